"""Diagnostics as DataFrames: issue 21's encoder-ratio study, SPDRL's target term and the replay gap, and
what the runs cost (issue 24).

Pure functions of the store (``data``): they read only keys listed in ``data.REPORT_METRICS``, so
``bcpo runs prune`` keeps what they need.  ``scripts/results_page.py`` and ``studies/enc-ratio/readout.py``
render them.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from ..store import ResultStore
from .data import Selection, completed, curves, env_label, load_runs, metric_frame, order_algos, order_envs

STUDY_TAG = "study=enc-ratio"
"""Tag of the encoder-ratio study's runs (studies/enc-ratio/README.md)."""
MIN_RATIO = 5.0
"""The rule's floor: Alg. 1's "N_enc >> N_rl" (ratio 2 is measured, never chosen)."""
RULE = ("among the ratios ≥ 5 (Alg. 1's N_enc ≫ N_rl) with 3 seeds, the smallest r whose mean final test "
        "return R(r) ≥ R(best) − 2·sqrt(SE(r)² + SE(best)²), best = the ratio with the highest R "
        "(studies/enc-ratio/README.md).")
"""``choose_ratio``'s rule in words, as the study's README fixed it before the runs."""
SPACE_TAG = "study=space-order"
"""Tag of the SPaCE-ordering study's runs (studies/space-order/README.md)."""
ORDER_RULE = ("if |R(absolute) − R(improvement)| > 2·sqrt(SE(absolute)² + SE(improvement)²), the arm with "
              "the higher R; otherwise improvement, the paper's rule as reported "
              "(studies/space-order/README.md).")
"""``choose_order``'s rule in words, as the study's README fixed it before the runs."""
REPLAY_TAG = "study=replay-gap"
"""Tag of the replay-gap ablation's runs (studies/replay-gap/README.md)."""
REPLAY_RULE = ("P = the mean whole-buffer probe at the last diagnostic, noise = 2·sqrt(SE(recency 1)² + "
               "SE(default)²): data age explains the gap if P(recency 1) − P(default) > noise and the oldest "
               "fifth's accuracy rises by more than its own noise; if the difference is within the noise, "
               "data age alone does not explain it and the curriculum is the next test; a probe beyond the "
               "noise with the oldest fifth within its own: data age explains part of it; a probe lower "
               "beyond the noise: data age does not explain it (studies/replay-gap/README.md; the last two "
               "cases were written down before the runs finished).")
"""``choose_recency``'s rule in words, as the ablation's README fixed it before the runs."""
ALPHA_SHARE = 0.5
"""Issue 21's check of SPDRL: alpha > 0 over at least this share of a run's teacher updates."""


def _final(m: pd.DataFrame) -> pd.DataFrame:
    """Each run's value at its last step (one row per run_id)."""
    return m.sort_values("step").groupby("run_id", as_index=False).last()


def _returns(store: ResultStore, runs: pd.DataFrame) -> pd.DataFrame:
    """Per run: ``run_id, final_test`` (its last test evaluation), ``mean_test`` (over all of them) and
    ``wall_min`` (the last stretch's ended - started)."""
    test = curves(store, runs, "test")
    out = _final(test)[["run_id", "value"]].rename(columns={"value": "final_test"})
    out = out.merge(test.groupby("run_id", as_index=False).value.mean().rename(
        columns={"value": "mean_test"}), on="run_id")
    walls = {r.id: (r.ended_at - r.started_at).total_seconds() / 60 if r.ended_at and r.started_at
             else math.nan for r in store.list_runs(ids=[int(i) for i in runs.run_id])}
    out["wall_min"] = out.run_id.map(walls)
    return out


def enc_ratio_study(store: ResultStore, tag: str = STUDY_TAG) -> pd.DataFrame:
    """One row per COMPLETED study run: ``run_id, seed, ratio, final_test, mean_test, probe_acc,
    nce_eval, encoder_share, wall_min``.  ``final_test`` is the last test evaluation (step = steps),
    ``mean_test`` the mean over all of the run's test evaluations (the curve's area over its length),
    the diagnostics are the last ones the run logged, ``wall_min`` the run's wall minutes (ended - started
    of its last stretch; a resumed run's earlier stretches are not in it)."""
    runs = completed(load_runs(store, Selection(tag=tag)))
    cols = ["run_id", "seed", "ratio", "final_test", "mean_test", "probe_acc", "nce_eval", "encoder_share",
            "wall_min"]
    if runs.empty:
        return pd.DataFrame(columns=cols)
    runs = runs.assign(ratio=[float(p["algo_params.enc_ratio"]) for p in runs.params])
    out = runs[["run_id", "seed", "ratio"]].merge(_returns(store, runs), on="run_id")
    for key, name in (("ib/probe_acc", "probe_acc"), ("ib/nce_eval", "nce_eval"),
                      ("time/encoder_share", "encoder_share")):
        m = _final(metric_frame(store, runs, key))[["run_id", "value"]].rename(columns={"value": name})
        out = out.merge(m, on="run_id", how="left")
    return out[cols].sort_values(["ratio", "seed"]).reset_index(drop=True)


def ratio_summary(study: pd.DataFrame) -> pd.DataFrame:
    """Per ratio: seeds, the mean and standard error (seed std / sqrt n) of the final test return, the
    means of the other columns."""
    g = study.groupby("ratio")
    out = g.agg(seeds=("run_id", "size"), final_test=("final_test", "mean"),
                final_sd=("final_test", "std"), mean_test=("mean_test", "mean"),
                probe_acc=("probe_acc", "mean"), nce_eval=("nce_eval", "mean"),
                encoder_share=("encoder_share", "mean"), wall_min=("wall_min", "mean")).reset_index()
    out["final_se"] = out.final_sd / np.sqrt(out.seeds)
    return out


def choose_ratio(summary: pd.DataFrame, min_seeds: int = 3) -> tuple[float | None, str]:
    """The study's decision rule (studies/enc-ratio/README.md, fixed before the runs): among ratios >=
    ``MIN_RATIO`` with ``min_seeds`` seeds, the smallest r with R(r) >= R(best) - 2 sqrt(SE(r)^2 +
    SE(best)^2), best = the highest mean final test return R.  Returns (ratio, why); None while a
    candidate ratio lacks its seeds."""
    cand = summary[summary.ratio >= MIN_RATIO]
    short = cand[cand.seeds < min_seeds]
    if cand.empty or not short.empty:
        missing = ", ".join(f"{r:g} ({n} of {min_seeds})" for r, n in zip(short.ratio, short.seeds,
                                                                           strict=True))
        return None, f"not decided: ratios short of {min_seeds} seeds: {missing or 'no runs'}"
    best = cand.loc[cand.final_test.idxmax()]
    ok = cand[cand.final_test >= best.final_test - 2 * np.sqrt(cand.final_se ** 2 + best.final_se ** 2)]
    r = float(ok.ratio.min())
    return r, (f"best R = {best.final_test:.1f} ± {best.final_se:.1f} at ratio {best.ratio:g}; "
               f"within 2 pooled SE: {', '.join(f'{x:g}' for x in sorted(ok.ratio))}; smallest: {r:g}")


def order_study(store: ResultStore, tag: str = SPACE_TAG) -> pd.DataFrame:
    """One row per COMPLETED run of the SPaCE-ordering study: ``run_id, seed, order, final_test, mean_test,
    wall_min`` (as ``enc_ratio_study``)."""
    runs = completed(load_runs(store, Selection("space", tag=tag)))
    cols = ["run_id", "seed", "order", "final_test", "mean_test", "wall_min"]
    if runs.empty:
        return pd.DataFrame(columns=cols)
    runs = runs.assign(order=[str(p["algo_params.order"]).strip('"') for p in runs.params])
    out = runs[["run_id", "seed", "order"]].merge(_returns(store, runs), on="run_id")
    return out[cols].sort_values(["order", "seed"]).reset_index(drop=True)


def order_summary(study: pd.DataFrame) -> pd.DataFrame:
    """Per ordering: seeds, mean and standard error of the final test return, mean curve, mean wall."""
    g = study.groupby("order")
    out = g.agg(seeds=("run_id", "size"), final_test=("final_test", "mean"), final_sd=("final_test", "std"),
                mean_test=("mean_test", "mean"), wall_min=("wall_min", "mean")).reset_index()
    out["final_se"] = out.final_sd / np.sqrt(out.seeds)
    return out


def choose_order(summary: pd.DataFrame, min_seeds: int = 3) -> tuple[str | None, str]:
    """The SPaCE-ordering rule (``ORDER_RULE``): (order, why); None while an arm lacks ``min_seeds``."""
    arms = summary.set_index("order")
    short = [f"{o} ({int(arms.seeds.get(o, 0))} of {min_seeds})" for o in ("absolute", "improvement")
             if arms.seeds.get(o, 0) < min_seeds]
    if short:
        return None, f"not decided: arms short of {min_seeds} seeds: {', '.join(short)}"
    a, i = arms.loc["absolute"], arms.loc["improvement"]
    gap, noise = a.final_test - i.final_test, 2 * math.sqrt(a.final_se ** 2 + i.final_se ** 2)
    if abs(gap) > noise:
        pick = "absolute" if gap > 0 else "improvement"
        return pick, f"gap R(absolute) - R(improvement) = {gap:.1f} beyond the noise {noise:.1f}: {pick}"
    return "improvement", (f"gap R(absolute) - R(improvement) = {gap:.1f} within the noise {noise:.1f}: "
                           "not told apart, so the paper's rule, improvement")


UNMATCHED = ("seed", "algo_params.recency")
"""What may differ between the ablation's runs and the main runs they are compared with."""


def _comparable(p: dict, q: dict) -> bool:
    """Two runs' configs agree on every key both store but ``UNMATCHED`` (a key one lacks is one a later
    version added, such as ``spec``: it cannot differ in substance)."""
    return all(p[k] == q[k] for k in (p.keys() & q.keys()) - set(UNMATCHED))


def recency_study(store: ResultStore, tag: str = REPLAY_TAG) -> pd.DataFrame:
    """The replay-gap ablation (issue 21): one row per COMPLETED run, its runs (tagged ``tag``) beside the
    main BCPO runs whose config agrees with one of them on everything but seed and ``recency`` (task,
    steps, encoder ratio, β horizon, ...: the comparison the README fixed): ``run_id, env, seed,
    recency, probe_acc, age0, age4, nce_eval, final_test, mean_test, wall_min`` (the diagnostics at each
    run's last one, as ``replay_gap``).  Runs without the age split are left out."""
    cols = ["run_id", "env", "seed", "recency", "probe_acc", "age0", "age4", "nce_eval", "final_test",
            "mean_test", "wall_min"]
    arm = completed(load_runs(store, Selection("bcpo", tag=tag)))
    if arm.empty:
        return pd.DataFrame(columns=cols)
    main = completed(load_runs(store, Selection("bcpo")))
    main = main[~main.run_id.isin(arm.run_id)]
    main = main[np.array([any(_comparable(p, q) for q in arm.params) for p in main.params], dtype=bool)]
    runs = pd.concat([arm, main], ignore_index=True)
    # a run stored before recency was a parameter predates the age split too: it has nothing to add
    runs = runs[["algo_params.recency" in p for p in runs.params]]
    runs = runs.assign(recency=[float(p["algo_params.recency"]) for p in runs.params])
    gap = pd.concat([replay_gap(store, Selection("bcpo", tag=tag)), replay_gap(store, Selection("bcpo"))],
                    ignore_index=True)
    if gap.empty:
        return pd.DataFrame(columns=cols)
    out = runs[["run_id", "env", "seed", "recency"]].merge(
        gap.drop_duplicates("run_id")[["run_id", "probe_acc", "age0", "age4"]], on="run_id")
    nce = _final(metric_frame(store, runs, "ib/nce_eval"))[["run_id", "value"]].rename(
        columns={"value": "nce_eval"})
    out = out.merge(nce, on="run_id", how="left").merge(_returns(store, runs), on="run_id")
    return out[cols].sort_values(["env", "recency", "seed"]).reset_index(drop=True)


def recency_summary(study: pd.DataFrame) -> pd.DataFrame:
    """Per task and recency: runs, the mean and standard error (seed sd / sqrt n) of the whole-buffer
    probe, its oldest fifth and the final test return, the means of the other columns."""
    g = study.groupby(["env", "recency"], sort=False)
    out = g.agg(seeds=("run_id", "size"), probe_acc=("probe_acc", "mean"), probe_sd=("probe_acc", "std"),
                age0=("age0", "mean"), age4=("age4", "mean"), age4_sd=("age4", "std"),
                nce_eval=("nce_eval", "mean"), final_test=("final_test", "mean"),
                final_sd=("final_test", "std"), mean_test=("mean_test", "mean"),
                wall_min=("wall_min", "mean")).reset_index()
    for m in ("probe", "age4", "final"):
        out[f"{m}_se"] = out[f"{m}_sd"] / np.sqrt(out.seeds)
    return out.sort_values(["env", "recency"]).reset_index(drop=True)


def choose_recency(summary: pd.DataFrame, min_seeds: int = 3) -> tuple[str | None, str]:
    """The replay-gap ablation's reading (``REPLAY_RULE``), per task: (verdict, why); None while an arm
    lacks ``min_seeds`` runs.  The default arm is a task's smallest recency, the ablation's its largest."""
    if "env" not in summary:
        summary = summary.assign(env="")
    readings = [_read_recency(g, min_seeds) for _, g in summary.groupby("env", sort=False)]
    if len(readings) == 1:
        return readings[0]
    labels = [env_label(e) for e in summary.env.unique()]
    whys = "; ".join(f"{t}: {w}" for t, (_, w) in zip(labels, readings, strict=True))
    if any(v is None for v, _ in readings):
        return None, whys
    return "; ".join(f"{t}: {v}" for t, (v, _) in zip(labels, readings, strict=True)), whys


def _read_recency(summary: pd.DataFrame, min_seeds: int) -> tuple[str | None, str]:
    if len(summary) < 2 or (summary.seeds < min_seeds).any():
        have = ", ".join(f"recency {r:g} ({int(n)})" for r, n in zip(summary.recency, summary.seeds,
                                                                    strict=True))
        return None, f"not decided: each arm needs {min_seeds} runs; have {have or 'none'}"
    d, a = summary.iloc[0], summary.iloc[-1]
    gap, noise = a.probe_acc - d.probe_acc, 2 * math.sqrt(a.probe_se ** 2 + d.probe_se ** 2)
    old, old_noise = a.age4 - d.age4, 2 * math.sqrt(a.age4_se ** 2 + d.age4_se ** 2)
    head = (f"probe P(recency {a.recency:g}) − P(recency {d.recency:g}) = {gap:+.2f} against the noise "
            f"{noise:.2f}; oldest fifth {old:+.2f} against {old_noise:.2f}")
    if gap > noise and old > old_noise:
        return "data age explains the gap", f"{head}: both beyond the noise"
    if abs(gap) <= noise:
        return ("data age alone does not explain the gap",
                f"{head}: the probe within the noise, so the curriculum is the next test")
    if gap > noise:
        return ("data age explains part of the gap",
                f"{head}: the probe rises beyond the noise, the oldest fifth not beyond its own")
    return "data age does not explain the gap", f"{head}: coding the whole buffer lowers the probe"


ON_TARGET_KL = 0.01
"""SPDRL's context distribution is "on its target" once KL(p || target) (``curriculum/kl_target``) is below
this: from then on each update can only hold it there, and SPDRL is Gaussian domain randomisation."""


def spdrl_alpha(store: ResultStore, sel: Selection = Selection()) -> pd.DataFrame:
    """Per SPDRL run: ``run_id, env, seed, updates`` (teacher updates, ``curriculum/teacher_updates``
    increments), ``alpha_on`` (of those, with ``curriculum/alpha`` > 0), ``alpha_zero`` (the others: spdl
    makes its first 24 at alpha = 0), ``share``, the first step with alpha > 0, ``on_target_step`` (the
    first step with KL(p || target) < ON_TARGET_KL, NaN if never) and ``updates_to_target`` (updates done
    by then).  The checks that the target term acts in every run and of how the updates are paced
    against spdl's ≈ 400 (baselines/spdrl.toml)."""
    runs = completed(load_runs(store, Selection("spdrl", sel.env, sel.tag, sel.arm)))
    cols = ["run_id", "env", "seed", "updates", "alpha_on", "alpha_zero", "share", "first_alpha_step",
            "on_target_step", "updates_to_target"]
    if runs.empty:
        return pd.DataFrame(columns=cols)
    keys = ["curriculum/alpha", "curriculum/teacher_updates", "curriculum/kl_target"]
    m = metric_frame(store, runs, keys)
    w = m.pivot_table(index=["run_id", "step"], columns="key", values="value").reset_index()
    w = w.reindex(columns=["run_id", "step", *keys])
    rows = []
    for r in runs.itertuples():
        x = w[w.run_id == r.run_id].sort_values("step")
        if x.empty or x["curriculum/teacher_updates"].isna().all():
            rows.append((r.run_id, r.env, r.seed, 0, 0, 0, math.nan, math.nan, math.nan, math.nan))
            continue
        upd = x[x["curriculum/teacher_updates"].diff().fillna(x["curriculum/teacher_updates"]) > 0]
        on = upd[upd["curriculum/alpha"] > 0]
        hit = x[x["curriculum/kl_target"] < ON_TARGET_KL]
        t = float(hit.step.min()) if len(hit) else math.nan
        done = float(x[x.step <= t]["curriculum/teacher_updates"].max()) if len(hit) else math.nan
        rows.append((r.run_id, r.env, r.seed, len(upd), len(on), len(upd) - len(on),
                     len(on) / len(upd) if len(upd) else math.nan,
                     float(on.step.min()) if len(on) else math.nan, t, done))
    return pd.DataFrame(rows, columns=cols)


def replay_gap(store: ResultStore, sel: Selection = Selection()) -> pd.DataFrame:
    """BCPO's whole-buffer probe at each run's last diagnostic, split by data age and by context (issue
    21): one row per run with ``probe_acc``, ``age0`` (newest fifth) .. ``age4`` (oldest), and per cell
    ``c{i}`` (accuracy) and ``share{i}`` (the cell's share of D_rec).  Runs without the split (before
    issue 21) are left out."""
    runs = completed(load_runs(store, Selection("bcpo", sel.env, sel.tag, sel.arm)))
    if runs.empty:
        return pd.DataFrame()
    m = metric_frame(store, runs, ["ib/probe_acc%", "ib/recent_share_%"], like=True)
    if m.empty or not m.key.str.startswith("ib/probe_acc_age").any():
        return pd.DataFrame()
    last = m[m.step == m.groupby("run_id").step.transform("max")]
    w = last.pivot_table(index=["run_id", "env", "seed"], columns="key", values="value").reset_index()
    w.columns = [c.replace("ib/probe_acc_age", "age").replace("ib/probe_acc_c", "c")
                 .replace("ib/recent_share_c", "share").replace("ib/probe_acc", "probe_acc")
                 for c in w.columns]
    return w[w.age0.notna()].reset_index(drop=True)


COST_COLUMNS = ["run_id", "algo", "env", "seed", "steps", "train_sps", "hours"]


def run_costs(store: ResultStore, sel: Selection = Selection()) -> pd.DataFrame:
    """What each COMPLETED run cost, from its ``time/sps`` rows: ``run_id, algo, env, seed, steps,
    train_sps, hours``.

    The row at step s is the env steps since the previous log point over the wall seconds between them
    (training.py logs every ``LOG_INTERVAL`` steps and at the last), so evaluations and BCPO's encoder
    phases are inside it.  ``hours``: the sum over the rows of (s - s_prev) / sps.  A resume deletes the
    rows after its checkpoint and starts its clock anew, so a run trained in several stretches counts
    each step once and not the time it lay dead (``ended_at - started_at`` holds only the last stretch).
    ``train_sps``: the training phase's steps over its seconds, the rows that start after the warm-up
    (the warm-up's random steps are ~100x faster; the first update's row, with BCPO's pre-training, is in
    ``hours`` only).  Runs without ``time/sps`` rows (pruned before the key was kept) are left out.
    Every number is a share of whatever else ran on that machine."""
    runs = completed(load_runs(store, sel))
    m = metric_frame(store, runs, "time/sps")
    rows = []
    for r in runs.itertuples():
        x = m[(m.run_id == r.run_id) & (m.value > 0)].sort_values("step")
        if x.empty:
            continue
        prev = np.concatenate([[0], x.step.to_numpy()[:-1]])
        seconds = (x.step.to_numpy() - prev) / x.value.to_numpy()
        train = prev >= int(r.params.get("sac.warmup_steps", 0)) + 1
        sps = (x.step.to_numpy() - prev)[train].sum() / seconds[train].sum() if train.any() else math.nan
        rows.append((r.run_id, r.algo, r.env, r.seed, int(x.step.max()), sps, seconds.sum() / 3600))
    return pd.DataFrame(rows, columns=COST_COLUMNS)


def cost_summary(costs: pd.DataFrame) -> pd.DataFrame:
    """Per task and algorithm (the reports' order): ``env, algo, runs, steps`` (the runs' lengths, one
    number when they agree, else "lo–hi"), the lowest and highest ``train_sps`` and per-run ``hours``,
    and ``total_hours``."""
    cols = ["env", "algo", "runs", "steps", "sps_lo", "sps_hi", "hours_lo", "hours_hi", "total_hours"]
    rows = []
    for env in order_envs(costs.env):
        for algo in order_algos(costs.algo[costs.env == env]):
            g = costs[(costs.env == env) & (costs.algo == algo)]
            lo, hi = int(g.steps.min()), int(g.steps.max())
            rows.append((env, algo, len(g), f"{lo:,}" if lo == hi else f"{lo:,}–{hi:,}", g.train_sps.min(),
                         g.train_sps.max(), g.hours.min(), g.hours.max(), g.hours.sum()))
    return pd.DataFrame(rows, columns=cols)
