"""A small kill -9 campaign (the full one is scripts/faults.py on sweeps/smoke.toml): one run killed with
SIGKILL during training, inside a checkpoint write, inside a DB write and before its first checkpoint, then
re-run until it completes; it must equal an uninterrupted run row for row, value for value."""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

import faults  # noqa: E402

SWEEP = ('algos = ["dr"]\nenvs = ["cartpole"]\nseeds = 1\nsteps = 400\n'
         '[sac]\nwarmup_steps = 100\nbatch_size = 32\nhidden = [32, 32]\n'
         '[eval]\ninterval = 150\nepisodes = 2\n[env]\nmax_episode_steps = 100\n')


def test_kill9_at_every_kind_of_moment_then_resume_equals_uninterrupted(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    sweep = tmp_path / "s.toml"
    sweep.write_text(SWEEP)
    env = {**os.environ, "PYTHONHASHSEED": "0",
           "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), os.environ.get("PYTHONPATH", "")])}
    env.pop("BCPO_ARTIFACTS", None)
    ref, url, log = f"sqlite:///{tmp_path / 'ref.db'}", f"sqlite:///{tmp_path / 'f.db'}", tmp_path / "log"
    assert faults.invoke(None, ["sweep", "run", str(sweep), "--db", ref, "--workers", "1"], env, log) == 0
    args = ["sweep", "run", str(sweep), "--db", url, "--workers", "1"]
    plan = [faults.Fault("first"), faults.Fault("db", 3), faults.Fault("checkpoint", 2),
            faults.Fault("train", 0.5)]
    codes = [faults.invoke(f, args, env, log) for f in plan]
    assert codes[:3] == [-signal.SIGKILL] * 3, log.read_text()[-3000:]
    if codes[3] != 0:
        assert faults.invoke(None, args, env, log) == 0, log.read_text()[-3000:]
    got = faults.compare(url, ref)
    assert got == faults.Comparison(runs=1, not_completed=0, missing_rows=0, extra_rows=0, duplicate_rows=0,
                                    runs_whose_values_differ=0, eval_rows_differ=0)


# -- a full disk ----------------------------------------------------------------------------------------
import subprocess  # noqa: E402
from contextlib import contextmanager  # noqa: E402

import pytest  # noqa: E402


@contextmanager
def _small_fs(path: Path, size: str = "1m"):
    """A small tmpfs at ``path`` (root only; skipped elsewhere): a disk that really fills."""
    path.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs",
                                            str(path)], capture_output=True).returncode != 0:
        pytest.skip("needs root to mount a small tmpfs (a disk that fills)")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)


def _fill(fs: Path, leave: int) -> Path:
    """Fill ``fs`` until only about ``leave`` bytes are free; return the filler (delete it to free)."""
    filler = fs / "filler"
    with open(filler, "wb") as f:
        free = os.statvfs(fs).f_bavail * os.statvfs(fs).f_frsize
        f.write(b"\0" * max(free - leave, 0))
    return filler


@pytest.mark.parametrize("when,steps", [("checkpoint", 400), ("completion", 140)])
def test_full_disk_fails_the_run_with_the_reason_cleans_up_and_resumes(tmp_path, monkeypatch, when, steps):
    """A full artifacts disk during a checkpoint (after the evaluation at 150) or at completion (a 140-step
    run writes no checkpoint, only its final policy): the run ends FAILED with the reason (not RUNNING, no
    chained traceback), no partial ``*.tmp`` file keeps the disk full, and once space is freed the same
    run completes."""
    from bcpo_cli import training
    from bcpo_cli.experiment import make_run_config
    from bcpo_cli.store import ResultStore
    from conftest import tiny_overrides

    monkeypatch.chdir(tmp_path)
    url = f"sqlite:///{tmp_path / 'r.db'}"  # the database is elsewhere: it can still be written
    cfg = make_run_config("dr", "cartpole", 0, steps, tiny_overrides())
    with _small_fs(tmp_path / "art") as fs:
        filler = _fill(fs, leave=4096)  # the start-up write probe passes, a checkpoint cannot
        res = training.run(cfg, url, artifacts=fs)
        rec = ResultStore(url).get_run(str(res.run_id))
        assert (res.status, rec.status) == ("FAILED", "FAILED"), res.detail
        assert "No space left on device" in rec.failure_reason, rec.failure_reason
        assert "Traceback" not in rec.failure_reason and "\n" not in res.detail
        assert not list(fs.rglob("*.tmp")), "a partial file keeps the disk full"
        filler.unlink()
        again = training.run(cfg, url, artifacts=fs)
        assert again.status == "COMPLETED", again.detail


def _main(args: list[str], env: dict[str, str] | None = None, patch: str = "") -> subprocess.CompletedProcess:
    """The console script (``cli.main``, where an error no command foresaw becomes one line), with
    ``patch`` run first in the same process."""
    code = f"import sys\n{patch}\nfrom bcpo_cli.cli import main\nsys.argv = ['bcpo', *{args!r}]\nmain()\n"
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env={**os.environ, **(env or {})}, cwd=ROOT)


EXAMPLE = ROOT / "results.db.example"


@pytest.mark.parametrize("what", ["all", "figure", "prune"])
def test_an_output_disk_without_room_is_refused_before_anything_is_written(tmp_path, what):
    """The writability check writes real bytes and asks for the room the command needs: a 0-byte probe
    was created on a full disk too, and `report --all` then stopped after 29 files."""
    with _small_fs(tmp_path / "out", "2m") as fs:
        _fill(fs, leave=256 * 1024)
        before = sorted(p.name for p in fs.iterdir())
        args = {"all": ["report", "--all", "--out", str(fs / "rep")],
                "figure": ["report", "--figure", "stress", "--out", str(fs / "s.png")],
                "prune": ["runs", "prune", "--out", str(fs / "p.db")]}[what]
        r = _main([*args, "--db", str(EXAMPLE)])
        assert r.returncode == 2 and "MB free and this writes up to" in r.stderr, r.stderr
        assert sorted(p.name for p in fs.iterdir()) == before


def test_a_disk_that_fills_during_report_all_is_one_line_and_a_rerun_replaces_the_leftovers(tmp_path):
    """Past the check (the room asked for is made small here), the disk fills halfway: one line, exit 1,
    no traceback; the manifest, written first, lists every file, so once space is freed the same command
    replaces what was left instead of refusing it as someone else's."""
    with _small_fs(tmp_path / "out", "3m") as fs:
        filler = _fill(fs, leave=900 * 1024)  # room for the tables, not for every figure
        out = fs / "rep"
        args = ["report", "--all", "--out", str(out), "--db", str(EXAMPLE)]
        small = "import bcpo_cli.outputs as o; o.REPORT_BYTES = 64 * 1024"  # past the check, on 3 MB
        r = _main(args, patch=small)
        assert r.returncode == 1, r.stderr
        assert "No space left on device" in r.stderr and "Traceback" not in r.stderr, r.stderr
        assert "a bug in bcpo-cli" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
        listed = (out / ".bcpo-report").read_text()
        left = [p.name for p in out.iterdir() if p.name != ".bcpo-report"]
        assert left and all(f"{n}\n" in listed for n in left), (left, listed)
        assert not [n for n in left if n.endswith(".tmp") or ".tmp." in n]
        filler.unlink()
        again = _main(args, patch=small)
        assert again.returncode == 0, again.stderr
        assert (out / "index.html").is_file()


def test_a_full_database_disk_before_training_fails_the_run_with_the_reason_and_resumes(tmp_path):
    """Only the database on the full filesystem: its claim cannot be written.  The run's result says so
    (exit 1, no traceback), nothing is trained, and once space is freed the same command completes it."""
    tiny = tmp_path / "tiny.toml"
    tiny.write_text("[sac]\nwarmup_steps = 50\nbatch_size = 16\nhidden = [16]\n"
                    "[eval]\ninterval = 100\nepisodes = 1\n")
    with _small_fs(tmp_path / "db", "2m") as fs:
        filler = _fill(fs, leave=200 * 1024)
        args = ["train", "--algo", "dr", "--env", "cartpole", "--steps", "300", "--config", str(tiny),
                "--db", f"sqlite:///{fs / 'r.db'}", "--artifacts", str(tmp_path / "art")]
        r = _main(args, env={"COLUMNS": "200"})
        assert r.returncode == 1, r.stdout + r.stderr
        assert "Traceback" not in r.stdout + r.stderr
        assert "could not be written before training began" in " ".join(r.stdout.split())
        filler.unlink()
        again = _main(args, env={"COLUMNS": "200"})
        assert again.returncode == 0 and "COMPLETED" in again.stdout, again.stdout + again.stderr
