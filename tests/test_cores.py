"""Threads per run (``bcpo_cli.cores``) and the worker count (``executor.default_workers``): the core
budget is shared, re-divided, and never changes a run's results."""

from __future__ import annotations

import os

import pytest
import torch

from bcpo_cli import cores, training
from bcpo_cli.executor import default_workers, makespan
from bcpo_cli.experiment import make_run_config
from conftest import tiny_overrides


def test_makespan_and_default_workers_known_answers():
    assert makespan(5, 2, 2) == pytest.approx(2 + 1 / 1.3)  # rounds 2, 2, then 1 alone on 2 threads
    assert makespan(5, 3, 2) == pytest.approx(1.5 + 1.0)  # rounds 3 (on 2 cores), then 2
    assert [default_workers(n, 2) for n in (1, 2, 3, 4, 5, 6, 7, 9, 270)] == [1, 2, 3, 2, 3, 2, 4, 3, 2]
    assert default_workers(20, 16) == 20


@pytest.fixture
def registry(tmp_path, monkeypatch):
    monkeypatch.setenv(cores.THREADS_ENV, str(tmp_path / "reg"))
    monkeypatch.setattr(cores, "host_cores", lambda: 4)
    monkeypatch.setattr(cores.LoadProbe, "others", lambda self: None)  # no other load in these tests
    old = torch.get_num_threads()
    yield tmp_path / "reg"
    torch.set_num_threads(old)


def test_runs_share_the_cores_and_the_last_gets_them_back(registry):
    with cores.CoreShare() as a:
        assert a.threads == 4
        with cores.CoreShare() as b:
            assert b.threads == 2 and a.refresh() == 2 and torch.get_num_threads() == 2
        assert a.refresh() == 4  # b finished: its cores come back
    assert not list(registry.glob("*.run"))


def test_fixed_threads_and_dead_registrations(registry):
    registry.mkdir(parents=True)
    dead = 2**22 + 12345  # above the default pid_max: no such process
    (registry / f"{dead}-1.run").touch()
    (registry / f"{os.getpid()}-0.run").touch()  # another run in this process
    with cores.CoreShare() as a:
        assert a.threads == 2  # this one and the live registration; the dead one is removed
    assert not (registry / f"{dead}-1.run").exists()
    with cores.CoreShare(fixed=3) as b:
        assert b.refresh() == 3 and torch.get_num_threads() == 3


def test_other_load_takes_cores_away(registry, monkeypatch):
    monkeypatch.setattr(cores.LoadProbe, "others", lambda self: 2.7)
    with cores.CoreShare() as a:
        assert a.threads == 1  # floor(4 - 2.7 + 0.25)
    monkeypatch.setattr(cores.LoadProbe, "others", lambda self: 0.1)
    with cores.CoreShare() as a:
        assert a.threads == 4


def test_run_results_do_not_depend_on_threads(tmp_path):
    from test_training import _metric_rows

    rows = []
    for t in (1, 2):
        url = f"sqlite:///{tmp_path}/t{t}.db"
        cfg = make_run_config("dr", "cartpole", 0, 400, tiny_overrides())
        r = training.run(cfg, url, threads=t)
        assert r.status == "COMPLETED"
        rows.append(_metric_rows(url, r.run_id))
    assert rows[0] == rows[1]


def test_long_inner_phases_keep_the_heartbeat_and_the_core_share_current(tmp_path, registry, monkeypatch):
    """BCPO's inner loop (minutes per episode end at 20 encoder steps per update) calls the loop's
    keepalive: the heartbeat is written and the cores re-divided while it runs, not only at log steps
    (a run that kept 2 threads after a second run started beside it ran ~10x slower)."""
    from bcpo_cli.algos import bcpo as bcpo_mod
    from bcpo_cli.store import ResultStore

    monkeypatch.setattr(bcpo_mod, "KEEPALIVE_EVERY", 5)
    monkeypatch.setattr(training, "FLUSH_SECONDS", 0.0)  # every keepalive is due
    beats, refreshes, in_inner = [], [], []
    real_inner, real_beat = bcpo_mod.BCPOAgent._inner, ResultStore.heartbeat
    real_refresh = cores.CoreShare.refresh

    def inner(self, *a, **k):
        in_inner.append(True)
        try:
            return real_inner(self, *a, **k)
        finally:
            in_inner.pop()

    def beat(self, run_id, steps_done, **kw):
        beats.append(bool(in_inner))
        return real_beat(self, run_id, steps_done, **kw)

    def refresh(self):
        refreshes.append(bool(in_inner))
        return real_refresh(self)

    monkeypatch.setattr(bcpo_mod.BCPOAgent, "_inner", inner)
    monkeypatch.setattr(ResultStore, "heartbeat", beat)
    monkeypatch.setattr(cores.CoreShare, "refresh", refresh)
    cfg = make_run_config("bcpo", "cartpole", 0, 400, {**tiny_overrides(), "algo": {"enc_ratio": 2.0}})
    r = training.run(cfg, f"sqlite:///{tmp_path}/k.db")
    assert r.status == "COMPLETED"
    assert sum(beats) >= 10 and sum(refreshes) >= 10  # inside inner phases, not just at log steps
