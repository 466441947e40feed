"""studies/precision/PLAN.md's rules applied to its working database: per cell (algorithm, task) and arm
(fp32, medium) the asymptotic test return (mean of each run's last 5 evaluations) as mean ± SE with n,
the noise margin 2·sqrt(SE₁² + SE₂²), the curves' overlay share for ``train/q_mean`` and ``loss/critic``,
and the verdict (provisional below 5 runs an arm).

    python studies/precision/judge.py sqlite:////work/precision/working.db [--write]

``--write`` also writes studies/precision/RESULTS.md: the table and the default the plan's rule gives.
"""

from __future__ import annotations

import json
import math
import sys

import pandas as pd
from sqlalchemy import create_engine

LAST_K, FULL_N, OVERLAY = 5, 5, 0.9
CURVES = ("train/q_mean", "loss/critic")
WARMUP = 3000


def load(url: str) -> tuple[pd.DataFrame, pd.DataFrame]:
    eng = create_engine(url)
    runs = pd.read_sql("SELECT r.id AS run_id, r.algo, r.env, r.seed, r.status, r.config_json FROM runs r "
                       "JOIN tags t ON t.run_id = r.id WHERE t.key = 'study' AND t.value = 'precision'", eng)
    runs["precision"] = [json.loads(c).get("precision", "fp32") for c in runs.config_json]
    runs = runs[runs.status == "COMPLETED"].drop(columns="config_json")
    keys = ", ".join(f"'{k}'" for k in ("eval/test_return", *CURVES))
    ids = ", ".join(map(str, runs.run_id)) or "-1"
    m = pd.read_sql(f"SELECT run_id, key, step, value FROM metrics WHERE key IN ({keys}) "
                    f"AND run_id IN ({ids})", eng)
    return runs, m.merge(runs, on="run_id")


def overlay(m: pd.DataFrame, key: str) -> float:
    """The smaller of the two shares: steps where one arm's seed mean lies within the other's seed range."""
    c = m[(m.key == key) & (m.step > WARMUP)]
    shares = []
    for a, b in (("medium", "fp32"), ("fp32", "medium")):
        mean = c[c.precision == a].groupby("step").value.mean()
        rng = c[c.precision == b].groupby("step").value.agg(["min", "max"])
        common = mean.index.intersection(rng.index)
        if not len(common):
            return math.nan
        inside = (mean[common] >= rng["min"][common]) & (mean[common] <= rng["max"][common])
        shares.append(float(inside.mean()))
    return min(shares)


def judge(url: str) -> pd.DataFrame:
    _, m = load(url)
    ev = m[m.key == "eval/test_return"].sort_values("step")
    score = ev.groupby("run_id").tail(LAST_K).groupby(["run_id", "algo", "env", "precision"],
                                                        as_index=False).value.mean()
    rows = []
    for (algo, env), cell in score.groupby(["algo", "env"]):
        arm = {p: g.value.to_numpy() for p, g in cell.groupby("precision")}
        stat = {p: (v.mean(), v.std(ddof=1) / math.sqrt(len(v)) if len(v) > 1 else math.nan, len(v))
                for p, v in arm.items()}
        if {"fp32", "medium"} - set(stat):
            continue
        (m1, s1, n1), (m2, s2, n2) = stat["fp32"], stat["medium"]
        noise = 2 * math.sqrt(s1 ** 2 + s2 ** 2)
        cm = m[(m.algo == algo) & (m.env == env)]
        shares = {k: overlay(cm, k) for k in CURVES}
        equivalent = abs(m2 - m1) <= noise and all(s >= OVERLAY for s in shares.values())
        rows.append({"cell": f"{algo} {env}", "fp32": f"{m1:.1f} ± {s1:.1f} (n={n1})",
                     "medium": f"{m2:.1f} ± {s2:.1f} (n={n2})", "gap": round(m2 - m1, 1),
                     "noise": round(noise, 1), **{f"overlay {k}": round(v, 2) for k, v in shares.items()},
                     "verdict": ("equivalent" if equivalent else "not equivalent")
                     + ("" if min(n1, n2) >= FULL_N else f" (provisional, n={min(n1, n2)})")})
    return pd.DataFrame(rows)


def default(t: pd.DataFrame) -> str:
    """The plan's rule for the default: medium only if it is equivalent on all three cells (each
    complete); fp32 as soon as a complete cell is not equivalent; undecided (fp32 stays) otherwise."""
    complete = t[~t.verdict.str.contains("provisional")]
    failed = complete[complete.verdict == "not equivalent"]
    if len(failed):
        return (f"fp32 stays the default: medium is not equivalent on {', '.join(failed.cell)} (a complete "
                "cell), so by the plan's rule no other cell can make it the default.")
    if len(complete) == 3:
        return "medium becomes the default: equivalent on all three cells."
    return "undecided (fp32 stays): not every cell is complete and none has failed."


def markdown(t: pd.DataFrame) -> str:
    """A markdown table (without the optional tabulate)."""
    lines = ["| " + " | ".join(t.columns) + " |", "|" + "---|" * len(t.columns)]
    lines += ["| " + " | ".join(map(str, r)) + " |" for r in t.itertuples(index=False)]
    return "\n".join(lines)


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if a != "--write"]
    t = judge(args[0] if args else "sqlite:////work/precision/working.db")
    if t.empty:
        print("no cell has COMPLETED runs of both arms yet")
        sys.exit(0)
    print(markdown(t))
    print(default(t))
    if "--write" in sys.argv:
        from pathlib import Path

        out = Path(__file__).with_name("RESULTS.md")
        head = ("# Results of the precision study (written by judge.py from the working database)\n\n"
                "Judged by [PLAN.md](PLAN.md)'s rules: asymptotic test return (mean of each run's last 5 "
                "evaluations) as mean ± SE (n), the noise 2·sqrt(SE₁² + SE₂²), the curves' overlay share "
                "(≥ 0.9 needed).\n\n")
        out.write_text(head + markdown(t) + "\n\n**Default:** " + default(t) + "\n")
        print(f"wrote {out}")

