"""The arms and verdicts of studies/hopper-ratio-beta/PLAN.md from its database, through the reports' own
functions: ``python studies/hopper-ratio-beta/summarize.py DB_URL [--write]`` prints them, and with
``--write`` writes RESULTS.md beside this file (every number there comes from this script).

Arms (PLAN.md): A = BCPO tagged ``arm=hopper-ratio-20``; B = BCPO's main Hopper runs at 60k steps
(``enc_ratio`` 5, β over 500k); C = BCPO tagged ``arm=beta-over-run``; DR and SAC = their main Hopper
runs at 60k steps.  Metric: Table 2's asymptotic test return (the mean of a run's last 5 test
evaluations); per arm mean ± SE with n; noise(X, Y) = 2 · sqrt(SE_X² + SE_Y²).  With fewer than 6 runs in
an arm every verdict is labelled provisional with the arms' n, as the plan says.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import pandas as pd

from bcpo_cli.reports import claims as C
from bcpo_cli.reports import tables as T
from bcpo_cli.reports.data import Selection, completed, curves, load_runs
from bcpo_cli.store import ResultStore

HERE = Path(__file__).parent
ENV, STEPS, FULL = "hopper", 60_000, 6
ARM_TAGS = {"A": "hopper-ratio-20", "C": "beta-over-run"}
ARMS = ("A", "B", "C", "DR", "SAC")


def _se(x: np.ndarray) -> float:
    return float(np.std(x, ddof=1) / math.sqrt(len(x))) if len(x) > 1 else float("nan")


def _where(url: str) -> str:
    """The database as the page names it: a SQLite file by its name (the path is this machine's)."""
    return f"`{url.rsplit('/', 1)[-1]}`" if url.startswith("sqlite") else "a server database"


def arm_of(algo: str, tags: dict[str, str]) -> str | None:
    """The plan's arm of a completed 60k-step Hopper run, or None (another study's run)."""
    arm = tags.get("arm")
    if algo == "bcpo":
        return next((k for k, v in ARM_TAGS.items() if v == arm), None) if arm else (
            None if tags.get("ablation") else "B")
    if arm or tags.get("ablation"):
        return None
    return {"dr": "DR", "sac": "SAC"}.get(algo)


def arm_runs(store: ResultStore) -> pd.DataFrame:
    """The study's completed runs, one row each, with their ``arm`` column."""
    runs = completed(load_runs(store, Selection(env=ENV), main_only=False))
    runs = runs[runs.steps == STEPS].copy()
    runs["arm"] = [arm_of(a, t) for a, t in zip(runs.algo, runs.tags, strict=True)]
    return runs.dropna(subset=["arm"]).reset_index(drop=True)


def scores(store: ResultStore, runs: pd.DataFrame) -> pd.DataFrame:
    """Per run: ``run_id, arm, algo, seed, score`` (Table 2's metric)."""
    s = T.asymptotic_returns(curves(store, runs, "test"), T.LAST_K)
    return s.merge(runs[["run_id", "arm"]], on="run_id").sort_values(["arm", "seed"])


def gap(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(mean(a) − mean(b), the plan's noise margin)."""
    return float(a.mean() - b.mean()), 2 * math.sqrt(_se(a) ** 2 + _se(b) ** 2)


def above(a: np.ndarray, b: np.ndarray) -> bool:
    d, noise = gap(a, b)
    return d > noise


def within(a: np.ndarray, b: np.ndarray) -> bool:
    d, noise = gap(a, b)
    return abs(d) <= noise


def rule(by: dict[str, np.ndarray]) -> str:
    """Which of the plan's rules 1-4 the arms A, B, C meet."""
    a, b, c = by["A"], by["B"], by["C"]
    one = above(a, b) and within(a, c)
    two = above(c, a)
    if one and not two:
        return "rule 1: the encoder ratio explains the drop"
    if two and not above(a, b):
        return "rule 2: β's rise over the run explains the drop"
    if within(a, b) and within(a, c) and within(b, c):
        return "rule 3: A, B and C are pairwise within noise (seed noise)"
    return "rule 4: another pattern, reported arm by arm with no causal reading"


def default_ratio(by: dict[str, np.ndarray]) -> str:
    d, noise = gap(by["A"], by["B"])
    if d > noise:
        return f"20 (A − B = {d:+.1f} > noise {noise:.1f})"
    if d <= 0:
        return f"stays 5 (B ≥ A: A − B = {d:+.1f}, noise {noise:.1f})"
    return (f"20, not resolved at this n (0 < A − B = {d:+.1f} ≤ noise {noise:.1f}); the ratio-5 runs stay "
            "as a labelled, cheaper arm")


def summary(url: str) -> str:
    store = ResultStore(url, read_only=True)
    runs = arm_runs(store)
    s = scores(store, runs)
    by = {arm: s[s.arm == arm].score.to_numpy(float) for arm in ARMS}
    n = {arm: len(v) for arm, v in by.items()}
    provisional = any(k < FULL for k in n.values())
    label = (" (provisional: n " + ", ".join(f"{a} {k}" for a, k in n.items()) + ")") if provisional else ""
    out = ["# Results: the Hopper encoder-ratio × β-horizon study", "",
           f"The plan: [PLAN.md](PLAN.md). Written by `summarize.py` from the study's database "
           f"({_where(url)}).", "",
           "## Asymptotic test return (Table 2's metric: the mean of a run's last 5 test evaluations)", "",
           "| arm | mean ± SE | n | runs | per seed |", "|---|---|---|---|---|"]
    for arm in ARMS:
        g, v = s[s.arm == arm], by[arm]
        if not len(v):
            out.append(f"| {arm} | – | 0 | | |")
            continue
        out.append(f"| {arm} | {v.mean():.1f} ± {_se(v):.1f} | {len(v)} | "
                   f"{', '.join(str(i) for i in g.run_id)} | {', '.join(f'{x:.1f}' for x in v)} |")
    out += ["", "## Verdicts" + label, ""]
    if min(n["A"], n["B"], n["C"]) >= 2:
        for x, y in (("A", "B"), ("C", "A"), ("A", "C"), ("B", "C")):
            d, noise = gap(by[x], by[y])
            out.append(f"- {x} − {y} = {d:+.1f}, noise {noise:.1f}")
        out += [f"- **{rule(by)}**", f"- **Default ratio**: {default_ratio(by)}"]
    else:
        out.append("- A, B and C need 2 runs each before any rule can be read.")
    for y in ("DR", "SAC"):
        if n["B"] >= 2 and n[y] >= 2:
            d, noise = gap(by["B"], by[y])
            out.append(f"- B − {y} = {d:+.1f}, noise {noise:.1f} (reported, deciding nothing)")
    test = s.assign(env=ENV)
    ahead = C.bcpo_ahead_of_dr(test[test.arm.isin(["B", "DR"])], [ENV])[0]
    out.append(f"- P(BCPO > DR), arm B against DR: {C._fmt(ahead['value'], ahead['lo'], ahead['hi'])} "
               f"(n {ahead['n']}): {ahead['verdict']}")
    coded = runs[runs.arm.isin(["A", "B", "C"])]
    use = C.latent_use(store, coded, [ENV])[0]
    out += ["", "## Rule D: does the policy use its code? (arms A-C, each run's final policy)", ""]
    if use["statistic"]:
        out.append(f"- {use['statistic']}: {C._fmt(use['value'], use['lo'], use['hi'])}, n {use['n']}: "
                   f"**{use['verdict']}**")
    out.append(f"- {use['detail']}")
    drops = C.latent_drops(store, coded)
    sh = drops[drops["mode"] == "shuffle"].merge(runs[["run_id", "arm"]], on="run_id")
    if len(sh):
        out += ["", "| run | arm | seed | own return | shuffled | drop |", "|---|---|---|---|---|---|"]
        out += [f"| {r.run_id} | {r.arm} | {r.seed} | {r.own:.1f} | {r.replaced:.1f} | {r.drop:+.3f} |"
                for r in sh.sort_values(["arm", "seed"]).itertuples()]
    store.close()
    return "\n".join(out) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("db")
    ap.add_argument("--write", action="store_true")
    a = ap.parse_args()
    text = summary(a.db)
    print(text)
    if a.write:
        (HERE / "RESULTS.md").write_text(text)


if __name__ == "__main__":
    main()
