"""How many torch threads a training run takes: the host's cores shared by the runs training on it.

On a small CPU two ``bcpo train`` commands with torch's default (one thread per core each) oversubscribe
the cores, and an OpenMP update whose second thread is descheduled waits for it at every barrier: we
measured 0.6 s per update at load 13, and on this 2-core box a 2-thread update falls from ~300 to under
40 per second while anything else runs (issue 11; ``shared/research/perf-stacking-and-overhead.md``).
So, unless ``--threads`` fixes a number, every run registers itself in a per-user directory and takes
``max(1, cores // active runs)`` threads, re-checked at every log step: two runs take one core each, and
the last run of a sweep gets both cores back when the other finishes instead of going on alone on one.
Other programs count too: from ``/proc/stat`` (Linux) the CPU time the rest of the machine used since the
last check, less this process's own, gives the cores others keep busy, and the run takes no more threads
than the cores left (rounded down; one at least), since a thread too many costs far more than one too few.

At the paper's network sizes the thread count never changes results: every algorithm's updates are
bitwise independent of it (``tests/test_contract.py``, ``tests/test_fastsac.py``; the encoders' layer
norm reduces its parameter gradients itself for this, ``encoders.layer_norm_param_grads``).  Not yet at
every size: an encoder whose last hidden layer is small (a task file's ``[sizes]``, e.g. 16 -> 4) gets an
output-layer weight gradient that depends on the threads (a strict xfail in ``tests/test_fastsac.py``
says so until it is fixed); ``--threads N`` makes such runs repeat bitwise.
"""

from __future__ import annotations

import math
import os
import tempfile
import time
from pathlib import Path
from types import TracebackType

import torch

THREADS_ENV = "BCPO_CORES_DIR"
"""Overrides the registry directory (default ``<tmp>/bcpo-cores-<uid>``)."""


def host_cores() -> int:
    """Cores this process may run on (its CPU affinity, as containers and ``taskset`` restrict it)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def registry() -> Path:
    return Path(os.environ.get(THREADS_ENV) or Path(tempfile.gettempdir()) / f"bcpo-cores-{os.getuid()}")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: alive
        return True
    return True


def _busy_seconds() -> float | None:
    """CPU seconds the whole machine has been busy since boot (``/proc/stat``), or None off Linux."""
    try:
        with open("/proc/stat") as f:
            fields = [int(x) for x in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0)  # idle + iowait
    return (sum(fields[:8]) - idle) / os.sysconf("SC_CLK_TCK")


class LoadProbe:
    """Cores kept busy by *other* processes between two calls (machine busy time less our own)."""

    def __init__(self) -> None:
        self.last = self._sample()

    @staticmethod
    def _sample() -> tuple[float, float, float] | None:
        busy = _busy_seconds()
        return None if busy is None else (time.monotonic(), busy, time.process_time())

    def others(self) -> float | None:
        now = self._sample()
        last, self.last = self.last, now
        if now is None or last is None or now[0] - last[0] < 0.5:
            return None
        return max(0.0, (now[1] - last[1]) - (now[2] - last[2])) / (now[0] - last[0])


def active_runs(root: Path) -> int:
    """Registered runs whose process is alive (files of dead processes are removed on the way)."""
    n = 0
    for f in root.glob("*.run"):
        try:
            pid = int(f.stem.split("-")[0])
        except ValueError:
            continue
        if _alive(pid):
            n += 1
        else:
            f.unlink(missing_ok=True)
    return n


class CoreShare:
    """Context manager around one run: registers it, sets torch's threads, and ``refresh()`` re-divides
    the cores.  ``fixed`` (``--threads N``) opts out of sharing: N threads, always."""

    def __init__(self, fixed: int | None = None) -> None:
        self.fixed = fixed
        self.cores = host_cores()
        self.root = registry()
        self.file: Path | None = None
        self.threads = torch.get_num_threads()
        self.probe = LoadProbe()

    def __enter__(self) -> CoreShare:
        if self.fixed is None:
            try:
                self.root.mkdir(parents=True, exist_ok=True)
                self.file = self.root / f"{os.getpid()}-{id(self)}.run"
                self.file.touch()
            except OSError:  # no shared directory: fall back to one thread, never oversubscribe
                self.file = None
        self.refresh()
        return self

    def share(self) -> int:
        if self.fixed is not None:
            return self.fixed
        if self.file is None:
            return 1
        try:
            n = max(1, active_runs(self.root))
        except OSError:
            n = self.cores
        share = max(1, self.cores // n)
        others = self.probe.others()
        if others is not None:
            share = min(share, max(1, math.floor(self.cores - others + 0.25)))
        return share

    def refresh(self) -> int:
        t = self.share()
        if t != self.threads or t != torch.get_num_threads():
            torch.set_num_threads(t)
            self.threads = t
        return t

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if self.file is not None:
            self.file.unlink(missing_ok=True)
