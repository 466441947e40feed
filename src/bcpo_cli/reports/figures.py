"""The data behind the paper's figures, as DataFrames (plots.py draws them).

Bands are 95 % Student-t confidence intervals of the seed mean with three or more seeds (Fig. 6: "95 %
CIs over three seeds").  With two seeds the t-quantile is 12.7 and the interval says nothing a reader can
use (it spans far beyond any return the task allows), so the band is then the range of the two seeds, and
the figure says so; one seed has no band.
"""

from __future__ import annotations

import re

import numpy as np
import pandas as pd
from scipy import stats as st

from ..ablation import BETA_VARIANTS, DEFAULT_BETA_VARIANT, TAG_KEY
from ..store import ResultStore
from .data import NoData, Selection, completed, curves, evaluation_rows, load_runs, metric_frame, order_envs

CI = 0.95
BAND_COLUMNS = ["step", "mean", "lo", "hi", "n"]


def t_band(values: pd.DataFrame, by: list[str], x: str) -> pd.DataFrame:
    """Seed mean and its band per ``by + [x]`` (95 % t-interval from 3 seeds, the range of 2, none for 1),
    at the x every seed of the group has."""
    cols = [*by, x, "mean", "lo", "hi", "n"]
    if values.empty:
        return pd.DataFrame(columns=cols)
    seeds = values.groupby(by).run_id.transform("nunique")
    g = values.assign(_s=seeds).groupby([*by, x], as_index=False)
    b = g.agg(mean=("value", "mean"), sd=("value", lambda v: v.std(ddof=1)),
              n=("run_id", "nunique"), _s=("_s", "first"), vmin=("value", "min"), vmax=("value", "max"))
    b = b[b.n == b._s]
    half = st.t.ppf(0.5 + CI / 2, np.maximum(b.n - 1, 1)) * b.sd / np.sqrt(b.n)
    half = half.where(b.n > 2)
    b["lo"] = (b["mean"] - half).where(b.n > 2, b.vmin.where(b.n == 2))
    b["hi"] = (b["mean"] + half).where(b.n > 2, b.vmax.where(b.n == 2))
    return b[cols].sort_values([*by, x]).reset_index(drop=True)


def curve_bands(store: ResultStore, split: str, sel: Selection = Selection()) -> pd.DataFrame:
    """Figs. 4 (``test``) and 8 (``train``): ``algo, env, step, mean, lo, hi, n``."""
    runs = completed(load_runs(store, sel))
    c = curves(store, runs, split)
    if c.empty:
        raise NoData(f"no COMPLETED run has eval/{split}_return" + _hint(sel))
    return t_band(c, ["algo", "env"], "step")


def sac_bands(store: ResultStore, sel: Selection = Selection()) -> pd.DataFrame:
    """Fig. 3: plain SAC (κ = 1) training-context return per task."""
    if sel.algo and sel.algo != "sac":
        raise NoData("the SAC baseline figure shows only --algo sac")
    runs = completed(load_runs(store, Selection("sac", sel.env, sel.tag)))
    c = curves(store, runs, "train")
    if c.empty:
        raise NoData("no COMPLETED sac run in the database; train one with `bcpo train --algo sac`")
    return t_band(c, ["algo", "env"], "step")


def stress_bands(store: ResultStore, sel: Selection = Selection()) -> pd.DataFrame:
    """Fig. 5: return against κ from the ``stress`` split at each run's final step (rollouts averaged
    per κ within a run, then the seed mean and CI): ``algo, env, kappa, mean, lo, hi, n``."""
    runs = completed(load_runs(store, sel))
    e = evaluation_rows(store, runs, "stress")
    if e.empty:
        raise NoData("no stress evaluations stored; run `bcpo stress --kappa 0.1:5.0`" + _hint(sel))
    e = e.assign(kappa=e.kappa.round(6))
    per_run = e.groupby(["run_id", "algo", "env", "kappa"], as_index=False).episode_return.mean()
    return t_band(per_run.rename(columns={"episode_return": "value"}), ["algo", "env"], "kappa")


# -- Fig. 6: the beta ablation --------------------------------------------------------------------------
def _variant(tag: str | None) -> str | None:
    return tag.split(":", 1)[1] if tag and tag.startswith("beta:") else None


def beta_frames(store: ResultStore, sel: Selection = Selection()) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(schedules, returns) of Fig. 6.  Runs: COMPLETED BCPO runs tagged ``ablation=beta:<name>``.

    schedules: ``variant, step, beta, source``; the stored ``ib/beta`` series (seed mean) where the runs
    logged it, else the variant's definition (``ablation.BETA_VARIANTS``) over the run's steps.
    returns: ``variant, env, step, mean, lo, hi, n`` of ``eval/test_return``."""
    runs = completed(load_runs(store, Selection("bcpo", sel.env, sel.tag or f"{TAG_KEY}=beta:*")))
    runs = runs.assign(variant=[_variant(t) for t in runs.ablation]).dropna(subset=["variant"])
    if runs.empty:
        raise NoData("no COMPLETED runs tagged ablation=beta:*; run `bcpo ablate --beta`" + _hint(sel))
    order = {v.name: i for i, v in enumerate(BETA_VARIANTS)}
    defs = {v.name: v for v in BETA_VARIANTS}
    beta = metric_frame(store, runs, "ib/beta").merge(runs[["run_id", "variant"]], on="run_id")
    sched = []
    for name, grp in runs.groupby("variant"):
        b = beta[beta.variant == name]
        if not b.empty:
            s = b.groupby("step", as_index=False).value.mean().rename(columns={"value": "beta"})
            sched.append(s.assign(variant=name, source="stored ib/beta"))
        elif name in defs:
            steps = np.linspace(0, int(grp.steps.max()), 101)
            sched.append(pd.DataFrame({"step": steps, "beta": [defs[name].beta(u) for u in steps / steps[-1]],
                                       "variant": name, "source": "definition"}))
    schedules = pd.concat(sched, ignore_index=True) if sched else pd.DataFrame(
        columns=["step", "beta", "variant", "source"])
    c = curves(store, runs, "test").merge(runs[["run_id", "variant"]], on="run_id")
    returns = t_band(c, ["variant", "env"], "step")
    rank = schedules.variant.map(lambda n: order.get(n, len(order)))  # BETA_VARIANTS order
    schedules = schedules.assign(_r=rank).sort_values(["_r", "step"]).reset_index(drop=True)
    return schedules[["variant", "step", "beta", "source"]], returns


def variant_label(name: str) -> str:
    v = {b.name: b for b in BETA_VARIANTS}.get(name)
    if v is None:
        return name
    lab = f"β = {v.start:g}" if v.static else f"β: {v.start:g} ↗ {v.end:g}"
    return lab + (" (default)" if name == DEFAULT_BETA_VARIANT else "")


# -- Fig. 7: the latent embedding -----------------------------------------------------------------------
_LATENT = re.compile(r"^latent/c(\d+)/(mean(\d+)|cov(\d+)_(\d+)|kappa|n)$")


def embedding_frame(store: ResultStore, sel: Selection = Selection(),
                    run_id: int | None = None) -> tuple[pd.DataFrame, dict]:
    """Fig. 7 for one BCPO run (``run_id``, else the lowest seed on --env, else CartPole, else the first
    task): ``step, progress, context, kappa, n, mean, cov`` (``mean`` a length-D array, ``cov`` D x D)
    and the run's info (run_id, env, seed, steps, dim)."""
    if sel.algo and sel.algo != "bcpo":
        raise NoData("the embedding figure shows BCPO's latent snapshots only (--algo bcpo)")
    runs = completed(load_runs(store, Selection("bcpo", sel.env, sel.tag)))
    if run_id is not None:
        runs = runs[runs.run_id == run_id]
    m = metric_frame(store, runs, "latent/%", like=True)
    if m.empty:
        raise NoData("no COMPLETED BCPO run stored latent/ snapshots" + _hint(sel))
    envs = order_envs(m.env)
    env = sel.env or ("cartpole" if "cartpole" in envs else envs[0])
    cand = runs[(runs.env == env) & runs.run_id.isin(m.run_id)].sort_values(["seed", "run_id"])
    run = cand.iloc[0]
    m = m[m.run_id == run.run_id]
    parsed = m.key.str.extract(_LATENT)
    m = m.assign(ctx=parsed[0], what=parsed[1], d=parsed[2], e1=parsed[3], e2=parsed[4])
    m = m.dropna(subset=["ctx"])
    dim = int(m.d.dropna().astype(int).max()) + 1
    rows = []
    for (step, ctx), g in m.groupby(["step", "ctx"]):
        mean = np.full(dim, np.nan)
        cov = np.full((dim, dim), np.nan)
        kappa = n = np.nan
        for r in g.itertuples():
            if r.what == "kappa":
                kappa = r.value
            elif r.what == "n":
                n = r.value
            elif isinstance(r.d, str):
                mean[int(r.d)] = r.value
            else:
                i, j = int(r.e1), int(r.e2)
                cov[i, j] = cov[j, i] = r.value
        if np.isfinite(mean).all():
            rows.append({"step": int(step), "progress": int(step) / int(run.steps), "context": int(ctx),
                         "kappa": kappa, "n": n, "mean": mean,
                         "cov": np.nan_to_num(cov) if np.isfinite(cov).any() else np.zeros((dim, dim))})
    frame = pd.DataFrame(rows).sort_values(["step", "kappa", "context"]).reset_index(drop=True)
    info = {"run_id": int(run.run_id), "env": env, "seed": int(run.seed), "steps": int(run.steps),
            "dim": dim, "snapshots": tuple(run.params.get("algo_params.snapshots") or ())}
    return frame, info


def nominal_progress(step: int, steps: int, snapshots: tuple[float, ...]) -> float:
    """The configured snapshot fraction a stored snapshot step belongs to: BCPO snapshots at the first
    episode end past each fraction, so the stored step lies up to an episode later.  The largest
    fraction at most 5 % of training before the step, else step / steps."""
    actual = step / steps
    below = [f for f in snapshots if f <= actual + 1e-9 and actual - f < 0.05]
    return max(below) if below else actual


def project_2d(means: np.ndarray, covs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Project D-dim Gaussians (means N x D, covs N x D x D) onto the top two principal axes of their
    mixture (between-context scatter of the means + mean within-context covariance).  Returns the
    projected means (N x 2), covariances P Σ Pᵀ (N x 2 x 2) and P (2 x D).  D <= 2 is returned as is."""
    if means.shape[1] < 2:  # a 1-D latent: put it on the x axis
        means = np.hstack([means, np.zeros((len(means), 1))])
        covs = np.pad(covs, ((0, 0), (0, 1), (0, 1)))
    if means.shape[1] == 2:
        return means, covs, np.eye(2)
    centred = means - means.mean(0)
    total = centred.T @ centred / len(means) + covs.mean(0)
    w, v = np.linalg.eigh(total)
    p = v[:, np.argsort(w)[::-1][:2]].T
    return means @ p.T, np.einsum("ij,njk,lk->nil", p, covs, p), p


def _hint(sel: Selection) -> str:
    f = " ".join(f"--{k} {v}" for k, v in (("algo", sel.algo), ("env", sel.env), ("tag", sel.tag)) if v)
    return f" (filters: {f})" if f else ""
