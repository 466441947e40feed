"""Matplotlib drawings of the figure frames (figures.py), sized for the paper's text width with 8 pt
type; one fixed colour per algorithm in every figure.  Uses ``matplotlib.figure.Figure`` directly (no
pyplot, no GUI backend), so it is safe headless and in threads.
"""

from __future__ import annotations

import functools
import math
import textwrap
from collections.abc import Callable
from pathlib import Path
from typing import ParamSpec, TypeVar

import matplotlib as mpl
import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.patches import Ellipse, Patch
from matplotlib.ticker import EngFormatter

from .. import outputs
from ..ablation import BETA_VARIANTS, DEFAULT_BETA_VARIANT
from ..envs import STRESS_RANGE, TRAIN_RANGE
from .data import algo_label, env_label, order_algos, order_envs
from .figures import BANDS, bounds, nominal_progress, project_2d, variant_label

TEXT_WIDTH = 6.75
"""Inches: the paper's full text width (Figs. 4, 5, 8 span it); panels are a third of it."""
PANEL_H = 1.85
FIGURES = ("eval-curves", "train-curves", "stress", "beta", "embedding", "sac-baseline")
SUFFIXES = (".png", ".pdf")
ALGO_COLORS: dict[str, str] = {
    "bcpo": "#d62728", "dr": "#1f77b4", "rr": "#ff7f0e", "space": "#2ca02c", "spdrl": "#9467bd",
    "mse": "#8c564b", "obsaug": "#e377c2", "pearl": "#17becf", "sac": "#7f7f7f",
}
ALGO_DASHES: dict[str, object] = {
    "bcpo": "-", "dr": (0, (5, 1.5)), "rr": (0, (3, 1, 1, 1)), "space": (0, (1, 1)),
    "spdrl": (0, (5, 1, 1, 1, 1, 1)), "mse": (0, (2, 1)), "obsaug": (0, (6, 2, 2, 2)), "pearl": (0, (1, 2)),
    "sac": (0, (8, 2)),
}
"""Line style per algorithm, so the curves part in greyscale print too: BCPO the only solid line (and
drawn thicker, on top), each baseline its own dash pattern."""
EMPHASIS = {"linewidth": 2.0, "zorder": 5}
"""The emphasised line (BCPO; Fig. 6's default schedule): thicker and drawn over the others."""
P = ParamSpec("P")
R = TypeVar("R")
_SPARE = ("#bcbd22", "#393b79", "#637939", "#8c6d31", "#843c39", "#7b4173")
RC = {"font.size": 8, "axes.titlesize": 8, "axes.labelsize": 8, "xtick.labelsize": 7, "ytick.labelsize": 7,
      "legend.fontsize": 7, "axes.spines.top": False, "axes.spines.right": False}
# Fig. 6(a): static weights red, monotonic schedules green (the paper's caption).
_STATIC = ("#fcae91", "#fb6a4a", "#cb181d")
_LINEAR = ("#00441b", "#41ab5d", "#a1d99b")  # the default (first: Table 5's 1e-4 -> 0.1) darkest


def algo_color(algo: str) -> str:
    """The colour of ``algo`` in every figure (unknown algorithms get a stable spare colour)."""
    if algo in ALGO_COLORS:
        return ALGO_COLORS[algo]
    return _SPARE[sum(map(ord, algo)) % len(_SPARE)]


def variant_color(name: str) -> str:
    static = [v.name for v in BETA_VARIANTS if v.static]
    linear = [v.name for v in BETA_VARIANTS if not v.static]
    if name in static:
        return _STATIC[static.index(name) % 3]
    if name in linear:
        return _LINEAR[linear.index(name) % 3]
    return algo_color(name)


def _rc(fn: Callable[P, R]) -> Callable[P, R]:
    """Draw under the paper's type sizes (rc settings are read when artists are created)."""

    @functools.wraps(fn)
    def wrapped(*a: P.args, **k: P.kwargs) -> R:
        with mpl.rc_context(RC):
            return fn(*a, **k)

    return wrapped


def _figure(n_panels: int, ncols: int = 3, height: float = PANEL_H) -> tuple[Figure, list]:
    ncols = max(1, min(ncols, n_panels))
    nrows = math.ceil(n_panels / ncols)
    fig = Figure(figsize=(TEXT_WIDTH, height * nrows + 0.6), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel().tolist()
    for ax in axes[n_panels:]:
        ax.set_visible(False)
    return fig, axes[:n_panels]


def _style(ax, xlabel: str, ylabel: str, steps: bool = True) -> None:
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if steps:
        ax.xaxis.set_major_formatter(EngFormatter(sep=""))
    ax.grid(alpha=0.25, linewidth=0.5)


def algo_dashes(algo: str) -> object:
    return ALGO_DASHES.get(algo, (0, (4, 1, 1, 1, 1, 1, 1, 1)))


def _band(ax, x, g: pd.DataFrame, color: str, label: str, linestyle: object = "-",
          emphasis: bool = False) -> None:
    """The seed mean of one series with its band (figures.BANDS): shading between ``lo`` and ``hi``, or,
    for ``seeds``, each seed's own curve thin beside the mean."""
    style = EMPHASIS if emphasis else {"linewidth": 1.0, "zorder": 3}
    # markers only where a series is too short to read as a line (a run evaluated once or twice)
    ax.plot(x, g["mean"], color=color, label=label, marker="o" if len(g) < 3 else None, markersize=3,
            linestyle=linestyle, **style)
    if "band" in g and (g.band == "seeds").all() and (g.n > 1).all():
        for k in range(int(g.n.iloc[0])):
            ax.plot(x, [v[k] for v in g.seeds], color=color, linewidth=0.4, alpha=0.6,
                    zorder=style["zorder"] - 1)
    elif g.lo.notna().any():
        ax.fill_between(x, g.lo.astype(float), g.hi.astype(float), color=color, linewidth=0,
                        alpha=0.25 if emphasis else 0.12, zorder=style["zorder"] - 1)


def _legend(fig: Figure, handles: list, labels: list[str], ncol: int | None = None) -> None:
    fig.legend(handles, labels, loc="outside lower center", ncol=ncol or min(len(labels), 5),
               frameon=False, fontsize=7)


def seeds_label(b: pd.DataFrame) -> str:
    """A panel's seed count: "5 seeds", or "3-5 seeds" where its methods differ ("1 seed": no band)."""
    n = sorted({int(x) for x in b.n})
    if not n:
        return ""
    count = str(n[0]) if len(n) == 1 else f"{n[0]}–{n[-1]}"
    return f"{count} seed{'s' if n[-1] > 1 else ''}" + (" per method" if len(n) > 1 else " each")


def band_note(b: pd.DataFrame) -> str:
    """The title's line on the shading: the band (figures.BANDS) and where it is clipped."""
    kind = str(b.band.iloc[0]) if "band" in b and len(b) else "ci"
    if (b.n <= 1).all():
        return "line: the one seed (no band)"
    note = f"line: seed mean; {'' if kind == 'seeds' else 'shading: '}{BANDS[kind]}"
    if kind == "seeds":
        return note
    lim = bounds(b)
    clips = [f"[{lim[e].lo:g}, {lim[e].hi:g}] on {env_label(e)}" for e in order_envs(lim)
             if lim[e].source == "task"]
    observed = [env_label(e) for e in order_envs(lim) if lim[e].source == "observed"]
    parts = clips + ([f"the seeds' extremes on {', '.join(observed)}"] if observed else [])
    return note + (f", clipped to {'; '.join(parts)}" if parts else "")


def _suptitle(fig: Figure, text: str, fontsize: float = 8) -> None:
    """The figure's title, each line wrapped to the text width (about 110 characters at 8 pt)."""
    width = int(110 * 8 / fontsize)
    fig.suptitle("\n".join(textwrap.fill(line, width) for line in text.split("\n")), fontsize=fontsize)


def _panel_title(ax, text: str, b: pd.DataFrame) -> None:
    seeds = seeds_label(b)
    ax.set_title(f"{text} ({seeds})" if seeds else text)


@_rc
def plot_curves(bands: pd.DataFrame, split: str, title: str | None = None,
                ylabel: str | None = None) -> Figure:
    """Figs. 4 / 8 / 3: return against env steps, seed mean with 95 % CI band, one panel per task."""
    envs = order_envs(bands.env)
    fig, axes = _figure(len(envs))
    ylabel = ylabel or {"test": "Test return", "train": "Training-context return"}[split]
    for ax, env in zip(axes, envs, strict=True):
        for algo in order_algos(bands.algo):
            g = bands[(bands.algo == algo) & (bands.env == env)]
            if not g.empty:
                _band(ax, g.step, g, algo_color(algo), algo_label(algo), algo_dashes(algo), algo == "bcpo")
        _panel_title(ax, env_label(env), bands[bands.env == env])
        _style(ax, "Environment steps", ylabel)
    handles, labels = _unique_handles(axes)
    _legend(fig, handles, labels)
    _suptitle(fig, f"{title or ylabel + ' vs. training steps'}\n{band_note(bands)}")
    return fig


def _ranges(g: pd.DataFrame) -> tuple[tuple[float, float], tuple[float, float]]:
    """A stress panel's (training, stress) range: the task's own (``figures.task_ranges``) or the
    paper's (Sec. 7.1)."""
    if "train_low" in g and not g.empty and pd.notna(g.train_low.iloc[0]):
        r = g.iloc[0]
        return (float(r.train_low), float(r.train_high)), (float(r.stress_low), float(r.stress_high))
    return TRAIN_RANGE, STRESS_RANGE


@_rc
def plot_stress(bands: pd.DataFrame) -> Figure:
    """Fig. 5: return against κ; training interval shaded blue, the OOD regime orange."""
    envs = order_envs(bands.env)
    fig, axes = _figure(len(envs))
    ranges = {env: _ranges(bands[bands.env == env]) for env in envs}
    for ax, env in zip(axes, envs, strict=True):
        (t_lo, t_hi), (lo, hi) = ranges[env]
        ax.axvspan(lo, t_lo, color="tab:orange", alpha=0.12, linewidth=0)
        ax.axvspan(t_hi, hi, color="tab:orange", alpha=0.12, linewidth=0)
        ax.axvspan(t_lo, t_hi, color="tab:blue", alpha=0.15, linewidth=0)
        for algo in order_algos(bands.algo):
            g = bands[(bands.algo == algo) & (bands.env == env)]
            if not g.empty:
                _band(ax, g.kappa, g, algo_color(algo), algo_label(algo), algo_dashes(algo), algo == "bcpo")
        ax.set_xlim(lo, hi)
        _panel_title(ax, env_label(env), bands[bands.env == env])
        _style(ax, "Context scale κ", "Return", steps=False)
    handles, labels = _unique_handles(axes)
    handles += [Patch(color="tab:blue", alpha=0.3), Patch(color="tab:orange", alpha=0.25)]
    if len(set(ranges.values())) == 1:
        (t_lo, t_hi), (lo, hi) = next(iter(ranges.values()))
        labels += [f"training interval [{t_lo:.2f}, {t_hi:.1f}]", f"OOD regime [{lo:.1f}, {hi:.1f}]"]
    else:  # tasks with ranges of their own (task files): each panel shades its task's
        labels += ["training interval (each task's)", "OOD regime (each task's)"]
    _legend(fig, handles, labels, ncol=min(len(labels), 6))
    _suptitle(fig, f"Stress test (Fig. 5): return vs. κ of the final policy\n{band_note(bands)}")
    return fig


@_rc
def plot_beta(schedules: pd.DataFrame, returns: pd.DataFrame) -> Figure:
    """Fig. 6: (a) the β schedules from step 0, (b) test return per schedule (one panel per task); the
    default schedule (Table 5's) drawn thick, solid and on top, the others thinner and dashed."""
    envs = order_envs(returns.env) if not returns.empty else []
    fig, axes = _figure(1 + len(envs))
    order = [v.name for v in BETA_VARIANTS]
    names = sorted(schedules.variant.unique(), key=lambda n: order.index(n) if n in order else 99)
    ax = axes[0]
    for name in names:
        default = name == DEFAULT_BETA_VARIANT
        mine = schedules[schedules.variant == name]
        for source in [x for x in ("stored ib/beta", "definition") if x in set(mine.source)]:
            seg = mine[mine.source == source]  # the stored line first: it is the legend's handle
            ax.plot(seg.step, seg.beta, color=variant_color(name), label=variant_label(name),
                    linestyle="-" if source == "stored ib/beta" else (0, (2, 1.5)),
                    **(EMPHASIS if default else {"linewidth": 1.0, "zorder": 3}))
    ax.set_xlim(left=0)
    ax.set_title("(a) β schedules")
    _style(ax, "Environment steps", "IB weight β")
    for ax, env in zip(axes[1:], envs, strict=True):
        for name in names:
            g = returns[(returns.variant == name) & (returns.env == env)]
            if not g.empty:
                default = name == DEFAULT_BETA_VARIANT
                _band(ax, g.step, g, variant_color(name), variant_label(name),
                      "-" if default else (0, (4, 1.5)), default)
        _panel_title(ax, f"(b) test return, {env_label(env)}", returns[returns.env == env])
        _style(ax, "Environment steps", "Test return")
    handles, labels = _unique_handles(axes)
    _legend(fig, handles, labels, ncol=3)
    src = set(schedules.source)
    note = "solid: stored ib/beta" if src == {"stored ib/beta"} else (
        "dotted: schedule definition (no stored ib/beta)" if src == {"definition"} else
        "solid: stored ib/beta, dotted: its definition where none was stored")
    seeds = f"; (b) {band_note(returns)}" if not returns.empty else ""
    _suptitle(fig, f"Ablation on the IB weight β (Fig. 6), the default schedule bold\n(a) {note}{seeds}")
    return fig


def _ellipse(ax, mean, cov, color, filled: bool) -> None:
    """The 95 % ellipse of a 2-D Gaussian: filled for the spread of posterior means, a dashed outline for
    the posterior's own Σ_φ."""
    chi = math.sqrt(5.991)  # 95 % of a 2-D Gaussian: chi2(2).ppf(0.95)
    w, v = np.linalg.eigh(cov)
    w = np.clip(w, 0, None)
    angle = math.degrees(math.atan2(v[1, -1], v[0, -1]))
    face = (*color[:3], 0.25) if filled else "none"
    ax.add_patch(Ellipse(mean, 2 * chi * math.sqrt(w[-1]), 2 * chi * math.sqrt(w[0]), angle=angle,
                         facecolor=face, edgecolor=color, linewidth=0.8 if filled else 0.6,
                         linestyle="-" if filled else (0, (2, 1.5))))


@_rc
def plot_embedding(frame: pd.DataFrame, info: dict) -> tuple[Figure, str]:
    """Fig. 7: per context, the embedding's mean and covariance at each stored progress point: the mean
    and 95 % ellipse of the posterior means μ_φ(o) over the context's windows (filled) and, where the run
    logged it, the 95 % ellipse of the posterior's own covariance Σ_φ = diag(σ̄²), σ̄ its mean standard
    deviation over those windows (dashed).  Each panel after the first keeps the previous panel's axis
    signs (figures.project_2d).  Returns the figure and its caption."""
    steps = sorted(frame.step.unique())
    # the paper's five progress points side by side; fewer stored snapshots keep the panel size
    fig, axes = _figure(max(len(steps), 3), ncols=min(max(len(steps), 3), 5), height=1.55)
    for ax in axes[len(steps):]:
        ax.set_visible(False)
    axes = axes[:len(steps)]
    kappas = sorted(frame.kappa.unique())
    cmap = mpl.colormaps["viridis"]
    colors = {k: cmap(i / max(1, len(kappas) - 1)) for i, k in enumerate(kappas)}
    has_sigma = bool(frame["sigma"].map(lambda v: np.isfinite(v).all()).any())
    prev = None
    for ax, step in zip(axes, steps, strict=True):
        g = frame[frame.step == step]
        sig = np.stack([np.diag(np.nan_to_num(v) ** 2) for v in g["sigma"]])
        covs = np.stack(g["cov"])
        mu, cov, prev = project_2d(np.stack(g["mean"]), covs, prev)
        psig = np.einsum("ij,njk,lk->nil", prev, sig, prev) if info["dim"] > 2 else sig
        for m, c, cs, k, ok in zip(mu, cov, psig, g.kappa, g["sigma"].map(lambda v: np.isfinite(v).all()),
                                   strict=True):
            _ellipse(ax, m, c, colors[k], filled=True)
            if ok:
                _ellipse(ax, m, cs, colors[k], filled=False)
            ax.plot(*m, "o", color=colors[k], markersize=2.5, label=f"κ = {k:.2f}")
        ax.set_aspect("equal", adjustable="datalim")
        ax.autoscale_view()
        pct = 100 * nominal_progress(int(step), info["steps"], info.get("snapshots", ()))
        before = "\nbefore training" if bool(g.before_training.iloc[0]) else ""
        ax.set_title(f"progress {pct:.0f} %\n(step {step:,}){before}")
        ax.tick_params(labelsize=6)
        ax.grid(alpha=0.25, linewidth=0.5)
    axes[0].set_ylabel("z₂" if info["dim"] <= 2 else "PC 2")
    for ax in axes:
        ax.set_xlabel("z₁" if info["dim"] <= 2 else "PC 1")
    handles, labels = _unique_handles(axes)
    # contexts appear panel by panel (cells are made as contexts are observed): list them in κ order
    pairs = sorted(zip(labels, handles, strict=True), key=lambda p: float(p[0].split("=")[1]))
    labels, handles = [p[0] for p in pairs], [p[1] for p in pairs]
    _legend(fig, handles, labels, ncol=len(labels) if len(labels) <= 6 else math.ceil(len(labels) / 2))
    what = ("filled: 95 % ellipse of the posterior means μ_φ(o) over the context's windows; dashed: 95 % "
            "ellipse of the posterior's own Σ_φ (mean σ_φ per dimension)" if has_sigma else
            "95 % ellipse of the posterior means μ_φ(o) over the context's windows (this run predates "
            "the logging of Σ_φ)")
    proj = ("" if info["dim"] <= 2 else
            f" z has {info['dim']} dimensions: each panel projects onto the top two principal axes of that "
            "snapshot's context mixture (means Pμ, covariances PΣPᵀ), each axis signed to agree with the "
            "previous panel's.")
    warm = (f" Snapshots within the {info['warmup_steps']:,}-step warm-up (an untrained encoder) are "
            "left out." if not frame.before_training.any() else
            f" Panels marked 'before training' lie within the {info['warmup_steps']:,}-step warm-up, "
            "before the encoder's first update.")
    caption = (f"Latent context distribution during BCPO training on {env_label(info['env'])} "
               f"(run {info['run_id']}, seed {info['seed']}), per training context: its mean; {what}."
               + proj + warm)
    _suptitle(fig, f"Embedding (Fig. 7): latent context distribution, BCPO on {env_label(info['env'])} "
              f"(run {info['run_id']}, seed {info['seed']}), per training context\n{what}"
              + ("" if info["dim"] <= 2 else f"; z is {info['dim']}-D: projected on each snapshot's "
                 "top two principal axes, signs kept from panel to panel"), fontsize=6.5)
    return fig, caption


def _unique_handles(axes: list) -> tuple[list, list[str]]:
    seen: dict[str, object] = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            seen.setdefault(lab, h)
    return list(seen.values()), list(seen)


def save(fig: Figure, out: Path) -> Path:
    out = Path(out)
    # No creation date in a PDF: the same store renders the same bytes (committed figures do not churn).
    # Our mark (outputs.MARK) lets a later run replace this file and refuse any other of the same name.
    meta = ({"CreationDate": None, "Creator": outputs.MARK} if out.suffix == ".pdf"
            else {"Software": outputs.MARK})
    fig.savefig(out, dpi=200 if out.suffix == ".png" else None, metadata=meta)
    return out
