"""Training through the library: smoke on every task, determinism, exact resume, failure handling."""

from __future__ import annotations

import math
import time
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest
import torch

from bcpo_cli import training
from bcpo_cli.envs import PAPER_TASKS
from bcpo_cli.experiment import make_run_config
from bcpo_cli.seeding import derive_seed
from bcpo_cli.store import ResultStore
from conftest import tiny_overrides


def _run(db_url, env="cartpole", seed=0, steps=300, **kw):
    cfg = make_run_config("dr", env, seed, steps, tiny_overrides())
    return cfg, training.run(cfg, db_url, **kw)


@pytest.mark.parametrize("env", PAPER_TASKS)
def test_smoke_cli_train_reaches_updates_on_every_task(db_url, tmp_path, env):
    """Through the real CLI: learning starts (warm-up 100) well before the 300-step run ends."""
    from typer.testing import CliRunner

    from bcpo_cli.cli import app

    cfg = tmp_path / "tiny.toml"
    cfg.write_text('[sac]\nwarmup_steps = 100\nbatch_size = 32\nhidden = [32, 32]\n'
                   '[eval]\ninterval = 150\nepisodes = 2\n[env]\nmax_episode_steps = 100\n')
    r = CliRunner().invoke(app, ["train", "--algo", "dr", "--env", env, "--steps", "300",
                                 "--config", str(cfg), "--db", db_url, "--workers", "1"],
                           catch_exceptions=False)
    assert r.exit_code == 0, r.output
    store = ResultStore(db_url)
    (rec,) = store.list_runs()
    assert rec.status == "COMPLETED" and rec.steps_done == 300
    last = store.latest_metrics(rec.id)
    assert "loss/critic" in last and "loss/actor" in last
    evals = store.evaluations(rec.id)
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


@pytest.mark.both_databases
def test_completed_run_is_skipped(db_url):
    _, a = _run(db_url)
    _, b = _run(db_url)
    assert a.run_id == b.run_id and b.status == "SKIPPED"


def _metric_rows(url: str, run_id: int) -> list[tuple]:
    """Every (key, step, value) of a run except wall-clock throughput, in a fixed order."""
    from sqlalchemy import select

    from bcpo_cli.store.models import Metric

    store = ResultStore(url)
    with store.engine.connect() as c:
        rows = c.execute(select(Metric.key, Metric.step, Metric.value).where(
            Metric.run_id == run_id, ~Metric.key.startswith("time/")).order_by(Metric.key, Metric.step))
        out = [tuple(r) for r in rows]
    store.close()
    return out


@pytest.mark.both_databases
def test_interrupt_marks_killed_and_resume_is_exact(db_url, other_db_url, monkeypatch):
    monkeypatch.setattr(training, "LOG_INTERVAL", 50)
    steps = 600
    cfg = make_run_config("dr", "cartpole", 1, steps, tiny_overrides())
    ref = training.run(cfg, other_db_url)
    ref_evals = ResultStore(other_db_url).evaluations(ref.run_id)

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
    # Every metric (losses included: their running sums are checkpointed) equals the uninterrupted run.
    assert _metric_rows(db_url, killed.run_id) == _metric_rows(other_db_url, ref.run_id)


def test_a_checkpoint_by_wall_time_bounds_what_an_interrupt_costs_and_changes_nothing(db_url, other_db_url,
                                                                                     monkeypatch):
    """With ``CHECKPOINT_SECONDS`` = 0 a checkpoint is taken at every episode boundary, not only after an
    evaluation: a Ctrl-C at step 400 resumes from the last episode end before it (the evaluation's
    checkpoint is at the first boundary after 300), and the resumed run equals an uninterrupted run made
    with the default schedule, every evaluation and metric row included, and the reason says where it
    resumes."""
    monkeypatch.setattr(training, "LOG_INTERVAL", 50)
    over = tiny_overrides() | {"env": {"max_episode_steps": 30}}  # several episode ends between evals
    cfg = make_run_config("dr", "cartpole", 1, 600, over)
    ref = training.run(cfg, other_db_url, threads=1)
    ends = [s for s, _ in ResultStore(other_db_url).metric_series(ref.run_id, "train/episode_length")]
    after_eval = min(s for s in ends if s >= 300)  # where the default schedule's checkpoint is
    monkeypatch.setattr(training, "CHECKPOINT_SECONDS", 0.0)

    def stop_at_400(info):
        if info["step"] >= 400:
            raise KeyboardInterrupt

    killed = training.run(cfg, db_url, progress=stop_at_400, threads=1)
    store = ResultStore(db_url)
    ck = store.artifact(killed.run_id, "checkpoint")
    last_end = max(s for s in ends if s < 400)
    assert last_end > after_eval and ck is not None and ck[1] == last_end
    assert f"resumes from step {last_end}" in killed.detail
    assert f"resumes from step {last_end}" in store.get_run(str(killed.run_id)).failure_reason
    resumed = training.run(cfg, db_url, threads=1)
    assert resumed.status == "COMPLETED"
    assert store.evaluations(killed.run_id) == ResultStore(other_db_url).evaluations(ref.run_id)
    assert _metric_rows(db_url, killed.run_id) == _metric_rows(other_db_url, ref.run_id)


def test_a_run_killed_again_right_after_resuming_still_resumes_from_its_checkpoint(db_url, other_db_url,
                                                                                   monkeypatch):
    """Resuming keeps the recorded checkpoint's files (its clean-up deletes only what that checkpoint does
    not need), so a second kill before the next checkpoint loses nothing: the third process resumes from
    the same checkpoint and ends exactly as an uninterrupted run."""
    monkeypatch.setattr(training, "LOG_INTERVAL", 50)
    cfg = make_run_config("dr", "cartpole", 3, 600, tiny_overrides())
    ref = training.run(cfg, other_db_url)

    def stop_at_400(info):
        if info["step"] >= 400:
            raise KeyboardInterrupt

    def stop_at_once(info):
        raise KeyboardInterrupt

    first = training.run(cfg, db_url, progress=stop_at_400)
    store = ResultStore(db_url)
    ck = store.artifact(first.run_id, "checkpoint")
    assert first.status == "KILLED" and ck is not None
    second = training.run(cfg, db_url, progress=stop_at_once)  # killed at its first log: no new checkpoint
    assert second.status == "KILLED" and store.artifact(first.run_id, "checkpoint") == ck
    assert Path(ck[0]).is_file()
    third = training.run(cfg, db_url)
    assert third.status == "COMPLETED" and third.run_id == first.run_id
    assert store.evaluations(third.run_id) == ResultStore(other_db_url).evaluations(ref.run_id)
    assert _metric_rows(db_url, third.run_id) == _metric_rows(other_db_url, ref.run_id)


@pytest.mark.both_databases
def test_run_stopped_before_its_first_checkpoint_finishes(db_url, other_db_url):
    """The bug: a run that flushed rows but died before any checkpoint failed every re-run with a UNIQUE
    violation (rewind only ran when a checkpoint existed).  Now the re-run starts over, exactly."""
    cfg = make_run_config("dr", "cartpole", 2, 300, tiny_overrides())
    ref = training.run(cfg, other_db_url)

    def stop(info):
        if info["step"] >= 120:  # past an episode (rows flushed when KILLED), before the first checkpoint
            raise KeyboardInterrupt

    killed = training.run(cfg, db_url, progress=stop)
    store = ResultStore(db_url)
    assert killed.status == "KILLED" and store.artifact(killed.run_id, "checkpoint") is None
    assert store.metric_series(killed.run_id, "train/episode_return")  # rows the re-run writes again
    res = training.run(cfg, db_url)
    assert res.status == "COMPLETED", res.detail
    assert store.evaluations(res.run_id) == ResultStore(other_db_url).evaluations(ref.run_id)
    assert _metric_rows(db_url, res.run_id) == _metric_rows(other_db_url, ref.run_id)


def test_foreign_checkpoint_in_a_shared_artifacts_root_is_not_resumed(db_url, other_db_url, monkeypatch,
                                                                      tmp_path):
    """Two databases sharing $BCPO_ARTIFACTS: a run never resumes a checkpoint its own DB did not record."""
    monkeypatch.setenv("BCPO_ARTIFACTS", str(tmp_path / "shared"))
    cfg = make_run_config("dr", "cartpole", 3, 300, tiny_overrides())

    def stop(info):
        if info["step"] >= 250:
            raise KeyboardInterrupt

    assert training.run(cfg, other_db_url, progress=stop).status == "KILLED"  # leaves a checkpoint
    res = training.run(cfg, db_url)
    assert res.status == "COMPLETED"
    first_step = ResultStore(db_url).metric_series(res.run_id, "train/episode_return")[0][0]
    assert first_step < 150  # trained from step 0, not from the other database's checkpoint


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


@pytest.mark.parametrize("where", ["eval", "train"])
def test_diverged_policy_fails_the_run_as_a_nan_loss_does(db_url, monkeypatch, where):
    """A policy whose parameters became NaN (``[sac] lr = inf`` did it before configs refused inf) acts
    NaN: its evaluation returns (and training returns) are NaN.  The run ends FAILED with the documented
    non-finite reason, not an IntegrityError on the evaluations' NOT NULL column, raised again from the
    FAILED bookkeeping's flush."""
    from bcpo_cli.algos.base import SACAgent
    from bcpo_cli.evaluation import Rollout

    if where == "eval":  # only the evaluation rollouts diverge
        real = training.evaluate

        def diverged(*a, **kw):
            return [r._replace(episode_return=float("nan")) for r in real(*a, **kw)]

        monkeypatch.setattr(training, "evaluate", diverged)
        assert Rollout._fields  # a NamedTuple: _replace keeps every other field
    else:
        real_act = SACAgent.act
        monkeypatch.setattr(SACAgent, "act", lambda self, o, w, d: real_act(self, o, w, d) * float("nan"))
    _, res = _run(db_url)
    rec = ResultStore(db_url).get_run(str(res.run_id))
    assert res.status == "FAILED" and rec.status == "FAILED", res.detail
    assert "became nan" in rec.failure_reason and "the policy diverged" in rec.failure_reason
    assert "Traceback" not in rec.failure_reason


def test_exception_marks_failed(db_url, monkeypatch):
    def boom(self):
        raise RuntimeError("evaluation exploded")

    monkeypatch.setattr(training.Trainer, "_evaluate", boom)
    _, res = _run(db_url)
    rec = ResultStore(db_url).get_run(str(res.run_id))
    assert rec.status == "FAILED" and "evaluation exploded" in rec.failure_reason


@pytest.mark.both_databases
def test_running_run_is_skipped_unless_its_heartbeat_is_stale(db_url):
    from datetime import timedelta

    from sqlalchemy import update

    from bcpo_cli.store.models import Run
    from bcpo_cli.store.store import STALE_AFTER, utcnow

    cfg = make_run_config("dr", "cartpole", 0, 200, tiny_overrides())
    store = ResultStore(db_url)
    rid, skip = training.register(cfg, store, "cpu")
    assert skip is None
    store.start_run(rid)  # another process is (apparently) training it
    assert training.run(cfg, db_url).status == "SKIPPED"
    with store.engine.begin() as c:  # ... until its heartbeat is older than STALE_AFTER: it died
        c.execute(update(Run).where(Run.id == rid).values(
            heartbeat_at=utcnow() - STALE_AFTER - timedelta(seconds=1)))
    res = training.run(cfg, db_url)
    assert res.status == "COMPLETED" and res.run_id == rid


def test_artifacts_root_is_resolved_to_an_absolute_path_in_order(tmp_path, monkeypatch):
    """--artifacts, else $BCPO_ARTIFACTS, else <db>.artifacts beside a SQLite file, else ./bcpo-artifacts;
    always absolute (it is handed to workers whose working directory differs)."""
    from pathlib import Path

    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("BCPO_ARTIFACTS", raising=False)
    assert training.resolve_artifacts(None, None) == tmp_path / "bcpo-artifacts"
    assert training.resolve_artifacts(None, Path("r.db")) == tmp_path / "r.artifacts"
    monkeypatch.setenv("BCPO_ARTIFACTS", "from-env")
    assert training.resolve_artifacts(None, Path("r.db")) == tmp_path / "from-env"
    assert training.resolve_artifacts("opt", Path("r.db")) == tmp_path / "opt"


RACERS = 3


def _racer(cfg, url: str, artifacts, barrier, out) -> None:
    """A process resuming ``cfg``'s run: it registers (reads the run), waits until every racer has, then
    claims; it reports its result and how often it loaded a checkpoint or rewound the store."""
    touched = {"n": 0}
    real_claim, real_rewind = ResultStore.claim_run, ResultStore.rewind

    def claim_run(self, seen, provenance=None):
        barrier.wait(120)
        return real_claim(self, seen, provenance)

    def rewind(self, run_id, step, **kw):
        touched["n"] += 1
        return real_rewind(self, run_id, step, **kw)

    ResultStore.claim_run, ResultStore.rewind = claim_run, rewind  # type: ignore[method-assign]
    try:
        res = training.run(cfg, url, artifacts=artifacts)
    except BaseException as e:  # reported, so the test fails at once with the reason
        out.put(("ERROR", repr(e), touched["n"]))
        raise
    out.put((res.status, res.detail, touched["n"]))


@pytest.mark.both_databases
def test_processes_racing_to_resume_one_killed_run_one_resumes_the_others_touch_nothing(
        db_url, other_db_url, tmp_path):
    """Three processes resume the same KILLED run at once: one wins the claim and completes it exactly as
    an uninterrupted run; the others return SKIPPED without loading its checkpoint or rewinding it."""
    import multiprocessing as mp

    cfg = make_run_config("dr", "cartpole", 5, 450, tiny_overrides())
    ref = training.run(cfg, other_db_url)
    art = tmp_path / "race-artifacts"

    def stop(info):
        if info["step"] >= 400:
            raise KeyboardInterrupt

    killed = training.run(cfg, db_url, progress=stop, artifacts=art)
    store = ResultStore(db_url)
    assert killed.status == "KILLED" and store.artifact(killed.run_id, "checkpoint") is not None
    ctx = mp.get_context("spawn")
    barrier, out = ctx.Barrier(RACERS), ctx.Queue()
    procs = [ctx.Process(target=_racer, args=(cfg, db_url, art, barrier, out)) for _ in range(RACERS)]
    for p in procs:
        p.start()
    results = sorted(out.get(timeout=300) for _ in procs)
    for p in procs:
        p.join(60)
    assert results == [("COMPLETED", "", 1)] + [("SKIPPED", training.RUNNING_ELSEWHERE, 0)] * (RACERS - 1)
    assert store.get_run(str(killed.run_id)).attempt == 2  # the first run, then one resume
    assert store.evaluations(killed.run_id) == ResultStore(other_db_url).evaluations(ref.run_id)
    assert _metric_rows(db_url, killed.run_id) == _metric_rows(other_db_url, ref.run_id)
    store.close()


@pytest.mark.both_databases
def test_a_stalled_process_whose_run_was_taken_over_stops_and_writes_nothing(
        db_url, other_db_url, monkeypatch, tmp_path):
    """A run's process stalls past the heartbeat limit at step 400 (a suspended laptop, a partitioned
    node) and another process claims the run.  The stalled one, waking, must not write a row, a status or
    a checkpoint for it (its next write raises ``RunLost``): it returns SKIPPED, and the run, resumed by
    its new owner from the last checkpoint, ends exactly as an uninterrupted run."""
    from bcpo_cli.store.models import Run

    monkeypatch.setattr(training, "LOG_INTERVAL", 50)
    cfg = make_run_config("dr", "cartpole", 6, 450, tiny_overrides())
    ref = training.run(cfg, other_db_url)
    art = tmp_path / "stall-artifacts"
    other = ResultStore(db_url)
    seen: dict = {}

    def take_over(info):
        if info["step"] >= 400 and not seen:
            with other.engine.begin() as c:  # the heartbeat stopped long ago, as far as others can tell
                c.execute(Run.__table__.update().where(Run.id == info["run_id"]).values(
                    heartbeat_at=datetime(2000, 1, 1)))
            assert other.claim_run(other.get_run(str(info["run_id"])), {"host": "elsewhere", "pid": 1})
            seen.update(row=other.get_run(str(info["run_id"])), evals=other.evaluations(info["run_id"]),
                        metrics=_metric_rows(db_url, info["run_id"]), files=_files(art))

    lost = training.run(cfg, db_url, progress=take_over, artifacts=art)
    assert lost.status == "SKIPPED" and "taken over by another process" in lost.detail, lost
    assert other.get_run(str(lost.run_id)) == seen["row"]  # still the new owner's RUNNING claim
    assert other.evaluations(lost.run_id) == seen["evals"]
    assert _metric_rows(db_url, lost.run_id) == seen["metrics"]
    assert _files(art) == seen["files"] and any("/state-" in n for n in seen["files"])
    # The new owner (here: a process resuming it once the claim "elsewhere" is stale in turn).
    with other.engine.begin() as c:
        c.execute(Run.__table__.update().where(Run.id == lost.run_id).values(
            heartbeat_at=datetime(2000, 1, 1)))
    done = training.run(cfg, db_url, artifacts=art)
    assert done.status == "COMPLETED"
    assert other.evaluations(done.run_id) == ResultStore(other_db_url).evaluations(ref.run_id)
    assert _metric_rows(db_url, done.run_id) == _metric_rows(other_db_url, ref.run_id)
    other.close()


def test_ctrl_c_after_a_takeover_still_reads_killed(db_url, monkeypatch):
    """Ctrl-C reaching a process whose run was taken over: nothing is written (the KILLED status is
    refused), but the caller still sees KILLED, so a batch stops instead of starting its next run."""
    from bcpo_cli.store.models import Run

    monkeypatch.setattr(training, "LOG_INTERVAL", 50)
    cfg = make_run_config("dr", "cartpole", 10, 450, tiny_overrides())
    other = ResultStore(db_url)

    def take_over_then_ctrl_c(info):
        if info["step"] >= 200:
            with other.engine.begin() as c:
                c.execute(Run.__table__.update().where(Run.id == info["run_id"]).values(
                    heartbeat_at=datetime(2000, 1, 1)))
            assert other.claim_run(other.get_run(str(info["run_id"])), {"host": "elsewhere", "pid": 1})
            raise KeyboardInterrupt

    res = training.run(cfg, db_url, progress=take_over_then_ctrl_c)
    assert res.status == "KILLED" and "taken over" in res.detail, res
    assert other.get_run(str(res.run_id)).status == "RUNNING"  # the new owner's claim, untouched
    other.close()


def _files(root) -> dict[str, bytes]:
    return {str(f.relative_to(root)): f.read_bytes() for f in sorted(root.rglob("*")) if f.is_file()}


@pytest.mark.both_databases
def test_checkpoint_files_of_a_process_that_lost_its_run_are_never_resumed(
        db_url, other_db_url, monkeypatch, tmp_path):
    """The review's scenario: process A passes the fenced flush of a checkpoint, then stalls while writing
    its files.  B takes the run over, resumes the recorded (older) checkpoint and is killed before its
    own first checkpoint.  A wakes, writes its state file, and its fenced record of it is refused.  The
    next resume must use the recorded checkpoint, not A's newer files, and end exactly as an
    uninterrupted run.  (With one ``state.pt`` overwritten in place, it loaded A's state, whose replay
    chunk B had deleted, and the run failed on every re-run.)"""
    from bcpo_cli.store.models import Run

    monkeypatch.setattr(training, "LOG_INTERVAL", 50)
    cfg = make_run_config("dr", "cartpole", 9, 600, tiny_overrides())
    ref = training.run(cfg, other_db_url)
    art = tmp_path / "lost-artifacts"
    store = ResultStore(db_url)
    real_save = training.checkpoint.save
    seen: dict = {}

    def save(obj, path):
        if path.name.startswith("state") and obj["step"] > 300 and not seen:  # A's second checkpoint
            rid = store.list_runs()[0].id
            seen["recorded"] = store.artifact(rid, "checkpoint")
            with store.engine.begin() as c:  # A's heartbeat looks long dead to B
                c.execute(Run.__table__.update().where(Run.id == rid).values(
                    heartbeat_at=datetime(2000, 1, 1)))

            def kill_b(info):
                if info["step"] > seen["recorded"][1]:
                    raise KeyboardInterrupt

            seen["b"] = training.run(cfg, db_url, progress=kill_b, artifacts=art)
        real_save(obj, path)

    monkeypatch.setattr(training.checkpoint, "save", save)
    a = training.run(cfg, db_url, artifacts=art)
    monkeypatch.setattr(training.checkpoint, "save", real_save)
    assert seen["b"].status == "KILLED" and a.status == "SKIPPED", (seen["b"], a)
    assert store.artifact(a.run_id, "checkpoint") == seen["recorded"]  # B never checkpointed
    done = training.run(cfg, db_url, artifacts=art)
    assert done.status == "COMPLETED", done.detail
    assert store.evaluations(done.run_id) == ResultStore(other_db_url).evaluations(ref.run_id)
    assert _metric_rows(db_url, done.run_id) == _metric_rows(other_db_url, ref.run_id)
    assert sorted(_files(art)) == [f"{cfg.config_hash()}/policy.pt"]
    store.close()


def test_a_checkpoint_in_the_format_before_2026_12_15_resumes_exactly(db_url, other_db_url, monkeypatch,
                                                                     tmp_path):
    """Runs killed under the old format (``state.pt`` overwritten in place, chunks ``buffer-<s>-<e>.pt``,
    the directory recorded) still resume, exactly; the first new checkpoint replaces the old files."""
    from bcpo_cli import checkpoint

    monkeypatch.setattr(training, "LOG_INTERVAL", 50)
    cfg = make_run_config("dr", "cartpole", 11, 600, tiny_overrides())
    ref = training.run(cfg, other_db_url)

    def stop(info):
        if info["step"] >= 400:
            raise KeyboardInterrupt

    killed = training.run(cfg, db_url, progress=stop)
    store = ResultStore(db_url)
    path, step = store.artifact(killed.run_id, "checkpoint")
    ckpt = tmp_path / "results.artifacts" / cfg.config_hash()
    state = checkpoint.load(ckpt / Path(path).name)
    for name in state.pop("chunks"):  # rewrite it as the old code wrote it
        (ckpt / name).rename(ckpt / (name.rsplit("-", 1)[0] + ".pt"))
    checkpoint.save(state, ckpt / "state.pt")
    (ckpt / Path(path).name).unlink()
    t = state["buffer_t"]  # a chunk written after the state (the old code's crash case): not part of it
    after = ckpt / f"buffer-{t:09d}-{t + 50:09d}.pt"
    after.write_bytes(b"not a checkpoint: loading it would fail")
    store.set_artifact(killed.run_id, "checkpoint", str(ckpt), step)
    done = training.run(cfg, db_url)
    assert not after.exists()
    assert done.status == "COMPLETED", done.detail
    assert store.evaluations(done.run_id) == ResultStore(other_db_url).evaluations(ref.run_id)
    assert _metric_rows(db_url, done.run_id) == _metric_rows(other_db_url, ref.run_id)
    store.close()


def test_runs_show_sizes_a_checkpoint_with_its_replay_chunks(db_url, monkeypatch, tmp_path):
    import json

    from typer.testing import CliRunner

    from bcpo_cli.cli import app

    monkeypatch.setattr(training, "LOG_INTERVAL", 50)
    cfg = make_run_config("dr", "cartpole", 12, 600, tiny_overrides())

    def stop(info):
        if info["step"] >= 400:
            raise KeyboardInterrupt

    killed = training.run(cfg, db_url, progress=stop)
    r = CliRunner().invoke(app, ["runs", "show", str(killed.run_id), "--json", "--db", db_url])
    (art,) = json.loads(r.output)["artifacts"]
    files = list((tmp_path / "results.artifacts" / cfg.config_hash()).iterdir())
    assert art["kind"] == "checkpoint" and any(f.name.startswith("buffer-") for f in files)
    assert art["bytes"] == sum(f.stat().st_size for f in files) > Path(art["path"]).stat().st_size


def test_code_history_keeps_the_code_of_the_rows_that_remain():
    h = training.code_history
    assert h("", "a", 0) == "a@0"
    assert h("a@0", "a", 400) == "a@0"  # resumed by the same code: nothing new
    assert h("a@0", "b", 400) == "a@0 b@400"
    assert h("a@0 b@400", "c", 300) == "a@0 c@300"  # b's rows after 300 were rewound
    assert h("a@0 b@400", "a", 300) == "a@0"
    assert h("a@0 b@400", "b", 400) == "a@0 b@400"
    assert h("a@0", "b", 0) == "b@0"  # restarted from scratch


def test_a_run_records_the_code_that_trained_it_not_the_code_that_registered_it(db_url, monkeypatch):
    """A run registered by one version, killed, and resumed by another: its row names the code training
    it last, and ``code_history`` the code of each stretch of its rows."""
    def code(commit):
        prov = {"git_commit": commit * 40, "git_dirty": commit == "c", "versions": '{"bcpo-cli": "0"}',
                "host": "h", "device": "cpu"}
        monkeypatch.setattr(training, "provenance", lambda device: prov)

    cfg = make_run_config("dr", "cartpole", 8, 450, tiny_overrides())
    code("a")
    store = ResultStore(db_url)
    rid, _ = training.register(cfg, store, "cpu")  # a driver of version a queues it
    code("b")

    def stop(info):
        if info["step"] >= 400:
            raise KeyboardInterrupt

    assert training.run(cfg, db_url, progress=stop).status == "KILLED"
    assert store.get_run(str(rid)).git_commit == "b" * 40
    assert store.tags(rid)[training.CODE_TAG] == "bbbbbbbbbbbb@0"
    ckpt_step = store.artifact(rid, "checkpoint")[1]
    code("c")
    assert training.run(cfg, db_url).status == "COMPLETED"
    rec = store.get_run(str(rid))
    assert (rec.git_commit, rec.git_dirty) == ("c" * 40, True)
    assert store.tags(rid)[training.CODE_TAG] == f"bbbbbbbbbbbb@0 cccccccccccc+dirty@{ckpt_step}"
    assert 0 < ckpt_step < 400
    store.close()


def test_resume_is_exact_when_the_replay_ring_wrapped(db_url, monkeypatch, tmp_path):
    """Buffer smaller than a checkpoint's new rows (60 < 150): each checkpoint drops the chunks the ring
    has overwritten and its previous state file, the resumed ring matches the reference, and completion
    deletes the checkpoint (temporary files of killed writes included)."""
    monkeypatch.setattr(training, "LOG_INTERVAL", 50)
    ov = tiny_overrides(buffer_size=60)
    cfg = make_run_config("dr", "cartpole", 4, 700, ov)
    ref_url = db_url.replace("results.db", "ref.db")
    ref = training.run(cfg, ref_url)

    def stop(info):
        if info["step"] >= 650:
            raise KeyboardInterrupt

    assert training.run(cfg, db_url, progress=stop).status == "KILLED"
    ckpt = tmp_path / "results.artifacts" / cfg.config_hash()
    path, step = ResultStore(db_url).artifact(1, "checkpoint")
    assert [f.name for f in ckpt.glob("state*")] == [Path(path).name] and step > 450  # 3 checkpoints
    chunks = sorted(ckpt.glob("buffer-*.pt"))
    ends = [int(f.stem.split("-")[2]) for f in chunks]
    assert len(chunks) == 1 and ends[0] > 60  # the older chunks, wholly overwritten, were deleted
    (ckpt / "buffer-000000300-000000450-a1.pt.tmp").write_bytes(b"half a write")  # a killed write's
    res = training.run(cfg, db_url)
    assert res.status == "COMPLETED"
    assert ResultStore(db_url).evaluations(res.run_id) == ResultStore(ref_url).evaluations(ref.run_id)
    assert sorted(f.name for f in ckpt.iterdir()) == ["policy.pt"]


def test_a_process_that_stalls_while_resuming_deletes_none_of_the_new_owners_files(
        db_url, other_db_url, monkeypatch, tmp_path):
    """The review's race: A resumes a run, passes its fenced rewind, and stalls before deleting the files
    its checkpoint does not need.  B takes the run over, checkpoints and is killed.  A wakes: it must not
    delete B's files (a later claim's), and a re-run resumes B's checkpoint (not from step 0)."""
    from bcpo_cli.store.models import Run

    monkeypatch.setattr(training, "LOG_INTERVAL", 50)
    cfg = make_run_config("dr", "cartpole", 13, 600, tiny_overrides())
    ref = training.run(cfg, other_db_url)

    def stop_at(n):
        def stop(info):
            if info["step"] >= n:
                raise KeyboardInterrupt
        return stop

    assert training.run(cfg, db_url, progress=stop_at(250)).status == "KILLED"
    store = ResultStore(db_url)
    rid = store.list_runs()[0].id
    real = training.Trainer._delete_unneeded_files
    seen: dict = {}

    def stalled(self):
        if not seen:
            seen["a"] = True  # B's own resume passes through here too: only A stalls
            with store.engine.begin() as c:  # A's heartbeat looks long dead to B
                c.execute(Run.__table__.update().where(Run.id == rid).values(
                    heartbeat_at=datetime(2000, 1, 1)))
            seen["b"] = training.run(cfg, db_url, progress=stop_at(500))
            seen["recorded"] = store.artifact(rid, "checkpoint")
        real(self)

    monkeypatch.setattr(training.Trainer, "_delete_unneeded_files", stalled)
    a = training.run(cfg, db_url)
    monkeypatch.setattr(training.Trainer, "_delete_unneeded_files", real)
    assert seen["b"].status == "KILLED" and a.status == "SKIPPED", (seen["b"], a)
    assert seen["recorded"][1] > 300 and Path(seen["recorded"][0]).exists()  # B's checkpoint survived
    before = time.time()
    again = training.run(cfg, db_url)
    assert again.status == "COMPLETED"
    with store.engine.connect() as c:  # resumed from B's checkpoint: B's rows up to it were kept
        kept = c.exec_driver_sql("SELECT count(*) FROM metrics WHERE run_id = ? AND step <= ? AND "
                                 "wall_time < ?", (rid, seen["recorded"][1], before)).scalar()
    assert kept > 0
    assert store.evaluations(rid) == ResultStore(other_db_url).evaluations(ref.run_id)
    store.close()


def test_full_disk_during_a_checkpoint_fails_the_run_with_a_clear_reason(db_url, tmp_path):
    """A real ENOSPC (the checkpoint's temporary file is /dev/full): FAILED, reason says so, the store is
    consistent, and once there is space again the re-run completes."""
    cfg = make_run_config("dr", "cartpole", 5, 300, tiny_overrides())
    ckpt = tmp_path / "results.artifacts" / cfg.config_hash()
    # The first checkpoint is at the first episode end after the evaluation at 150 (episodes <= 100 steps).
    full = [ckpt / f"state-{s:09d}-a1.pt.tmp" for s in range(150, 251)]

    def fill_disk(info):  # after the start, whose clean-up would delete these leftovers of a killed write
        if not full[0].is_symlink():
            for f in full:
                f.symlink_to("/dev/full")

    res = training.run(cfg, db_url, progress=fill_disk)
    store = ResultStore(db_url)
    rec = store.get_run(str(res.run_id))
    assert res.status == "FAILED" and rec.status == "FAILED"
    assert "cannot write checkpoints" in rec.failure_reason
    assert "No space left on device" in rec.failure_reason
    assert store.artifact(rec.id, "checkpoint") is None
    assert {e["step"] for e in store.evaluations(rec.id)} == {150}  # flushed before the failed write
    assert sum(not f.is_symlink() for f in full) == 1  # the failed write deleted its temporary file
    for f in full:
        f.unlink(missing_ok=True)
    again = training.run(cfg, db_url)
    assert again.status == "COMPLETED" and again.run_id == rec.id
    assert {e["step"] for e in store.evaluations(rec.id)} == {150, 300}


def test_unwritable_artifacts_dir_fails_at_once(db_url, tmp_path, monkeypatch):
    (tmp_path / "afile").write_text("not a directory")
    monkeypatch.setenv("BCPO_ARTIFACTS", str(tmp_path / "afile" / "ckpts"))
    _, res = _run(db_url)
    rec = ResultStore(db_url).get_run(str(res.run_id))
    assert rec.status == "FAILED" and rec.steps_done == 0
    assert rec.failure_reason.startswith("ArtifactWriteError: cannot write checkpoints in")
    assert "Traceback" not in rec.failure_reason


# -- live windows (acting) == buffer windows (learning), issue 9 ---------------------------------------
def _bcpo_cfg(steps: int = 260):
    ov = {**tiny_overrides(), "algo": {"n_pretrain": 5, "enc_ratio": 0.05, "enc_batch": 16,
                                       "min_recent": 50, "probe_per_context": 4}}
    ov["eval"] = {"interval": 10_000, "episodes": 2, "splits": ["test"]}
    return make_run_config("bcpo", "cartpole", 0, steps, ov)


def test_training_loop_acts_on_the_buffers_window(db_url, monkeypatch):
    """Every window the loop hands to act() for step t equals buffer.get(t, window=k).window (o_t), so
    the encoder acts on exactly the windows it learns from."""
    from bcpo_cli.algos.bcpo import BCPOAgent
    seen: list[tuple[int, torch.Tensor, torch.Tensor]] = []
    hold: dict = {}
    real_act, real_end = BCPOAgent.act, BCPOAgent.on_episode_end

    def act(self, obs, window, deterministic):
        if not deterministic and "buf" in hold:
            seen.append((hold["buf"].t, window.sar.clone(), window.mask.clone()))
        return real_act(self, obs, window, deterministic)

    def on_end(self, ep, buffer):
        hold["buf"] = buffer
        return real_end(self, ep, buffer)

    monkeypatch.setattr(BCPOAgent, "act", act)
    monkeypatch.setattr(BCPOAgent, "on_episode_end", on_end)
    assert training.run(_bcpo_cfg(), db_url).status == "COMPLETED"
    buf = hold["buf"]
    assert len(seen) > 100 and any(m.any() and not m.all() for _, _, m in seen)
    for t, sar, mask in seen:
        w = buf.get(torch.tensor([t]), window=10).window
        assert torch.equal(mask, w.mask) and torch.allclose(sar, w.sar), t


def test_evaluation_acts_on_the_buffers_window(monkeypatch):
    """The batched evaluation's per-env windows equal the windows a replay buffer holding the same
    episodes would give (o_t of each step), including after other envs have finished."""
    from bcpo_cli.algos import ALGOS
    from bcpo_cli.buffer import ReplayBuffer
    from bcpo_cli.envs import TASKS
    from bcpo_cli.evaluation import EvalEnvs, evaluate
    cfg = _bcpo_cfg()
    torch.manual_seed(0)
    agent = ALGOS["bcpo"].build(cfg, TASKS["cartpole"], torch.device("cpu"))
    pool = EvalEnvs("cartpole", None, 60)
    envs = pool.take(3)
    steps: dict[int, list] = {i: [] for i in range(3)}
    for i, env in enumerate(envs):
        real_step = env.step

        def step(a, i=i, real_step=real_step):
            nxt, r, term, trunc, info = real_step(a)
            steps[i].append((np.asarray(a, dtype=np.float64), float(r)))
            return nxt, r, term, trunc or len(steps[i]) >= 15 + 10 * i, info  # staggered ends
        env.step = step
    acts: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor, np.ndarray]] = []
    real_act = agent.act

    def act(obs, window, deterministic):
        a = real_act(obs, window, deterministic)
        acts.append((obs.clone(), window.sar.clone(), window.mask.clone(), a.numpy().copy()))
        return a

    agent.act = act
    rolls = evaluate(agent, pool, np.array([0.6, 1.4, 2.4]), 0, "test", torch.device("cpu"))
    assert len({r.length for r in rolls}) > 1  # envs end at different steps
    t = TASKS["cartpole"]
    per_env: dict[int, list] = {i: [] for i in range(3)}
    live = list(range(3))
    for obs, sar, mask, a in acts:  # rows of each call are the envs still running, in index order
        for j, i in enumerate(live):
            per_env[i].append((obs[j].numpy(), a[j], sar[j], mask[j]))
        live = [i for i in live if len(per_env[i]) < rolls[i].length]
    for i in range(3):
        buf = ReplayBuffer(1000, t.obs_dim, t.act_dim, t.context_dim, "cpu")
        rows = per_env[i]
        for step, (obs, a, _, _) in enumerate(rows):
            buf.add(obs, a, steps[i][step][1], obs, False, np.zeros(t.context_dim), 0)
        for step, (_, _, sar, mask) in enumerate(rows):
            w = buf.get(torch.tensor([step]), window=10).window
            assert torch.equal(mask, w.mask[0]) and torch.allclose(sar, w.sar[0]), (i, step)


def test_bcpo_continuous_cells_and_iw_clip_resume_exactly(db_url, monkeypatch):
    """BCPO on the continuous range with the IW clip on: the online cells, the sampler and the replay
    rows' behaviour log-densities survive a resume (every metric equals the uninterrupted run's)."""
    import math

    from bcpo_cli.algos.bcpo import BCPOAgent
    from conftest import interrupted_and_resumed
    monkeypatch.setattr(training, "LOG_INTERVAL", 50)
    buffers: list = []
    real_end = BCPOAgent.on_episode_end

    def on_end(self, ep, buffer):
        if not buffers or buffers[-1] is not buffer:
            buffers.append(buffer)
        return real_end(self, ep, buffer)

    monkeypatch.setattr(BCPOAgent, "on_episode_end", on_end)
    ov = {**tiny_overrides(), "algo": {"n_pretrain": 5, "enc_ratio": 0.05, "enc_batch": 16, "min_recent": 50,
                                       "probe_per_context": 4, "discrete": False, "ctx_explore": 0.5,
                                       "iw_clip": 0.2}}
    cfg = make_run_config("bcpo", "cartpole", 1, 600, ov)
    ref_url, ref_id, run_id = interrupted_and_resumed(cfg, db_url)
    assert ResultStore(db_url).evaluations(run_id) == ResultStore(ref_url).evaluations(ref_id)
    assert _metric_rows(db_url, run_id) == _metric_rows(ref_url, ref_id)
    n_bin = [v for k, _, v in _metric_rows(ref_url, ref_id) if k == "curriculum/n_bin"]
    assert n_bin[0] == 1 and n_bin == sorted(n_bin) and n_bin[-1] > 1
    assert any(k == "ib/iw_at_bound" for k, _, _ in _metric_rows(ref_url, ref_id))
    ref, resumed = buffers[0], buffers[-1]  # the resumed buffer's early rows came from the checkpoint
    col = ref.column("log_prob")
    assert torch.equal(resumed.data[: resumed.t, col], ref.data[: ref.t, col])
    lp = ref.data[: ref.t, col].squeeze(-1)
    assert torch.allclose(lp[:100], torch.full((100,), -math.log(2.0)))  # warm-up: U[-1, 1]
    assert bool((lp[100:] != 0).all()) and bool(torch.isfinite(lp).all())  # the policy's log-density


def _routing_run(cfg, url, monkeypatch, stop_at=None):
    """Train ``cfg`` with the training env's (terminated, truncated) recorded step by step, and the
    final buffer's ``terminated`` column captured when the run completes."""
    seen: list[tuple[bool, bool]] = []
    captured: dict[str, torch.Tensor] = {}
    real_make, real_finish = training.make_env, training.Trainer._finish_completed

    def make(*a, **k):
        env = real_make(*a, **k)
        step = env.step

        def recorded(action):
            out = step(action)
            seen.append((bool(out[2]), bool(out[3])))
            return out

        env.step = recorded
        return env

    def finish(self):
        b = self.buffer
        captured["terminated"] = b.data[: len(b), b.column("terminated")].squeeze(-1).clone()
        real_finish(self)

    monkeypatch.setattr(training, "make_env", make)
    monkeypatch.setattr(training.Trainer, "_finish_completed", finish)

    def stop(info):
        if stop_at is not None and info["step"] >= stop_at:
            raise KeyboardInterrupt

    res = training.run(cfg, url, progress=stop if stop_at else None, threads=1)
    return res, seen, captured


def test_the_loop_stores_terminated_and_never_a_time_limit_truncation(db_url, monkeypatch):
    """Terminated is not truncated (the brief's spec): the buffer's flag is the env's ``terminated``
    alone, so a time-limit truncation keeps its bootstrap.  A Hopper run with a 40-step limit has both
    (it falls under the warm-up's random actions, or the limit cuts the episode), and a run
    interrupted and resumed from its checkpoint stores the same flags."""
    cfg = make_run_config("dr", "hopper", 0, 400, {**tiny_overrides(), "env": {"max_episode_steps": 40}})
    res, seen, captured = _routing_run(cfg, db_url, monkeypatch)
    assert res.status == "COMPLETED"
    term = np.array([t for t, _ in seen])
    trunc = np.array([u and not t for t, u in seen])
    assert term.sum() >= 3 and trunc.sum() >= 3, (term.sum(), trunc.sum())  # both happen
    stored = captured["terminated"].numpy()
    assert len(stored) == len(seen) == cfg.steps
    assert np.array_equal(stored, term.astype(np.float32))  # a truncation is stored as not terminated
    assert not stored[trunc].any()
    # resumed from a checkpoint taken mid-run: the same flags, the restored rows and the new ones
    other = db_url.replace("results.db", "resumed.db")
    first, _, _ = _routing_run(cfg, other, monkeypatch, stop_at=250)
    assert first.status == "KILLED"
    again, _, resumed = _routing_run(cfg, other, monkeypatch)
    assert again.status == "COMPLETED" and torch.equal(resumed["terminated"], captured["terminated"])


@pytest.mark.parametrize("timed", [False, True], ids=["by-steps", "timed"])
def test_the_loops_schedule_at_non_default_settings(db_url, monkeypatch, timed):
    """What the loop does on which step, at settings whose defaults hide it (Table 4's schedule): no
    update during the warm-up and ``updates_per_step`` (3, not 1) after it; the policy acts only once the
    warm-up is over; each loss row is the mean of the updates since the last log step; each episode's
    return and length rows are the sums of what the env gave, at the step the episode ended; evaluations
    every ``eval.interval`` steps and at the end; the warm-up's uniform actions and their log-density;
    what each episode's info and reset hold; a checkpoint at the first episode end after each evaluation
    but the last (``timed``: at every episode end, the wall-time limit being 0) and a flush of the
    metrics every step when their limit is below 0.  The agent's update is a spy that returns its step;
    the throughput clock is a fake that advances a millisecond a step (so ``time/sps`` is 1,000)."""
    import types

    from bcpo_cli.store.models import Metric

    warmup, steps, interval = 50, 2100, 700
    over = {**tiny_overrides(warmup_steps=warmup, updates_per_step=3),
            "eval": {"interval": interval, "episodes": 1}}
    cfg = make_run_config("dr", "cartpole", 0, steps, over)
    updates: list[int] = []
    acts: list[int] = []
    windows: list = []
    env_steps: list[tuple[float, bool, bool]] = []
    contexts: list[np.ndarray] = []
    resets: list[np.ndarray] = []
    reset_seeds: list[int] = []
    infos: list = []
    saves: list[int] = []
    reported: list[int] = []
    first_sps: list = []
    hold: dict = {}
    real_init, real_make = training.Trainer.__init__, training.make_env
    real_save, real_finish = training.Trainer._save_checkpoint, training.Trainer._finish_completed
    real_flush = training.Trainer._flush
    flushes: list[int] = []

    def init(self, *a, **k):
        real_init(self, *a, **k)
        hold["trainer"] = self
        act, on_end = self.agent.act, self.agent.on_episode_end

        def update(buf, step):
            updates.append(step)
            probe, count = torch.tensor(float(step)), torch.tensor(1.0)
            if 1200 <= step < 1300:  # keys in another order: the sums are kept by name (the slow path)
                return {"loss/count": count, "loss/probe": probe}
            return {"loss/probe": probe, "loss/count": count}

        def spy_act(o, w, deterministic):
            if not deterministic:
                acts.append(self.step)
                windows.append(w)
            return act(o, w, deterministic)

        def spy_end(info, buf):
            infos.append(info)
            return {**on_end(info, buf), "probe/episode_step": info.step}

        self.agent.update, self.agent.act, self.agent.on_episode_end = update, spy_act, spy_end

    def make(*a, **k):
        env = real_make(*a, **k)
        step, reset = env.step, env.reset

        def recorded(action):
            out = step(action)
            env_steps.append((float(out[1]), bool(out[2]), bool(out[3])))
            contexts.append(np.array(env.context, dtype=np.float64))
            return out

        def recorded_reset(**kw):
            out = reset(**kw)
            resets.append(out[0].copy())
            reset_seeds.append(kw["seed"])
            return out

        env.step, env.reset = recorded, recorded_reset
        return env

    def save(self):
        saves.append(self.step)
        real_save(self)

    def finish(self):
        b = self.buffer
        hold["action"] = b.data[: len(b), b.column("act")].clone()
        hold["log_prob"] = b.data[: len(b), b.column("log_prob")].squeeze(-1).clone()
        hold["context"] = b.data[: len(b), b.column("context")].clone()
        real_finish(self)

    monkeypatch.setattr(training.Trainer, "__init__", init)
    monkeypatch.setattr(training.Trainer, "_save_checkpoint", save)
    monkeypatch.setattr(training.Trainer, "_finish_completed", finish)
    def flush(self):
        flushes.append(self.step)
        real_flush(self)

    clock = types.SimpleNamespace(**{k: getattr(time, k) for k in ("monotonic", "time", "sleep")},
                                  perf_counter=lambda: hold["trainer"].step * 1e-3)
    monkeypatch.setattr(training, "time", clock)
    monkeypatch.setattr(training.Trainer, "_flush", flush)
    monkeypatch.setattr(training, "make_env", make)
    if timed:
        monkeypatch.setattr(training, "CHECKPOINT_SECONDS", 0.0)
        monkeypatch.setattr(training, "FLUSH_SECONDS", -1.0)
    def progress(info):
        reported.append(info["step"])
        if info["step"] == warmup + 1:
            first_sps.append(info["sps"])

    res = training.run(cfg, db_url, threads=1, progress=progress)
    assert res.status == "COMPLETED"

    assert updates == [s for s in range(warmup + 1, steps + 1) for _ in range(3)]
    assert acts == list(range(warmup, steps))  # self.step before the step is taken
    assert all(w is None for w in windows)  # DR keeps no window: act is handed none
    # the warm-up's actions are U[-1, 1] with that density's log-prob; DR's policy keeps none (0)
    a, lp = hold["action"], hold["log_prob"]
    assert len(a) == steps and bool((a[:warmup].abs() <= 1).all()) and float(a[:warmup].abs().max()) > 0.8
    assert float(a[:warmup].min()) < -0.5 < 0.5 < float(a[:warmup].max())
    assert torch.equal(lp[:warmup], torch.full((warmup,), -math.log(2.0)))
    assert not lp[warmup:].any()
    # each row stores the context the env ran the step under
    ctx = hold["context"]
    assert torch.equal(ctx, torch.as_tensor(np.stack(contexts), dtype=ctx.dtype))
    assert len({float(c[0]) for c in contexts}) > 1  # several training contexts
    # the progress line: the first update, each log step, each evaluation
    assert {warmup + 1, 1000, 2000, 700, 1400, 2100} <= set(reported)
    assert first_sps[0] == 0.0 and isinstance(first_sps[0], float)  # no rate measured yet: 0, shown "-"
    store = ResultStore(db_url)
    with store.engine.connect() as c:
        from sqlalchemy import select
        rows = c.execute(select(Metric.key, Metric.step, Metric.value).where(Metric.run_id == res.run_id)
                         .order_by(Metric.key, Metric.step)).all()
    store.close()
    by = {}
    for k, s, v in rows:
        by.setdefault(k, []).append((s, v))
    log_steps = [1000, 2000, 2100]
    spans = [(warmup + 1, 1000), (1001, 2000), (2001, 2100)]
    assert by["loss/probe"] == [(s, pytest.approx(np.mean(np.arange(a, b + 1)))) for s, (a, b) in
                                zip(log_steps, spans, strict=True)]
    assert by["loss/count"] == [(s, 1.0) for s in log_steps]  # a mean, not a sum
    assert by["time/sps"] == [(s, pytest.approx(1000.0)) for s in log_steps]
    assert len(flushes) >= steps if timed else len(flushes) < 50

    ends, rets, lens, ret, n = [], [], [], 0.0, 0
    for i, (r, term, trunc) in enumerate(env_steps, start=1):
        ret, n = ret + r, n + 1
        if term or trunc:
            ends.append(i), rets.append(ret), lens.append(n)
            ret, n = 0.0, 0
    assert len(env_steps) == steps and len(ends) >= 21  # 100-step episodes at most
    assert by["train/episode_return"] == [(s, pytest.approx(r)) for s, r in zip(ends, rets, strict=True)]
    assert by["train/episode_length"] == [(s, float(n)) for s, n in zip(ends, lens, strict=True)]
    assert by["probe/episode_step"] == [(s, float(s)) for s in ends]  # the agent's metrics, as given
    assert [(s, v) for s, v in by["train/kappa"]] == [(i.step, float(i.kappa)) for i in infos]
    assert [(i.step, i.length) for i in infos] == list(zip(ends, lens, strict=True))
    assert [i.episode_return for i in infos] == pytest.approx(rets)
    # each episode starts from its own reset (seeded by the episode's index), and the info names it
    assert len(resets) >= len(infos) and len({r.tobytes() for r in resets}) == len(resets)
    assert all(np.array_equal(i.first_obs, r) for i, r in zip(infos, resets, strict=False))
    # seed stream 0, the training episodes' own: the evaluation splits use 1-3 (evaluation.SPLIT_CODES)
    assert reset_seeds == [derive_seed(cfg.seed, 0, e) for e in range(len(reset_seeds))]
    # a checkpoint at the first episode end after each evaluation but the last
    if timed:
        assert saves == [e for e in ends if e < steps]
    else:
        assert saves == [next(e for e in ends if e >= 700), next(e for e in ends if e >= 1400)]
    evals = ResultStore(db_url).evaluations(res.run_id)
    assert sorted({e["step"] for e in evals}) == [700, 1400, 2100]


def _spied_agent(monkeypatch, update=None, on_end=None, act=None):
    """Replace the agent's ``update`` / ``on_episode_end`` / ``act`` once the Trainer has built it, so a
    test sees the loop alone, without the cost of real SAC or encoder steps."""
    real_init = training.Trainer.__init__

    def init(self, *a, **k):
        real_init(self, *a, **k)
        ag = self.agent
        if update is not None:
            ag.update = update
        if on_end is not None:
            ag.on_episode_end = on_end
        if act is not None:
            real = ag.act
            ag.act = lambda o, w, d: act(self, real, o, w, d)

    monkeypatch.setattr(training.Trainer, "__init__", init)


@pytest.mark.parametrize("where", ["loss", "return"])
def test_the_loop_fails_a_run_whose_losses_or_returns_stop_being_finite(db_url, monkeypatch, where):
    """A loss mean that is not finite at a log step, or an episode return that is not, fails the run
    with the key and the step (a spy update makes the loss NaN from step 1,500; a NaN reward, the
    return, in the episode that holds step 1,234)."""
    _spied_agent(monkeypatch, update=lambda buf, step: {
        "loss/probe": torch.tensor(float("nan") if where == "loss" and step > 1500 else 1.0)})
    real_make = training.make_env
    n = {"t": 0}

    def make(*a, **k):
        env = real_make(*a, **k)
        step = env.step

        def poisoned(action):
            o, r, term, trunc, info = step(action)
            n["t"] += 1
            return o, float("nan") if where == "return" and n["t"] == 1234 else r, term, trunc, info

        env.step = poisoned
        return env

    monkeypatch.setattr(training, "make_env", make)
    over = {**tiny_overrides(warmup_steps=50), "eval": {"interval": 5000, "episodes": 1}}
    res = training.run(make_run_config("dr", "cartpole", 0, 3000, over), db_url, threads=1)
    rec = ResultStore(db_url).get_run(str(res.run_id))
    assert res.status == rec.status == "FAILED"
    if where == "loss":
        assert rec.failure_reason.startswith("NonFiniteLoss: loss/probe became nan by step 2000")
    else:
        reason = rec.failure_reason
        assert reason.startswith("NonFiniteLoss: train/episode_return became nan by step "), reason
        assert 1234 <= int(reason.split("by step ")[1].split()[0]) <= 1334  # the end of that episode
        assert "(the policy diverged)" in reason  # what it means, for the user reading `runs show`


def test_the_loop_hands_act_the_current_episodes_window(db_url, monkeypatch):
    """The fast twin of test_training_loop_acts_on_the_buffers_window (no real update or encoder step):
    each window the loop hands to act() at buffer row t is the buffer's own window of row t, reset at
    each episode's start."""
    seen: list[tuple[int, torch.Tensor, torch.Tensor]] = []
    densities: dict[int, float] = {}
    hold: dict = {}

    def act(trainer, real, o, w, deterministic):
        out = real(o, w, deterministic)
        if not deterministic:
            hold["buf"] = trainer.buffer
            seen.append((trainer.buffer.t, w.sar.clone(), w.mask.clone()))
            # the log-density an agent keeps for its action (BCPO's, with iw_clip): the spy's own value
            trainer.agent.behaviour_log_prob = densities[trainer.buffer.t] = -0.5 - 1e-3 * trainer.buffer.t
        return out

    _spied_agent(monkeypatch, update=lambda buf, step: {"loss/probe": torch.tensor(0.0)},
                 on_end=lambda ep, buf: {}, act=act)
    res = training.run(_bcpo_cfg(600), db_url, threads=1)
    assert res.status == "COMPLETED", ResultStore(db_url).get_run(str(res.run_id)).failure_reason
    buf = hold["buf"]
    assert len(seen) == 500 and sum(not m.any() for _, _, m in seen) >= 3  # episode starts: empty
    assert any(m.any() and not m.all() for _, _, m in seen)
    for t, sar, mask in seen:
        w = buf.get(torch.tensor([t]), window=10).window
        assert torch.equal(mask, w.mask) and torch.equal(sar, w.sar), t
    # each row stores the log-density the agent kept for its action (BCPO's importance weights)
    rows = torch.tensor(sorted(densities))
    stored = buf.get(rows).log_prob
    assert torch.equal(stored, torch.tensor([densities[t] for t in sorted(densities)], dtype=stored.dtype))
    assert len(set(stored.tolist())) > 100
