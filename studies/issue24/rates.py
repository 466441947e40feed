"""Measured env-steps/s and wall time per task and algorithm, from a working database's ``time/sps`` rows.

    python studies/issue24/rates.py [--db /work/results-small.db] [--envs walker2d ...]

(the working database, put back by ``carry.py restore``).

Each ``time/sps`` row is the rate over the ``LOG_INTERVAL`` (1,000) env steps before its step, wall clock
between two log points, so evaluations, diagnostics and BCPO's inner phases are inside it.  A run's
wall time is the sum of 1,000 / sps over its rows: the rows a resume rewinds are deleted, so a run
trained over several sessions counts each step once (``ended_at - started_at`` holds only the last
stretch).  The warm-up's rows (steps up to ``sac.warmup_steps``: random actions, no updates) are shown
apart from the training rate.  Every rate is a share of a box that ran two trainings at a time, one
torch thread each, unless the note of that session says otherwise.
"""

from __future__ import annotations

import argparse
import json
import sqlite3
from collections import defaultdict
from pathlib import Path

LOG_INTERVAL = 1000


def rows(db: Path, envs: list[str]) -> list[dict]:
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    marks = ",".join("?" * len(envs))
    runs = con.execute(f"SELECT id, algo, env, seed, status, steps, steps_done, config_json FROM runs "
                       f"WHERE env IN ({marks}) ORDER BY id", envs).fetchall()
    out = []
    for rid, algo, env, seed, status, steps, done, cfg in runs:
        warmup = json.loads(cfg)["sac"]["warmup_steps"]
        sps = con.execute("SELECT step, value FROM metrics WHERE run_id = ? AND key = 'time/sps' "
                          "ORDER BY step", (rid,)).fetchall()
        train = [v for s, v in sps if s > warmup + LOG_INTERVAL]  # rows wholly after the warm-up
        wall = sum(LOG_INTERVAL / v for _, v in sps if v > 0)
        out.append({"id": rid, "algo": algo, "env": env, "seed": seed, "status": status,
                    "steps": f"{done}/{steps}", "train_sps": sum(train) / len(train) if train else None,
                    "wall_h": wall / 3600})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--db", type=Path, default=Path("/work/results-small.db"))
    ap.add_argument("--envs", nargs="+", default=["walker2d", "halfcheetah", "ant", "humanoid"])
    a = ap.parse_args()
    by: dict[tuple[str, str], list[dict]] = defaultdict(list)
    print(f"{'run':>4} {'algo':7} {'env':12} {'seed':>4} {'status':9} {'steps':>12} {'sps':>6} {'wall h':>6}")
    for r in rows(a.db, a.envs):
        sps = f"{r['train_sps']:.1f}" if r["train_sps"] else "-"
        print(f"{r['id']:>4} {r['algo']:7} {r['env']:12} {r['seed']:>4} {r['status']:9} {r['steps']:>12} "
              f"{sps:>6} {r['wall_h']:>6.2f}")
        if r["status"] == "COMPLETED":
            by[(r["env"], r["algo"])].append(r)
    print("\nCOMPLETED runs, per task and algorithm: env-steps/s (training phase, run mean) and wall hours")
    for (env, algo), rs in sorted(by.items()):
        sps = [r["train_sps"] for r in rs if r["train_sps"]]
        print(f"{env:12} {algo:7} n={len(rs)} sps {min(sps):.1f}-{max(sps):.1f}  wall "
              f"{min(r['wall_h'] for r in rs):.2f}-{max(r['wall_h'] for r in rs):.2f} h")


if __name__ == "__main__":
    main()
