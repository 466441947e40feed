"""The metrics of studies/hopper-mass-friction/PLAN.md from its database, through the reports' own
functions: ``python studies/hopper-mass-friction/summarize.py DB_URL [--write]`` prints them, and with
``--write`` writes RESULTS.md beside this file (every number there comes from this script)."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import pandas as pd

from bcpo_cli.reports import figures as F
from bcpo_cli.reports import tables as T
from bcpo_cli.reports.data import Selection, algo_label, completed, curves, load_runs
from bcpo_cli.store import ResultStore

HERE = Path(__file__).parent
TAG = "study=hopper-mass-friction"
ENV = "hopper-mass-friction"


def _se(x: np.ndarray) -> float:
    return float(np.std(x, ddof=1) / math.sqrt(len(x))) if len(x) > 1 else float("nan")


def summary(url: str, env: str = ENV, tag: str | None = TAG) -> str:
    store = ResultStore(url, read_only=True)
    sel = Selection(env=env, tag=tag)
    out = ["# Results: a first two-dimensional experiment (Hopper, torso mass x foot-floor friction)", "",
           f"The plan: [PLAN.md](PLAN.md). Written by `summarize.py` from the study's database ({url}).", ""]
    # 1. the asymptotic test return (Table 2's metric)
    runs = completed(load_runs(store, sel))
    test = T.asymptotic_returns(curves(store, runs, "test"), T.LAST_K)
    out += ["## Asymptotic test return (mean of the last 5 test evaluations; 50 test points)", "",
            "| method | mean ± SE | n | per seed |", "|---|---|---|---|"]
    arms = {}
    for algo, g in test.groupby("algo"):
        v = g.sort_values("seed").score.to_numpy()
        arms[algo] = v
        out.append(f"| {algo_label(algo)} | {v.mean():.1f} ± {_se(v):.1f} | {len(v)} | "
                   f"{', '.join(f'{x:.1f}' for x in v)} |")
    if {"bcpo", "dr"} <= set(arms):
        b, d = arms["bcpo"], arms["dr"]
        gap, noise = b.mean() - d.mean(), 2 * math.sqrt(_se(b) ** 2 + _se(d) ** 2)
        verdict = "not resolved (fewer than 2 runs a side)" if not math.isfinite(noise) else (
            "not resolved (inside the noise margin)") if abs(gap) <= noise else (
            "BCPO ahead" if gap > 0 else "DR ahead")
        out += ["", f"BCPO − DR: {gap:+.1f}; noise margin 2·sqrt(SE₁² + SE₂²) = {noise:.1f}: {verdict}."]
    # 2. robustness over the whole stress set
    rob = T.robustness(store, sel)
    out += ["", "## Robustness over the stress set (each run's final policy)", "",
            "| method | stat | mean [95 % bootstrap CI] | n | contexts | worst point (mode) |",
            "|---|---|---|---|---|---|"]
    for r in rob.itertuples(index=False):
        ci = f" [{r.lo:.1f}, {r.hi:.1f}]" if math.isfinite(r.lo) else ""
        out.append(f"| {algo_label(r.algo)} | {r.stat} | {r.mean:.1f}{ci} | {r.n} | {r.contexts} | "
                   f"{r.where if r.stat == 'worst' else ''} |")
    # 3. per dim: the ends of each line against its nominal point
    bands = F.stress_bands(store, sel)
    out += ["", "## Along each dim (the other nominal): seed mean return", "",
            "| method | dim | at the low end | nearest nominal | at the high end | high / nominal |",
            "|---|---|---|---|---|---|"]
    for (algo, dim), g in bands.groupby(["algo", "dim"]):
        g = g.sort_values("kappa")
        nom = g.iloc[(g.kappa - 1.0).abs().argmin()]
        lo, hi = g.iloc[0], g.iloc[-1]
        out.append(f"| {algo_label(algo)} | {dim} | {lo['mean']:.1f} (κ {lo.kappa:g}) | {nom['mean']:.1f} "
                   f"(κ {nom.kappa:.3g}) | {hi['mean']:.1f} (κ {hi.kappa:g}) | "
                   f"{hi['mean'] / nom['mean']:.2f} |")
    # 4. the plane: where the return falls below half the nominal one
    grid = F.stress_grid(store, sel)
    out += ["", "## The 2-D grid: share of its points below half the method's nominal return", "",
            "| method | inside the training box | outside it | nominal return (line point nearest 1, 1) |",
            "|---|---|---|---|"]
    for algo, g in grid.groupby("algo"):
        lines = bands[bands.algo == algo]
        nominal = float(lines.iloc[(lines.kappa - 1.0).abs().argmin()]["mean"])
        inside = ((g.x >= g.x_train_low) & (g.x <= g.x_train_high) & (g.y >= g.y_train_low)
                  & (g.y <= g.y_train_high))
        low = g["mean"] < 0.5 * nominal
        cells = [f"{int((low & m).sum())} of {int(m.sum())}" for m in (inside, ~inside)]
        out.append(f"| {algo_label(algo)} | {cells[0]} | {cells[1]} | {nominal:.1f} |")
    store.close()
    return "\n".join(out) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("db")
    ap.add_argument("--write", action="store_true")
    ap.add_argument("--env", default=ENV, help="the task (another database's, to try the script)")
    ap.add_argument("--tag", default=TAG, help="the runs' tag ('' for every run)")
    a = ap.parse_args()
    text = summary(a.db, a.env, a.tag or None)
    print(text)
    if a.write:
        (HERE / "RESULTS.md").write_text(text)


if __name__ == "__main__":
    pd.set_option("display.width", 200)
    main()
