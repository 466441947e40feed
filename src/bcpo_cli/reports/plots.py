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
from matplotlib.lines import Line2D
from matplotlib.patches import Ellipse, Patch
from matplotlib.ticker import EngFormatter, MaxNLocator

from .. import outputs
from ..ablation import BETA_VARIANTS, DEFAULT_BETA_VARIANT
from ..envs import STRESS_RANGE, TRAIN_RANGE
from .data import algo_label, env_label, order_algos, order_envs
from .figures import BANDS, bounds, nominal_progress, project_2d, se_coverage, variant_label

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
NORMAL = {"linewidth": 1.0, "zorder": 3}
"""Every other line."""
FAINT = {"linewidth": 0.6, "alpha": 0.45, "zorder": 2}
"""A method drawn for context only, in a panel of more than BOLD_ABOVE methods."""
BOLD_ABOVE = 5
"""A panel drawing more methods than this draws BCPO, DR and the best rival bold, the rest faint."""
P = ParamSpec("P")
R = TypeVar("R")
_SPARE = ("#bcbd22", "#393b79", "#637939", "#8c6d31", "#843c39", "#7b4173")
RC = {"font.size": 8, "axes.titlesize": 8, "axes.labelsize": 8, "xtick.labelsize": 7, "ytick.labelsize": 7,
      "legend.fontsize": 7, "axes.spines.top": False, "axes.spines.right": False}
# Fig. 6(a): static weights red, monotonic schedules green (the paper's caption).
# No pale tint: every schedule is a line a reader must find (β = 0.1 was the faintest and second best).
_STATIC = ("#ef3b2c", "#a50f15", "#fc8d59")
_LINEAR = ("#00441b", "#41ab5d", "#78c679")  # the default (first: Table 5's 1e-4 -> 0.1) darkest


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
          emphasis: bool = False, faint: bool = False) -> None:
    """The seed mean of one series with its band (figures.BANDS): shading between ``lo`` and ``hi``, or,
    for ``seeds``, each seed's own curve thin beside the mean.  ``emphasis``: thick and on top (BCPO);
    ``faint``: thin and pale, without its band (the methods besides BCPO, DR and the best rival in a
    crowded panel, ``BOLD_ABOVE``)."""
    style = EMPHASIS if emphasis else FAINT if faint else NORMAL
    # markers only where a series is too short to read as a line (a run evaluated once or twice)
    ax.plot(x, g["mean"], color=color, label=label, marker="o" if len(g) < 3 else None, markersize=3,
            linestyle=linestyle, **style)
    if faint:
        return
    if "band" in g and (g.band == "seeds").all() and (g.n > 1).all():
        for k in range(int(g.n.iloc[0])):
            ax.plot(x, [v[k] for v in g.seeds], color=color, linewidth=0.4, alpha=0.6,
                    zorder=style["zorder"] - 1)
    elif g.lo.notna().any():
        ax.fill_between(x, g.lo.astype(float), g.hi.astype(float), color=color, linewidth=0,
                        alpha=0.25 if emphasis else 0.12, zorder=style["zorder"] - 1)


def bold_methods(algos: list[str], rival: str | None) -> set[str] | None:
    """The methods a panel draws at full weight: all of them up to BOLD_ABOVE, else BCPO, DR and the
    best rival (``None``: all)."""
    if len(algos) <= BOLD_ABOVE:
        return None
    return {"bcpo", "dr"} | ({rival} if rival else set())


OWN_METHODS = 3
"""A panel drawing only some of the legend's methods names them in its title, up to this many (more
get a legend of their own in the panel)."""


def _panel_notes(axes: list, envs: list[str], notes: dict[str, str], labels: list[str]) -> None:
    """Each panel's significance note (claims.panel_notes) as its title's second line, where it hides no
    data; a panel drawing only some of the figure legend's ``labels`` names its own methods (a legend
    lists only what its panel draws): in its title, or in a legend of its own."""
    for ax, env in zip(axes, envs, strict=True):
        h, lab = ax.get_legend_handles_labels()
        title = ax.get_title()
        if set(lab) != set(labels):
            if len(lab) <= OWN_METHODS:
                title += "\n" + ", ".join(x.removesuffix(" (ours)") for x in lab) + " only"
            else:
                ax.legend(h, lab, loc="best", fontsize=5.5, framealpha=0.6, edgecolor="none")
        note = notes.get(env, "")
        ax.set_title(f"{title}\n{note}" if note else title, fontsize=7 if note else None)


def _note_key(notes: dict[str, str]) -> str:
    """The title's line that reads the panels' notes."""
    if not any(notes.values()):
        return ""
    return ("; under each panel's title: the claims table's verdict (✓ holds, ✗ does not, ? not resolved: "
            "the 95 % CI straddles its threshold or a side has fewer than 3 runs)")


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
    if kind == "se":  # what ± 1 SE means at the seed counts drawn
        ns = sorted({int(x) for x in b.n if x > 1})
        note += (f" (≈ {'/'.join(f'{100 * se_coverage(n):.0f}' for n in ns)} % intervals at "
                 f"{'/'.join(map(str, ns))} seeds)")
    if kind == "seeds":
        return note
    lim = bounds(b)
    clips = [f"[{lim[e].lo:g}, {lim[e].hi:g}] on {env_label(e)}" for e in order_envs(lim)
             if lim[e].source == "task"]
    observed = [env_label(e) for e in order_envs(lim) if lim[e].source == "observed"]
    rest = "elsewhere" if clips else "on every panel"
    parts = clips + ([f"the seeds' extremes {rest}"] if observed else [])
    return note + (f", clipped to {', '.join(parts)}" if parts else "")


def _suptitle(fig: Figure, text: str, fontsize: float = 8) -> None:
    """The figure's title, each line wrapped to the text width (about 110 characters at 8 pt)."""
    width = int(110 * 8 / fontsize)
    fig.suptitle("\n".join(textwrap.fill(line, width) for line in text.split("\n")), fontsize=fontsize)


def _panel_title(ax, text: str, b: pd.DataFrame) -> None:
    seeds = seeds_label(b)
    ax.set_title(f"{text} ({seeds})" if seeds else text)


def _notes(notes: pd.DataFrame | None) -> tuple[dict[str, str], dict[str, str | None]]:
    """(text per task, best rival per task) of claims.panel_notes (empty without notes)."""
    if notes is None or notes.empty:
        return {}, {}
    return dict(zip(notes.env, notes.text, strict=True)), dict(zip(notes.env, notes.rival, strict=True))


def _methods(ax, bands: pd.DataFrame, env: str, x: str, rival: str | None) -> None:
    """Every method's band on one panel: BCPO emphasised; in a crowded panel only BCPO, DR and the best
    rival at full weight (bold_methods)."""
    algos = [a for a in order_algos(bands.algo) if not bands[(bands.algo == a) & (bands.env == env)].empty]
    bold = bold_methods(algos, rival)
    for algo in algos:
        g = bands[(bands.algo == algo) & (bands.env == env)]
        _band(ax, g[x], g, algo_color(algo), algo_label(algo), algo_dashes(algo), algo == "bcpo",
              faint=bold is not None and algo not in bold)


def _crowd_note(bands: pd.DataFrame) -> str:
    crowded = any(bands[bands.env == e].algo.nunique() > BOLD_ABOVE for e in bands.env.unique())
    return (f"; over {BOLD_ABOVE} methods: BCPO, DR and the best rival bold" if crowded else "")


@_rc
def plot_curves(bands: pd.DataFrame, split: str, title: str | None = None,
                ylabel: str | None = None, notes: pd.DataFrame | None = None) -> Figure:
    """Figs. 4 / 8 / 3: return against env steps, seed mean with its band, one panel per task; each
    panel's corner gives what ``notes`` (claims.panel_notes) says is significant there."""
    envs = order_envs(bands.env)
    fig, axes = _figure(len(envs))
    ylabel = ylabel or {"test": "Test return", "train": "Training-context return"}[split]
    text, rival = _notes(notes)
    for ax, env in zip(axes, envs, strict=True):
        _methods(ax, bands, env, "step", rival.get(env))
        _panel_title(ax, env_label(env), bands[bands.env == env])
        _style(ax, "Environment steps", ylabel)
    handles, labels = _unique_handles(axes)
    _legend(fig, handles, labels)
    _panel_notes(axes, envs, text, labels)
    _suptitle(fig, f"{title or ylabel + ' vs. training steps'}\n{band_note(bands)}{_crowd_note(bands)}"
              f"{_note_key(text)}")
    return fig


def _ranges(g: pd.DataFrame) -> tuple[tuple[float, float], tuple[float, float]]:
    """A stress panel's (training, stress) range: the task's own (``figures.task_ranges``) or the
    paper's (Sec. 7.1)."""
    if "train_low" in g and not g.empty and pd.notna(g.train_low.iloc[0]):
        r = g.iloc[0]
        return (float(r.train_low), float(r.train_high)), (float(r.stress_low), float(r.stress_high))
    return TRAIN_RANGE, STRESS_RANGE


TRAIN_SHADE = {"color": "0.88", "linewidth": 0}
"""Fig. 5's training interval: neutral grey, so no method's colour is lost on it."""
OOD_SHADE = {"facecolor": "none", "edgecolor": "0.85", "hatch": "//", "linewidth": 0}
"""Fig. 5's OOD regime: hatched, no colour of its own."""


def stress_ticks(train: tuple[float, float], stress: tuple[float, float]) -> list[float]:
    """Fig. 5's x ticks: the ends of the training interval and of the stress range, and κ = 1 (nominal)
    where it stands clear of them (at least a tenth of the range away)."""
    ticks = sorted({stress[0], train[0], train[1], stress[1]})
    gap = 0.1 * (stress[1] - stress[0])
    if stress[0] < 1 < stress[1] and all(abs(1 - t) >= gap for t in ticks):
        ticks = sorted([*ticks, 1.0])
    return ticks


def _stress_panels(bands: pd.DataFrame) -> list[tuple[str, str, str]]:
    """Fig. 5's panels: (key, task, dim): one per task with one κ, one per dim of a task with dims (in
    the task file's order); ``key`` names the panel in ``bands.panel``."""
    out = []
    for env in order_envs(bands.env):
        g = bands[bands.env == env]
        dims = g.sort_values("dim_index").dim.unique() if "dim_index" in g else g.dim.unique()
        out += [(env if not d else f"{env} · {d}", env, str(d)) for d in dims]
    return out


HEAT_CMAP = "viridis"
"""The 2-D stress grid's colour map (perceptually uniform, readable in grey)."""
BOX_EDGE = {"fill": False, "edgecolor": "white", "linestyle": "--", "linewidth": 1.2}
"""The training box drawn on a heat map."""


@_rc
def plot_stress(bands: pd.DataFrame, notes: pd.DataFrame | None = None,
                grid: pd.DataFrame | None = None) -> Figure:
    """Fig. 5: return against κ; training interval shaded grey, the OOD regime hatched; each panel's
    corner gives the boundary-retention claim (``notes``, claims.panel_notes).  A task with dims has a
    panel per dim (that dim's scale, the others nominal) and, with ``grid`` (``figures.stress_grid``), a
    heat map per method of the seed mean return over its 2-D stress grid, the training box dashed."""
    bands = bands.assign(dim=bands.dim.fillna("")) if "dim" in bands else bands.assign(dim="")
    bands = bands.assign(panel=np.where(bands.dim == "", bands.env, bands.env + " · " + bands.dim))
    panels = _stress_panels(bands)
    heat = ([] if grid is None or grid.empty else
            [(env, algo) for env in order_envs(grid.env) for algo in order_algos(grid[grid.env == env].algo)])
    fig, axes = _figure(len(panels) + len(heat))
    by_panel = bands.assign(env=bands.panel)
    ranges = {key: _ranges(by_panel[by_panel.env == key]) for key, _, _ in panels}
    text, rival = _notes(notes)
    for ax, (key, env, dim) in zip(axes, panels, strict=False):
        (t_lo, t_hi), (lo, hi) = ranges[key]
        ax.axvspan(lo, t_lo, **OOD_SHADE)
        ax.axvspan(t_hi, hi, **OOD_SHADE)
        ax.axvspan(t_lo, t_hi, **TRAIN_SHADE)
        _methods(ax, by_panel, key, "kappa", rival.get(env))
        ax.set_xlim(lo, hi)
        ax.set_xticks(stress_ticks((t_lo, t_hi), (lo, hi)))
        ax.xaxis.set_major_formatter(lambda v, _: f"{v:g}")
        _panel_title(ax, env_label(env) + (f"\n{dim}" if dim else ""), by_panel[by_panel.env == key])
        _style(ax, f"Scale of {dim} (others nominal)" if dim else "Context scale κ", "Return", steps=False)
    line_axes = axes[:len(panels)]
    handles, labels = _unique_handles(line_axes)
    _panel_notes(line_axes, [k for k, _, _ in panels], text, labels)
    handles += [Patch(**TRAIN_SHADE), Patch(**OOD_SHADE)]
    if len(set(ranges.values())) == 1:
        (t_lo, t_hi), (lo, hi) = next(iter(ranges.values()))
        labels += [f"training interval [{t_lo:g}, {t_hi:g}]", f"OOD regime [{lo:g}, {hi:g}]"]
    else:  # tasks with ranges of their own (task files): each panel shades its task's
        labels += ["training interval (each task's)", "OOD regime (each task's)"]
    for ax, (env, algo) in zip(axes[len(panels):], heat, strict=True):
        _heat_map(fig, ax, grid, env, algo)  # type: ignore[arg-type]
    if heat:
        handles.append(Patch(**{**BOX_EDGE, "edgecolor": "0.3"}))
        labels.append("training box (heat maps)")
    _legend(fig, handles, labels, ncol=min(len(labels), 6))
    heat_note = "; heat maps: seed mean return over the 2-D stress grid" if heat else ""
    _suptitle(fig, f"Stress test (Fig. 5): return vs. κ of the final policy\n{band_note(bands)}"
              f"{_crowd_note(bands)}{heat_note}{_note_key(text)}")
    return fig


def _heat_map(fig: Figure, ax, grid: pd.DataFrame, env: str, algo: str) -> None:
    """One method's seed mean return over a task's 2-D stress grid; one colour scale per task, so its
    methods' maps compare by colour."""
    from matplotlib.patches import Rectangle

    task = grid[grid.env == env]
    g = task[task.algo == algo]
    piv = g.pivot(index="y", columns="x", values="mean")
    mesh = ax.pcolormesh(piv.columns.to_numpy(), piv.index.to_numpy(), piv.to_numpy(), shading="nearest",
                         cmap=HEAT_CMAP, vmin=float(task["mean"].min()), vmax=float(task["mean"].max()))
    fig.colorbar(mesh, ax=ax, label="Return")
    r = g.iloc[0]
    ax.add_patch(Rectangle((r.x_train_low, r.y_train_low), r.x_train_high - r.x_train_low,
                           r.y_train_high - r.y_train_low, **BOX_EDGE))
    ax.plot([1.0], [1.0], marker="+", color="white", markersize=8)  # the nominal context
    n = int(g.n.min())
    ax.set_title(f"{env_label(env)}\n{algo_label(algo)} ({n} seed{'s' if n != 1 else ''})")
    ax.set_xlabel(f"Scale of {r.x_dim}")
    ax.set_ylabel(f"Scale of {r.y_dim}")


VARIANT_DASHES: dict[str, object] = {
    "static-0.1": (0, (5, 1.5)), "static-0.5": (0, (2, 1)), "static-1.0": (0, (6, 1.5, 1, 1.5)),
    "linear-1e-4-0.5": (0, (3, 1, 1, 1)), "linear-1e-4-1.0": (0, (1, 1)),
}
"""Fig. 6: each schedule's own line, the same in (a), (b) and the legend; the default solid."""


def variant_style(name: str) -> dict:
    """Colour, dashes and weight of one β schedule in every panel of Fig. 6 and in its legend."""
    default = name == DEFAULT_BETA_VARIANT
    dashes = "-" if default else VARIANT_DASHES.get(name, (0, (4, 1.5)))
    return {"color": variant_color(name), "linestyle": dashes, **(EMPHASIS if default else NORMAL)}


@_rc
def plot_beta(schedules: pd.DataFrame, returns: pd.DataFrame) -> Figure:
    """Fig. 6: (a) the β schedules from step 0, (b) test return per schedule (one panel per task); the
    default schedule (Table 5's) drawn thick, solid and on top, each other its own dash pattern, the
    same in every panel and in the legend."""
    envs = order_envs(returns.env) if not returns.empty else []
    fig, axes = _figure(1 + len(envs))
    order = [v.name for v in BETA_VARIANTS]
    names = sorted(schedules.variant.unique(), key=lambda n: order.index(n) if n in order else 99)
    ax = axes[0]
    for name in names:
        mine = schedules[schedules.variant == name]
        for source in [x for x in ("stored ib/beta", "definition") if x in set(mine.source)]:
            seg = mine[mine.source == source]
            ax.plot(seg.step, seg.beta, **variant_style(name),
                    alpha=1.0 if source == "stored ib/beta" else 0.4)
    ax.set_xlim(left=0)
    ax.set_title("(a) β schedules")
    _style(ax, "Environment steps", "IB weight β")
    for ax, env in zip(axes[1:], envs, strict=True):
        for name in names:
            g = returns[(returns.variant == name) & (returns.env == env)]
            if not g.empty:
                st = variant_style(name)
                _band(ax, g.step, g, st["color"], variant_label(name), st["linestyle"],
                      name == DEFAULT_BETA_VARIANT)
        _panel_title(ax, f"(b) test return, {env_label(env)}", returns[returns.env == env])
        _style(ax, "Environment steps", "Test return")
    # proxies drawn as the lines are, so the legend shows each schedule's own dashes and weight
    handles = [Line2D([], [], **variant_style(n)) for n in names]
    _legend(fig, handles, [variant_label(n) for n in names], ncol=3)
    src = set(schedules.source)
    note = "stored ib/beta" if src == {"stored ib/beta"} else (
        "faded: the schedule's definition (no stored ib/beta)" if src == {"definition"} else
        "full colour: stored ib/beta; faded: its definition where none was stored")
    seeds = f"; (b) {band_note(returns)}" if not returns.empty else ""
    _suptitle(fig, f"Ablation on the IB weight β (Fig. 6), the default schedule bold\n(a) {note}{seeds}")
    return fig


def ellipse_extent(ellipses: list[tuple[np.ndarray, np.ndarray]], margin: float = 0.08
                   ) -> tuple[tuple[float, float], tuple[float, float]]:
    """The x and y limits that hold every 95 % ellipse (mean, 2 × 2 covariance) drawn by ``_ellipse``,
    with ``margin`` of the span on each side: the bounding box of an ellipse is its mean ± r·sqrt(Σ_ii)."""
    r = math.sqrt(5.991)
    lo = np.min([m - r * np.sqrt(np.clip(np.diag(c), 0, None)) for m, c in ellipses], axis=0)
    hi = np.max([m + r * np.sqrt(np.clip(np.diag(c), 0, None)) for m, c in ellipses], axis=0)
    pad = margin * np.maximum(hi - lo, 1e-6)
    return (float(lo[0] - pad[0]), float(hi[0] + pad[0])), (float(lo[1] - pad[1]), float(hi[1] + pad[1]))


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
    fig, axes = _figure(max(len(steps), 3), ncols=min(max(len(steps), 3), 5), height=2.3)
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
        drawn = []
        for m, c, cs, k, ok in zip(mu, cov, psig, g.kappa, g["sigma"].map(lambda v: np.isfinite(v).all()),
                                   strict=True):
            _ellipse(ax, m, c, colors[k], filled=True)
            drawn.append((m, c))
            if ok:
                _ellipse(ax, m, cs, colors[k], filled=False)
                drawn.append((m, cs))
            ax.plot(*m, "o", color=colors[k], markersize=2.5, label=f"κ = {k:.2f}")
        (x0, x1), (y0, y1) = ellipse_extent(drawn)
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal", adjustable="box")  # zoomed to the data; the box, not the limits, gives way
        ax.xaxis.set_major_locator(MaxNLocator(4))
        ax.yaxis.set_major_locator(MaxNLocator(4))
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
    warm_short = (f"snapshots in the {info['warmup_steps']:,}-step warm-up (untrained encoder) left out"
                  if not frame.before_training.any() else
                  f"panels marked 'before training' lie in the {info['warmup_steps']:,}-step warm-up, "
                  "before the encoder's first update")
    caption = (f"Latent context distribution during BCPO training on {env_label(info['env'])} "
               f"(run {info['run_id']}, seed {info['seed']}), per training context: its mean; {what}."
               + proj + warm)
    _suptitle(fig, f"Embedding (Fig. 7): latent context distribution, BCPO on {env_label(info['env'])} "
              f"(run {info['run_id']}, seed {info['seed']}), per training context\n{what}"
              + ("" if info["dim"] <= 2 else f"; z is {info['dim']}-D: projected on each snapshot's "
                 "top two principal axes, signs kept from panel to panel") + f"; {warm_short}", fontsize=6.5)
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
