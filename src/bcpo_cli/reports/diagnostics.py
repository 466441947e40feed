"""Issue 21's diagnostics as DataFrames: the encoder-ratio study, SPDRL's target term, the replay gap.

Pure functions of the store (``data``): they read only keys listed in ``data.REPORT_METRICS``, so
``bcpo runs prune`` keeps what they need.  ``scripts/results_page.py`` and ``studies/enc-ratio/readout.py``
render them.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from ..store import ResultStore
from .data import Selection, completed, curves, load_runs, metric_frame

STUDY_TAG = "study=enc-ratio"
"""Tag of the encoder-ratio study's runs (studies/enc-ratio/README.md)."""
MIN_RATIO = 5.0
"""The rule's floor: Alg. 1's "N_enc >> N_rl" (ratio 2 is measured, never chosen)."""
RULE = ("among the ratios ≥ 5 (Alg. 1's N_enc ≫ N_rl) with 3 seeds, the smallest r whose mean final test "
        "return R(r) ≥ R(best) − 2·sqrt(SE(r)² + SE(best)²), best = the ratio with the highest R "
        "(studies/enc-ratio/README.md).")
"""``choose_ratio``'s rule in words, as the study's README fixed it before the runs."""
ALPHA_SHARE = 0.5
"""Issue 21's check of SPDRL: alpha > 0 over at least this share of a run's teacher updates."""


def _final(m: pd.DataFrame) -> pd.DataFrame:
    """Each run's value at its last step (one row per run_id)."""
    return m.sort_values("step").groupby("run_id", as_index=False).last()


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
    test = curves(store, runs, "test")
    out = runs[["run_id", "seed", "ratio"]].merge(
        _final(test)[["run_id", "value"]].rename(columns={"value": "final_test"}), on="run_id")
    out = out.merge(test.groupby("run_id", as_index=False).value.mean().rename(
        columns={"value": "mean_test"}), on="run_id")
    for key, name in (("ib/probe_acc", "probe_acc"), ("ib/nce_eval", "nce_eval"),
                      ("time/encoder_share", "encoder_share")):
        m = _final(metric_frame(store, runs, key))[["run_id", "value"]].rename(columns={"value": name})
        out = out.merge(m, on="run_id", how="left")
    walls = {r.id: (r.ended_at - r.started_at).total_seconds() / 60 if r.ended_at and r.started_at
             else math.nan for r in store.list_runs(ids=[int(i) for i in runs.run_id])}
    out["wall_min"] = out.run_id.map(walls)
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


def spdrl_alpha(store: ResultStore, sel: Selection = Selection()) -> pd.DataFrame:
    """Per SPDRL run: ``run_id, env, seed, updates`` (teacher updates, ``curriculum/updated`` rows with
    a solve), ``alpha_on`` (of those, with ``curriculum/alpha`` > 0), ``share`` and the first step with
    alpha > 0.  Issue 21's check that the target term acts in every run."""
    runs = completed(load_runs(store, Selection("spdrl", sel.env, sel.tag, sel.arm)))
    cols = ["run_id", "env", "seed", "updates", "alpha_on", "share", "first_alpha_step"]
    if runs.empty:
        return pd.DataFrame(columns=cols)
    m = metric_frame(store, runs, ["curriculum/alpha", "curriculum/teacher_updates"])
    w = m.pivot_table(index=["run_id", "step"], columns="key", values="value").reset_index()
    rows = []
    for r in runs.itertuples():
        x = w[w.run_id == r.run_id].sort_values("step")
        if x.empty or "curriculum/teacher_updates" not in x:
            rows.append((r.run_id, r.env, r.seed, 0, 0, math.nan, math.nan))
            continue
        upd = x[x["curriculum/teacher_updates"].diff().fillna(x["curriculum/teacher_updates"]) > 0]
        on = upd[upd["curriculum/alpha"] > 0]
        rows.append((r.run_id, r.env, r.seed, len(upd), len(on), len(on) / len(upd) if len(upd) else math.nan,
                     float(on.step.min()) if len(on) else math.nan))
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
