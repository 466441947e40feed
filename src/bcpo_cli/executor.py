"""Running many runs: inline, in local worker processes, or on a Ray cluster.  Executors see runs as
configs and results only; every run writes its own rows to the store.

Local parallelism is one process per worker; each run takes ``cores // runs training on this host``
threads unless ``threads`` fixes it (``bcpo_cli.cores``): on this 2-core box independent processes scale
about 1.9x while vector envs and extra threads oversubscribe (shared/research/perf-anchors.md), and the
last run of a batch gets the cores the finished ones freed.  Processes are spawned (never forked) so
torch and MuJoCo start clean.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing as mp
import os
import queue
import signal
import socket
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy.engine import make_url

from .config import RunConfig
from .cores import host_cores
from .store import ResultStore, validate_url
from .training import Progress, RunResult, run

ResultCallback = Callable[[RunResult], None]


def sqlite_file(url: str) -> bool:
    """Whether ``url`` is a SQLite *file* (which only one machine, and here one writer, may use)."""
    u = make_url(validate_url(url))
    return u.get_backend_name() == "sqlite" and u.database not in (None, "", ":memory:")


TWO_THREAD_SPEEDUP = 1.3
"""One run on two threads against one thread (a training loop on this 2-core CPU: ~250 vs ~190
env-steps/s on Hopper, issue 11), the model behind ``default_workers``."""


def makespan(n_runs: int, workers: int, cores: int, speedup: float = TWO_THREAD_SPEEDUP) -> float:
    """Time, in single-thread run lengths, of ``n_runs`` equal runs on ``workers`` processes sharing
    ``cores`` (``bcpo_cli.cores``): a round of k >= cores runs takes k / cores; a final round of fewer
    runs than cores gives each the spare threads, worth ``speedup`` per doubling."""
    t, left = 0.0, n_runs
    while left > 0:
        k = min(workers, left)
        t += k / cores if k >= cores else 1.0 / speedup ** math.log2(cores // k)
        left -= k
    return t


def default_workers(n_runs: int, cores: int | None = None) -> int:
    """Worker processes for ``n_runs`` runs: the count between ``cores`` and ``2 cores`` whose
    ``makespan`` is least (the fewest on a tie, for memory).  Five seeds on two cores take 3 workers:
    rounds of 3 then 2 keep both cores busy to the end, where 2 workers leave the fifth run alone
    (2 x 1 + 1 / 1.3 = 2.77 run lengths against 1.5 + 1 = 2.5)."""
    c = cores or host_cores()
    if n_runs <= c:
        return max(1, n_runs)
    return min(range(c, min(n_runs, 2 * c) + 1), key=lambda w: (makespan(n_runs, w, c), w))


def run_inline(
    cfgs: Sequence[RunConfig], url: str, device: str, progress: Progress | None,
    on_result: ResultCallback | None = None, *, artifacts: Path, threads: int | None = None,
) -> list[RunResult]:
    out = []
    for cfg in cfgs:
        r = run(cfg, url, device=device, progress=progress, artifacts=artifacts, threads=threads)
        out.append(r)
        if on_result:
            on_result(r)
        if r.status == "KILLED":
            break
    return out


_QUEUE: Any = None
_ORPHANED = threading.Event()
PARENT_POLL_SECONDS = 0.5
"""How often a worker checks that the ``bcpo`` process that started it is still alive."""


def _init_worker(q: Any, parent_pid: int, stopping: Any = None) -> None:
    global _QUEUE, _STOPPING
    _QUEUE, _STOPPING = q, stopping
    threading.Thread(target=_watch_parent, args=(parent_pid,), daemon=True).start()


def _watch_parent(parent_pid: int) -> None:
    """No orphans: when the parent dies (``kill -9`` included, which it cannot forward), stop the run the
    way SIGTERM does (KILLED at the next env step, resumable) and let the worker exit."""
    while os.getppid() == parent_pid:
        time.sleep(PARENT_POLL_SECONDS)
    _ORPHANED.set()
    os.kill(os.getpid(), signal.SIGTERM)


def _put(info: dict[str, Any]) -> None:
    try:
        _QUEUE.put_nowait(info)
    except Exception:  # a full or closed queue must never stop training
        pass


class BatchInterrupted(RuntimeError):
    """A worker whose run was interrupted refuses the runs the pool had already queued for it."""


_INTERRUPTED = threading.Event()
_STOPPING: Any = None
"""The parent's ``multiprocessing.Event``: set once the batch is being stopped (Ctrl-C, SIGTERM)."""


def _batch_stopping() -> bool:
    if _STOPPING is None:
        return False
    # After its own run was interrupted, a worker waits briefly for the parent's verdict: a Ctrl-C
    # reaches worker and parent at once, while a signal sent to this worker alone stops only its run.
    return bool(_STOPPING.is_set() or (_INTERRUPTED.is_set() and _STOPPING.wait(2.0)))


def _work(cfg: RunConfig, url: str, device: str, threads: int | None, artifacts: Path) -> RunResult:
    if _ORPHANED.is_set():
        os._exit(0)  # nobody is left to take the result: do not start another run
    if _batch_stopping():
        # A process started just as the batch was being stopped: it takes no run, which stays QUEUED.
        raise BatchInterrupted(f"not started: the batch was interrupted ({cfg.algo}/{cfg.env}/{cfg.seed})")
    r = run(cfg, url, device=device, progress=_put, threads=threads, artifacts=artifacts)
    if _ORPHANED.is_set():
        os._exit(0)
    if r.status == "KILLED":  # SIGINT / SIGTERM reached this run
        _INTERRUPTED.set()
    return r


def _process_main(cfg: RunConfig, url: str, device: str, threads: int | None, artifacts: Path, q: Any,
                  parent_pid: int, stopping: Any, results: Any) -> None:
    """One worker process: train one run and send its result back."""
    _init_worker(q, parent_pid, stopping)
    try:
        results.put((cfg.config_hash(), _work(cfg, url, device, threads, artifacts)))
    except BatchInterrupted:
        results.put((cfg.config_hash(), None))


def _death(exitcode: int | None) -> str:
    if exitcode is not None and exitcode < 0:
        sig = signal.Signals(-exitcode).name
        why = " (the kernel's OOM killer, or kill -9)" if -exitcode == signal.SIGKILL else ""
        return f"killed by {sig}{why}"
    return f"exited with code {exitcode} before reporting a result"


def _mark_dead(url: str, cfg: RunConfig, pid: int, exitcode: int | None) -> RunResult:
    """The result of a run whose worker process died without reporting one: its row (still RUNNING by
    that pid) is marked KILLED with the reason, so it resumes from its last checkpoint on a re-run."""
    reason = f"worker process {pid} {_death(exitcode)}; re-run the same command to resume"
    store = ResultStore(url)
    try:
        rec = store.find_run(cfg.config_hash())
        if rec is not None and rec.status == "RUNNING" and rec.pid == pid:
            store.finish_run(rec.id, "KILLED", reason, attempt=rec.attempt)
        rid, done = (rec.id, rec.steps_done) if rec is not None else (-1, 0)
    finally:
        store.close()
    return RunResult(rid, cfg.config_hash(), cfg.algo, cfg.env, cfg.seed, "KILLED", done, reason)


@contextlib.contextmanager
def sigint_stops_the_batch() -> Iterator[None]:
    """Make SIGINT raise ``KeyboardInterrupt`` in the parent even where it arrived ignored.  A command a
    script starts in the background (``bcpo sweep run ... &``) inherits SIGINT ignored, while each run's
    training re-arms it (``training._StopOnSignal``): a SIGINT to the process group then stopped every
    run in flight and the parent, deaf to it, started the next cells, a trail of KILLED runs.  With this
    the batch stops as one, in the foreground or not."""
    if threading.current_thread() is not threading.main_thread() or \
            signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:
        yield
        return
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)


def run_local(
    cfgs: Sequence[RunConfig], url: str, device: str, workers: int, progress: Progress | None,
    on_result: ResultCallback | None = None, *, artifacts: Path, threads: int | None = None,
) -> list[RunResult]:
    """Run ``cfgs`` on up to ``workers`` spawned processes, one process per run; Ctrl-C / SIGTERM stop
    (and mark KILLED) them all.  A worker that dies (the OOM killer's SIGKILL) takes only its own run:
    the parent marks that run KILLED with the reason and the others train on (a ``ProcessPoolExecutor``
    broke the whole pool, terminating the healthy siblings, and raised ``BrokenProcessPool``).
    ``artifacts``: the absolute artifacts root every run writes under (``training.resolve_artifacts``);
    ``threads``: torch threads per run, ``None`` = share the host's cores (``bcpo_cli.cores``)."""
    if workers <= 1:
        return run_inline(cfgs, url, device, progress, on_result, artifacts=artifacts, threads=threads)
    ctx = mp.get_context("spawn")
    q = ctx.Queue(maxsize=10_000)
    done_q = ctx.Queue()
    stopping = ctx.Event()
    stop = threading.Event()

    def drain() -> None:
        while not stop.is_set():
            try:
                info = q.get(timeout=0.2)
            except queue.Empty:
                continue
            except (EOFError, OSError):
                return
            if progress:
                progress(info)

    pump = threading.Thread(target=drain, daemon=True)
    pump.start()
    results: list[RunResult] = []
    todo = list(cfgs)
    running: dict[str, tuple[Any, RunConfig]] = {}
    old = signal.getsignal(signal.SIGTERM)

    def on_term(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt("SIGTERM")

    def take(h: str, r: RunResult | None) -> None:
        proc, _ = running.pop(h)
        proc.join()
        if r is not None:
            results.append(r)
            if on_result:
                on_result(r)

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, on_term)
    with sigint_stops_the_batch():
        try:
            while todo or running:
                while todo and len(running) < workers and not stopping.is_set():
                    cfg = todo.pop(0)
                    proc = ctx.Process(target=_process_main, daemon=False, args=(
                        cfg, url, device, threads, artifacts, q, os.getpid(), stopping, done_q))
                    proc.start()
                    running[cfg.config_hash()] = (proc, cfg)
                try:
                    h, r = done_q.get(timeout=0.5)
                    take(h, r)
                except queue.Empty:
                    pass
                for h, (proc, cfg) in list(running.items()):
                    if not proc.is_alive():
                        try:  # a result sent just before exiting may still be in the pipe
                            h2, r = done_q.get(timeout=1.0)
                            take(h2, r)
                            continue
                        except queue.Empty:
                            pass
                        if h in running:
                            dead = _mark_dead(url, cfg, proc.pid, proc.exitcode)
                            take(h, dead)
        except KeyboardInterrupt:
            stopping.set()  # first: no further run starts
            # Workers in the foreground process group got SIGINT themselves; on SIGTERM forward it.
            for proc, _ in running.values():
                try:
                    os.kill(proc.pid, signal.SIGTERM)
                except (ProcessLookupError, OSError):
                    pass
            for proc, _ in running.values():
                proc.join()
            raise
        finally:
            if threading.current_thread() is threading.main_thread():
                signal.signal(signal.SIGTERM, old)
            stop.set()
            pump.join(timeout=2)
    return results


class ExecutorUnavailable(RuntimeError):
    """The executor cannot start (no reachable Ray cluster): nothing has been registered or run."""


RAY_CONNECT_SECONDS = 5.0
"""How long ``connect_ray`` waits for a Ray address to accept a TCP connection."""


def connect_ray(address: str | None) -> None:
    """Join the Ray cluster at ``address`` (else ``$RAY_ADDRESS``; neither: start a local one), before the
    driver registers any run.  An address is first tried with a plain TCP connection: ``ray.init`` retries
    an unreachable one for a minute or more, then raises a raw ``ConnectionError`` (and, after
    registration, left QUEUED runs behind).  Raises ``ExecutorUnavailable`` naming what to do."""
    import ray

    addr = address or os.environ.get("RAY_ADDRESS")
    hint = "start one with `ray start --head`, or leave out --address and $RAY_ADDRESS to start a local one"
    if addr and addr != "auto":
        hostport = addr.removeprefix("ray://").rsplit(":", 1)
        host, port = (hostport[0], hostport[1]) if len(hostport) == 2 else (hostport[0], "6379")
        try:
            socket.create_connection((host, int(port)), timeout=RAY_CONNECT_SECONDS).close()
        except (OSError, ValueError) as e:
            reason = getattr(e, "strerror", None) or str(e) or type(e).__name__
            raise ExecutorUnavailable(f"cannot reach the Ray cluster at {addr!r} ({reason}); {hint}") \
                from None
    try:
        ray.init(address=addr, ignore_reinit_error=True, log_to_driver=False)
    except (ConnectionError, RuntimeError, ValueError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ExecutorUnavailable(f"cannot join the Ray cluster at {addr!r} ({first}); {hint}") from None


@dataclass(frozen=True)
class RayResources:
    """What each run asks Ray for (``--cpus-per-run``; one GPU per run with ``--device cuda``)."""

    num_cpus: float = 1.0
    num_gpus: float = 0.0


def run_ray(
    cfgs: Sequence[RunConfig], url: str, device: str, progress: Progress | None,
    on_result: ResultCallback | None = None, address: str | None = None,
    resources: RayResources | None = None, *, artifacts: Path,
) -> list[RunResult]:
    """Fan runs out on Ray: ``ray.init(address)`` joins an existing cluster (``--address``, else
    ``$RAY_ADDRESS``), or starts a local one.  Each run is one task asking for ``resources``.

    Where the rows go: with a server database (PostgreSQL) every worker writes to ``url`` itself.  With a
    SQLite file the workers never open it: they send their writes to one ``StoreWriter`` actor pinned to
    the driver's node, the single writer of the file (SQLite must not be shared over a network
    filesystem).  Progress is read back from the store's ``steps_done`` column.

    Checkpoints and final policies go under ``artifacts``, the driver's absolute path (a task inherits
    neither the driver's environment nor its working directory); on several nodes, a shared filesystem.
    """
    try:
        import ray
    except ImportError:  # pragma: no cover - depends on the optional extra
        raise RuntimeError("the ray executor needs Ray: pip install 'bcpo-cli[ray]'") from None
    res = resources or RayResources(num_gpus=1.0 if device.startswith("cuda") else 0.0)
    ray.init(address=address or os.environ.get("RAY_ADDRESS"), ignore_reinit_error=True,
             log_to_driver=False)
    writer = None
    if sqlite_file(url):
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        here = ray.get_runtime_context().get_node_id()
        writer = ray.remote(num_cpus=0)(StoreWriter).options(
            scheduling_strategy=NodeAffinitySchedulingStrategy(here, soft=False)).remote(url)
    task = ray.remote(num_cpus=res.num_cpus, num_gpus=res.num_gpus)(_ray_work)
    refs = {task.remote(c, url, device, artifacts, writer): c for c in cfgs}
    store = ResultStore(url)
    hashes = {c.config_hash(): c for c in cfgs}
    results: list[RunResult] = []
    with sigint_stops_the_batch():
        try:
            pending = list(refs)
            while pending:
                done, pending = ray.wait(pending, timeout=1.0, num_returns=len(pending))
                for ref in done:
                    r = ray.get(ref)
                    results.append(r)
                    if on_result:
                        on_result(r)
                if progress:
                    for rec in store.list_runs():
                        if rec.config_hash in hashes and rec.status == "RUNNING":
                            progress({"run_id": rec.id, "step": rec.steps_done, "total": rec.steps})
                time.sleep(0.2)
        except KeyboardInterrupt:
            for ref in refs:
                ray.cancel(ref)  # Ray sends KeyboardInterrupt to the task: it marks its run KILLED
            if writer is not None:  # let the cancelled runs' KILLED rows reach the file
                ray.wait(list(refs), num_returns=len(refs), timeout=30)
            raise
        finally:
            store.close()
    return results


class StoreWriter:
    """A Ray actor owning the one ``ResultStore`` of a SQLite file: calls run one at a time, in order."""

    def __init__(self, url: str) -> None:
        self.store = ResultStore(url)

    def call(self, name: str, args: tuple, kwargs: dict) -> Any:
        if name.startswith("_") or name in ("close", "engine"):
            raise AttributeError(name)
        return getattr(self.store, name)(*args, **kwargs)

    def attr(self, name: str) -> Any:
        return getattr(self.store, name)


class RemoteStore:
    """The ``ResultStore`` interface of a worker whose writes go to a ``StoreWriter`` actor."""

    def __init__(self, writer: Any) -> None:
        import ray

        self._ray, self._writer = ray, writer
        self.sqlite_path = ray.get(writer.attr.remote("sqlite_path"))

    def __getattr__(self, name: str) -> Callable[..., Any]:
        def call(*args: Any, **kwargs: Any) -> Any:
            return self._ray.get(self._writer.call.remote(name, args, kwargs))

        return call

    def close(self) -> None:
        pass  # the actor's store outlives every run


def _ray_work(cfg: RunConfig, url: str, device: str, artifacts: Path, writer: Any = None) -> RunResult:
    store = RemoteStore(writer) if writer is not None else None
    return run(cfg, url, device=device, threads=1, store=store, artifacts=artifacts)
