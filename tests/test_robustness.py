"""``bcpo report --table robustness``: worst case and CVaR over the stress set, known answers."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from bcpo_cli.cli import app
from bcpo_cli.reports import tables as T

EXAMPLE = Path(__file__).resolve().parents[1] / "results.db.example"


def _stress(returns_by_run: dict[int, list[float]], rollouts: int = 2) -> pd.DataFrame:
    """Stress rows: run r's i-th κ (0.1 + 0.1 i) returns returns_by_run[r][i] on average over ``rollouts``
    rollouts (spread ± 1 around it, so a mean over rollouts is needed to get it back)."""
    rows = []
    for rid, rets in returns_by_run.items():
        for i, v in enumerate(rets):
            for j in range(rollouts):
                rows.append({"run_id": rid, "algo": "dr", "env": "hopper", "seed": rid, "step": 100,
                             "kappa": 0.1 + 0.1 * i, "episode_return": v + (1 if j % 2 else -1)})
    return pd.DataFrame(rows)


def test_worst_cvar_and_average_known_answers():
    s = T.stress_scores(_stress({1: [10, 9, 8, 7, 6, 5, 4, 3, 2, 1]}))
    r = s.iloc[0]
    assert r.worst == 1 and r.worst_kappa == pytest.approx(1.0) and r.contexts == 10
    assert r.cvar == 1  # ceil(0.1 * 10) = 1 context
    assert r.average == pytest.approx(5.5)
    # a share whose count is not 1: the mean of the 3 lowest of 10 (ceil(0.25 * 10))
    assert T.stress_scores(_stress({1: [10, 9, 8, 7, 6, 5, 4, 3, 2, 1]}), share=0.25).cvar.iloc[0] == 2.0
    # 50 contexts: the 5 lowest
    fifty = list(range(50, 0, -1))
    assert T.stress_scores(_stress({1: fifty})).cvar.iloc[0] == pytest.approx(3.0)


def test_bootstrap_ci_of_the_mean():
    assert T.bootstrap_mean_ci(np.array([3.0, 3.0, 3.0])) == (3.0, 3.0)
    lo, hi = T.bootstrap_mean_ci(np.array([1.0]))
    assert np.isnan(lo) and np.isnan(hi)
    lo, hi = T.bootstrap_mean_ci(np.array([0.0, 10.0]))
    assert lo == 0.0 and hi == 10.0  # two runs: the resampled means span both ends
    x = np.random.default_rng(1).normal(100, 10, size=40)
    lo, hi = T.bootstrap_mean_ci(x)
    se = x.std(ddof=1) / np.sqrt(len(x))
    assert lo < x.mean() < hi and hi - lo == pytest.approx(2 * 1.96 * se, rel=0.15)


def test_robustness_table_on_the_example(tmp_path):
    db = tmp_path / "ex.db"
    shutil.copy(EXAMPLE, db)
    from bcpo_cli.reports.data import Selection
    from bcpo_cli.store import ResultStore

    store = ResultStore(f"sqlite:///{db}", migrate=False)
    t = T.robustness(store, Selection(env="hopper"))
    store.close()
    import sqlite3

    con = sqlite3.connect(db)
    per = pd.read_sql("SELECT e.run_id, round(e.kappa, 6) AS kappa, avg(e.episode_return) AS r FROM "
                      "evaluations e JOIN runs r ON r.id = e.run_id WHERE e.split='stress' AND "
                      "r.env='hopper' AND r.algo='bcpo' AND r.status='COMPLETED' AND NOT EXISTS (SELECT 1 "
                      "FROM tags t WHERE t.run_id=r.id AND t.key IN ('arm','ablation','study')) AND "
                      "e.step = (SELECT max(step) FROM evaluations WHERE run_id=e.run_id AND split='stress') "
                      "GROUP BY e.run_id, round(e.kappa, 6)", con)
    con.close()
    worst = per.groupby("run_id").r.min()
    row = t[(t.algo == "bcpo") & (t.stat == "worst")].iloc[0]
    assert row.n == len(worst) and row["mean"] == pytest.approx(worst.mean(), rel=1e-12)
    assert row.lo <= row["mean"] <= row.hi
    r = CliRunner().invoke(app, ["report", "--table", "robustness", "--db", str(db), "--format", "csv"])
    assert r.exit_code == 0 and "cvar" in r.output and "worst" in r.output
