"""Our numbers beside the paper's, and the paper's qualitative claims measured on the store
(``bcpo report --table vs-paper`` and ``--table claims``; definitions: docs/reports.md).

Every claim is one row per task: a statistic with its 95 % stratified-bootstrap CI over runs (rliable:
the IQM of a per-run score, or the probability of improvement P(X > Y) where the claim is a comparison)
and a verdict from a rule stated here, never by eye:

* **holds** — the CI lies wholly on the claim's side of its threshold;
* **does not hold** — the CI lies wholly on the other side;
* **not resolved** — the CI straddles the threshold (too small an effect), or a side has fewer than
  MIN_RUNS runs;
* **no data** — the store lacks what the statistic needs (the detail says what).

The bootstrap CI of a tiny sample is no measure of its uncertainty: with one run it is the point itself,
and when every run of X beats every run of Y every resample gives P = 1, so 2 runs against 3 read
[1, 1] (an exact one-sided Mann-Whitney p of 0.10).  Hence MIN_RUNS: at 3 against 3, complete separation
has p = 0.05.  The ``n`` column shows the runs.
"""

from __future__ import annotations

from collections.abc import Collection

import numpy as np
import pandas as pd

from ..ablation import ARM_KEY
from ..envs import TRAIN_RANGE
from ..store import ResultStore
from . import paper
from . import stats as S
from .data import (
    PAPER_ENVS,
    NoData,
    Selection,
    algo_label,
    completed,
    curves,
    env_label,
    evaluation_rows,
    load_runs,
    metric_frame,
    order_algos,
    order_envs,
    task_dims,
)
from .figures import embedding_frame
from .tables import LAST_K, REFERENCE, THRESHOLD, asymptotic_returns, sample_efficiency, summarize

CLAIM_COLUMNS = ["claim", "env", "statistic", "n", "value", "lo", "hi", "threshold", "verdict", "detail"]
TRAIN_LOW, TRAIN_HIGH = TRAIN_RANGE
"""The training interval of κ (Sec. 7.1, [0.75, 2.0]); the stress test's in-distribution region."""
BOUNDARY_WIDTH = 0.25
"""Graceful degradation: κ within this distance of a training-interval end, inside vs outside."""
RETENTION_OK = 0.8
"""Graceful degradation: the return just outside the training interval keeps at least this share of the
return just inside it (no "collapse at the train-OOD regime boundary", Sec. 7.2 'Stress test')."""
NCE_SHARE = 0.9
"""Î_NCE "approaching log N": the last diagnostic's Î_NCE is at least this share of log N."""
PROBE_OK = 0.9
"""Whole-buffer probe accuracy "stays high": at least this at the last diagnostic."""
SEPARATED = 0.5
"""Fig. 7's clusters "separate": at least this share of context pairs have disjoint 95 % ellipses."""
ELLIPSE_R = float(np.sqrt(5.991))
"""Radius of a 2-D 95 % Gaussian ellipse in standard deviations (chi-square, 2 dof)."""
LATENT_EQUIV = 0.05
"""The latent-use claim's equivalence margin: a shuffled code that moves the return by less than this
share of it, CI included, is "not used" (studies/hopper-ratio-beta/PLAN.md, rule D)."""
LATENT_MODES = ("shuffle", "prior", "zero")
MIN_RUNS = 3
"""Fewest runs on each side of a statistic for a verdict other than "not resolved" (module docstring)."""

CLAIMS: dict[str, str] = {
    "bcpo-ahead-of-dr": "BCPO ahead of DR on the test range (Table 2)",
    "mse-degrades-ood": "MSE degrades out of distribution (Table 2 vs Table 6)",
    "obsaug-strong": "ObsAug strong on CartPole and Hopper (Table 2)",
    "bcpo-graceful-stress": "BCPO degrades gracefully in the stress test (Fig. 5)",
    "latent-clusters": "BCPO's latent clusters separate (Fig. 7)",
    "nce-approaches-log-n": "Î_NCE approaches log N while the whole-buffer probe accuracy stays high",
    "latent-use": "BCPO's policy uses its code z (return changes when z is shuffled)",
    "dr-needs-more-data": "DR needs more data than BCPO to reach 80 % of BCPO's final score (Sec. 7.2)",
}


def paper_says(claim: str, env: str) -> str:
    """What the paper itself shows for ``claim`` on ``env``: its Table 2 / Table 6 cells where the claim
    rests on them (issue 21: "BCPO ahead of DR" is our reading of the abstract, while Table 2 has DR ahead
    on CartPole and Hopper), else where the paper says it in words.  "—" where the paper has no cell
    and on a task that is not the paper's (a user's own)."""
    if env not in PAPER_ENVS:
        return "—"
    t2, t6 = paper.TABLE2, paper.TABLE6
    if claim == "bcpo-ahead-of-dr":
        if ("bcpo", env) not in t2 or ("dr", env) not in t2:
            return "—"
        b, d = t2["bcpo", env][0], t2["dr", env][0]
        return f"Table 2: BCPO {b:.1f}, DR {d:.1f} ({'BCPO' if b > d else 'DR'} ahead)"
    if claim == "mse-degrades-ood":
        cells = [("mse", env) in t and ("dr", env) in t for t in (t2, t6)]
        if not all(cells):
            return "—"
        keep = {a: t2[a, env][0] / t6[a, env][0] for a in ("mse", "dr")}
        return f"Tables 2/6: test / train return MSE {keep['mse']:.2f}, DR {keep['dr']:.2f}"
    if claim == "obsaug-strong":
        rank = paper.paper_rank("test", "obsaug", env)
        n = sum(e == env for _, e in t2)
        return "—" if rank is None else f"Table 2: ObsAug {t2['obsaug', env][0]:.1f}, rank {rank} of {n}"
    if claim == "latent-clusters":  # Fig. 7 is CartPole's alone
        return ("Fig. 7: six compact, well-separated clusters at 85 % of training (in words)"
                if env == "cartpole" else "— (Fig. 7 shows CartPole only)")
    return {"bcpo-graceful-stress": "Sec. 7.2, Fig. 5: declines smoothly, no collapse at the boundary "
                                    "(all six tasks, in words)",
            "latent-use": "Sec. 6, Alg. 1: the policy is π(a | s, z) (assumed, not measured)",
            "dr-needs-more-data": (f"Sec. 7.2: DR needs 2-3× BCPO's data (BCPO at 80 % by "
                                   f"{paper.BCPO_80_STEPS[env] / 1000:g}k)" if env in paper.BCPO_80_STEPS
                                   else "Sec. 7.2: DR needs 2-3× BCPO's data"),
            "nce-approaches-log-n": "Sec. 6: a diagnostic to monitor (in words, no number)"}.get(claim, "—")


# -- our numbers beside the paper's ---------------------------------------------------------------------
def vs_paper(store: ResultStore, split: str, sel: Selection = Selection(), k: int = LAST_K) -> pd.DataFrame:
    """Per (algo, env) with a COMPLETED run and a cell in the paper's table: ``algo, env, n, mean, cov,
    paper_mean, paper_cov, ratio, rank, paper_rank``.  ``rank`` is among the paper's eight algorithms
    present here (SAC left out), so it reads against the paper's rank."""
    runs = completed(load_runs(store, sel))
    scores = asymptotic_returns(curves(store, runs, split), k)
    ref = paper.table(split)
    scores = scores[[(a, e) in ref for a, e in zip(scores.algo, scores.env, strict=True)]]
    if scores.empty:
        raise NoData(f"no COMPLETED run of the paper's algorithms and tasks has eval/{split}_return")
    s = summarize(scores)
    s["paper_mean"] = [ref[a, e][0] for a, e in zip(s.algo, s.env, strict=True)]
    s["paper_cov"] = [ref[a, e][1] for a, e in zip(s.algo, s.env, strict=True)]
    s["ratio"] = s["mean"] / s["paper_mean"]
    s["paper_rank"] = [paper.paper_rank(split, a, e) for a, e in zip(s.algo, s.env, strict=True)]
    order = {a: i for i, a in enumerate(order_algos(s.algo))}
    eorder = {e: i for i, e in enumerate(order_envs(s.env))}
    s = s.assign(_a=s.algo.map(order), _e=s.env.map(eorder)).sort_values(["_e", "_a"])
    return s[["algo", "env", "n", "mean", "cov", "paper_mean", "paper_cov", "ratio", "rank",
              "paper_rank"]].reset_index(drop=True)


def efficiency_vs_paper(store: ResultStore, sel: Selection = Selection(), k: int = LAST_K) -> pd.DataFrame:
    """Sec. 7.2 beside ours, per task with a BCPO run: ``env, target, bcpo_step, paper_bcpo_step, dr_multiple,
    paper_dr_multiple`` (steps to 80 % of BCPO's final score; DR's step as a multiple of BCPO's; a
    missing value is NaN).  Our final score is at our budget, so our target is lower than the paper's."""
    t = sample_efficiency(store, Selection(None, sel.env, sel.tag), k)
    rows = []
    for env in order_envs(t.env):
        b = t[(t.algo == REFERENCE) & (t.env == env)]
        d = t[(t.algo == "dr") & (t.env == env)]
        if b.empty or not np.isfinite(b.target.iloc[0]):
            continue
        step = b.step.iloc[0]
        rows.append({"env": env, "target": float(b.target.iloc[0]),
                     "bcpo_step": float(step) if pd.notna(step) else np.nan,
                     "paper_bcpo_step": float(paper.BCPO_80_STEPS.get(env, np.nan)),
                     "dr_multiple": float(d.multiple.iloc[0]) if not d.empty else np.nan,
                     "paper_dr_multiple": "2-3"})
    if not rows:
        raise NoData("no task has a COMPLETED BCPO run to set the 80 % target")
    return pd.DataFrame(rows)


# -- statistics -----------------------------------------------------------------------------------------
def _iqm(values: np.ndarray) -> tuple[float, float, float]:
    """IQM of per-run values with its 95 % stratified-bootstrap CI (rliable, one task)."""
    r = S.iqm_table({"x": np.asarray(values, float).reshape(-1, 1)}, S.IQM_REPS).iloc[0]
    return float(r.iqm), float(r.lo), float(r.hi)


def _poi(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """P(X > Y) over runs with its 95 % CI (rliable, one task)."""
    t = S.improvement_table({"x": np.asarray(x, float).reshape(-1, 1),
                             "y": np.asarray(y, float).reshape(-1, 1)}, S.POI_REPS)
    r = t[(t.x == "x") & (t.y == "y")].iloc[0]
    return float(r.poi), float(r.lo), float(r.hi)


def verdict(lo: float, hi: float, threshold: float, above: bool = True) -> str:
    """``holds`` when [lo, hi] lies wholly on the claim's side of ``threshold`` (above it, or below when
    ``above`` is False), ``does not hold`` when wholly on the other side, else ``not resolved``."""
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return "no data"
    good, bad = (lo > threshold, hi < threshold) if above else (hi < threshold, lo > threshold)
    return "holds" if good else "does not hold" if bad else "not resolved"


def gated(v: str, n: int | str) -> str:
    """``v``, unless a side of ``n`` (runs, or ``"x/y"`` for two algorithms) has fewer than MIN_RUNS:
    then a holds / does not hold is "not resolved"."""
    few = min(int(k) for k in str(n).split("/")) < MIN_RUNS
    return "not resolved" if few and v in ("holds", "does not hold") else v


def _row(claim: str, env: str, statistic: str, n: int | str, v: float, lo: float, hi: float,
         threshold: float, above: bool, detail: str) -> dict:
    return {"claim": claim, "env": env, "statistic": statistic, "n": str(n), "value": v, "lo": lo,
            "hi": hi, "threshold": threshold, "verdict": gated(verdict(lo, hi, threshold, above), n),
            "detail": detail}


def _missing(claim: str, env: str, detail: str) -> dict:
    return {"claim": claim, "env": env, "statistic": "", "n": "0", "value": np.nan, "lo": np.nan,
            "hi": np.nan, "threshold": np.nan, "verdict": "no data", "detail": detail}


def _fmt(v: float, lo: float, hi: float) -> str:
    return f"{v:.3g} [{lo:.3g}, {hi:.3g}]"


def _short(algo: str) -> str:
    return algo_label(algo).removesuffix(" (ours)")


def _by_algo(scores: pd.DataFrame, env: str, column: str = "score") -> dict[str, np.ndarray]:
    s = scores[scores.env == env].sort_values("seed")
    return {a: g[column].to_numpy(float) for a, g in s.groupby("algo")}


# -- the claims -----------------------------------------------------------------------------------------
def _improvement(claim: str, scores: pd.DataFrame, envs: list[str], x: str, y: str, what: str,
                 column: str = "score") -> list[dict]:
    """Per task, P(X > Y) on ``column`` of the runs (the IQM of each beside it); holds above 1/2."""
    out = []
    for env in envs:
        by = _by_algo(scores, env, column)
        if x not in by or y not in by:
            out.append(_missing(claim, env, f"needs COMPLETED {x} and {y} runs with a {what}"))
            continue
        lx, ly = _short(x), _short(y)
        out.append(_row(claim, env, f"P({lx} > {ly}), {what}", f"{len(by[x])}/{len(by[y])}",
                        *_poi(by[x], by[y]), 0.5, True,
                        f"IQM {what}: {lx} {_fmt(*_iqm(by[x]))}, {ly} {_fmt(*_iqm(by[y]))}"))
    return out


def bcpo_ahead_of_dr(test: pd.DataFrame, envs: list[str]) -> list[dict]:
    """P(BCPO > DR) on the runs' asymptotic test returns; holds when its CI lies above 1/2."""
    return _improvement("bcpo-ahead-of-dr", test, envs, "bcpo", "dr", "test return")


def retention(test: pd.DataFrame, train: pd.DataFrame) -> pd.DataFrame:
    """Per run: asymptotic test return / asymptotic train return (NaN where the train return is not
    positive, where a ratio means nothing)."""
    m = test.merge(train[["run_id", "score"]], on="run_id", suffixes=("", "_train"))
    m["retention"] = (m.score / m.score_train).where(m.score_train > 0)
    return m.dropna(subset=["retention"])


def mse_degrades_ood(test: pd.DataFrame, train: pd.DataFrame, envs: list[str]) -> list[dict]:
    """MSE keeps less of its training-context return on the test range than DR (same training
    contexts, no context input): P(DR retention > MSE retention) above 1/2, retention = test / train."""
    return _improvement("mse-degrades-ood", retention(test, train), envs, "dr", "mse",
                        "retention (test / train return)", "retention")


def obsaug_strong(test: pd.DataFrame, envs: list[str]) -> list[dict]:
    """ObsAug is the best on the test range: P(ObsAug > X) for its strongest rival X (the algorithm with
    the lowest P) above 1/2.  SAC (κ = 1 only) is not a rival."""
    out = []
    for env in [e for e in envs if e in ("cartpole", "hopper")]:
        by = {a: v for a, v in _by_algo(test, env).items() if a != "sac"}
        if "obsaug" not in by or len(by) < 2:
            out.append(_missing("obsaug-strong", env, "needs COMPLETED obsaug runs and another algorithm's"))
            continue
        rivals = {a: _poi(by["obsaug"], v) for a, v in by.items() if a != "obsaug"}
        worst = min(rivals, key=lambda a: (rivals[a][0], rivals[a][1]))
        means = {a: float(np.mean(v)) for a, v in by.items()}
        rank = 1 + sum(m > means["obsaug"] for m in means.values())
        out.append(_row("obsaug-strong", env, f"P(ObsAug > {_short(worst)}), its strongest rival",
                        f"{len(by['obsaug'])}/{len(by[worst])}", *rivals[worst], 0.5, True,
                        f"ObsAug's rank by seed mean: {rank} of {len(by)}; "
                        f"IQM test return {_fmt(*_iqm(by['obsaug']))}"))
    return out


def boundary_retention(stress: pd.DataFrame) -> pd.DataFrame:
    """Per run: mean stress return on κ within BOUNDARY_WIDTH outside the training interval over the
    mean within BOUNDARY_WIDTH inside it, each the mean of the two ends' means (so each end weighs
    alike however many κ of the grid fall in its window; an end the grid does not cover on both sides
    is left out): ``run_id, algo, env, seed, value``."""
    k = stress.kappa
    windows = {
        ("inside", "low"): (k >= TRAIN_LOW) & (k <= TRAIN_LOW + BOUNDARY_WIDTH),
        ("inside", "high"): (k <= TRAIN_HIGH) & (k >= TRAIN_HIGH - BOUNDARY_WIDTH),
        ("outside", "low"): (k < TRAIN_LOW) & (k >= TRAIN_LOW - BOUNDARY_WIDTH),
        ("outside", "high"): (k > TRAIN_HIGH) & (k <= TRAIN_HIGH + BOUNDARY_WIDTH),
    }
    keys = ["run_id", "algo", "env", "seed"]
    means = pd.concat({w: stress[mask].groupby(keys).episode_return.mean() for w, mask in windows.items()},
                      axis=1)
    both = means["inside"].notna() & means["outside"].notna()  # an end the kappa grid covers on both sides
    m = pd.DataFrame({"inside": means["inside"].where(both).mean(axis=1),
                      "outside": means["outside"].where(both).mean(axis=1)}).reset_index()
    m["value"] = (m.outside / m.inside).where(m.inside > 0)
    return m.dropna(subset=["value"])


def bcpo_graceful_stress(stress: pd.DataFrame, envs: list[str], dims: Collection[str] = ()) -> list[dict]:
    """No collapse at the train-OOD boundary: BCPO's boundary retention (boundary_retention) has its IQM
    CI above RETENTION_OK; DR's shown beside it.  ``dims``: tasks with several context dimensions, whose
    stress rows are per-dim lines (not one κ axis): not resolved here, the stress figure's panels show
    each dim."""
    ret = boundary_retention(stress[~stress.env.isin(list(dims))])
    out = []
    for env in envs:
        if env in dims:
            out.append(_missing("bcpo-graceful-stress", env, "a task with several context dimensions: one "
                                "panel per dim in the stress figure, no one κ boundary"))
            continue
        by = _by_algo(ret, env, "value")
        if "bcpo" not in by:
            out.append(_missing("bcpo-graceful-stress", env,
                                "needs `bcpo stress` rows of COMPLETED bcpo runs around κ = 0.75 and 2.0"))
            continue
        dr = f"; DR {_fmt(*_iqm(by['dr']))}" if "dr" in by else ""
        out.append(_row("bcpo-graceful-stress", env,
                        f"IQM of BCPO's return within {BOUNDARY_WIDTH:g} outside / inside [0.75, 2.0]",
                        len(by["bcpo"]), *_iqm(by["bcpo"]), RETENTION_OK, True,
                        f"boundary retention, same measure{dr}" if dr else "boundary retention"))
    return out


def disjoint_share(frame: pd.DataFrame) -> float:
    """Share of context pairs whose 95 % ellipses are disjoint along the line between their centres:
    ``|mu_i - mu_j| > r (s_i + s_j)``, s = the std of each cluster along that line, r = ELLIPSE_R."""
    means, covs = np.stack(frame["mean"].to_list()), np.stack(frame["cov"].to_list())
    n, hits = len(means), 0
    if n < 2:
        return float("nan")
    for i in range(n):
        for j in range(i + 1, n):
            d = means[j] - means[i]
            dist = float(np.linalg.norm(d))
            if dist == 0:
                continue
            u = d / dist
            s = np.sqrt(max(u @ covs[i] @ u, 0.0)) + np.sqrt(max(u @ covs[j] @ u, 0.0))
            hits += dist > ELLIPSE_R * s
    return hits / (n * (n - 1) / 2)


def latent_clusters(store: ResultStore, runs: pd.DataFrame, envs: list[str]) -> list[dict]:
    """Per BCPO run, the share of context pairs with disjoint 95 % ellipses (disjoint_share) at its
    first and last latent snapshot after the warm-up (figures.embedding_frame: before the encoder's first
    update the snapshot shows an untrained encoder); holds when the last snapshot's IQM CI lies above
    SEPARATED."""
    out = []
    for env in envs:
        ids = runs[(runs.algo == "bcpo") & (runs.env == env)].sort_values("seed").run_id
        first, last = [], []
        for rid in ids:
            try:
                f, _ = embedding_frame(store, Selection("bcpo", env, None), int(rid))
            except NoData:
                continue
            steps = sorted(f.step.unique())
            first.append(disjoint_share(f[f.step == steps[0]]))
            last.append(disjoint_share(f[f.step == steps[-1]]))
        last_a = np.array([v for v in last if np.isfinite(v)])
        if not len(last_a):
            out.append(_missing("latent-clusters", env, "needs latent/ snapshots of COMPLETED bcpo runs"))
            continue
        first_a = np.array([v for v in first if np.isfinite(v)])
        out.append(_row("latent-clusters", env,
                        "IQM share of context pairs with disjoint 95 % ellipses, last snapshot",
                        len(last_a), *_iqm(last_a), SEPARATED, True,
                        f"at the first snapshot after the warm-up {_fmt(*_iqm(first_a))}"
                        if len(first_a) else ""))
    return out


def nce_approaches_log_n(store: ResultStore, runs: pd.DataFrame, envs: list[str]) -> list[dict]:
    """At each BCPO run's last diagnostic: the running Î_NCE over log N (``ib/nce_running / ib/log_n``:
    Sec. 6's running average of the inner steps' estimate, on the newest data D_rec) with its IQM CI above
    NCE_SHARE, and the whole-buffer probe accuracy (``ib/probe_acc``: a nearest-class-mean probe on a
    context-balanced batch from all of D) with its CI above PROBE_OK; the verdict is the weaker of the two.
    The detail adds Î_NCE on that whole-buffer batch (``ib/nce_eval``): far below the running one, the
    code fits the newest data and drifts on the old (the replay gap of Sec. 5)."""
    keys = ["ib/nce_running", "ib/nce_eval", "ib/log_n", "ib/probe_acc"]
    m = metric_frame(store, runs[runs.algo == "bcpo"], keys)
    out = []
    for env in envs:
        e = m[m.env == env]
        if e.empty:
            out.append(_missing("nce-approaches-log-n", env, "needs ib/ diagnostics of COMPLETED bcpo runs"))
            continue
        w = e.pivot_table(index=["run_id", "step"], columns="key", values="value")
        w = w.reindex(columns=keys).dropna().reset_index()
        if w.empty:
            out.append(_missing("nce-approaches-log-n", env,
                                f"no diagnostic step has all of {', '.join(keys)}"))
            continue
        w = w.sort_values("step")
        first, last = w.groupby("run_id").head(1), w.groupby("run_id").tail(1)
        s = _iqm((last["ib/nce_running"] / last["ib/log_n"]).to_numpy())
        a = _iqm(last["ib/probe_acc"].to_numpy())
        v1, v2 = verdict(s[1], s[2], NCE_SHARE), verdict(a[1], a[2], PROBE_OK)
        order = ["does not hold", "not resolved", "no data", "holds"]
        whole = _iqm((last["ib/nce_eval"] / last["ib/log_n"]).to_numpy())
        start = _iqm((first["ib/nce_running"] / first["ib/log_n"]).to_numpy())
        row = _row("nce-approaches-log-n", env, "IQM running Î_NCE / log N at the last diagnostic",
                   len(last), *s, NCE_SHARE, True,
                   f"whole-buffer probe accuracy {_fmt(*a)} (threshold {PROBE_OK:g}: {v2}); "
                   f"whole-buffer Î_NCE / log N {_fmt(*whole)}; running Î_NCE / log N at the first "
                   f"diagnostic {_fmt(*start)}; log N = {float(last['ib/log_n'].median()):.3g}")
        row["verdict"] = gated(min(v1, v2, key=order.index), len(last))
        out.append(row)
    return out


def latent_drops(store: ResultStore, runs: pd.DataFrame) -> pd.DataFrame:
    """Per coded run with a latent-use evaluation (``bcpo eval --latent MODE``, default test contexts):
    ``run_id, algo, env, seed, step, own, mode, replaced, drop`` where ``own`` is the run's own test
    return at its final step (the same rollouts' contexts and env seeds) and ``drop = 1 - replaced /
    own``, the share of its return lost (NaN where ``own`` is not positive)."""
    keys = ["eval/test_return"] + [f"eval/test@{m}_return" for m in LATENT_MODES]
    m = metric_frame(store, runs, keys)
    cols = ["run_id", "algo", "env", "seed", "step", "own", "mode", "replaced", "drop"]
    if m.empty:
        return pd.DataFrame(columns=cols)
    final = runs.set_index("run_id").steps
    m = m[m.step == m.run_id.map(final)]
    own = m[m.key == "eval/test_return"].set_index("run_id").value
    rep = m[m.key != "eval/test_return"].copy()
    rep["mode"] = rep.key.str.removeprefix("eval/test@").str.removesuffix("_return")
    rep["own"], rep["replaced"] = rep.run_id.map(own), rep.value
    rep = rep.dropna(subset=["own"])
    rep["drop"] = (1 - rep.replaced / rep.own).where(rep.own > 0)
    return rep[cols].reset_index(drop=True)


def latent_use(store: ResultStore, runs: pd.DataFrame, envs: list[str]) -> list[dict]:
    """Does BCPO's policy use its code?  The IQM over BCPO runs of the share of the final test return
    lost when each episode acts on another context's code (``--latent shuffle``: the code of the
    rollout half the test range away, ``evaluation.LatentSwap``), with its 95 % CI.  Unlike the other
    claims this one is two-sided: it **holds** (the code is used) when the CI excludes 0, **does not hold**
    when the CI lies within ±LATENT_EQUIV (the return does not depend on the code), else not resolved.
    The detail gives the prior and zero codes' drops and the seed-mean returns."""
    d = latent_drops(store, runs[runs.algo == "bcpo"])
    out = []
    for env in envs:
        e = d[(d.env == env)].dropna(subset=["drop"])
        sh = e[e["mode"] == "shuffle"].sort_values("seed")
        if sh.empty:
            out.append(_missing("latent-use", env, "needs `bcpo eval --algo bcpo --latent shuffle` on "
                                "COMPLETED bcpo runs (their final policies)"))
            continue
        v, lo, hi = _iqm(sh["drop"].to_numpy())
        used = lo > 0 or hi < 0
        unused = -LATENT_EQUIV < lo and hi < LATENT_EQUIV
        others = "; ".join(f"{m} {_fmt(*_iqm(g['drop'].to_numpy()))} (n {len(g)})"
                           for m in ("prior", "zero") if not (g := e[e["mode"] == m]).empty)
        row = _row("latent-use", env, "IQM share of the test return lost with z shuffled", len(sh),
                   v, lo, hi, 0.0, True,
                   f"return own {sh.own.mean():.1f}, shuffled {sh.replaced.mean():.1f} (seed means); "
                   f"equivalence ±{LATENT_EQUIV:g}" + (f"; other codes: {others}" if others else ""))
        row["verdict"] = gated("holds" if used else "does not hold" if unused else "not resolved", len(sh))
        out.append(row)
    return out


EFF_REPS = 2_000
"""Bootstrap resamples of the sample-efficiency multiple's CI."""


def _crossings(curves_: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Per row of ``curves_`` [R, T], the first column index reaching that row's target (-1 = never)."""
    hit = curves_ >= targets[:, None]
    return np.where(hit.any(1), hit.argmax(1), -1)


def efficiency_multiple(bcpo: np.ndarray, dr: np.ndarray, steps_b: np.ndarray, steps_d: np.ndarray,
                        asym: np.ndarray, reps: int = EFF_REPS, seed: int = S.SEED,
                        threshold: float = THRESHOLD) -> tuple[float, np.ndarray]:
    """Sec. 7.2's "DR requires 2-3× more data": DR's steps over BCPO's to reach ``threshold`` of BCPO's
    final score (its asymptotic test return, Table 2's metric: the target ``sample_efficiency`` uses),
    each on its seed-mean test curve.  ``bcpo`` [n_b, T] and ``dr`` [n_d, T'] are the runs' curves at
    ``steps_b`` / ``steps_d``, ``asym`` [n_b] BCPO's asymptotic returns.  Returns the point value and
    ``reps`` bootstrap values (BCPO's and DR's runs resampled independently, the target recomputed from
    each BCPO resample): ``inf`` where DR never reaches the target, NaN where either side is above it at
    its first evaluation (the step is then only a bound)."""
    rng = np.random.default_rng(seed)

    def ratio(ib: np.ndarray, id_: np.ndarray) -> np.ndarray:
        f = asym[ib].mean(1)
        target = f - (1 - threshold) * np.abs(f)
        cb, cd = _crossings(bcpo[ib].mean(1), target), _crossings(dr[id_].mean(1), target)
        r = np.where(cd < 0, np.inf, steps_d[np.maximum(cd, 0)] / steps_b[np.maximum(cb, 0)])
        return np.where((cb <= 0) | (cd == 0), np.nan, r)  # cb < 0 cannot be: BCPO reaches 80 % of itself

    point = float(ratio(np.arange(len(bcpo))[None], np.arange(len(dr))[None])[0])
    boot = ratio(rng.integers(len(bcpo), size=(reps, len(bcpo))), rng.integers(len(dr), size=(reps, len(dr))))
    return point, boot


def dr_needs_more_data(curve: pd.DataFrame, envs: list[str], k: int = LAST_K) -> list[dict]:
    """DR's steps over BCPO's to 80 % of BCPO's final score (``efficiency_multiple``) with its 95 %
    bootstrap CI; holds when the CI lies above 1 (DR needs more data).  The evaluation grid's step is the
    ratio's resolution: the detail gives it and the paper's 2-3×."""
    claim, out = "dr-needs-more-data", []
    for env in envs:
        c = curve[curve.env == env]
        wide = {a: c[c.algo == a].pivot_table(index="run_id", columns="step", values="value").dropna(axis=1)
                for a in ("bcpo", "dr")}
        if any(w.empty for w in wide.values()):
            out.append(_missing(claim, env, "needs COMPLETED bcpo and dr runs with test curves"))
            continue
        b, d = wide["bcpo"], wide["dr"]
        asym = asymptotic_returns(c[c.algo == "bcpo"], k).set_index("run_id").score.reindex(b.index)
        steps_b, steps_d = b.columns.to_numpy(float), d.columns.to_numpy(float)
        point, boot = efficiency_multiple(b.to_numpy(float), d.to_numpy(float), steps_b, steps_d,
                                          asym.to_numpy(float))
        n = f"{len(b)}/{len(d)}"
        grid = float(np.min(np.diff(steps_b))) if len(steps_b) > 1 else float(steps_b[0])
        kept = boot[~np.isnan(boot)]
        if np.isnan(point) or not len(kept):
            out.append({**_missing(claim, env, "BCPO or DR is above the target at its first evaluation "
                                   f"(≤ {grid:,.0f} steps): the step is only a bound, no multiple"), "n": n})
            continue
        lo, hi = (float(np.quantile(kept, q, method="inverted_cdf")) for q in (0.025, 0.975))
        f = float(asym.mean())
        target = np.array([f - (1 - THRESHOLD) * abs(f)])
        b_step = steps_b[_crossings(b.to_numpy(float).mean(0)[None], target)[0]]
        never = (f"DR never reaches it in {steps_d[-1]:,.0f} steps: the multiple is above "
                 f"{steps_d[-1] / b_step:.2g}; " if point == np.inf else "")
        row = _row(claim, env, "DR's steps / BCPO's to 80 % of BCPO's final test score", n, point, lo, hi,
                   1.0, True,
                   f"{never}evaluations every {grid:,.0f} steps: BCPO's step {b_step:,.0f}, so the multiple "
                   f"moves in steps of {grid / b_step:.2g}; ∞: a resample where DR never reaches it; "
                   f"{1 - len(kept) / len(boot):.0%} of resamples left out (a first-evaluation hit); "
                   "the paper: 2-3×")
        big = np.finfo(float).max  # a CI end at ∞ (DR never there) still lies above 1
        row["verdict"] = gated(verdict(min(lo, big), min(hi, big), 1.0), n)
        out.append(row)
    return out


def claims(store: ResultStore, sel: Selection = Selection(), k: int = LAST_K) -> pd.DataFrame:
    """Every claim of CLAIMS on every task with runs: one row per (claim, task), ``CLAIM_COLUMNS`` and
    ``env_label``, ``paper`` (``paper_says``) (bootstrap repetitions: stats.IQM_REPS / POI_REPS).

    With ``sel.arm``, only the tasks that arm has runs on: elsewhere every row would be the main runs'
    own, shown as if they were the arm's.  ``attrs["arm_left_out"]`` lists the tasks left out."""
    runs = completed(load_runs(store, sel))
    if runs.empty:
        raise NoData("no COMPLETED runs to test the paper's claims on")
    envs = order_envs(runs.env)
    left_out: list[str] = []
    if sel.arm is not None:
        armed = {e for e, tags in zip(runs.env, runs.tags, strict=True) if tags.get(ARM_KEY) == sel.arm}
        left_out = [e for e in envs if e not in armed]
        envs = [e for e in envs if e in armed]
        if not envs:
            raise NoData(f"arm {sel.arm!r} has no COMPLETED run to test the paper's claims on")
        runs = runs[runs.env.isin(envs)].reset_index(drop=True)
    test_curve = curves(store, runs, "test")
    test = asymptotic_returns(test_curve, k)
    train = asymptotic_returns(curves(store, runs, "train"), k)
    stress = evaluation_rows(store, runs, "stress")
    stress = stress.groupby(["run_id", "algo", "env", "seed", "kappa"], as_index=False).episode_return.mean()
    rows = (bcpo_ahead_of_dr(test, envs) + mse_degrades_ood(test, train, envs) + obsaug_strong(test, envs)
            + bcpo_graceful_stress(stress, envs, task_dims(runs)) + latent_clusters(store, runs, envs)
            + nce_approaches_log_n(store, runs, envs) + latent_use(store, runs, envs)
            + dr_needs_more_data(test_curve, envs, k))
    t = pd.DataFrame(rows, columns=CLAIM_COLUMNS)
    t["env_label"] = t.env.map(env_label)
    t["paper"] = [paper_says(c, e) for c, e in zip(t.claim, t.env, strict=True)]
    t.attrs["arm"], t.attrs["arm_left_out"] = sel.arm, left_out
    return t


# -- the verdict summary --------------------------------------------------------------------------------
SUMMARY_COLUMNS = ["env", "runs", "rank", "vs_dr", "vs_sac", "rival", "vs_rival", "latent", "data"]


def _comparison(by: dict[str, np.ndarray], x: str, y: str) -> dict:
    """P(X > Y) with its CI and gated verdict (``value, lo, hi, verdict``), or no data."""
    if x not in by or y not in by:
        return {"value": np.nan, "lo": np.nan, "hi": np.nan, "verdict": "no data", "n": "0"}
    v, lo, hi = _poi(by[x], by[y])
    n = f"{len(by[x])}/{len(by[y])}"
    return {"value": v, "lo": lo, "hi": hi, "verdict": gated(verdict(lo, hi, 0.5), n), "n": n}


def summary(store: ResultStore, sel: Selection = Selection(), k: int = LAST_K,
            claims_table: pd.DataFrame | None = None) -> pd.DataFrame:
    """The answer at a glance (``bcpo report --summary``), one row per task with BCPO runs: ``runs``
    (BCPO / DR / SAC(κ = 1)), BCPO's ``rank`` among the contextual methods by seed-mean test return
    (Table 2's rank, "r of m"), and as dicts ``value, lo, hi, verdict, n``: P(BCPO > DR) (the claim
    bcpo-ahead-of-dr), P(BCPO > SAC(κ = 1)), P(BCPO > the best rival, ``rival``: the other contextual
    method with the highest seed mean), the latent-use claim and DR's data multiple (dr-needs-more-data).
    ``attrs["beta_end"]``: the largest β any main BCPO run reached, what this budget can say about the
    bottleneck.  ``claims_table``: ``claims(store, sel, k)`` when the caller has it already."""
    c = claims(store, sel, k) if claims_table is None else claims_table
    runs = completed(load_runs(store, sel))
    test = asymptotic_returns(curves(store, runs, "test"), k)
    rows = []
    for env in order_envs(test.env):
        by = _by_algo(test, env)
        if "bcpo" not in by:
            continue
        means = {a: float(np.mean(v)) for a, v in by.items() if a != "sac"}
        rank = 1 + sum(m > means["bcpo"] for m in means.values())
        rivals = {a: m for a, m in means.items() if a != "bcpo"}
        rival = max(rivals, key=rivals.get) if rivals else None  # type: ignore[arg-type]

        def claim_row(key: str, env: str = env) -> dict:
            r = c[(c.claim == key) & (c.env == env)]
            if r.empty:
                return {"value": np.nan, "lo": np.nan, "hi": np.nan, "verdict": "no data", "n": "0"}
            r = r.iloc[0]
            return {"value": r.value, "lo": r.lo, "hi": r.hi, "verdict": r.verdict, "n": r.n}

        rows.append({"env": env, "runs": "/".join(str(len(by.get(a, ()))) for a in ("bcpo", "dr", "sac")),
                     "rank": f"{rank} of {len(means)}", "vs_dr": claim_row("bcpo-ahead-of-dr"),
                     "vs_sac": _comparison(by, "bcpo", "sac"), "rival": rival,
                     "vs_rival": _comparison(by, "bcpo", rival) if rival else _comparison({}, "", ""),
                     "latent": claim_row("latent-use"), "data": claim_row("dr-needs-more-data")})
    if not rows:
        raise NoData("no COMPLETED bcpo run to summarise")
    t = pd.DataFrame(rows, columns=SUMMARY_COLUMNS)
    beta = metric_frame(store, runs[runs.algo == "bcpo"], "ib/beta")
    t.attrs["beta_end"] = float(beta.groupby("run_id").value.last().max()) if not beta.empty else np.nan
    return t


# -- the figures' panel notes ---------------------------------------------------------------------------
NOTE_COLUMNS = ["env", "rival", "text", "verdict"]
VERDICT_MARK = {"holds": "✓", "does not hold": "✗", "not resolved": "?", "no data": ""}
"""The mark of a verdict on a figure (the summary's marks)."""


def _poi_note(by: dict[str, np.ndarray]) -> tuple[str, str]:
    c = _comparison(by, "bcpo", "dr")
    if c["verdict"] == "no data":
        return "", "no data"
    return f"P(BCPO > DR) {_fmt(c['value'], c['lo'], c['hi'])} {VERDICT_MARK[c['verdict']]}", c["verdict"]


def panel_notes(store: ResultStore, split: str, sel: Selection = Selection(),
                k: int = LAST_K) -> pd.DataFrame:
    """What a figure's panel says is significant, one row per task (``NOTE_COLUMNS``): the ``text`` for
    its panel, its ``verdict``, and the ``rival`` to draw bold beside BCPO and DR (the other contextual
    method with the highest seed mean on Table 2's asymptotic test return, as in ``summary``).

    ``split`` "test" (Fig. 4): P(BCPO > DR) on the asymptotic test return with its 95 % CI, the claim
    bcpo-ahead-of-dr of the claims table; "train" (Fig. 8): the same on the training-context return
    (Table 6); "stress" (Fig. 5): the claim bcpo-graceful-stress, BCPO's boundary retention.  Every
    verdict is gated by MIN_RUNS as in the tables, so a figure never says more than they do."""
    runs = completed(load_runs(store, sel))
    if runs.empty:
        return pd.DataFrame(columns=NOTE_COLUMNS)
    test = asymptotic_returns(curves(store, runs, "test"), k)
    envs = order_envs(runs.env)
    graceful: dict[str, dict] = {}
    if split == "stress":
        stress = evaluation_rows(store, runs, "stress")
        if not stress.empty:
            stress = stress.groupby(["run_id", "algo", "env", "seed", "kappa"],
                                    as_index=False).episode_return.mean()
            graceful = {r["env"]: r for r in bcpo_graceful_stress(stress, envs, task_dims(runs))}
    scores = asymptotic_returns(curves(store, runs, "train"), k) if split == "train" else test
    rows = []
    for env in envs:
        means = {a: float(np.mean(v)) for a, v in _by_algo(test, env).items() if a not in ("bcpo", "sac")}
        rival = max(means, key=means.get) if means else None  # type: ignore[arg-type]
        if split == "stress":
            r = graceful.get(env)
            text, v = ("", "no data") if r is None or r["verdict"] == "no data" else (
                f"BCPO retention {_fmt(r['value'], r['lo'], r['hi'])} {VERDICT_MARK[r['verdict']]}",
                r["verdict"])
        else:
            text, v = _poi_note(_by_algo(scores, env))
        rows.append({"env": env, "rival": rival, "text": text, "verdict": v})
    return pd.DataFrame(rows, columns=NOTE_COLUMNS)
