"""A real `bcpo train` process: SIGTERM and Ctrl-C (SIGINT to the process group) mark every run KILLED
and exit 130 (exact resume itself is tested in test_training.py and test_contract.py)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from bcpo_cli.store import ResultStore

CONFIG = ('[sac]\nwarmup_steps = 50\nbatch_size = 16\nhidden = [16, 16]\n'
          '[eval]\ninterval = 200\nepisodes = 1\n[env]\nmax_episode_steps = 100\n')


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # what a script's `cmd &` does to a background job


def _start(tmp_path, seeds: int, workers: int, background: bool = False) -> tuple[subprocess.Popen, str]:
    (tmp_path / "c.toml").write_text(CONFIG)
    url = f"sqlite:///{tmp_path / 'r.db'}"
    cmd = [sys.executable, "-m", "bcpo_cli", "train", "--algo", "dr", "--env", "cartpole",
           "--steps", "200000", "--seeds", str(seeds), "--workers", str(workers),
           "--config", str(tmp_path / "c.toml"), "--db", url]
    p = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         start_new_session=True, preexec_fn=_ignore_sigint if background else None)
    return p, url


def _wait_running(url: str, n: int, timeout: float = 600) -> None:
    # A wait, not a timed assert: two spawned workers importing torch on a loaded 2-core box took over
    # the old 120 s in one CI run (issue 22's closing note); 600 s only bounds a hang.
    t0 = time.time()
    while time.time() - t0 < timeout:
        try:
            recs = ResultStore(url).list_runs(status="RUNNING")
        except Exception:
            recs = []
        if len(recs) == n and all(r.steps_done >= 200 for r in recs):
            return
        time.sleep(0.5)
    raise AssertionError("runs did not start")


@pytest.mark.parametrize("sig, seeds, workers, background", [
    (signal.SIGTERM, 1, 1, False), (signal.SIGTERM, 2, 2, False), (signal.SIGINT, 2, 2, False),
    (signal.SIGTERM, 4, 2, False), (signal.SIGINT, 4, 2, False), (signal.SIGINT, 4, 2, True),
    (signal.SIGINT, 1, 1, True)])
def test_signal_marks_killed(tmp_path, sig, seeds, workers, background):
    """With more runs than workers, the runs not yet started stay QUEUED: a worker whose run was
    interrupted takes no further run (the pool has already queued one for it).  ``background``: the
    command started with SIGINT ignored, as a script's ``cmd &`` starts it; a SIGINT to its process group
    must still stop the batch (it used to stop only the runs in flight while the next cells started)."""
    p, url = _start(tmp_path, seeds, workers, background)
    started = min(seeds, workers)
    try:
        _wait_running(url, started)
        if sig == signal.SIGINT:
            os.killpg(p.pid, signal.SIGINT)  # what Ctrl-C in a terminal does
        else:
            p.send_signal(sig)
        out, _ = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode == 130, out.decode()
    recs = sorted(ResultStore(url).list_runs(), key=lambda r: r.id)
    assert [r.status for r in recs] == ["KILLED"] * started + ["QUEUED"] * (seeds - started)
    assert all("interrupted" in (r.failure_reason or "") for r in recs[:started])


def test_kill9_of_the_parent_leaves_no_orphans_and_the_runs_resume(tmp_path):
    """`kill -9` of `bcpo` itself: its workers notice (they poll their parent), mark their runs KILLED and
    exit within seconds; the runs are resumable at once."""
    from bcpo_cli.store.store import pid_alive

    p, url = _start(tmp_path, 2, 2)
    try:
        _wait_running(url, 2)
        pids = [r.pid for r in ResultStore(url).list_runs()]
        assert all(pids) and p.pid not in pids  # trained in worker processes, pids recorded
        os.kill(p.pid, signal.SIGKILL)
        p.communicate(timeout=30)
        t0 = time.time()
        while any(pid_alive(q) for q in pids) and time.time() - t0 < 30:
            time.sleep(0.2)
        assert not any(pid_alive(q) for q in pids), "workers outlived their parent"
        recs = ResultStore(url).list_runs()
        assert [r.status for r in recs] == ["KILLED"] * 2
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)


def test_ctrl_c_inside_a_long_inner_phase_stops_at_once_and_resumes_exactly(tmp_path, monkeypatch):
    """A SIGINT during BCPO's inner phase (a minute or more per episode end at enc_ratio 20) stops the run
    within KEEPALIVE_EVERY encoder steps, not at the phase's end; the re-run resumes from the last
    checkpoint and ends equal to an uninterrupted run."""
    import signal as sig

    from bcpo_cli import training
    from bcpo_cli.algos import bcpo as bcpo_mod
    from bcpo_cli.experiment import make_run_config
    from conftest import tiny_overrides
    from test_training import _metric_rows

    cfg = make_run_config("bcpo", "cartpole", 0, 500, {**tiny_overrides(), "algo": {"enc_ratio": 4.0}})
    ref = training.run(cfg, f"sqlite:///{tmp_path}/ref.db")
    assert ref.status == "COMPLETED"
    done: list[int] = []
    real_step = bcpo_mod.BCPOAgent.ib_step

    def step(self, b, at, w=None):
        done.append(at)
        if len(done) == 300:  # inside the pre-training phase: min(2000, 4 x 100 warm-up rows) = 400 steps
            os.kill(os.getpid(), sig.SIGINT)
        return real_step(self, b, at, w)

    monkeypatch.setattr(bcpo_mod.BCPOAgent, "ib_step", step)
    url = f"sqlite:///{tmp_path}/results.db"
    r = training.run(cfg, url)
    assert r.status == "KILLED"
    assert 300 <= len(done) < 300 + bcpo_mod.KEEPALIVE_EVERY  # stopped mid-phase, not at its end
    monkeypatch.setattr(bcpo_mod.BCPOAgent, "ib_step", real_step)
    again = training.run(cfg, url)
    assert again.status == "COMPLETED" and again.run_id == r.run_id
    assert _metric_rows(url, r.run_id) == _metric_rows(f"sqlite:///{tmp_path}/ref.db", ref.run_id)


def test_kill9_of_one_worker_marks_its_run_killed_and_the_sibling_completes(tmp_path):
    """What the OOM killer does: SIGKILL to one worker of `bcpo train --seeds 2`.  The parent marks that
    run KILLED with the reason, the sibling trains on to COMPLETED (a process pool broke, terminated it
    and raised BrokenProcessPool), the exit code says a run was killed, and a re-run completes both."""
    (tmp_path / "c.toml").write_text(CONFIG)
    url = f"sqlite:///{tmp_path / 'r.db'}"
    cmd = [sys.executable, "-m", "bcpo_cli", "train", "--algo", "dr", "--env", "cartpole", "--steps", "3000",
           "--seeds", "2", "--workers", "2", "--config", str(tmp_path / "c.toml"), "--db", url]
    p = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         start_new_session=True)
    try:
        _wait_running(url, 2)
        victim, sibling = ResultStore(url).list_runs()
        os.kill(victim.pid, signal.SIGKILL)
        out, _ = p.communicate(timeout=600)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    text = out.decode()
    assert "BrokenProcessPool" not in text and "Traceback" not in text, text
    assert p.returncode == 130, text
    store = ResultStore(url)
    dead, alive = store.get_run(str(victim.id)), store.get_run(str(sibling.id))
    assert (dead.status, alive.status) == ("KILLED", "COMPLETED"), text
    assert "killed by SIGKILL" in dead.failure_reason
    again = subprocess.run(cmd, cwd=tmp_path, capture_output=True, timeout=600)
    assert again.returncode == 0, again.stdout.decode()[-2000:]
    assert [r.status for r in ResultStore(url).list_runs()] == ["COMPLETED", "COMPLETED"]
