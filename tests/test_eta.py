"""The progress bar's phase and ETA (bcpo_cli.eta): known answers for a BCPO-like run whose warm-up runs
at 1,000 env steps/s, then pre-trains its encoder for minutes, then trains at 5 env steps/s."""

from __future__ import annotations

import json
import time
from datetime import datetime, timezone

import pytest
from typer.testing import CliRunner

from bcpo_cli.cli import app
from bcpo_cli.eta import (
    PRETRAIN,
    STALE,
    TRAINING,
    WARMUP,
    RunClock,
    StoredProgress,
    eta_seconds,
    format_eta,
    phase_of,
    stored_progress,
    training_start,
)
from bcpo_cli.store import MetricRow, ResultStore


def test_phases():
    assert phase_of(0, 3000) == WARMUP and phase_of(3000, 3000) == WARMUP
    assert phase_of(3000, 3000, pretraining=True) == PRETRAIN
    assert phase_of(3001, 3000) == TRAINING


def test_eta_comes_from_the_training_rate_only():
    """Warm-up 3,000 steps in 3 s (1,000 sps), pre-training 600 s, then 5 sps: at step 4,001 (200 s after
    the first update returned at step 3,001) the ETA is the 495,999 steps left at 5 sps = 99,199.8 s
    (27.6 h), not the warm-up's 497 s."""
    c = RunClock(total=500_000, warmup=3000)
    assert c.observe(1000, 1.0) == (WARMUP, None)
    assert c.observe(3000, 3.0) == (WARMUP, None)  # unknown, not 497 s
    assert c.observe(3000, 300.0, pretraining=True) == (PRETRAIN, None)  # frozen step: still unknown
    assert c.observe(3001, 603.0) == (TRAINING, None)  # the training rate starts here
    phase, eta = c.observe(4001, 803.0)
    assert phase == TRAINING and abs(eta - 495_999 / 5.0) < 1e-6
    assert format_eta(eta) == "27:33:20"


def test_eta_edge_cases():
    assert eta_seconds(10, 5.0, 100, None) is None
    assert eta_seconds(10, 5.0, 100, (10, 1.0)) is None  # no progress since the start
    assert eta_seconds(100, 9.0, 100, (10, 0.0)) == 0.0
    assert format_eta(None) == "?" and format_eta(59.6) == "0:01:00"


# -- bcpo runs list: rate and ETA of RUNNING runs from the store alone --------------------------------------

WARMUP_ROWS = [(1000, 101.0), (2000, 102.0), (3000, 103.0)]  # warm-up at 1,000 sps from t = 100
"""time/sps rows of a BCPO-like run: warm-up 3,000 steps in 3 s, then 600 s of encoder pre-training."""


def test_stored_rate_is_the_training_phase_between_its_first_row_and_the_heartbeat():
    """First training row at step 4,000 (t = 900, after the pre-training), heartbeat at step 9,000 (t =
    1,900): 5,000 steps in 1,000 s = 5 sps; 491,000 steps left = 98,200 s, less the 10 s since the heartbeat.
    From the warm-up's last row (3,000 at t = 103) the rate would be 6,000 / 1,797 = 3.3 sps (ETA 41 h)."""
    rows = [*WARMUP_ROWS, (4000, 900.0), (5000, 1100.0)]
    start = training_start(rows, warmup=3000, attempt_start=100.0)
    assert start == (4000, 900.0)
    p = stored_progress(500_000, 3000, 9000, heartbeat=1900.0, start=start, now=1910.0)
    assert p.rate == 5.0 and p.eta == 491_000 / 5.0 - 10.0 and p.note == ""


def test_a_resumed_run_measures_from_its_current_attempt_only():
    """Attempt 1 trained at 5 sps (rows 4,000..15,000, t = 900..3,100), died, and lay dead until a re-run
    claimed it at t = 50,000 and resumed from its step-15,000 checkpoint (the store deleted attempt 1's
    later rows).  Attempt 2: step 16,000 at t = 50,400, heartbeat at step 21,000 at t = 51,400: 5 sps.
    Measured from attempt 1's first row (4,000 at t = 900) it would be 17,000 / 50,500 = 0.34 sps."""
    old = [*WARMUP_ROWS, *((s, 900.0 + (s - 4000) / 5) for s in range(4000, 15001, 1000))]
    new = [(16000, 50_400.0), (17000, 50_600.0), (20000, 51_200.0)]
    start = training_start(old + new, warmup=3000, attempt_start=50_000.0)
    assert start == (16000, 50_400.0)
    p = stored_progress(100_000, 3000, 21_000, heartbeat=51_400.0, start=start, now=51_400.0)
    assert p.rate == 5.0 and p.eta == 79_000 / 5.0


def test_unknown_rates_say_why():
    # in the warm-up, and in BCPO's pre-training (the first update, at warm-up + 1): no training row yet
    assert stored_progress(500_000, 3000, 2500, 103.0, None, 104.0) == StoredProgress(None, None, WARMUP)
    assert stored_progress(500_000, 3000, 3001, 500.0, None, 501.0) == StoredProgress(None, None, PRETRAIN)
    # training, but the heartbeat has not moved past the first training row yet
    assert stored_progress(500_000, 3000, 4000, 900.0, (4000, 900.0), 901.0).rate is None
    # a stale run (process gone, heartbeat too old) gives no rate and no ETA, whatever its rows say
    p = stored_progress(500_000, 3000, 9000, 1900.0, (4000, 900.0), 99_999.0, stale=True)
    assert p == StoredProgress(None, None, STALE)
    # the ETA is never negative (a heartbeat older than the time left, say a slow database)
    assert stored_progress(10_000, 0, 9990, 1000.0, (1000, 0.0), 1100.0).eta == 0.0


@pytest.mark.both_databases
def test_runs_list_shows_rate_and_eta_of_running_runs_only(db_url):
    """Through the real store and CLI: a RUNNING run resumed 2,000 s ago keeps rows of its first attempt
    (before the resume); its rate comes from the rows written since (5 sps); a stale RUNNING run and a
    COMPLETED run show none."""
    store = ResultStore(db_url)
    now = time.time()
    started = now - 2000.0

    def run(seed: int, algo: str = "bcpo", env: str = "hopper") -> int:
        return store.create_run(config_hash=f"h{seed}", algo=algo, env=env, seed=seed,
                                steps=500_000, config={"sac": {"warmup_steps": 3000}}, params={},
                                provenance={"host": "elsewhere", "pid": 1})

    live, dead, done = run(0), run(1), run(12, "obsaug", "halfcheetah")  # the widest names
    for rid in (live, dead, done):
        store.start_run(rid, {"host": "elsewhere", "pid": 1})
    old = [MetricRow("time/sps", s, 1.0, started - 9000.0 + s / 10) for s in range(1000, 15001, 1000)]
    beat = now - 10.0  # 5,000 steps after the resumed attempt's first row, at 5 sps
    new = [MetricRow("time/sps", s, 5.0, beat - 1000.0 + (s - 16000) / 5) for s in (16000, 17000)]
    store.record(live, old + new, [], 15000)
    _set(store, live, started, 21_000, beat)
    _set(store, dead, started, 8000, now - 3600.0)  # heartbeat an hour old: stale (limit 120 s)
    store.record(done, [MetricRow("eval/train_return", 500_000, 12345.6, now),
                        MetricRow("eval/test_return", 500_000, -1234.4, now)], [], 500_000)
    store.finish_run(done, "COMPLETED")
    store.close()
    rows = {r["id"]: r for r in json.loads(CliRunner().invoke(app, ["runs", "list", "--json", "--db",
                                                                     db_url]).output)}
    assert abs(rows[live]["rate_sps"] - 5.0) < 1e-6, rows[live]
    assert abs(rows[live]["eta_s"] - ((500_000 - 21_000) / 5.0 - 10.0)) < 5.0
    assert rows[dead]["rate_sps"] is None and rows[dead]["progress_note"] == STALE
    assert rows[done]["rate_sps"] is None and rows[done]["eta_s"] is None
    # the table in an 80-column terminal (CI's, a pager's): every cell whole, none cut to "…"
    table = CliRunner().invoke(app, ["runs", "list", "--db", db_url], env={"COLUMNS": "80"}).output
    assert "…" not in table and max(map(len, table.splitlines())) <= 80, table
    line = {int(ln.split()[0]): ln.split() for ln in table.splitlines() if ln.split()[:1] != []
            and ln.split()[0].isdigit()}
    head = next(ln.split() for ln in table.splitlines() if ln.split()[:2] == ["id", "algo"])
    assert head == ["id", "algo", "env", "seed", "status", "steps", "sps", "ETA", "train", "test"], table
    cell = {rid: dict(zip(head, cells, strict=False)) for rid, cells in line.items()}
    assert cell[live]["sps"] == "5" and cell[live]["ETA"].startswith("26:36:"), table  # 95,790 s
    assert cell[dead]["sps"] == "stale" and cell[dead]["ETA"] == "-", table
    assert cell[done]["status"] == "COMPLETED" and cell[done]["sps"] == cell[done]["ETA"] == "-", table
    assert cell[live]["steps"] == "21k/500k" and cell[done]["steps"] == "500k/500k", table
    assert (cell[done]["train"], cell[done]["test"]) == ("12346", "-1234"), table  # never 1.235e+04
    # with no RUNNING run, rate and ETA are no columns at all
    quiet = CliRunner().invoke(app, ["runs", "list", "--status", "COMPLETED", "--db", db_url],
                               env={"COLUMNS": "80"}).output
    assert "sps" not in quiet and "ETA" not in quiet and "COMPLETED" in quiet, quiet


def _set(store: ResultStore, rid: int, started: float, steps_done: int, beat: float) -> None:
    """Put a run's claim time, steps and heartbeat at known instants (a training process writes them)."""
    from sqlalchemy import update

    from bcpo_cli.store.models import Run

    utc = lambda t: datetime.fromtimestamp(t, timezone.utc).replace(tzinfo=None)  # noqa: E731
    with store.engine.begin() as c:
        c.execute(update(Run).where(Run.id == rid).values(started_at=utc(started), heartbeat_at=utc(beat),
                                                          steps_done=steps_done))
