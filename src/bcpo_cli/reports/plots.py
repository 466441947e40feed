"""Matplotlib drawings of the figure frames (figures.py), sized for the paper's text width with 8 pt
type; one fixed colour per algorithm in every figure.  Uses ``matplotlib.figure.Figure`` directly (no
pyplot, no GUI backend), so it is safe headless and in threads.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from pathlib import Path
from typing import ParamSpec, TypeVar

import matplotlib as mpl
import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.patches import Ellipse, Patch
from matplotlib.ticker import EngFormatter

from ..ablation import BETA_VARIANTS
from ..envs import STRESS_RANGE, TRAIN_RANGE
from .data import algo_label, env_label, order_algos, order_envs
from .figures import nominal_progress, project_2d, variant_label

TEXT_WIDTH = 6.75
"""Inches: the paper's full text width (Figs. 4, 5, 8 span it); panels are a third of it."""
PANEL_H = 1.85
FIGURES = ("eval-curves", "train-curves", "stress", "beta", "embedding", "sac-baseline")
SUFFIXES = (".png", ".pdf")
ALGO_COLORS: dict[str, str] = {
    "bcpo": "#d62728", "dr": "#1f77b4", "rr": "#ff7f0e", "space": "#2ca02c", "spdrl": "#9467bd",
    "mse": "#8c564b", "obsaug": "#e377c2", "pearl": "#17becf", "sac": "#7f7f7f",
}
P = ParamSpec("P")
R = TypeVar("R")
_SPARE = ("#bcbd22", "#393b79", "#637939", "#8c6d31", "#843c39", "#7b4173")
RC = {"font.size": 8, "axes.titlesize": 8, "axes.labelsize": 8, "xtick.labelsize": 7, "ytick.labelsize": 7,
      "legend.fontsize": 7, "axes.spines.top": False, "axes.spines.right": False}
# Fig. 6(a): static weights red, monotonic schedules green (the paper's caption).
_STATIC = ("#fcae91", "#fb6a4a", "#cb181d")
_LINEAR = ("#a1d99b", "#41ab5d", "#006d2c")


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


def _band(ax, x, g: pd.DataFrame, color: str, label: str) -> None:
    # markers only where a series is too short to read as a line (a run evaluated once or twice)
    ax.plot(x, g["mean"], color=color, linewidth=1.2, label=label, marker="o" if len(g) < 3 else None,
            markersize=3)
    if g.lo.notna().any():
        ax.fill_between(x, g.lo.astype(float), g.hi.astype(float), color=color, alpha=0.2, linewidth=0)


def _legend(fig: Figure, handles: list, labels: list[str], ncol: int | None = None) -> None:
    fig.legend(handles, labels, loc="outside lower center", ncol=ncol or min(len(labels), 5),
               frameon=False, fontsize=7)


def _seeds_note(b: pd.DataFrame) -> str:
    n = sorted({int(x) for x in b.n})
    if n == [1]:
        return "1 seed, so no CI band"
    seeds = f"mean of {'/'.join(map(str, n))} seeds"
    if max(n) <= 2:
        return f"{seeds}, shading: range of the 2 seeds (a 95 % CI needs 3)"
    if min(n) <= 2:
        return f"{seeds}, shading: 95 % CI of the seed mean (range where 2 seeds)"
    return f"{seeds}, shading: 95 % CI of the seed mean"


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
                _band(ax, g.step, g, algo_color(algo), algo_label(algo))
        ax.set_title(env_label(env))
        _style(ax, "Environment steps", ylabel)
    handles, labels = _unique_handles(axes)
    _legend(fig, handles, labels)
    fig.suptitle(f"{title or ylabel + ' vs. training steps'}\n{_seeds_note(bands)}", fontsize=8)
    return fig


@_rc
def plot_stress(bands: pd.DataFrame) -> Figure:
    """Fig. 5: return against κ; training interval shaded blue, the OOD regime orange."""
    envs = order_envs(bands.env)
    fig, axes = _figure(len(envs))
    for ax, env in zip(axes, envs, strict=True):
        lo, hi = STRESS_RANGE
        ax.axvspan(lo, TRAIN_RANGE[0], color="tab:orange", alpha=0.12, linewidth=0)
        ax.axvspan(TRAIN_RANGE[1], hi, color="tab:orange", alpha=0.12, linewidth=0)
        ax.axvspan(*TRAIN_RANGE, color="tab:blue", alpha=0.15, linewidth=0)
        for algo in order_algos(bands.algo):
            g = bands[(bands.algo == algo) & (bands.env == env)]
            if not g.empty:
                _band(ax, g.kappa, g, algo_color(algo), algo_label(algo))
        ax.set_xlim(lo, hi)
        ax.set_title(env_label(env))
        _style(ax, "Context scale κ", "Return", steps=False)
    handles, labels = _unique_handles(axes)
    handles += [Patch(color="tab:blue", alpha=0.3), Patch(color="tab:orange", alpha=0.25)]
    labels += [f"training interval [{TRAIN_RANGE[0]:.2f}, {TRAIN_RANGE[1]:.1f}]",
               f"OOD regime [{STRESS_RANGE[0]:.1f}, {STRESS_RANGE[1]:.1f}]"]
    _legend(fig, handles, labels, ncol=min(len(labels), 6))
    fig.suptitle(f"Stress test (Fig. 5): return vs. κ of the final policy\n{_seeds_note(bands)}", fontsize=8)
    return fig


@_rc
def plot_beta(schedules: pd.DataFrame, returns: pd.DataFrame) -> Figure:
    """Fig. 6: (a) the β schedules, (b) test return per schedule (one panel per task) with 95 % CIs."""
    envs = order_envs(returns.env) if not returns.empty else []
    fig, axes = _figure(1 + len(envs))
    order = [v.name for v in BETA_VARIANTS]
    names = sorted(schedules.variant.unique(), key=lambda n: order.index(n) if n in order else 99)
    ax = axes[0]
    for name in names:
        s = schedules[schedules.variant == name]
        ax.plot(s.step, s.beta, color=variant_color(name), linewidth=1.2, label=variant_label(name),
                linestyle="-" if s.source.iloc[0] == "stored ib/beta" else "--")
    ax.set_title("(a) β schedules")
    _style(ax, "Environment steps", "IB weight β")
    for ax, env in zip(axes[1:], envs, strict=True):
        for name in names:
            g = returns[(returns.variant == name) & (returns.env == env)]
            if not g.empty:
                _band(ax, g.step, g, variant_color(name), variant_label(name))
        ax.set_title(f"(b) test return, {env_label(env)}")
        _style(ax, "Environment steps", "Test return")
    handles, labels = _unique_handles(axes)
    _legend(fig, handles, labels, ncol=3)
    src = set(schedules.source)
    note = "solid: stored ib/beta" if src == {"stored ib/beta"} else (
        "dashed: schedule definition (no stored ib/beta)" if src == {"definition"} else
        "solid: stored ib/beta, dashed: definition")
    seeds = f"; (b) {_seeds_note(returns)}" if not returns.empty else ""
    fig.suptitle(f"Ablation on the IB weight β (Fig. 6)\n(a) {note}{seeds}", fontsize=8)
    return fig


@_rc
def plot_embedding(frame: pd.DataFrame, info: dict) -> tuple[Figure, str]:
    """Fig. 7: per-context latent means and 95 % covariance ellipses at each stored progress point.
    Returns the figure and its caption (which says when z was projected)."""
    steps = sorted(frame.step.unique())
    # the paper's five progress points side by side; fewer stored snapshots keep the panel size
    fig, axes = _figure(max(len(steps), 3), ncols=min(max(len(steps), 3), 5), height=1.55)
    for ax in axes[len(steps):]:
        ax.set_visible(False)
    axes = axes[:len(steps)]
    kappas = sorted(frame.kappa.unique())
    cmap = mpl.colormaps["viridis"]
    colors = {k: cmap(i / max(1, len(kappas) - 1)) for i, k in enumerate(kappas)}
    chi = math.sqrt(5.991)  # 95 % of a 2-D Gaussian: chi2(2).ppf(0.95)
    for ax, step in zip(axes, steps, strict=True):
        g = frame[frame.step == step]
        mu, cov, _ = project_2d(np.stack(g["mean"]), np.stack(g["cov"]))
        for (m, c), k in zip(zip(mu, cov, strict=True), g.kappa, strict=True):
            w, v = np.linalg.eigh(c)
            w = np.clip(w, 0, None)
            angle = math.degrees(math.atan2(v[1, -1], v[0, -1]))
            ax.add_patch(Ellipse(m, 2 * chi * math.sqrt(w[-1]), 2 * chi * math.sqrt(w[0]), angle=angle,
                                 facecolor=(*colors[k][:3], 0.25), edgecolor=colors[k], linewidth=0.8))
            ax.plot(*m, "o", color=colors[k], markersize=2.5, label=f"κ = {k:.2f}")
        ax.set_aspect("equal", adjustable="datalim")
        ax.autoscale_view()
        pct = 100 * nominal_progress(int(step), info["steps"], info.get("snapshots", ()))
        ax.set_title(f"progress {pct:.0f} %\n(step {step:,})")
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
    proj = ("" if info["dim"] <= 2 else
            f" z has {info['dim']} dimensions: each panel shows its projection onto the top two principal "
            "axes of that snapshot's context mixture (means Pμ, covariances PΣPᵀ).")
    caption = (f"Latent context distribution during BCPO training on {env_label(info['env'])} "
               f"(run {info['run_id']}, seed {info['seed']}): per training context, the mean and 95 % "
               "ellipse of the encoder's posterior means (latent/ snapshots)." + proj)
    fig.suptitle(f"Embedding (Fig. 7): latent context distribution, BCPO on {env_label(info['env'])} "
                 f"(run {info['run_id']}, seed {info['seed']}): mean and 95 % ellipse per training context"
                 + ("" if info["dim"] <= 2 else f"\nz is {info['dim']}-D: projected on each snapshot's "
                    "top two principal axes (Pμ, PΣPᵀ)"), fontsize=7)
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
    meta = {"CreationDate": None} if out.suffix == ".pdf" else None
    fig.savefig(out, dpi=200 if out.suffix == ".png" else None, metadata=meta)
    return out
