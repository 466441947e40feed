"""Training through the library: smoke on every task, determinism, exact resume, failure handling."""

from __future__ import annotations

import pytest
import torch

from bcpo_cli import training
from bcpo_cli.envs import PAPER_TASKS
from bcpo_cli.experiment import make_run_config
from bcpo_cli.store import ResultStore
from conftest import tiny_overrides


def _run(db_url, env="cartpole", seed=0, steps=300, **kw):
    cfg = make_run_config("dr", env, seed, steps, tiny_overrides())
    return cfg, training.run(cfg, db_url, **kw)


@pytest.mark.parametrize("env", PAPER_TASKS)
def test_smoke_reaches_updates_on_every_task(db_url, env):
    _, res = _run(db_url, env)
    assert res.status == "COMPLETED" and res.steps_done == 300
    store = ResultStore(db_url)
    last = store.latest_metrics(res.run_id)
    assert "loss/critic" in last and "loss/actor" in last  # learning started before the end
    evals = store.evaluations(res.run_id)
    assert {e["step"] for e in evals} == {150, 300}
    assert {e["split"] for e in evals} == {"train", "test"}
    assert all(0.5 <= e["kappa"] <= 2.5 for e in evals)


def test_same_seed_same_results(db_url):
    torch.set_num_threads(1)
    _, a = _run(db_url, seed=3)
    store = ResultStore(db_url)
    first = [e["episode_return"] for e in store.evaluations(a.run_id)]
    cfg = make_run_config("dr", "cartpole", 3, 300, tiny_overrides())
    other = db_url.replace("results.db", "other.db")
    b = training.run(cfg, other)
    second = [e["episode_return"] for e in ResultStore(other).evaluations(b.run_id)]
    assert first == second
    c = training.run(make_run_config("dr", "cartpole", 4, 300, tiny_overrides()), db_url)
    assert [e["episode_return"] for e in store.evaluations(c.run_id)] != first


def test_completed_run_is_skipped(db_url):
    _, a = _run(db_url)
    _, b = _run(db_url)
    assert a.run_id == b.run_id and b.status == "SKIPPED"


def test_interrupt_marks_killed_and_resume_is_exact(db_url, monkeypatch):
    monkeypatch.setattr(training, "LOG_INTERVAL", 50)
    steps = 600
    cfg = make_run_config("dr", "cartpole", 1, steps, tiny_overrides())
    ref = training.run(cfg, db_url.replace("results.db", "ref.db"))
    ref_evals = ResultStore(db_url.replace("results.db", "ref.db")).evaluations(ref.run_id)

    def stop_at_400(info):
        if info["step"] >= 400:
            raise KeyboardInterrupt

    killed = training.run(cfg, db_url, progress=stop_at_400)
    store = ResultStore(db_url)
    rec = store.get_run(str(killed.run_id))
    assert killed.status == "KILLED" and rec.status == "KILLED"
    assert "interrupted" in rec.failure_reason
    ck = store.artifact(killed.run_id, "checkpoint")
    assert ck is not None and 300 <= ck[1] < 400
    resumed = training.run(cfg, db_url)
    assert resumed.status == "COMPLETED" and resumed.run_id == killed.run_id
    got = store.evaluations(killed.run_id)
    assert got == ref_evals  # identical to the uninterrupted run, no duplicated rows
    steps_logged = [s for s, _ in store.metric_series(killed.run_id, "time/sps")]
    assert steps_logged == sorted(set(steps_logged))


def test_nan_loss_fails_the_run_with_a_reason(db_url, monkeypatch):
    from bcpo_cli.algos.base import SACAgent

    real = SACAgent.update

    def poisoned(self, buffer, step):
        out = dict(real(self, buffer, step))
        out["loss/critic"] = out["loss/critic"] * float("nan")
        return out

    monkeypatch.setattr(SACAgent, "update", poisoned)
    monkeypatch.setattr(training, "LOG_INTERVAL", 100)
    _, res = _run(db_url)
    rec = ResultStore(db_url).get_run(str(res.run_id))
    assert res.status == "FAILED" and rec.status == "FAILED"
    assert "loss/critic became nan" in rec.failure_reason


def test_exception_marks_failed(db_url, monkeypatch):
    def boom(self):
        raise RuntimeError("evaluation exploded")

    monkeypatch.setattr(training.Trainer, "_evaluate", boom)
    _, res = _run(db_url)
    rec = ResultStore(db_url).get_run(str(res.run_id))
    assert rec.status == "FAILED" and "evaluation exploded" in rec.failure_reason
