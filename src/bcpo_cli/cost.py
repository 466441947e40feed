"""What runs cost: core-hours and wall-clock hours of (algorithm, task, steps) runs, from measured per-step
CPU rates.

The rates are measured by ``benchmarks/core_hours.py`` (process CPU time on one torch thread: warm-up step,
update step, BCPO's encoder step and diagnostic, evaluation env step) and shipped as package data in
``bcpo_cli/data/rates.json``, each entry with its date, CPU model, threads and load average.  A run of
``cfg`` costs (CPU seconds, one thread)::

    warm-up   min(W, steps) * warmup_step                         (W = sac.warmup_steps, Table 4: 3,000)
    training  (steps - W) * (warmup_step + U * (update_step - warmup_step))   (U = sac.updates_per_step)
    BCPO      + (steps - W) * U * enc_ratio * encoder_step        (ceil(enc_ratio * N_rl) inner steps per
              + min(n_pretrain, ceil(enc_ratio * W)) * encoder_step   episode, plus the pre-training)
              + (1 + (steps - W) // diag_every) * diagnostic
    eval      n_eval * len(splits) * episodes * max_episode_steps * eval_env_step
              (n_eval = evaluations every eval.interval and at the end; full-length episodes, as a trained
              policy runs them: an upper bound for policies that fall early)

so the estimate follows a config's ``enc_ratio`` (BCPO's encoder is over half its time at the default 5).
A run resumed from step ``start`` costs only what is left: the terms above over (start, steps], the
pre-training and the first diagnostic only if ``start`` is within the warm-up, and no evaluation at all
once ``start`` reaches ``steps``.
The rates are scaled to the machine that runs the estimate (``scale_to_machine``): each entry records the
one-thread float32 matrix-product speed of the machine that measured it (``gemm_gflops`` in CPU time, as
its rates), and the estimate times the same product here (``machine_gflops``, CPU time too, so programs
already on the cores do not read as a slower machine) and multiplies every per-step cost by reference /
here.
Training is GEMM-bound (py-spy, issue 24: 70 % of a BCPO Walker2d run in the encoder's inner steps, 93 % of
DR's in the SAC update), and the same "AMD EPYC" ran both 3-4x apart in two sessions.  What CPU time cannot
see is a hypervisor taking the cores or a CPU quota: there wall time stretches beyond the estimate.
Wall time: ``wall_hours`` plays the runs through the local executor's model (``executor.makespan``: k
processes share the cores, a lone run gets the spare threads at ``TWO_THREAD_SPEEDUP``), or one run per CPU
and no spare threads for a Ray cluster (``--cpus-per-run 1``).  Both ignore a busy machine: the rates are CPU
time, so other programs on the cores stretch wall time by their share.
"""

from __future__ import annotations

import json
import math
import os
import statistics
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import cache
from pathlib import Path
from typing import Any, TextIO

from .config import RunConfig

RATES_FILE = Path(__file__).parent / "data" / "rates.json"
"""The measured rates (package data), written by ``benchmarks/core_hours.py``."""
LONG_WALL_HOURS = 1 / 6
"""``bcpo train`` prints its estimate before a batch expected to take longer than this (10 minutes)."""
TWO_THREAD_SPEEDUP = 1.3
"""= ``executor.TWO_THREAD_SPEEDUP`` (a lone run on two threads against one; issue 11), kept here so this
module imports no torch; ``tests/test_cost.py`` checks they agree."""


@dataclass(frozen=True)
class Rate:
    """Per-step CPU seconds of one (algorithm, task) on one thread (``benchmarks/core_hours.py``)."""

    algo: str
    env: str
    warmup_step: float
    update_step: float
    eval_env_step: float
    encoder_step: float = 0.0
    diagnostic: float = 0.0
    measured: dict[str, Any] = field(default_factory=dict, compare=False)
    precision: str = "fp32"
    """The precision it was measured at (``config.PRECISIONS``).  A rate asked for at another precision
    that was never measured at it is fp32's, with ``measured["fallback"]`` naming the one asked for."""


GEMM_SIZE = 256
"""``machine_gflops`` times (GEMM_SIZE x GEMM_SIZE) @ (GEMM_SIZE x GEMM_SIZE) float32 products, the shape of
the SAC networks' hidden layers (Table 4: 256 units) at a 256-transition batch."""
GFLOPS_ENV = "BCPO_MACHINE_GFLOPS"
"""Set to a number to skip the measurement and use that speed (a cluster's nodes, or the reference machine's
own value to print estimates unscaled)."""


def gemm_gflops(reps: int = 11, products: int = 20, *, cpu_time: bool = False) -> float:
    """This machine's one-thread float32 matrix-product speed now, in GFLOP/s: the median over ``reps`` of
    the time of ``products`` GEMM_SIZE-cubed products (about 0.1 s in all at 80 GFLOP/s).  Wall time by
    default: the speed a program started now gets, which other programs on the cores halve.
    ``cpu_time``: process CPU time, the speed of a core however busy the machine is, the clock
    ``benchmarks/core_hours.py`` times its rates by (2026-12-23: 78-82 GFLOP/s with two trainings on both
    cores, 82 with none, while wall time read 40 and 82).  Always at full float32 precision, whatever
    the process's run precision (``precision.full``): the rates of every mode are scaled by it."""
    clock = time.process_time if cpu_time else time.perf_counter
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    matmul = torch.get_float32_matmul_precision()
    torch.set_float32_matmul_precision("highest")
    try:
        g = torch.Generator().manual_seed(0)
        a, b = (torch.randn(GEMM_SIZE, GEMM_SIZE, generator=g) for _ in range(2))
        out = torch.empty(GEMM_SIZE, GEMM_SIZE)
        for _ in range(products):  # warm-up: first-call dispatch and page faults
            torch.mm(a, b, out=out)
        times = []
        for _ in range(reps):
            t = clock()
            for _ in range(products):
                torch.mm(a, b, out=out)
            times.append(clock() - t)
    finally:
        torch.set_num_threads(threads)
        torch.set_float32_matmul_precision(matmul)
    return 2 * GEMM_SIZE**3 * products / statistics.median(times) / 1e9


def pinned_gflops() -> float | None:
    """The speed ``$BCPO_MACHINE_GFLOPS`` pins, None if unset; ValueError unless a finite number > 0."""
    pinned = os.environ.get(GFLOPS_ENV, "").strip()
    if not pinned:
        return None
    try:
        v = float(pinned)
    except ValueError:
        v = math.nan
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"${GFLOPS_ENV} must be a positive number of GFLOP/s (or unset, to measure "
                         f"this machine), got {pinned!r}")
    return v


@cache
def _measured_gflops() -> float:
    return gemm_gflops(cpu_time=True)


def machine_gflops() -> float:
    """``$BCPO_MACHINE_GFLOPS`` if set, else ``gemm_gflops`` in CPU time (measured once per process)."""
    return pinned_gflops() or _measured_gflops()


def scale_to_machine(rates: dict[tuple[str, str], Rate], gflops: float) -> dict[tuple[str, str], Rate]:
    """``rates`` as they would be measured on a machine whose ``gemm_gflops`` is ``gflops``: each entry's
    per-step costs times its ``measured["gemm_gflops"]`` / ``gflops``, with the factor recorded in its
    ``measured["scaled"]``; an entry that recorded no speed is kept as it is."""
    out = {}
    for k, r in rates.items():
        ref = r.measured.get("gemm_gflops")
        if not ref:
            out[k] = r
            continue
        f = ref / gflops
        out[k] = replace(r, warmup_step=r.warmup_step * f, update_step=r.update_step * f,
                         eval_env_step=r.eval_env_step * f, encoder_step=r.encoder_step * f,
                         diagnostic=r.diagnostic * f,
                         measured={**r.measured, "scaled": f, "machine_gflops": gflops})
    return out


def machine_rates(precision: str = "fp32") -> dict[tuple[str, str], Rate]:
    """The shipped rates of ``precision`` scaled to this machine (``scale_to_machine`` at
    ``machine_gflops``): what the CLI's estimates use."""
    return scale_to_machine(load_rates(precision=precision), machine_gflops())


@cache
def load_rates(path: Path = RATES_FILE, precision: str = "fp32") -> dict[tuple[str, str], Rate]:
    """The rates file's entries of ``precision`` as {(algo, env): Rate} (an entry without a
    ``precision`` is fp32's); an (algo, env) measured at fp32 only stands in with fp32's rate, marked
    ``measured["fallback"] = precision``.  Empty if there is no file."""
    if not path.is_file():
        return {}
    out: dict[tuple[str, str], Rate] = {}
    for r in json.loads(path.read_text())["rates"]:
        at = r.get("precision", "fp32")
        if at not in ("fp32", precision) or (at == "fp32" and (r["algo"], r["env"]) in out):
            continue
        measured = dict(r.get("measured", {}))
        if at != precision:
            measured["fallback"] = precision
        out[r["algo"], r["env"]] = Rate(
            r["algo"], r["env"], r["cpu_s_per_warmup_step"], r["cpu_s_per_update_step"],
            r["cpu_s_per_eval_env_step"], r.get("cpu_s_per_encoder_step", 0.0),
            r.get("cpu_s_per_diagnostic", 0.0), measured, at)
    return out


def batch_precision(cfgs: Sequence[RunConfig]) -> str:
    """The precision of a batch of runs (one ``bcpo train`` or sweep: its ``[run] precision``); the most
    common one if they mix."""
    counts: dict[str, int] = {}
    for c in cfgs:
        counts[c.precision] = counts.get(c.precision, 0) + 1
    return max(counts, key=counts.get) if counts else "fp32"  # type: ignore[arg-type]


def run_cpu_seconds(cfg: RunConfig, rate: Rate, start: int = 0) -> float:
    """CPU seconds (one thread) of the run ``cfg`` at ``rate`` (the model in the module docstring), from
    env step ``start`` on (a run resuming from its checkpoint at that step; 0: the whole run)."""
    steps, warm = cfg.steps, min(cfg.sac.warmup_steps, cfg.steps)
    start = min(max(start, 0), steps)
    train, ups = steps - max(warm, start), cfg.sac.updates_per_step
    s = (max(warm - start, 0) * rate.warmup_step
         + train * (rate.warmup_step + ups * (rate.update_step - rate.warmup_step)))
    p = cfg.algo_params
    ratio = getattr(p, "enc_ratio", None)
    if rate.encoder_step and ratio is not None and train > 0:
        # the pre-training runs once, at the end of the warm-up: a run resumed past it has done it
        pretrain = min(getattr(p, "n_pretrain", 0), math.ceil(ratio * warm)) if start <= warm else 0
        s += (train * ups * ratio + pretrain) * rate.encoder_step
        diag_every = getattr(p, "diag_interval", 0) or cfg.eval.interval
        s += ((start <= warm) + train // diag_every) * rate.diagnostic
    interval = cfg.eval.interval  # an evaluation at each multiple of it in (start, steps], and at the end
    n_eval = steps // interval + (steps % interval != 0) - start // interval if start < steps else 0
    horizon = cfg.task.max_episode_steps or 500
    s += n_eval * len(cfg.eval.splits) * cfg.eval.episodes * horizon * rate.eval_env_step
    return s


def wall_hours(run_hours: Sequence[float], cores: int, workers: int | None = None, *,
               spare_threads: bool = True) -> float:
    """Hours until the last of ``run_hours`` (one-thread hours each, started in order) finishes on
    ``cores`` cores with ``workers`` at a time (default: one per core).  k runs at a time each progress at
    cores / k of a thread when k >= cores; with fewer than the cores a run gets the spare threads, worth
    ``TWO_THREAD_SPEEDUP`` per doubling (``executor.makespan``, which this equals for equal runs), unless
    ``spare_threads`` is False (a Ray cluster: one thread per run, ``--cpus-per-run 1``)."""
    workers = workers or cores
    queue, active, t = list(run_hours), [], 0.0
    while queue or active:
        while queue and len(active) < workers:
            active.append(queue.pop(0))
        k = len(active)
        if k >= cores:
            speed = cores / k
        else:
            speed = TWO_THREAD_SPEEDUP ** math.log2(cores // k) if spare_threads else 1.0
        dt = min(active) / speed
        t += dt
        active = [w - dt * speed for w in active]
        active = [w for w in active if w > 1e-12]
    return t


@dataclass(frozen=True)
class Estimate:
    runs: int
    core_hours: float
    """Sum of the runs' one-thread CPU hours."""
    wall_hours: float
    cores: int
    workers: int
    missing: tuple[tuple[str, str], ...] = ()
    """(algo, env) pairs without a measured rate (left out of the sums)."""


def measured_twin(cfg: RunConfig) -> str:
    """For a task file or entry point, the built-in task on the same model (``gym_id`` or ``builtin``),
    whose measured rate stands in for it (a scaled friction or gravity costs what the torso mass does);
    "" if none."""
    from .envs import TASKS

    spec = cfg.taskspec
    return next((n for n, t in TASKS.items() if (t.gym_id and t.gym_id == spec.gym_id)
                 or (t.builtin and t.builtin == spec.builtin)), "")


def rate_for(cfg: RunConfig, rates: Mapping[tuple[str, str], Rate]) -> Rate | None:
    """The measured rate of ``cfg``'s (algorithm, task), or of the built-in task it shares a model with
    (``measured_twin``); None if neither was measured."""
    return rates.get((cfg.algo, cfg.env)) or rates.get((cfg.algo, measured_twin(cfg)))


def estimate(cfgs: Sequence[RunConfig], cores: int, workers: int | None = None, *, ray: bool = False,
             rates: dict[tuple[str, str], Rate] | None = None, start: Mapping[str, int] | None = None,
             spare_threads: bool = True) -> Estimate:
    """Core-hours and wall hours of ``cfgs`` on ``cores`` cores: the local executor's ``workers``
    processes (default ``executor.default_workers``), or with ``ray`` one run per core.  ``start`` maps a
    config hash to the step its run resumes from; ``spare_threads`` False: each run keeps one thread
    (``--threads 1``), as on Ray."""
    rates = load_rates() if rates is None else rates
    start = start or {}
    hours, missing = [], []
    for c in cfgs:
        r = rate_for(c, rates)
        if r is None:
            missing.append((c.algo, c.env))
        else:
            hours.append(run_cpu_seconds(c, r, start.get(c.config_hash(), 0)) / 3600)
    if ray:
        workers = cores
    elif workers is None:
        workers = _default_workers(len(hours), cores)
    wall = wall_hours(hours, cores, workers, spare_threads=spare_threads and not ray) if hours else 0.0
    return Estimate(len(hours), sum(hours), wall, cores, workers, tuple(dict.fromkeys(missing)))


def _default_workers(n: int, cores: int) -> int:
    from .executor import default_workers  # torch and the trainer: only when needed

    return default_workers(n, cores) if n else 1


def cpu_model() -> str:
    """The CPU model name as ``lscpu`` prints it ("AMD EPYC" here), else ``/proc/cpuinfo``'s."""
    import subprocess

    try:
        for line in subprocess.run(["lscpu"], capture_output=True, text=True, check=True,
                                   timeout=10).stdout.splitlines():
            if line.startswith("Model name:"):
                return line.split(":", 1)[1].strip()
    except (OSError, subprocess.SubprocessError):
        pass
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown"


def _k(steps: int) -> str:
    return f"{steps // 1000}k" if steps % 1000 == 0 else f"{steps:,}"


def _hours(h: float) -> str:
    return f"{h:.2g}" if h < 10 else f"{h:,.0f}"


def measured_note(rates: dict[tuple[str, str], Rate] | None = None) -> str:
    """Where the rates come from: the CPU model, dates and load averages of the measurements."""
    rates = load_rates() if rates is None else rates
    ms = [r.measured for r in rates.values()]
    if not ms:
        return "no measured rates"
    dates = sorted({m.get("date", "?") for m in ms})
    machines = sorted({m.get("machine", "?") for m in ms})
    loads = [m["loadavg_before"][0] for m in ms if m.get("loadavg_before")]
    load = f", 1-min load {min(loads):.1f}-{max(loads):.1f}" if loads else ""
    span = dates[0] + (f"..{dates[-1]}" if len(dates) > 1 else "")
    note = f"rates measured on {'/'.join(machines)} {span} by benchmarks/core_hours.py, 1 thread{load}"
    scaled = [m for m in ms if "scaled" in m]
    if scaled:
        refs = sorted({m["gemm_gflops"] for m in scaled})
        ref = f"{refs[0]:.0f}" + (f"-{refs[-1]:.0f}" if len(refs) > 1 else "")
        factors = sorted({m["scaled"] for m in scaled})
        f = f"x{factors[0]:.2g}" + (f"-{factors[-1]:.2g}" if len(factors) > 1 else "")
        some = "" if len(scaled) == len(ms) else f" ({len(scaled)} of {len(ms)} entries)"
        note += (f"; scaled {f} to this machine{some}: one-thread GEMM {scaled[0]['machine_gflops']:.0f} "
                 f"GFLOP/s here, {ref} there")
    return note


def estimate_line(cfgs: Sequence[RunConfig], cores: int, workers: int | None = None, *, ray: bool = False,
                  rates: dict[tuple[str, str], Rate] | None = None, start: Mapping[str, int] | None = None,
                  spare_threads: bool = True) -> str | None:
    """``bcpo train``'s line, e.g. "5 runs × 500k steps ≈ 61 core-hours here, 31 hours on 2 cores (3
    workers)", with "(2 resuming, 740k steps left)" when ``start`` has runs resuming part-way; None when no
    run has a measured rate."""
    rates = load_rates() if rates is None else rates
    # on a Ray cluster with a free CPU per run, every run trains at once: the longest run is the wall time
    e = estimate(cfgs, len(cfgs) if ray else cores, workers, ray=ray, rates=rates, start=start,
                 spare_threads=spare_threads)
    if not e.runs:
        return None
    steps = sorted({c.steps for c in cfgs})
    runs = f"{len(cfgs)} run{'s' * (len(cfgs) != 1)}"
    size = f"{runs} × {_k(steps[0])} steps" if len(steps) == 1 else runs
    begun = {c.config_hash(): min(start[c.config_hash()], c.steps) for c in cfgs
             if start and start.get(c.config_hash(), 0) > 0}
    if begun:
        left = sum(c.steps for c in cfgs) - sum(begun.values())
        size += f" ({len(begun)} resuming, {_k(left) if left >= 1000 else left} steps left)"
    where = (f"at least {_hours(e.wall_hours)} hours on a Ray cluster with >= {len(cfgs)} free CPUs"
             if ray else f"{_hours(e.wall_hours)} hours on {cores} cores ({e.workers} "
                         f"worker{'s' * (e.workers != 1)})")
    machines = {r.measured.get("machine") for r in rates.values()}
    scaled = all("scaled" in r.measured for r in rates.values())
    here = ("here" if scaled or machines == {cpu_model()}
            else f"on the measured {'/'.join(sorted(map(str, machines)))}")
    gap = f"; no measured rate for {', '.join('/'.join(m) for m in e.missing)}" if e.missing else ""
    stand_in = sorted({f"{c.algo}/{c.env}" for c in cfgs if (r := rate_for(c, rates)) is not None
                       and r.measured.get("fallback")})
    if stand_in:
        gap += (f"; {cfgs[0].precision} not measured for {', '.join(stand_in)}: fp32's rate stands in "
                "(an upper bound where the mode is faster)")
    at = {r.precision for c in cfgs
          if (r := rate_for(c, rates)) is not None and not r.measured.get("fallback")}
    if at - {"fp32"}:
        here += f" at {'/'.join(sorted(at))}"
    cost = f"{_hours(e.core_hours)} core-hours {here}"
    return f"estimate: {size} ≈ {cost}, {where} ({measured_note(rates)}){gap}"


def announce(cfgs: Sequence[RunConfig], workers: int | None, executor: str,
             stream: TextIO | None = None, rates: dict[tuple[str, str], Rate] | None = None, *,
             start: Mapping[str, int] | None = None, threads: int | None = None) -> None:
    """Print ``estimate_line`` to stderr before a batch expected to run longer than ``LONG_WALL_HOURS``:
    ``cfgs`` are the runs that will train (``launch`` leaves the COMPLETED ones out), ``start`` the step
    each resumes from (its recorded checkpoint's), ``threads`` the ``--threads`` given (1: no spare
    threads for a lone run); ``rates`` default to the shipped ones of the batch's precision scaled to
    this machine (``machine_rates``)."""
    import sys

    from .cores import host_cores

    if not cfgs:
        return
    cores = host_cores()
    ray = executor == "ray"
    rates = machine_rates(batch_precision(cfgs)) if rates is None else rates
    spare = threads is None or threads > 1
    e = estimate(cfgs, len(cfgs) if ray else cores, workers, ray=ray, rates=rates, start=start,
                 spare_threads=spare)
    if not e.runs or e.wall_hours < LONG_WALL_HOURS:
        return
    line = estimate_line(cfgs, cores, workers, ray=ray, rates=rates, start=start, spare_threads=spare)
    if line:
        print(line, file=stream or sys.stderr, flush=True)


@dataclass(frozen=True)
class GroupEstimate:
    """One (task, algorithm) of a sweep: its runs' core-hours and wall hours on the stated cores alone."""

    env: str
    algo: str
    runs: int
    steps: int
    core_hours_per_run: float | None
    core_hours: float | None
    wall_hours: float | None
    """None: no measured rate for this (algo, env)."""


def sweep_estimate(cfgs: Sequence[RunConfig], cores: int, *, ray: bool = False,
                   rates: dict[tuple[str, str], Rate] | None = None,
                   ) -> tuple[list[GroupEstimate], Estimate]:
    """Per (task, algorithm) of ``cfgs`` in sweep order, and the whole sweep (``estimate``) on ``cores``."""
    rates = load_rates() if rates is None else rates
    groups: dict[tuple[str, str], list[RunConfig]] = {}
    for c in cfgs:
        groups.setdefault((c.env, c.algo), []).append(c)
    out = []
    for (env, algo), cs in groups.items():
        e = estimate(cs, cores, ray=ray, rates=rates)
        known = e.runs == len(cs)
        out.append(GroupEstimate(env, algo, len(cs), max(c.steps for c in cs),
                                 e.core_hours / e.runs if known else None, e.core_hours if known else None,
                                 e.wall_hours if known else None))
    return out, estimate(cfgs, cores, ray=ray, rates=rates)
