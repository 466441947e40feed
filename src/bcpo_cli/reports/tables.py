"""The paper's tables as DataFrames: Table 2 (testing), Table 6 (training, with the Cont./Disc. columns)
and the 80 % sample-efficiency comparison of Sec. 7.2.  Definitions: docs/reports.md.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from ..store import ResultStore
from .data import (
    NoData,
    Selection,
    completed,
    curves,
    evaluation_rows,
    load_runs,
    order_algos,
    order_envs,
    task_dims,
)

LAST_K = 5
"""Asymptotic return = mean of a run's last K evaluations (the paper reports "asymptotic" returns at
~5e5 steps with an evaluation every 5,000: K = 5 covers the last 5 % of training)."""
NEAR_ZERO = 0.05
"""A CoV is flagged when |mean| < NEAR_ZERO x the largest |mean| in its task's column: there the ratio
std/|mean| is dominated by its small denominator (Table 2's MSE/Ant ``-3.96 ± 43.07``)."""
THRESHOLD = 0.8
"""Sample efficiency: the "expert" target is 80 % of BCPO's final score (Sec. 7.2)."""
REFERENCE = "bcpo"

SUMMARY_COLUMNS = ["algo", "env", "n", "mean", "std", "cov", "near_zero", "rank"]

# Training-context kind per algorithm (Table 6's Cont./Disc. columns), from each module's train_set:
# dr/spdrl/mse/obsaug build ContextSet(low, high) or a Gaussian on it (continuous); rr/space/pearl use
# discrete_train_set(task); bcpo follows its ``discrete`` option; sac trains on the fixed default κ = 1.
CONTINUOUS_ALGOS = frozenset({"dr", "spdrl", "mse", "obsaug"})
DISCRETE_ALGOS = frozenset({"rr", "space", "pearl"})
FIXED_ALGOS = frozenset({"sac"})


def training_context(algo: str, params: dict[str, Any]) -> str:
    """``continuous``, ``discrete``, ``fixed`` (κ = 1) or ``unknown``, from a run's stored params."""
    if "algo_params.discrete" in params:
        return "discrete" if params["algo_params.discrete"] else "continuous"
    if algo in DISCRETE_ALGOS:
        return "discrete"
    if algo in CONTINUOUS_ALGOS:
        return "continuous"
    if algo in FIXED_ALGOS:
        return "fixed"
    if "algo_params.low" in params and "algo_params.high" in params:
        return "continuous"
    return "unknown"


def asymptotic_returns(curve: pd.DataFrame, k: int = LAST_K) -> pd.DataFrame:
    """Per run: the mean of its last ``k`` evaluations (all of them when it has fewer).
    Returns ``run_id, algo, env, seed, score, n_evals``."""
    cols = ["run_id", "algo", "env", "seed", "score", "n_evals"]
    if curve.empty:
        return pd.DataFrame(columns=cols)
    last = curve.sort_values("step").groupby("run_id").tail(k)
    g = last.groupby(["run_id", "algo", "env", "seed"], as_index=False).value
    out = g.agg(score="mean", n_evals="count")
    return out[cols].sort_values(["algo", "env", "seed"]).reset_index(drop=True)


RANK_MIN_METHODS, RANK_MIN_RUNS = 3, 3
"""Tables 2 and 6 rank (shade, mark) a task's column only where at least RANK_MIN_METHODS ranked
methods have at least RANK_MIN_RUNS runs each: the best of two methods at two seeds is no finding (the
claims' MIN_RUNS: at 3 against 3 a complete separation has p = 0.05)."""


def summarize(scores: pd.DataFrame, near_zero: float = NEAR_ZERO) -> pd.DataFrame:
    """Per (algo, env): seeds ``n``, ``mean``, sample ``std`` (ddof=1; NaN for one seed),
    ``cov`` = std / |mean|, ``near_zero`` flag and ``rank`` (1 = best mean in the task's column)."""
    if scores.empty:
        return pd.DataFrame(columns=SUMMARY_COLUMNS)
    g = scores.groupby(["algo", "env"], as_index=False).score
    s = g.agg(n="count", mean="mean", std=lambda x: x.std(ddof=1))
    s["cov"] = s["std"] / s["mean"].abs()
    scale = s.groupby("env")["mean"].transform(lambda m: m.abs().max())
    s["near_zero"] = (s["mean"].abs() < near_zero * scale) | (scale == 0)
    s["rank"] = s.groupby("env")["mean"].rank(ascending=False, method="min").astype(int)
    return s[SUMMARY_COLUMNS].reset_index(drop=True)


def results_table(store: ResultStore, split: str, sel: Selection = Selection(),
                  k: int = LAST_K) -> pd.DataFrame:
    """Tables 2 (``split='test'``) and 6 (``'train'``) in long form: one row per (algo, env) cell that
    has a run (``n = 0`` and NaNs where no COMPLETED run: shown N/A), plus ``context`` (training-context
    kinds of the algorithm's runs, e.g. ``continuous`` or ``continuous,discrete``)."""
    runs = load_runs(store, sel)
    if runs.empty:
        raise NoData(_no_runs(sel))
    done = completed(runs)
    s = summarize(asymptotic_returns(curves(store, done, split), k))
    grid = pd.MultiIndex.from_product([order_algos(runs.algo), order_envs(runs.env)],
                                      names=["algo", "env"]).to_frame(index=False)
    t = grid.merge(s, on=["algo", "env"], how="left")
    t["n"] = pd.to_numeric(t["n"]).fillna(0).astype(int)  # object dtype when no run has evaluations
    t["near_zero"] = t["near_zero"].astype("boolean").fillna(False).astype(bool)
    kinds = {a: ",".join(sorted({training_context(a, p) for p in grp.params}))
             for a, grp in runs.groupby("algo")}
    t["context"] = t.algo.map(kinds)
    # SAC trains on κ = 1 alone (Fig. 3's baseline, not a contextual method): a reference row in both
    # tables, shown but not ranked, so it never takes a mark from the methods the table compares
    t["rank"] = rank_cells(t)
    return t


def rank_cells(t: pd.DataFrame) -> pd.Series:
    """Each cell's rank in its task's column by seed ``mean`` (1 = best), among the ranked methods (not
    SAC's ``fixed`` context), and only in a column where RANK_MIN_METHODS of them have RANK_MIN_RUNS runs
    (``n``) each; else <NA>."""
    ranked = t["mean"].where(t.context != "fixed")
    solid = (ranked.notna() & (t.n >= RANK_MIN_RUNS)).groupby(t.env).transform("sum")
    rank = ranked.where(solid >= RANK_MIN_METHODS).groupby(t.env).rank(ascending=False, method="min")
    return rank.astype("Int64")


def testing_table(store: ResultStore, sel: Selection = Selection(), k: int = LAST_K) -> pd.DataFrame:
    """Table 2: asymptotic return on the test split (κ ∈ [0.5, 2.5])."""
    return results_table(store, "test", sel, k)


def training_table(store: ResultStore, sel: Selection = Selection(), k: int = LAST_K) -> pd.DataFrame:
    """Table 6: asymptotic return on each algorithm's own training contexts."""
    return results_table(store, "train", sel, k)


def seed_mean_curves(curve: pd.DataFrame) -> pd.DataFrame:
    """Per (algo, env, step): the mean over seeds, at the steps every seed of that (algo, env) has.
    Returns ``algo, env, step, mean, n``."""
    if curve.empty:
        return pd.DataFrame(columns=["algo", "env", "step", "mean", "n"])
    seeds = curve.groupby(["algo", "env"]).run_id.transform("nunique")
    g = curve.assign(_seeds=seeds).groupby(["algo", "env", "step"], as_index=False)
    m = g.agg(mean=("value", "mean"), n=("run_id", "nunique"), _seeds=("_seeds", "first"))
    m = m[m.n == m._seeds].drop(columns="_seeds")
    return m.sort_values(["algo", "env", "step"]).reset_index(drop=True)


def first_crossing(steps: np.ndarray, values: np.ndarray, threshold: float) -> int | None:
    """The first step whose value reaches ``threshold`` (None if never)."""
    hit = np.flatnonzero(values >= threshold)
    return int(steps[hit[0]]) if hit.size else None


def sample_efficiency(store: ResultStore, sel: Selection = Selection(), k: int = LAST_K,
                      threshold: float = THRESHOLD) -> pd.DataFrame:
    """Sec. 7.2's comparison: per (algo, env), the first env step at which the algorithm's seed-mean
    test curve reaches ``threshold`` of BCPO's final score (its Table 2 value), and that step as a
    multiple of BCPO's own.  Returns ``algo, env, target, step, multiple`` (``step`` None = never;
    ``target`` NaN = no COMPLETED BCPO run on that task, so no target) and ``first`` (the step is the
    curve's first evaluation: the curve started above the target, so the step says only "at most
    this", and ``multiple`` is left NaN where either side's step is such a first-evaluation hit)."""
    base = Selection(None, sel.env, sel.tag)
    runs = load_runs(store, base)
    if sel.algo:
        runs = runs[runs.algo.isin([sel.algo, REFERENCE])]
    if runs.empty:
        raise NoData(_no_runs(sel))
    done = completed(runs)
    curve = curves(store, done, "test")
    final = summarize(asymptotic_returns(curve, k))
    final = final[final.algo == REFERENCE].set_index("env")["mean"]
    means = seed_mean_curves(curve)
    rows = []
    for algo in order_algos(runs.algo):
        for env in order_envs(runs.env):
            f = final.get(env, np.nan)
            # 80 % of a negative final score would lie above it: use final - 20 % of |final| instead.
            target = f - (1 - threshold) * abs(f) if np.isfinite(f) else np.nan
            m = means[(means.algo == algo) & (means.env == env)]
            step = None
            if np.isfinite(target) and not m.empty:
                step = first_crossing(m.step.to_numpy(), m["mean"].to_numpy(), target)
            rows.append({"algo": algo, "env": env, "target": target, "step": step,
                         "first": step is not None and step == int(m.step.min()),
                         "has_runs": not m.empty})
    t = pd.DataFrame(rows)
    t["step"] = pd.array([s if s is not None else pd.NA for s in t.step], dtype="Int64")
    ref = t[t.algo == REFERENCE].set_index("env")
    mult = t.step.astype("Float64") / t.env.map(ref.step.astype("Float64")).astype("Float64")
    mult = mult.where(~(t["first"] | t.env.map(ref["first"]).fillna(False).astype(bool)))
    t["multiple"] = mult.where(np.isfinite(mult.fillna(np.nan).astype(float))).astype(float)
    if sel.algo and sel.algo != REFERENCE:
        t = t[t.algo == sel.algo]
    return t.reset_index(drop=True)


# -- robustness over the stress set (RRLS's worst case, and the worst-10 % mean) -------------------------
CVAR_SHARE = 0.10
"""The worst-``CVAR_SHARE`` mean (CVaR at 10 %): the mean of a run's ceil(0.1 K) lowest per-κ returns
over the K contexts of its stress set (5 of Fig. 5's 50 κ values)."""
ROBUST_REPS = 10_000
"""Bootstrap repetitions of each cell's 95 % percentile CI (runs resampled with replacement)."""
ROBUST_SEED = 0
ROBUST_COLUMNS = ["algo", "env", "n", "contexts", "stat", "mean", "lo", "hi", "where"]


def stress_scores(stress: pd.DataFrame, share: float = CVAR_SHARE) -> pd.DataFrame:
    """Per run of ``evaluation_rows(..., "stress")``: ``worst`` (the lowest per-κ mean return over its
    stress set, rollouts averaged within each κ), ``worst_kappa`` (where), ``cvar`` (the mean of the
    ``ceil(share K)`` lowest per-κ returns), ``average`` (the mean over all K) and ``contexts`` (K).  With
    a ``point`` column (a task with dims: each rollout's context point, ``robustness``) the contexts are
    the points and ``worst_kappa`` names the worst one."""
    cols = ["run_id", "algo", "env", "seed", "worst", "worst_kappa", "cvar", "average", "contexts"]
    if stress.empty:
        return pd.DataFrame(columns=cols)
    key = "point" if "point" in stress else "kappa"
    per = (stress.assign(kappa=stress.kappa.round(6)).rename(columns={key: "where"})
           .groupby(["run_id", "algo", "env", "seed", "where"], as_index=False).episode_return.mean())
    rows = []
    for (rid, algo, env, seed), g in per.groupby(["run_id", "algo", "env", "seed"]):
        v = g.sort_values("episode_return")
        k = max(1, int(np.ceil(share * len(v) - 1e-9)))
        rows.append({"run_id": rid, "algo": algo, "env": env, "seed": seed,
                     "worst": float(v.episode_return.iloc[0]), "worst_kappa": v["where"].iloc[0],
                     "cvar": float(v.episode_return.iloc[:k].mean()),
                     "average": float(v.episode_return.mean()), "contexts": len(v)})
    return pd.DataFrame(rows, columns=cols)


def bootstrap_mean_ci(x: np.ndarray, reps: int = ROBUST_REPS, seed: int = ROBUST_SEED) -> tuple[float, float]:
    """The 95 % percentile-bootstrap CI of the mean of ``x`` (runs resampled with replacement); NaN for
    fewer than 2 runs."""
    from .stats import percentile_ci

    x = np.asarray(x, float)
    if len(x) < 2:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    return percentile_ci(x[rng.integers(0, len(x), size=(reps, len(x)))].mean(axis=1))


def robustness(store: ResultStore, sel: Selection = Selection()) -> pd.DataFrame:
    """``bcpo report --table robustness``: per (algo, env) with stress evaluations, for each statistic
    (``stat``: ``worst``, ``cvar``, ``average``) the mean over runs with its bootstrap CI, ``n`` runs,
    ``contexts`` (K per run) and ``where`` (the κ at which the runs' worst case most often lies).  On a task
    with dims the stress set is every point of its per-dim lines and of its 2-D grid, and ``where`` the
    worst point, as ``name=scale, ...``."""
    runs = completed(load_runs(store, sel))
    stress = evaluation_rows(store, runs, "stress", context=True)
    dims = task_dims(runs)
    if dims:
        grid = evaluation_rows(store, runs, "stress2d", context=True)
        stress = pd.concat([stress, grid[grid.env.isin(list(dims))]], ignore_index=True)
        stress["point"] = [
            ", ".join(f"{d['name']}={x:g}" for d, x in zip(dims[env], c, strict=True)) if env in dims else k
            for env, c, k in zip(stress.env, stress.context, stress.kappa.round(6), strict=True)]
    scores = stress_scores(stress.drop(columns="context"))
    if scores.empty:
        raise NoData("no stress evaluations stored; run `bcpo stress --kappa 0.1:5.0`")
    rows = []
    for algo in order_algos(scores.algo):
        for env in order_envs(scores.env):
            g = scores[(scores.algo == algo) & (scores.env == env)]
            if g.empty:
                continue
            where = g.worst_kappa.mode().iloc[0]
            where = where if isinstance(where, str) else float(where)
            for stat in ("worst", "cvar", "average"):
                lo, hi = bootstrap_mean_ci(g[stat].to_numpy())
                rows.append({"algo": algo, "env": env, "n": len(g), "contexts": int(g.contexts.min()),
                             "stat": stat, "mean": float(g[stat].mean()), "lo": lo, "hi": hi,
                             "where": where})
    return pd.DataFrame(rows, columns=ROBUST_COLUMNS)


def _no_runs(sel: Selection) -> str:
    f = " ".join(f"--{k} {v}" for k, v in (("algo", sel.algo), ("env", sel.env), ("tag", sel.tag)) if v)
    return (f"no runs in the database match{' ' + f if f else ''}; "
            "train some with `bcpo train` or `bcpo sweep`")
