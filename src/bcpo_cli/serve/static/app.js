// bcpo serve: the pages, filled from the app's JSON API (bcpo_cli/serve/app.py).  No framework and no
// request to any other origin: Plotly is served by the app itself.  Every page polls /api/version each
// POLL_MS and refetches only when the store changed, so a row a training process writes shows within
// about a second, without a reload.
"use strict";
const POLL_MS = 1000;
const $ = (sel, el = document) => el.querySelector(sel);
const h = (tag, attrs = {}, ...kids) => {
  const el = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v === null || v === undefined || v === false) continue;
    if (k === "text") el.textContent = v; else if (k === "html") el.innerHTML = v;
    else if (k.startsWith("on")) el.addEventListener(k.slice(2), v); else el.setAttribute(k, v);
  }
  for (const kid of kids.flat()) if (kid !== null && kid !== undefined)
    el.append(kid instanceof Node ? kid : document.createTextNode(String(kid)));
  return el;
};
const num = (x, digits = 4) => (x === null || x === undefined) ? "–" :
  (Math.abs(x) >= 10 ** digits ? x.toFixed(0) : Number(x.toPrecision(digits)).toString());
const eta = (s) => {
  if (s === null || s === undefined) return "?";
  s = Math.round(s);
  return `${Math.floor(s / 3600)}:${String(Math.floor(s % 3600 / 60)).padStart(2, "0")}:${String(s % 60).padStart(2, "0")}`;
};
const steps = (n) => n >= 1000 ? `${Math.round(n / 100) / 10}k` : String(n);
const qs = (o) => { const p = new URLSearchParams(); for (const [k, v] of Object.entries(o)) if (v) p.set(k, v); const s = p.toString(); return s ? "?" + s : ""; };

async function api(path) {
  const r = await fetch(path, { headers: { Accept: "application/json" } });
  let body;
  try { body = await r.json(); } catch (e) { body = { error: `${r.status} ${r.statusText}` }; }
  if (!r.ok) throw new Error(body.error || `${r.status} ${r.statusText}`);
  return body;
}
function showError(e) {
  const box = $("#error");
  if (e) { box.textContent = String(e.message || e); box.hidden = false; $("#live").classList.add("stale"); }
  else { box.hidden = true; $("#live").classList.remove("stale"); }
}
let plotlyLoaded = null;
function loadPlotly() {  // 4.8 MB of script: only the pages that draw load it
  if (!plotlyLoaded) plotlyLoaded = new Promise((ok, fail) => {
    const s = h("script", { src: "/static/plotly.min.js" });
    s.onload = ok; s.onerror = () => fail(new Error("cannot load /static/plotly.min.js"));
    document.head.append(s);
  });
  return plotlyLoaded;
}
async function plot(el, fig) {
  await loadPlotly();
  Plotly.react(el, fig.data, fig.layout, { displaylogo: false, responsive: true });
}

// -- the runs page -----------------------------------------------------------------------------------
const RUN_FILTERS = ["algo", "env", "status", "tag"];
function runsPage(main) {
  const params = new URLSearchParams(location.search);
  const filters = Object.fromEntries(RUN_FILTERS.map((k) => [k, params.get(k) || ""]));
  const bar = h("div", { class: "filters", id: "filters" });
  const title = h("h1", { id: "runs-title" }, "Runs");
  const table = h("table", { id: "runs" });
  main.replaceChildren(title, bar, table);
  let choices = null;
  function drawFilters(ch) {
    const key = JSON.stringify(ch);
    if (key === choices) return;
    choices = key;
    bar.replaceChildren(...RUN_FILTERS.map((k) => {
      const sel = h("select", { id: `filter-${k}`, onchange: (ev) => {
        filters[k] = ev.target.value;
        history.replaceState(null, "", location.pathname + qs(filters));
        refresh();
      } }, h("option", { value: "", text: `every ${k === "env" ? "task" : k}` }),
      ...ch[k].map((v) => h("option", { value: v, text: v, selected: v === filters[k] ? "" : null })));
      if (filters[k] && !ch[k].includes(filters[k])) sel.append(h("option", { value: filters[k], text: filters[k], selected: "" }));
      return h("label", {}, sel);
    }));
  }
  async function refresh() {
    const d = await api("/api/runs" + qs(filters));
    drawFilters(d.filters);
    const live = d.runs.filter((r) => r.status === "RUNNING").length;
    title.textContent = `${d.runs.length} runs` + (live ? ` (${live} running)` : "");
    const head = ["id", "algorithm", "task", "seed", "tags", "status", "steps", "rate (steps/s)", "ETA", "host", "train", "test"];
    const left = new Set(["id", "algorithm", "task", "tags", "status", "steps", "host"]);
    const rows = d.runs.map((r) => h("tr", { "data-run-id": r.id, "data-status": r.status },
      h("td", { class: "l" }, h("a", { href: `/runs/${r.id}` }, String(r.id))),
      h("td", { class: "l algo" }, r.algo), h("td", { class: "l env" }, r.env), h("td", { class: "seed" }, r.seed),
      h("td", { class: "l tags" }, Object.entries(r.tags).map(([k, v]) => h("span", { class: "tag" }, `${k}=${v}`))),
      h("td", { class: `l st-${r.status} status` }, r.status),
      h("td", { class: "l steps", "data-steps-done": r.steps_done },
        h("span", { class: "bar" }, h("span", { style: `width:${Math.min(100, 100 * r.steps_done / Math.max(r.steps, 1)).toFixed(1)}%` })),
        `${steps(r.steps_done)} / ${steps(r.steps)}`),
      h("td", { class: "rate" }, r.status === "RUNNING" ? (r.rate_sps !== null ? num(r.rate_sps, 3) : (r.note || "?")) : "–"),
      h("td", { class: "eta" }, r.status === "RUNNING" && r.note !== "stale" ? eta(r.eta_s) : "–"),
      h("td", { class: "l host" }, r.host || "–"),
      h("td", { class: "train" }, num(r.train_return)), h("td", { class: "test" }, num(r.test_return))));
    table.replaceChildren(h("thead", {}, h("tr", {}, head.map((c) => h("th", { class: left.has(c) ? "l" : null }, c)))), h("tbody", {}, rows));
  }
  return { refresh, name: "runs" };
}

// -- a run's page ------------------------------------------------------------------------------------
function runPage(main, ref) {
  let key = new URLSearchParams(location.search).get("metric") || "";
  const head = h("h1", { id: "run-title" }, `Run ${ref}`);
  const facts = h("table", { class: "kv", id: "run-facts" });
  const picker = h("select", { id: "metric-key", onchange: (ev) => { key = ev.target.value; history.replaceState(null, "", location.pathname + qs({ metric: key })); drawMetric(); } });
  const count = h("span", { id: "metric-rows" }, "");
  const plotEl = h("div", { id: "metric-plot" });
  const evals = h("table", { id: "evaluations" });
  const config = h("pre", { id: "config" });
  main.replaceChildren(head, facts, h("h2", {}, "Metrics"), h("div", { class: "filters" }, h("label", {}, "metric ", picker), count), plotEl,
    h("h2", {}, "Evaluations"), evals, h("h2", {}, "Config"), config);
  let keys = "";
  loadPlotly();
  async function drawMetric() {
    if (!key) return;
    const f = await api(`/api/runs/${encodeURIComponent(ref)}/metric` + qs({ key }));
    await plot(plotEl, f);
    plotEl.dataset.points = f.rows;
  }
  async function refresh() {
    const d = await api(`/api/runs/${encodeURIComponent(ref)}`);
    head.textContent = `Run ${d.id}: ${d.algo} on ${d.env}, seed ${d.seed}`;
    const rows = [["status", d.status], ["steps", `${d.steps_done} / ${d.steps}`],
      ...(d.status === "RUNNING" ? [["rate (steps/s)", d.rate_sps !== null ? num(d.rate_sps, 3) : d.note || "?"], ["ETA", eta(d.eta_s)]] : []),
      ["host", d.host || "–"], ["device", d.device || "–"], ["created", d.created_at], ["started", d.started_at || "–"],
      ["ended", d.ended_at || "–"], ["git", `${d.git_commit || "–"}${d.git_dirty ? " (dirty)" : ""}`],
      ["config hash", d.config_hash], ["tags", Object.entries(d.tags).map(([k, v]) => `${k}=${v}`).join(", ") || "–"],
      ...(d.failure_reason ? [["failure", d.failure_reason]] : [])];
    facts.replaceChildren(...rows.map(([k, v]) => h("tr", {}, h("th", {}, k), h("td", { class: "l", "data-fact": k }, v))));
    const ks = d.metrics.map((m) => m.key);
    if (!key) key = ks.includes("eval/test_return") ? "eval/test_return" : (ks[0] || "");
    if (ks.join() !== keys) {
      keys = ks.join();
      picker.replaceChildren(...d.metrics.map((m) => h("option", { value: m.key, selected: m.key === key ? "" : null }, `${m.key} (${m.rows})`)));
    }
    const last = Math.max(-1, ...d.metrics.map((m) => m.last_step));
    count.textContent = `${d.metric_rows} metric rows, last at step ${last < 0 ? "–" : last}`;
    count.dataset.rows = d.metric_rows;
    evals.replaceChildren(h("thead", {}, h("tr", {}, ["step", "split", "episodes", "mean", "min", "max"].map((c) => h("th", {}, c)))),
      h("tbody", {}, d.evaluations.map((e) => h("tr", {}, h("td", { class: "l" }, e.step), h("td", { class: "l" }, e.split), h("td", {}, e.episodes),
        h("td", {}, num(e.mean_return)), h("td", {}, num(e.min_return)), h("td", {}, num(e.max_return))))));
    config.textContent = JSON.stringify(d.config, null, 2);
    await drawMetric();
  }
  return { refresh, name: "run" };
}

// -- the experiments ---------------------------------------------------------------------------------
let INFO = null;
function downloads(env) {
  const q = env ? qs({ env }) : "";
  return h("p", { class: "downloads", id: "downloads" }, "Figures (as bcpo report draws them): ",
    INFO.figures.map((f, i) => h("span", {}, i ? " · " : "", `${f} `, INFO.figure_types.map((t) => h("a", { href: `/api/figures/${f}.${t}${q}`, download: "" }, t)))));
}
function experimentsPage(main) {
  async function refresh() {
    const d = await api("/api/tasks");
    main.replaceChildren(h("h1", {}, "Experiments"), h("table", { id: "tasks" },
      h("thead", {}, h("tr", {}, ["task", "runs", "by status"].map((c) => h("th", {}, c)))),
      h("tbody", {}, d.tasks.map((t) => h("tr", { "data-env": t.env }, h("td", { class: "l" }, h("a", { href: `/experiments/${t.env}` }, t.label)),
        h("td", {}, t.runs), h("td", { class: "l" }, Object.entries(t.statuses).map(([s, n]) => `${s} ${n}`).join(", ")))))),
      downloads(null));
  }
  return { refresh, name: "experiments" };
}

function experimentPage(main, env) {
  const params = new URLSearchParams(location.search);
  const opts = { band: params.get("band") || "", precision: params.get("precision") || "" };
  const title = h("h1", { id: "exp-title" }, env);
  const controls = h("div", { class: "filters" },
    h("label", {}, "band ", h("select", { id: "band", onchange: (ev) => { opts.band = ev.target.value; changed(); } },
      h("option", { value: "", text: "each figure's default" }),
      Object.entries(INFO.bands).map(([k, v]) => h("option", { value: k, text: v, selected: k === opts.band ? "" : null })))),
    h("label", {}, "precision ", h("select", { id: "precision", onchange: (ev) => { opts.precision = ev.target.value; changed(); } },
      INFO.precisions.map((p) => h("option", { value: p, text: p, selected: p === (opts.precision || "fp32") ? "" : null })))));
  const table2 = h("table", { id: "table2" });
  const panels = h("div", { class: "panels" });
  const mk = (id, label) => { const p = h("div", { class: "panel", id: `panel-${id}` }, h("div", { class: "plot" }), h("div", { class: "finals" })); p.dataset.label = label; return p; };
  const P = { test: mk("test", "eval curves"), train: mk("train", "train curves"), stress: mk("stress", "stress") };
  panels.append(P.test, P.train, P.stress);
  const summary = h("div", { class: "tables", id: "summary" }, h("p", { class: "muted" }, "computing…"));
  const claims = h("div", { class: "tables", id: "claims" }, h("p", { class: "muted" }, "computing…"));
  main.replaceChildren(title, controls, h("h2", {}, "Asymptotic test return (Table 2)"), table2, panels,
    h("h2", {}, "Verdict summary"), summary, h("h2", {}, "Claims"), claims, h("h2", {}, "Downloads"), downloads(env));
  let done = null;
  loadPlotly();  // while the data is computed
  function changed() { history.replaceState(null, "", location.pathname + qs(opts)); done = null; refresh(); }
  async function panel(el, d, split) {
    const plotEl = $(".plot", el), fin = $(".finals", el);
    if (d.message) { plotEl.replaceChildren(h("p", { class: "msg" }, d.message)); fin.replaceChildren(); return; }
    if (!plotEl.classList.contains("js-plotly-plot")) plotEl.replaceChildren();
    await plot(plotEl, d.figure);
    fin.replaceChildren(...Object.entries(d.final || {}).map(([a, f]) => h("span", { class: "final", "data-algo": a, "data-split": split, "data-mean": f.mean, "data-n": f.n },
      `${f.label} ${num(f.mean)} (n=${f.n} at ${steps(f.step)})`)));
  }
  async function refresh(v) {
    const now = v ? v.done : (await api("/api/version")).done;
    // the tables (claims: bootstraps) change only when a run finishes: fetched beside the curves, not after
    const tables = now === done ? null : api(`/api/experiments/${encodeURIComponent(env)}/tables` + qs(opts)).then((t) => {
      summary.innerHTML = t.summary; claims.innerHTML = t.claims; done = now;
    });
    const d = await api(`/api/experiments/${encodeURIComponent(env)}` + qs(opts));
    title.textContent = `${d.env_label}: every method, seed-averaged`;
    table2.replaceChildren(h("thead", {}, h("tr", {}, ["method", "mean", "± SE", "n", "rank"].map((c) => h("th", {}, c)))),
      h("tbody", {}, d.table2.map((r) => h("tr", { "data-algo": r.algo }, h("td", { class: "l" }, r.label),
        h("td", { class: "mean", "data-value": r.mean }, num(r.mean)), h("td", {}, num(r.se, 3)), h("td", { class: "n" }, r.n), h("td", {}, r.rank ?? "–")))));
    if (d.table2_message) table2.append(h("caption", { class: "missing" }, d.table2_message));
    await Promise.all([panel(P.test, d.test, "test"), panel(P.train, d.train, "train"), panel(P.stress, d.stress, "stress")]);
    if (tables) await tables;
  }
  return { refresh, name: "experiment" };
}

// -- routing and the live poll -----------------------------------------------------------------------
async function main() {
  const url = new URL(location.href);
  if (url.searchParams.has("token")) {  // the cookie holds it now: keep it out of the address bar
    url.searchParams.delete("token");
    history.replaceState(null, "", url.pathname + url.search);
  }
  const root = $("#main");
  try { INFO = await api("/api/info"); } catch (e) { showError(e); INFO = { figures: [], figure_types: [], bands: {}, precisions: ["fp32"] }; }
  $("#db").textContent = INFO.db || "";
  const parts = location.pathname.split("/").filter(Boolean).map(decodeURIComponent);
  let view;
  if (parts[0] === "runs" && parts[1]) view = runPage(root, parts[1]);
  else if (parts[0] === "experiments" && parts[1]) view = experimentPage(root, parts[1]);
  else if (parts[0] === "experiments") view = experimentsPage(root);
  else view = runsPage(root);
  $(`#nav-${view.name.startsWith("run") ? "runs" : "experiments"}`).classList.add("on");
  let token = null, busy = false;
  async function tick() {
    if (busy) return;
    busy = true;
    try {
      const v = await api("/api/version");
      if (v.token !== token) {
        await view.refresh(v);
        token = v.token;
        document.body.dataset.version = token;
        document.body.dataset.loaded = view.name;
      }
      showError(null);
      $("#live").textContent = `live · ${new Date().toLocaleTimeString()}`;
    } catch (e) { showError(e); token = null; }
    finally { busy = false; }
  }
  await tick();
  setInterval(tick, POLL_MS);
}
document.addEventListener("DOMContentLoaded", main);
