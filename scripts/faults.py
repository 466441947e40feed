"""kill -9 fault injection: crash `bcpo sweep run` at chosen moments, re-run it until everything completes,
then check the result against an uninterrupted run of the same sweep.

Fault kinds (one per ``bcpo`` invocation; the process is killed with SIGKILL, so nothing of ours runs):

- ``train N``       an outside ``kill -9`` N seconds (float) after this invocation's run is training (its
                    row is RUNNING with our pid and steps done): a random moment of the loop;
- ``checkpoint K``  inside the K-th checkpoint file write (a replay chunk or the state), after half its
                    bytes are on disk;
- ``db K``          inside the K-th metrics/evaluations write, after its INSERTs ran, before COMMIT;
- ``first``         right after a run's first rows are committed, before that run has any checkpoint
                    (the "dies before its first checkpoint" bug of issue 10).

The in-process kinds are installed by this script, which then runs the real CLI in the same process
(``--workers 1``: runs are trained inline, so the hooks see them).  Usage::

    python scripts/faults.py campaign sweeps/smoke.toml --dir /tmp/faults --points 24 [--short 450]
    python scripts/faults.py inject db 3 -- sweep run sweeps/smoke.toml --db sqlite:///x.db --workers 1

``campaign`` prints a JSON summary (points, runs, missing / duplicate rows, runs whose values differ) and
exits 1 if anything differs.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import random
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

KINDS = ("train", "checkpoint", "db", "first")


@dataclass(frozen=True)
class Fault:
    kind: str
    arg: float = 0.0

    def argv(self) -> list[str]:
        return [self.kind] + ([] if self.kind == "first" else [str(self.arg)])


# -- the in-process hooks ---------------------------------------------------------------------------------
def _die() -> None:
    os.kill(os.getpid(), signal.SIGKILL)


def install(kind: str, k: int) -> None:
    """Patch the library so that this process SIGKILLs itself at the K-th occurrence of ``kind``."""
    from bcpo_cli import checkpoint
    from bcpo_cli.store import ResultStore

    calls = {"n": 0}
    if kind == "checkpoint":
        real_save = checkpoint.save

        def save(obj, path):
            calls["n"] += 1
            if calls["n"] < k:
                return real_save(obj, path)
            import torch

            buf = io.BytesIO()
            torch.save(checkpoint.encode(obj), buf)
            data = buf.getvalue()
            with open(path.with_name(path.name + ".tmp"), "wb") as f:
                f.write(data[: len(data) // 2])
                f.flush()
                os.fsync(f.fileno())
            _die()

        checkpoint.save = save
    elif kind in ("db", "first"):
        real_record = ResultStore.record

        @contextmanager
        def dying_write(self):
            with self.engine.connect().execution_options(bcpo_write=True) as conn, conn.begin():
                yield conn
                _die()  # the INSERTs ran; COMMIT never happens

        def record(self, run_id, metrics=(), evals=(), steps_done=None, **kw):
            if kind == "db":
                calls["n"] += 1
                if calls["n"] >= k:
                    self._write = dying_write.__get__(self)
                return real_record(self, run_id, metrics, evals, steps_done, **kw)
            real_record(self, run_id, metrics, evals, steps_done, **kw)
            if steps_done and self.artifact(run_id, "checkpoint") is None:
                _die()

        ResultStore.record = record
    else:
        raise SystemExit(f"unknown in-process fault {kind!r}; valid: checkpoint, db, first")


# -- one invocation -----------------------------------------------------------------------------------------
def _wait_training(p: subprocess.Popen | _Forked, url: str, timeout: float = 600) -> None:
    """Until a run of process ``p`` is RUNNING with steps done (or ``p`` exits)."""
    from bcpo_cli.store import ResultStore

    t0 = time.time()
    while p.poll() is None and time.time() - t0 < timeout:
        try:
            store = ResultStore(url, migrate=False)
            recs = store.list_runs(status="RUNNING")
            store.close()
        except Exception:  # not created yet
            recs = []
        if any(r.pid == p.pid and r.steps_done > 0 for r in recs):
            return
        time.sleep(0.2)


class _Forked:
    """A forked child running the CLI (``Popen``'s poll / wait / send_signal, for ``invoke``)."""

    def __init__(self, pid: int) -> None:
        self.pid, self.returncode = pid, None

    def _reap(self, flags: int) -> int | None:
        if self.returncode is None:
            pid, status = os.waitpid(self.pid, flags)
            if pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def poll(self) -> int | None:
        return self._reap(os.WNOHANG)

    def wait(self, timeout: float | None = None) -> int:
        t0 = time.time()
        while timeout is not None and self.poll() is None:
            if time.time() - t0 > timeout:
                raise subprocess.TimeoutExpired(str(self.pid), timeout)
            time.sleep(0.1)
        return self._reap(0)  # type: ignore[return-value]

    def send_signal(self, sig: int) -> None:
        os.kill(self.pid, sig)


def _fork(fault: Fault | None, bcpo_args: Sequence[str], out: Any) -> _Forked:
    """Fork this (already imported) process to run the CLI: no interpreter start-up per invocation,
    which on a busy machine is most of a short run's cost.  The child installs the fault's hook."""
    from bcpo_cli.cli import app

    pid = os.fork()
    if pid:
        return _Forked(pid)
    code = 1
    try:
        os.dup2(out.fileno(), 1)
        os.dup2(out.fileno(), 2)
        if fault is not None and fault.kind != "train":
            install(fault.kind, int(fault.arg))
        app(list(bcpo_args), prog_name="bcpo", standalone_mode=True)
        code = 0
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else 1
    finally:
        os._exit(code)


def invoke(fault: Fault | None, bcpo_args: Sequence[str], env: dict[str, str], log: Path,
           fork: bool = False) -> int:
    """Run ``bcpo ARGS`` (with ``fault``); return its exit code (-9 when it was killed).  ``fork``: in a
    fork of this process (which must not have started threads), else in a new interpreter."""
    if fork:
        with open(log, "ab") as out:
            out.write(f"\n$ (fork) {fault} bcpo {' '.join(bcpo_args)}\n".encode())
            out.flush()
            p = _fork(fault, bcpo_args, out)
            if fault is not None and fault.kind == "train":
                _wait_training(p, bcpo_args[bcpo_args.index("--db") + 1])
                try:
                    p.wait(timeout=fault.arg)
                except subprocess.TimeoutExpired:
                    p.send_signal(signal.SIGKILL)
            return p.wait()
    if fault is None or fault.kind == "train":
        cmd = [sys.executable, "-m", "bcpo_cli", *bcpo_args]
    else:
        cmd = [sys.executable, __file__, "inject", *fault.argv(), "--", *bcpo_args]
    with open(log, "ab") as out:
        out.write(f"\n$ {' '.join(cmd)}\n".encode())
        out.flush()
        p = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=env)
        if fault is not None and fault.kind == "train":
            _wait_training(p, bcpo_args[bcpo_args.index("--db") + 1])
            try:
                p.wait(timeout=fault.arg)
            except subprocess.TimeoutExpired:
                p.send_signal(signal.SIGKILL)
        return p.wait()


# -- comparing two stores ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Comparison:
    runs: int
    not_completed: int
    missing_rows: int
    extra_rows: int
    duplicate_rows: int
    runs_whose_values_differ: int
    eval_rows_differ: int


def compare(url: str, ref_url: str) -> Comparison:
    """Per config hash: status, metric rows (except wall-clock ``time/*``) and evaluation rows."""
    from sqlalchemy import func, select

    from bcpo_cli.store import ResultStore
    from bcpo_cli.store.models import Metric

    got, ref = ResultStore(url), ResultStore(ref_url)

    def metrics(store: ResultStore, rid: int) -> dict[tuple[str, int], float | None]:
        with store.engine.connect() as c:
            q = select(Metric.key, Metric.step, Metric.value).where(
                Metric.run_id == rid, ~Metric.key.startswith("time/"))
            return {(k, s): v for k, s, v in c.execute(q)}

    with got.engine.connect() as c:
        dup = c.execute(select(func.count()).select_from(
            select(Metric.run_id).group_by(Metric.run_id, Metric.key, Metric.step)
            .having(func.count() > 1).subquery())).scalar()
    runs = not_done = missing = extra = differ = eval_differ = 0
    for r in ref.list_runs():
        runs += 1
        mine = got.find_run(r.config_hash)
        if mine is None or mine.status != "COMPLETED":
            not_done += 1
            continue
        a, b = metrics(got, mine.id), metrics(ref, r.id)
        missing += len(b.keys() - a.keys())
        extra += len(a.keys() - b.keys())
        values_differ = any(a[k] != b[k] for k in a.keys() & b.keys())
        evals_differ = got.evaluations(mine.id) != ref.evaluations(r.id)
        differ += int(values_differ or evals_differ)
        eval_differ += int(evals_differ)
    got.close()
    ref.close()
    return Comparison(runs, not_done, missing, extra, int(dup or 0), differ, eval_differ)


# -- the campaign -----------------------------------------------------------------------------------------
def plan(points: int, seed: int, max_delay: float) -> list[Fault]:
    """``points`` faults cycling through the kinds, with random arguments."""
    rng = random.Random(seed)
    out = []
    for i in range(points):
        kind = KINDS[i % len(KINDS)]
        arg = {"train": round(rng.uniform(0.0, max_delay), 1), "checkpoint": rng.randint(1, 3),
               "db": rng.randint(1, 6), "first": 0}[kind]
        out.append(Fault(kind, arg))
    return out


SHORT = ("steps = {steps}\n[sac]\nwarmup_steps = 100\nbatch_size = 32\nhidden = [32, 32]\n"
         "[eval]\ninterval = 150\nepisodes = 2\n[env]\nmax_episode_steps = 100\n")


def shorten(sweep: str, out: Path, steps: int, skip: Sequence[str] = (), envs: Sequence[str] = ()) -> str:
    """The sweep's cells (same algorithms but ``skip``, tasks, seeds) with short runs, small networks."""
    import tomllib

    raw = tomllib.loads(Path(sweep).read_text())
    algos = [a for a in raw["algos"] if a not in skip]
    envs = [e for e in raw["envs"] if not envs or e in envs]
    out.write_text(f"algos = {json.dumps(algos)}\nenvs = {json.dumps(envs)}\n"
                   f"seeds = {json.dumps(raw.get('seeds', 1))}\n" + SHORT.format(steps=steps))
    return str(out)


def campaign(sweep: str, work: Path, points: int, seed: int, max_delay: float, max_reruns: int,
             ref_url: str | None, short: int = 0, skip: Sequence[str] = (), envs: Sequence[str] = (),
             fork: bool = False) -> dict:
    work.mkdir(parents=True, exist_ok=True)
    if short:
        sweep = shorten(sweep, work / "sweep-short.toml", short, skip, envs)
    url = f"sqlite:///{work / 'faulted.db'}"
    env = {**os.environ, "PYTHONHASHSEED": "0"}
    env.pop("BCPO_ARTIFACTS", None)
    log = work / "log.txt"
    t0 = time.time()
    if ref_url is None:
        ref_url = f"sqlite:///{work / 'reference.db'}"
        rc = invoke(None, ["sweep", "run", sweep, "--db", ref_url, "--workers", "1"], env, log)
        if rc != 0:
            raise SystemExit(f"the uninterrupted reference sweep failed (exit {rc}); see {log}")
    t_ref = time.time() - t0
    args = ["sweep", "run", sweep, "--db", url, "--workers", "1"]
    kills: list[dict] = []
    for f in plan(points, seed, max_delay):
        rc = invoke(f, args, env, log, fork)
        kills.append({**asdict(f), "exit": rc})
        if rc == 0:  # the sweep finished before this fault could fire
            break
    reruns = 0
    while reruns < max_reruns:
        reruns += 1
        if invoke(None, args, env, log, fork) == 0:
            break
    result = asdict(compare(url, ref_url))
    result.update(sweep=sweep, points=sum(k["exit"] == -signal.SIGKILL for k in kills),
                  points_by_kind={k: sum(x["kind"] == k and x["exit"] == -signal.SIGKILL for x in kills)
                                  for k in KINDS},
                  invocations=len(kills) + reruns, clean_reruns=reruns, reference_seconds=round(t_ref),
                  seconds=round(time.time() - t0), faults=kills)
    (work / "result.json").write_text(json.dumps(result, indent=1))
    return result


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "inject":
        sep = argv.index("--")
        kind, *rest = argv[1:sep]
        install(kind, int(float(rest[0])) if rest else 0)
        from bcpo_cli.cli import app

        return app(argv[sep + 1:], prog_name="bcpo", standalone_mode=True) or 0
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("campaign", help="kill -9 a sweep at many points, re-run, compare")
    c.add_argument("sweep")
    c.add_argument("--dir", type=Path, required=True, help="work directory (databases, log, result)")
    c.add_argument("--points", type=int, default=24)
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--max-delay", type=float, default=20.0, help="longest delay of a `train` kill (s)")
    c.add_argument("--max-reruns", type=int, default=5)
    c.add_argument("--reference", help="URL of an existing uninterrupted run of the same sweep")
    c.add_argument("--short", type=int, default=0, metavar="STEPS",
                   help="run the sweep's cells for STEPS steps with small networks (a busy machine)")
    c.add_argument("--skip-algos", nargs="*", default=[], help="with --short: leave these algorithms out")
    c.add_argument("--envs", nargs="*", default=[], help="with --short: only these tasks")
    c.add_argument("--fork", action="store_true",
                   help="run each invocation in a fork of this process (no interpreter start-up)")
    k = sub.add_parser("compare", help="compare a faulted store with an uninterrupted one")
    k.add_argument("url")
    k.add_argument("reference")
    a = ap.parse_args(argv)
    if a.cmd == "compare":
        cmp = asdict(compare(a.url, a.reference))
        print(json.dumps(cmp, indent=1))
        return 1 if any(v for k, v in cmp.items() if k != "runs") else 0
    res = campaign(a.sweep, a.dir, a.points, a.seed, a.max_delay, a.max_reruns, a.reference, a.short,
                   a.skip_algos, a.envs, a.fork)
    print(json.dumps({k: v for k, v in res.items() if k != "faults"}, indent=1))
    bad = res["not_completed"] or res["missing_rows"] or res["extra_rows"] or res["duplicate_rows"] \
        or res["runs_whose_values_differ"]
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
