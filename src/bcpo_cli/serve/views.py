"""What ``bcpo serve`` shows, as JSON-ready dicts read from the store (app.py serves them).

The experiment page's curves, stress curves, Table 2 cells, verdict summary and claims are the report's
own frames (``reports.figures.curve_bands`` / ``stress_bands``, ``reports.tables.testing_table``,
``reports.bundle.table_grids``), turned into Plotly figure dicts and HTML here: one aggregation, so the
page and ``bcpo report`` cannot disagree.  The runs page reads the store in a fixed number of queries
whatever the number of runs (the last evaluation of each run by an index seek on
``ix_metrics_run_key_step``), so it stays fast at thousands of runs and millions of metric rows.
"""

from __future__ import annotations

import html
import json
import math
import time
from typing import Any

import numpy as np
import pandas as pd
from sqlalchemy import case, func, select

from ..eta import run_progress
from ..reports import bundle
from ..reports import figures as F
from ..reports import formats as fm
from ..reports import plots as P
from ..reports import tables as T
from ..reports.data import (
    NoData,
    Selection,
    algo_label,
    env_label,
    order_algos,
    order_envs,
)
from ..store import ResultStore, scrub
from ..store.models import Evaluation, Metric, Run, Tag

LAST_EVAL_KEYS = ("eval/train_return", "eval/test_return")
MAX_POINTS = 4000
"""A run page's curve is thinned to at most this many points (every k-th row, the last always kept): a
browser draws 10^4-point lines slowly and a 1,000-pixel plot cannot show more."""


def _num(x: Any) -> float | None:
    """A JSON number (NaN and inf are not JSON: null)."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


# -- change detection ---------------------------------------------------------------------------------
def version(store: ResultStore) -> dict[str, Any]:
    """A token that changes whenever anything a page shows changes: the newest metric and evaluation
    row ids (primary keys: O(1) reads), and the runs' count, progress and heartbeats.  ``done`` changes
    only when a run finishes, gains an evaluation (``bcpo eval`` and ``stress`` store rollouts) or is
    retagged (``bcpo runs tag`` moves runs in and out of the main runs): what the experiment pages, which
    count COMPLETED runs only as the report does, depend on."""
    with store.engine.connect() as c:
        m = c.execute(select(func.max(Metric.id))).scalar()
        e = c.execute(select(func.max(Evaluation.id))).scalar()
        r = c.execute(select(func.count(Run.id), func.sum(Run.steps_done), func.max(Run.heartbeat_at),
                             func.max(Run.ended_at),
                             func.sum(case((Run.status == "COMPLETED", 1), else_=0)))).one()
        t = c.execute(select(func.count(), func.sum(func.length(Tag.key) + func.length(Tag.value)))).one()
    done = f"{r[3]}:{r[4]}:{e}:{t[0]}:{t[1]}"
    return {"token": f"{m}:{r[0]}:{r[1]}:{r[2]}:{done}", "done": done, "metrics": m or 0}


# -- the runs page ------------------------------------------------------------------------------------
def runs_rows(store: ResultStore, algo: str | None = None, env: str | None = None,
              status: str | None = None, tag: str | None = None) -> list[dict[str, Any]]:
    """Every run (filtered like ``bcpo runs list``): id, algo, task, seed, tags, status, steps done and
    total, rate and ETA (RUNNING runs), host, and the last train and test evaluation."""
    recs = store.list_runs(algo=algo or None, env=env or None, status=status or None, tag=tag or None)
    if not recs:
        return []
    ids = [r.id for r in recs]
    last = {}
    with store.engine.connect() as c:
        tags: dict[int, dict[str, str]] = {i: {} for i in ids}
        for rid, k, v in c.execute(select(Tag.run_id, Tag.key, Tag.value).where(Tag.run_id.in_(ids))):
            tags[rid][k] = v
        for key in LAST_EVAL_KEYS:
            sub = (select(Metric.value).where(Metric.run_id == Run.id, Metric.key == key)
                   .order_by(Metric.step.desc()).limit(1).correlate(Run).scalar_subquery())
            last[key] = dict(c.execute(select(Run.id, sub).where(Run.id.in_(ids))).all())
    now = time.time()
    rows = []
    for r in recs:
        p = run_progress(store, r, now) if r.status == "RUNNING" else None
        rows.append({
            "id": r.id, "algo": r.algo, "algo_label": algo_label(r.algo), "env": r.env,
            "env_label": env_label(r.env), "seed": r.seed, "tags": tags[r.id], "status": r.status,
            "steps_done": r.steps_done, "steps": r.steps, "host": r.host,
            "rate_sps": _num(p.rate) if p else None, "eta_s": _num(p.eta) if p else None,
            "note": p.note if p else "",
            "train_return": _num(last["eval/train_return"].get(r.id)),
            "test_return": _num(last["eval/test_return"].get(r.id)),
            "created_at": r.created_at.isoformat(timespec="seconds"),
        })
    return rows


def filter_choices(store: ResultStore) -> dict[str, list[str]]:
    """The values each runs-page filter offers: algorithms, tasks and statuses present, tag keys=values."""
    with store.engine.connect() as c:
        algos = [a for (a,) in c.execute(select(Run.algo).distinct())]
        envs = [e for (e,) in c.execute(select(Run.env).distinct())]
        statuses = sorted(s for (s,) in c.execute(select(Run.status).distinct()))
        tags = sorted(f"{k}={v}" for k, v in c.execute(select(Tag.key, Tag.value).distinct()))
    return {"algo": order_algos(algos), "env": order_envs(envs), "status": statuses, "tag": tags}


# -- a run's page -------------------------------------------------------------------------------------
def run_detail(store: ResultStore, ref: str) -> dict[str, Any] | None:
    """A run's row, config, tags, metric keys (rows and last step each) and evaluation summary; None when
    no run has that id or hash prefix.  Text that could carry the database URL is scrubbed of its
    password (``store.scrub``)."""
    rec = store.get_run(ref)
    if rec is None:
        return None
    d = json.loads(scrub(json.dumps(rec.to_json()), store.url))
    with store.engine.connect() as c:
        keys = c.execute(select(Metric.key, func.count(), func.max(Metric.step))
                         .where(Metric.run_id == rec.id).group_by(Metric.key).order_by(Metric.key)).all()
    d["tags"] = store.tags(rec.id)
    d["metrics"] = [{"key": k, "rows": n, "last_step": s} for k, n, s in keys]
    d["metric_rows"] = sum(n for _, n, _ in keys)
    d["evaluations"] = [{**e, "mean_return": _num(e["mean_return"]), "min_return": _num(e["min_return"]),
                         "max_return": _num(e["max_return"])} for e in store.evaluation_summary(rec.id)]
    if rec.status == "RUNNING":
        p = run_progress(store, rec, time.time())
        d["rate_sps"], d["eta_s"], d["note"] = _num(p.rate), _num(p.eta), p.note
    return d


def metric_figure(store: ResultStore, run_id: int, key: str) -> dict[str, Any]:
    """One metric of one run against steps, as a Plotly figure (thinned to MAX_POINTS)."""
    pts = store.metric_series(run_id, key)
    if len(pts) > MAX_POINTS:
        k = math.ceil(len(pts) / MAX_POINTS)
        pts = pts[::k] + ([pts[-1]] if (len(pts) - 1) % k else [])
    x = [s for s, _ in pts]
    y = [_num(v) for _, v in pts]
    return {"data": [{"type": "scatter", "mode": "lines", "x": x, "y": y, "name": key,
                      "line": {"color": "#1f77b4", "width": 1.5}}],
            "layout": _layout(key, "environment steps", key), "rows": len(x)}


# -- the experiment pages -----------------------------------------------------------------------------
def _layout(title: str, xlabel: str, ylabel: str) -> dict[str, Any]:
    return {"title": {"text": title, "font": {"size": 13}}, "margin": {"l": 60, "r": 10, "t": 36, "b": 44},
            "xaxis": {"title": {"text": xlabel}}, "yaxis": {"title": {"text": ylabel}}, "height": 340,
            "legend": {"font": {"size": 10}}, "hovermode": "x unified"}


def rival(b: pd.DataFrame, x: str) -> str | None:
    """The contextual method other than BCPO and DR with the highest seed mean at its last ``x``."""
    last = b.sort_values(x).groupby("algo")["mean"].last().drop(["bcpo", "dr", "sac"], errors="ignore")
    return str(last.idxmax()) if len(last.dropna()) else None


def band_traces(b: pd.DataFrame, x: str, algos: list[str]) -> list[dict[str, Any]]:
    """Per algorithm of a band frame (figures.seed_band): a filled band (lo..hi, where it has one) and
    the seed-mean line, whose hover names the seeds behind each point (``n``).  As in the report's
    figures (``plots.bold_methods``), a panel of more than ``plots.BOLD_ABOVE`` methods draws BCPO, DR
    and the best rival bold and the rest faint (a click on a legend entry shows one alone)."""
    traces = []
    band = str(b.band.iloc[0]) if len(b) else "se"
    bold = P.bold_methods(algos, rival(b, x))
    for algo in algos:
        g = b[b.algo == algo].sort_values(x)
        if g.empty:
            continue
        color, label = P.algo_color(algo), algo_label(algo)
        faint = bold is not None and algo not in bold
        xs = [_num(v) for v in g[x]]
        if band != "seeds" and g.lo.notna().any():
            lo, hi = [_num(v) for v in g.lo], [_num(v) for v in g.hi]
            traces.append({"type": "scatter", "x": xs + xs[::-1], "y": hi + lo[::-1], "fill": "toself",
                           "fillcolor": color, "opacity": 0.06 if faint else 0.18, "line": {"width": 0},
                           "hoverinfo": "skip",
                           "showlegend": False, "legendgroup": algo, "name": f"{label} band"})
        if band == "seeds":
            for i in range(max(len(s) for s in g.seeds)):
                ys = [_num(s[i]) if i < len(s) else None for s in g.seeds]
                traces.append({"type": "scatter", "mode": "lines", "x": xs, "y": ys, "hoverinfo": "skip",
                               "line": {"color": color, "width": 0.6}, "opacity": 0.5,
                               "showlegend": False, "legendgroup": algo, "name": f"{label} seed"})
        traces.append({"type": "scatter", "mode": "lines", "x": xs, "y": [_num(v) for v in g["mean"]],
                       "name": label, "legendgroup": algo, "customdata": [int(n) for n in g.n],
                       "hovertemplate": f"{label}: %{{y:.4g}} (n=%{{customdata}})<extra></extra>",
                       "opacity": 0.45 if faint else 1.0,
                       "line": {"color": color, "width": 2.5 if algo == "bcpo" else 0.8 if faint else 1.5,
                                "dash": "solid" if algo == "bcpo" else "dash"}})
    return traces


def curve_panel(store: ResultStore, split: str, sel: Selection, band: str) -> dict[str, Any]:
    """Fig. 4 (``test``) or Fig. 8 (``train``) for one task: the report's ``curve_bands``, with the seeds
    behind each algorithm's last point (``seeds``) and its final seed mean (``final``)."""
    b = F.curve_bands(store, split, sel, band)
    algos = order_algos(b.algo)
    what = "test return (κ ∈ test set)" if split == "test" else "return on the training contexts"
    fig = {"data": band_traces(b, "step", algos),
           "layout": _layout(f"{env_label(str(sel.env))}: {what}; {F.BANDS[band]}", "environment steps",
                             "return")}
    final = {}
    for algo in algos:
        g = b[b.algo == algo].sort_values("step")
        final[algo] = {"label": algo_label(algo), "step": int(g.step.iloc[-1]),
                       "mean": _num(g["mean"].iloc[-1]), "n": int(g.n.iloc[-1])}
    return {"figure": fig, "final": final}


def stress_panel(store: ResultStore, sel: Selection, band: str) -> dict[str, Any]:
    """Fig. 5 for one task: return against κ at each run's final policy, the report's ``stress_bands``
    (a task with dims: along its first dim, the others nominal; the stress figure has every dim)."""
    b = F.stress_bands(store, sel, band)
    dims = [d for d in dict.fromkeys(b.sort_values("dim_index").dim) if d]
    if dims:
        b = b[b.dim == dims[0]]
    where = f": along {dims[0]} (the others nominal; every dim in the stress figure)" if dims else ""
    fig = {"data": band_traces(b, "kappa", order_algos(b.algo)),
           "layout": _layout(f"{env_label(str(sel.env))}: stress test{where}; {F.BANDS[band]}",
                             f"scale of {dims[0]}" if dims else "κ (context scale)", "return")}
    r = b.iloc[0]
    shapes = []
    for lo, hi in ((r.train_low, r.train_high),):
        if pd.notna(lo) and pd.notna(hi):
            shapes.append({"type": "rect", "xref": "x", "yref": "paper", "x0": float(lo), "x1": float(hi),
                           "y0": 0, "y1": 1, "fillcolor": "#888", "opacity": 0.08, "line": {"width": 0}})
    fig["layout"]["shapes"] = shapes
    return {"figure": fig}


def table2_cells(store: ResultStore, sel: Selection, k: int = T.LAST_K) -> list[dict[str, Any]]:
    """Table 2's cells of one task (the report's ``testing_table``): mean, SE, n and rank per method."""
    t = T.testing_table(store, sel, k)
    t = t[t.env == sel.env]
    rows = []
    for r in t.itertuples(index=False):
        se = r.std / np.sqrt(r.n) if r.n >= 2 else np.nan
        rows.append({"algo": r.algo, "label": algo_label(r.algo), "mean": _num(r.mean), "se": _num(se),
                     "n": int(r.n), "rank": None if pd.isna(r.rank) else int(r.rank)})
    return rows


def tables_html(store: ResultStore, sel: Selection, k: int = T.LAST_K) -> dict[str, str]:
    """The verdict summary and the claims table of one task as HTML, the report's own grids."""
    out, memo = {}, {}
    for name in ("summary", "claims"):
        try:
            grids, _ = bundle.table_grids(store, name, sel, k, memo)
            out[name] = "\n".join(fm.to_html(g) for g in grids)
        except NoData as e:
            out[name] = f"<p class=missing>{html.escape(str(e))}</p>"
    return out


def experiment(store: ResultStore, sel: Selection, band: str | None = None) -> dict[str, Any]:
    """Everything of one task's experiment page but the tables (``tables_html``, slower, recomputed only
    when a run finishes): the eval and train curves, the stress curves and Table 2's cells, each a
    message instead where the store has no data for it."""
    page: dict[str, Any] = {"env": sel.env, "env_label": env_label(str(sel.env))}
    for name, split, fig in (("test", "test", "eval-curves"), ("train", "train", "train-curves")):
        try:
            page[name] = curve_panel(store, split, sel, band or F.FIGURE_BANDS[fig])
        except NoData as e:
            page[name] = {"message": str(e)}
    try:
        page["stress"] = stress_panel(store, sel, band or F.FIGURE_BANDS["stress"])
    except NoData as e:
        page["stress"] = {"message": str(e)}
    try:
        page["table2"] = table2_cells(store, sel)
    except NoData as e:
        page["table2"] = []
        page["table2_message"] = str(e)
    return page


def tasks(store: ResultStore) -> list[dict[str, Any]]:
    """Each task with runs: its runs by status (the experiments index)."""
    with store.engine.connect() as c:
        rows = c.execute(select(Run.env, Run.status, func.count()).group_by(Run.env, Run.status)).all()
    by: dict[str, dict[str, int]] = {}
    for env, status, n in rows:
        by.setdefault(env, {})[status] = n
    return [{"env": e, "label": env_label(e), "statuses": by[e], "runs": sum(by[e].values())}
            for e in order_envs(by)]
