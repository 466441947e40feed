"""The data behind the paper's figures, as DataFrames (plots.py draws them).

Curves are the seed mean with a band (``BANDS``), chosen per figure (``FIGURE_BANDS``; ``bcpo report
--band`` picks another) so that it informs at the 2-5 seeds of a reduced-budget reproduction:

* ``se`` -- the seed mean ± one standard error (s / sqrt(n)): how well the seeds pin down the mean.  The
  default of Figs. 3, 4, 5 and 8, where nine methods share a panel: a 95 % t-interval at 3 seeds is
  ± 4.30 s / sqrt(3), wider than the spread of the seeds themselves (on Hopper it ran from -347 to 1,959),
  and nine such bands hide every curve; the seed range of nine methods still overlaps into one blur.
* ``range`` -- the lowest to the highest seed: what the runs did, no model.  The default of Fig. 6(b),
  whose schedules have 2 seeds (there mean ± SE *is* the range of the two, so the honest name is used).
* ``seeds`` -- no band: each seed's own curve, thin, beside the mean.
* ``ci`` -- the 95 % Student-t interval of the seed mean (the paper's Fig. 6 caption), for 5+ seeds.

Every band is clipped to the task's attainable return range: CartPole's per-step reward lies in [0, 1],
so an episode returns [0, 500] (``RETURN_BOUNDS``); a MuJoCo return has no useful bound of its own (alive
bonus plus unbounded forward velocity, minus control cost), so its band is clipped to the lowest and highest
per-seed value drawn in that panel: a band beyond every run shows only that its interval is wide, which
its name already says.  One seed has no band.
"""

from __future__ import annotations

import re
from typing import NamedTuple

import numpy as np
import pandas as pd
from scipy import stats as st

from ..ablation import BETA_VARIANTS, DEFAULT_BETA_VARIANT, TAG_KEY
from ..config import SACConfig
from ..envs import STRESS_RANGE, TASKS, TRAIN_RANGE
from ..store import ResultStore
from .data import (
    NoData,
    Selection,
    completed,
    curves,
    evaluation_rows,
    load_runs,
    metric_frame,
    order_envs,
    task_dims,
    task_pair,
)

CI = 0.95
BANDS: dict[str, str] = {
    "se": "± 1 standard error of the seed mean",
    "range": "range of the seeds (lowest to highest)",
    "seeds": "thin lines: each seed",
    "ci": "95 % t-interval of the seed mean",
}
"""``--band`` choices and how a figure's title names them."""
FIGURE_BANDS: dict[str, str] = {"eval-curves": "se", "train-curves": "se", "sac-baseline": "se",
                                "stress": "se", "beta": "range"}
"""Each figure's default band (the module docstring argues each)."""
RETURN_BOUNDS: dict[str, tuple[float, float]] = {
    "cartpole": (0.0, float(TASKS["cartpole"].max_episode_steps))}
"""Attainable episode return per task where the task bounds it (CartPole: reward in [0, 1] per step)."""


def se_coverage(n: int) -> float:
    """The confidence of a ± 1 SE band of a mean of ``n`` seeds, read as a Student-t interval
    (2 F_t(1; n - 1) - 1): 50 % at 2 seeds, 58 % at 3, 63 % at 5, 68 % as n grows.  A figure's title
    gives it so that a reader does not take ± 1 SE at 2-3 seeds for a 95 % interval."""
    return float(2 * st.t.cdf(1.0, n - 1) - 1) if n >= 2 else float("nan")


class Bounds(NamedTuple):
    lo: float
    hi: float
    source: str  # "task" (RETURN_BOUNDS) or "observed" (the panel's per-seed extremes)


def seed_band(values: pd.DataFrame, by: list[str], x: str, band: str = "se") -> pd.DataFrame:
    """Seed mean and its ``band`` (BANDS) per ``by + [x]``, at the x every seed of the group has:
    ``*by, x, mean, lo, hi, n, seeds`` (``seeds``: the per-seed values in run order, for ``band='seeds'``
    and the clipping; ``lo``/``hi`` NaN for one seed or ``seeds``).  Not yet clipped (clip_bands)."""
    if band not in BANDS:
        raise ValueError(f"unknown band {band!r}; valid: {', '.join(BANDS)}")
    cols = [*by, x, "mean", "lo", "hi", "n", "seeds"]
    if values.empty:
        return pd.DataFrame(columns=cols)
    n_runs = values.groupby(by).run_id.transform("nunique")
    g = values.assign(_s=n_runs).sort_values("run_id").groupby([*by, x], as_index=False)
    b = g.agg(mean=("value", "mean"), sd=("value", lambda v: v.std(ddof=1)), n=("run_id", "nunique"),
              _s=("_s", "first"), vmin=("value", "min"), vmax=("value", "max"), seeds=("value", tuple))
    b = b[b.n == b._s].copy()
    if band == "se":
        half = b.sd / np.sqrt(b.n)
    elif band == "ci":
        half = st.t.ppf(0.5 + CI / 2, np.maximum(b.n - 1, 1)) * b.sd / np.sqrt(b.n)
    else:
        half = pd.Series(np.nan, index=b.index)
    if band == "range":
        b["lo"], b["hi"] = b.vmin, b.vmax
    else:
        b["lo"], b["hi"] = b["mean"] - half, b["mean"] + half
    b.loc[(b.n < 2) | (band == "seeds"), ["lo", "hi"]] = np.nan
    return b[cols].sort_values([*by, x]).reset_index(drop=True)


def bounds(b: pd.DataFrame) -> dict[str, Bounds]:
    """Per task of a band frame: its attainable return range (RETURN_BOUNDS), else the lowest and highest
    per-seed value in the frame."""
    out = {}
    for env, g in b.groupby("env"):
        if env in RETURN_BOUNDS:
            out[env] = Bounds(*RETURN_BOUNDS[env], "task")
        else:
            v = np.concatenate([np.asarray(s, float) for s in g.seeds]) if len(g) else np.array([0.0])
            out[env] = Bounds(float(v.min()), float(v.max()), "observed")
    return out


def clip_bands(b: pd.DataFrame) -> pd.DataFrame:
    """``lo``/``hi`` clipped to each task's bounds(): a band never shows a return no run could reach."""
    if b.empty:
        return b
    lim = bounds(b)
    lo = b.env.map(lambda e: lim[e].lo).astype(float)
    hi = b.env.map(lambda e: lim[e].hi).astype(float)
    return b.assign(lo=b.lo.astype(float).clip(lo, hi), hi=b.hi.astype(float).clip(lo, hi))


def _banded(values: pd.DataFrame, by: list[str], x: str, band: str) -> pd.DataFrame:
    return clip_bands(seed_band(values, by, x, band)).assign(band=band)


def curve_bands(store: ResultStore, split: str, sel: Selection = Selection(),
                band: str = FIGURE_BANDS["eval-curves"]) -> pd.DataFrame:
    """Figs. 4 (``test``) and 8 (``train``): ``algo, env, step, mean, lo, hi, n, seeds, band``."""
    runs = completed(load_runs(store, sel))
    c = curves(store, runs, split)
    if c.empty:
        raise NoData(f"no COMPLETED run has eval/{split}_return" + _hint(sel))
    return _banded(c, ["algo", "env"], "step", band)


def sac_bands(store: ResultStore, sel: Selection = Selection(),
              band: str = FIGURE_BANDS["sac-baseline"]) -> pd.DataFrame:
    """Fig. 3: plain SAC (κ = 1) training-context return per task."""
    if sel.algo and sel.algo != "sac":
        raise NoData("the SAC baseline figure shows only --algo sac")
    runs = completed(load_runs(store, Selection("sac", sel.env, sel.tag)))
    c = curves(store, runs, "train")
    if c.empty:
        raise NoData("no COMPLETED sac run in the database; train one with `bcpo train --algo sac`")
    return _banded(c, ["algo", "env"], "step", band)


def stress_bands(store: ResultStore, sel: Selection = Selection(),
                 band: str = FIGURE_BANDS["stress"]) -> pd.DataFrame:
    """Fig. 5: return against κ from the ``stress`` split at each run's final step (rollouts averaged
    per κ within a run, then the seed mean and CI): ``algo, env, dim, kappa, mean, lo, hi, n``.  ``dim``
    is empty for a task with one κ; a task with dims has one line per dim (``stress_lines``), its κ that
    dim's scale."""
    runs = completed(load_runs(store, sel))
    e = evaluation_rows(store, runs, "stress", context=True)
    if e.empty:
        raise NoData("no stress evaluations stored; run `bcpo stress --kappa 0.1:5.0`" + _hint(sel))
    e = stress_lines(e, task_dims(runs))
    e = e.assign(kappa=e.kappa.round(6))
    per_run = e.groupby(["run_id", "algo", "env", "dim", "kappa"], as_index=False).episode_return.mean()
    bands = _banded(per_run.rename(columns={"episode_return": "value"}), ["algo", "env", "dim"], "kappa",
                    band)
    return bands.merge(task_ranges(runs), on=["env", "dim"], how="left")


def stress_lines(e: pd.DataFrame, dims: dict[str, list[dict]]) -> pd.DataFrame:
    """``evaluation_rows(..., context=True)`` of the stress split as lines: a task with one κ as it is
    (``dim`` empty); a task with dims (``data.task_dims``): each rollout on the line of every dim it
    varies alone (the other dims at their nominal 1), with ``kappa`` that dim's scale and ``dim`` its
    name (the all-nominal point lies on every line)."""
    parts = [e[~e.env.isin(list(dims))].assign(dim="")]
    for env, ds in dims.items():
        g = e[e.env == env]
        if g.empty:
            continue
        pts = np.array(g.context.tolist(), dtype=float)
        for j, d in enumerate(ds):
            on = np.isclose(np.delete(pts, j, axis=1), 1.0, rtol=0, atol=1e-9).all(axis=1)
            parts.append(g[on].assign(dim=d["name"], kappa=pts[on, j]))
    return pd.concat(parts, ignore_index=True).drop(columns="context")


def stress_grid(store: ResultStore, sel: Selection = Selection()) -> pd.DataFrame:
    """The 2-D stress grid of each task with a ``stress_pair`` (split ``stress2d``): per (algo, env) and
    grid point, the seed mean of each run's mean return there: ``algo, env, x_dim, y_dim, x, y, mean,
    n``, with the pair's training box (``x_train_low`` ... ``y_train_high``)."""
    cols = ["algo", "env", "x_dim", "y_dim", "x", "y", "mean", "n", "x_train_low", "x_train_high",
            "y_train_low", "y_train_high"]
    runs = completed(load_runs(store, sel))
    pairs, dims = task_pair(runs), task_dims(runs)
    e = evaluation_rows(store, runs, "stress2d", context=True)
    e = e[e.env.isin(list(pairs))]
    if e.empty:
        raise NoData("no 2-D stress grid stored (a task file's contexts.stress_pair); run `bcpo stress`"
                     + _hint(sel))
    out = []
    for env, g in e.groupby("env"):
        names = [d["name"] for d in dims[str(env)]]
        i, j = (names.index(x) for x in pairs[str(env)])
        pts = np.array(g.context.tolist(), dtype=float)
        g = g.assign(x=pts[:, i].round(6), y=pts[:, j].round(6))
        per_run = g.groupby(["run_id", "algo", "x", "y"], as_index=False).episode_return.mean()
        cell = per_run.groupby(["algo", "x", "y"], as_index=False).episode_return.agg(["mean", "count"])
        di, dj = dims[str(env)][i], dims[str(env)][j]
        out.append(cell.rename(columns={"count": "n"}).assign(
            env=env, x_dim=names[i], y_dim=names[j], x_train_low=di["train"][0], x_train_high=di["train"][1],
            y_train_low=dj["train"][0], y_train_high=dj["train"][1]))
    return pd.concat(out, ignore_index=True)[cols]


def task_ranges(runs: pd.DataFrame) -> pd.DataFrame:
    """Per task (and dim, for a task with dims), the training and stress ranges its runs were made with
    (a task file's ``contexts`` or ``[[dims]]``, stored in the run's ``spec``; the paper's for the
    built-in tasks): ``env, dim, train_low, train_high, stress_low, stress_high``."""
    rows = []
    for env, g in runs.groupby("env"):
        p = g.params.iloc[0]
        for i, d in enumerate(p.get("spec.dims") or [None]):
            if d is None:
                train = p.get("spec.train_range") or TRAIN_RANGE
                stress, name = p.get("spec.stress_range") or STRESS_RANGE, ""
            else:
                train, stress, name = d["train"], d["stress"], d["name"]
            rows.append({"env": env, "dim": name, "dim_index": i, "train_low": float(train[0]),
                         "train_high": float(train[1]), "stress_low": float(stress[0]),
                         "stress_high": float(stress[1])})
    return pd.DataFrame(rows, columns=["env", "dim", "dim_index", "train_low", "train_high", "stress_low",
                                       "stress_high"])


# -- Fig. 6: the beta ablation --------------------------------------------------------------------------
def _variant(tag: str | None) -> str | None:
    return tag.split(":", 1)[1] if tag and tag.startswith("beta:") else None


def schedule_definition(name: str, start: float, end: float, run_steps: int, horizon: int) -> pd.DataFrame:
    """A variant's β from its definition (``ablation.BETA_VARIANTS``) at env steps ``start``..``end``:
    the schedule runs over ``horizon`` steps (``BCPOConfig.beta_horizon``; 0 = the run's own length
    ``run_steps``) and then holds its end value, as ``BCPO.beta_at`` does."""
    v = {b.name: b for b in BETA_VARIANTS}[name]
    steps = np.linspace(start, end, 101)
    return pd.DataFrame({"step": steps, "beta": [v.beta(x / (horizon or run_steps)) for x in steps],
                         "variant": name, "source": "definition"})


def beta_frames(store: ResultStore, sel: Selection = Selection(),
                band: str = FIGURE_BANDS["beta"]) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(schedules, returns) of Fig. 6.  Runs: COMPLETED BCPO runs tagged ``ablation=beta:<name>``.

    schedules: ``variant, step, beta, source``, from step 0: the stored ``ib/beta`` series (seed mean)
    where the runs logged it, and the variant's definition (schedule_definition, with the run's
    ``algo_params.beta_horizon``) where they did not: a whole run, or the steps before the first stored
    value (runs before the every-episode logging stored β only from the first update after warm-up).
    returns: ``variant, env, step, mean, lo, hi, n, seeds, band`` of ``eval/test_return``."""
    runs = completed(load_runs(store, Selection("bcpo", sel.env, sel.tag or f"{TAG_KEY}=beta:*")))
    runs = runs.assign(variant=[_variant(t) for t in runs.ablation]).dropna(subset=["variant"])
    if runs.empty:
        raise NoData("no COMPLETED runs tagged ablation=beta:*; run `bcpo ablate --beta`" + _hint(sel))
    order = {v.name: i for i, v in enumerate(BETA_VARIANTS)}
    beta = metric_frame(store, runs, "ib/beta").merge(runs[["run_id", "variant"]], on="run_id")
    sched = []
    for name, grp in runs.groupby("variant"):
        b = beta[beta.variant == name]
        first = float(b.step.min()) if not b.empty else None
        if first is not None:
            s = b.groupby("step", as_index=False).value.mean().rename(columns={"value": "beta"})
            sched.append(s.assign(variant=name, source="stored ib/beta"))
        if name in order and (first is None or first > 0):
            run = grp.sort_values("run_id").iloc[0]
            horizon = int(run.params.get("algo_params.beta_horizon") or 0)
            sched.append(schedule_definition(name, 0, first if first is not None else int(grp.steps.max()),
                                             int(run.steps), horizon))
    schedules = pd.concat(sched, ignore_index=True) if sched else pd.DataFrame(
        columns=["step", "beta", "variant", "source"])
    c = curves(store, runs, "test").merge(runs[["run_id", "variant"]], on="run_id")
    returns = _banded(c, ["variant", "env"], "step", band)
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
_LATENT = re.compile(r"^latent/c(\d+)/(mean(\d+)|cov(\d+)_(\d+)|sigma(\d+)|kappa(?:/([\w-]+))?|n)$")
"""A cell's snapshot metrics; ``kappa/<dim>`` on a task with dims (the cell's centre, one per dim)."""


def embedding_frame(store: ResultStore, sel: Selection = Selection(), run_id: int | None = None,
                    warmup: bool = False) -> tuple[pd.DataFrame, dict]:
    """Fig. 7 for one BCPO run (``run_id``, else the lowest seed on --env, else CartPole, else the first
    task): ``step, progress, context, kappa, n, mean, cov, sigma, before_training`` (``mean`` a length-D
    array, ``cov`` D x D: the spread of the context's posterior means; ``sigma`` length D: the context's
    mean posterior standard deviation σ_φ(o), NaN where the run predates its logging) and the run's info
    (run_id, env, seed, steps, dim, snapshots, warmup_steps).

    A snapshot at a step within the warm-up (``sac.warmup_steps``: the encoder's first update, its
    pre-training, comes with the first update after it) shows an untrained encoder: left out unless
    ``warmup``, and then marked ``before_training``."""
    if sel.algo and sel.algo != "bcpo":
        raise NoData("the embedding figure shows BCPO's latent snapshots only (--algo bcpo)")
    if run_id is not None:  # a named run, main or not (the claims read an arm's runs through it)
        runs = completed(load_runs(store, Selection("bcpo", sel.env), main_only=False))
        runs = runs[runs.run_id == run_id]
    else:
        runs = completed(load_runs(store, Selection("bcpo", sel.env, sel.tag, sel.arm)))
    m = metric_frame(store, runs, "latent/%", like=True)
    if m.empty:
        raise NoData("no COMPLETED BCPO run stored latent/ snapshots" + _hint(sel))
    envs = order_envs(m.env)
    env = sel.env or ("cartpole" if "cartpole" in envs else envs[0])
    cand = runs[(runs.env == env) & runs.run_id.isin(m.run_id)].sort_values(["seed", "run_id"])
    run = cand.iloc[0]
    warm = int(run.params.get("sac.warmup_steps", SACConfig.warmup_steps))
    m = m[m.run_id == run.run_id]
    parsed = m.key.str.extract(_LATENT)
    m = m.assign(ctx=parsed[0], what=parsed[1], d=parsed[2], e1=parsed[3], e2=parsed[4], sd=parsed[5])
    m = m.dropna(subset=["ctx"])
    dims = run.params.get("spec.dims") or []
    if dims:  # a task with dims: a cell is placed by its first dim's centre
        first = f"kappa/{dims[0]['name']}"
        m = m[~m.what.str.startswith("kappa/") | (m.what == first)]
        m = m.assign(what=m.what.where(m.what != first, "kappa"))
    dim = int(m.d.dropna().astype(int).max()) + 1
    rows = []
    for (step, ctx), g in m.groupby(["step", "ctx"]):
        mean, sigma = np.full(dim, np.nan), np.full(dim, np.nan)
        cov = np.full((dim, dim), np.nan)
        kappa = n = np.nan
        for r in g.itertuples():
            if r.what == "kappa":
                kappa = r.value
            elif r.what == "n":
                n = r.value
            elif isinstance(r.d, str):
                mean[int(r.d)] = r.value
            elif isinstance(r.sd, str):
                sigma[int(r.sd)] = r.value
            else:
                i, j = int(r.e1), int(r.e2)
                cov[i, j] = cov[j, i] = r.value
        if np.isfinite(mean).all():
            rows.append({"step": int(step), "progress": int(step) / int(run.steps), "context": int(ctx),
                         "kappa": kappa, "n": n, "mean": mean,
                         "cov": np.nan_to_num(cov) if np.isfinite(cov).any() else np.zeros((dim, dim)),
                         "sigma": sigma, "before_training": int(step) <= warm})
    frame = pd.DataFrame(rows).sort_values(["step", "kappa", "context"]).reset_index(drop=True)
    if not warmup:
        frame = frame[~frame.before_training].reset_index(drop=True)
        if frame.empty:
            raise NoData(f"run {int(run.run_id)}'s latent/ snapshots all lie in its {warm}-step warm-up, "
                         "before the encoder's first update (--warmup-snapshots shows them)")
    info = {"run_id": int(run.run_id), "env": env, "seed": int(run.seed), "steps": int(run.steps),
            "dim": dim, "snapshots": tuple(run.params.get("algo_params.snapshots") or ()),
            "warmup_steps": warm}
    return frame, info


def nominal_progress(step: int, steps: int, snapshots: tuple[float, ...]) -> float:
    """The configured snapshot fraction a stored snapshot step belongs to: BCPO snapshots at the first
    episode end past each fraction, so the stored step lies up to an episode later.  The largest
    fraction at most 5 % of training before the step, else step / steps."""
    actual = step / steps
    below = [f for f in snapshots if f <= actual + 1e-9 and actual - f < 0.05]
    return max(below) if below else actual


def project_2d(means: np.ndarray, covs: np.ndarray, prev: np.ndarray | None = None,
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Project D-dim Gaussians (means N x D, covs N x D x D) onto the top two principal axes of their
    mixture (between-context scatter of the means + mean within-context covariance).  Returns the
    projected means (N x 2), covariances P Σ Pᵀ (N x 2 x 2) and P (2 x D).  D <= 2 is returned as is.

    An eigenvector's sign is arbitrary, so each axis is oriented to agree with ``prev`` (the previous
    panel's P: a positive dot product) or, for the first panel, to have its largest component positive;
    the axes then keep their sense from panel to panel instead of flipping at random."""
    if means.shape[1] < 2:  # a 1-D latent: put it on the x axis
        means = np.hstack([means, np.zeros((len(means), 1))])
        covs = np.pad(covs, ((0, 0), (0, 1), (0, 1)))
    if means.shape[1] == 2:
        return means, covs, np.eye(2)
    centred = means - means.mean(0)
    total = centred.T @ centred / len(means) + covs.mean(0)
    w, v = np.linalg.eigh(total)
    p = v[:, np.argsort(w)[::-1][:2]].T
    for i in range(2):
        ref = prev[i] if prev is not None else np.eye(p.shape[1])[np.argmax(np.abs(p[i]))]
        if p[i] @ ref < 0:
            p[i] = -p[i]
    return means @ p.T, np.einsum("ij,njk,lk->nil", p, covs, p), p


def _hint(sel: Selection) -> str:
    f = " ".join(f"--{k} {v}" for k, v in (("algo", sel.algo), ("env", sel.env), ("tag", sel.tag)) if v)
    return f" (filters: {f})" if f else ""
