"""Launching a batch of runs from the CLI: register them, show progress, print a summary."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import torch
import typer
from rich.table import Table
from rich.text import Text
from sqlalchemy.engine import make_url

from .. import executor, precision
from ..config import ConfigError, RunConfig
from ..cost import announce
from ..footprint import check_run_limits
from ..limits import MAX_SEED, MAX_SEEDS, MAX_THREADS, MAX_WORKERS
from ..store import ResultStore
from ..training import RunResult, recorded_checkpoint, register
from .common import (
    RunProgress,
    bad_input,
    check_machine_speed,
    console,
    open_store,
    out,
    require_extra,
    resolve_artifacts_dir,
)

EXECUTORS = ("local", "ray")

ExecutorOption = typer.Option("local", "--executor", help="local (processes here) or ray.")
AddressOption = typer.Option(
    None, "--address", help="Ray cluster to join (default $RAY_ADDRESS, else start a local one).")
CpusOption = typer.Option(1.0, "--cpus-per-run", help="CPUs each run asks Ray for (--executor ray).")
DryRunOption = typer.Option(False, "--dry-run", help="List what would run; write nothing.")
ThreadsOption = typer.Option(
    None, "--threads", help="Torch threads per run (default: the host's cores divided among the runs "
    "training on it, re-divided as runs finish).")


def check_device(device: str) -> str:
    if device == "cpu":
        return device
    if device.startswith("cuda"):
        if not torch.cuda.is_available():
            bad_input("--device cuda was given but CUDA is not available here; valid: cpu")
        return device
    bad_input(f"invalid --device {device!r}; valid: cpu, cuda, cuda:N")


@dataclass(frozen=True)
class LaunchOptions:
    """How to run a batch: the CLI options shared by ``train`` and ``sweep run``."""

    device: str = "cpu"
    workers: int | None = None
    executor: str = "local"
    address: str | None = None
    """Ray cluster to join (``ray://host:10001`` or ``host:6379``); default ``$RAY_ADDRESS`` or local."""
    cpus_per_run: float = 1.0
    dry_run: bool = False
    threads: int | None = None
    """Torch threads per run; ``None`` = share the host's cores (``bcpo_cli.cores``)."""
    artifacts: str | None = None
    """``--artifacts``; ``launch`` resolves it (with the database) to one absolute path for every run."""


def check_seeds(seeds: int, seed_start: int) -> None:
    """``--seeds N --seed-start S`` (seeds S .. S+N-1) within ``bcpo_cli.limits``, before any config is
    built (a billion seeds hung ``--dry-run`` while it built them)."""
    if not 1 <= seeds <= MAX_SEEDS:
        bad_input(f"--seeds must be >= 1 and <= {MAX_SEEDS:,}, got {seeds}")
    if not 0 <= seed_start <= MAX_SEED - seeds + 1:
        bad_input(f"--seed-start must be >= 0 (seeds are 0, 1, ...) and the last seed <= {MAX_SEED:,}, "
                  f"got {seed_start}")


def check_options(o: LaunchOptions) -> LaunchOptions:
    if o.executor not in EXECUTORS:
        bad_input(f"invalid --executor {o.executor!r}; valid: {', '.join(EXECUTORS)}")
    if o.executor == "ray":
        require_extra("ray", "ray", "--executor ray")
    if o.workers is not None and not 1 <= o.workers <= MAX_WORKERS:
        bad_input(f"--workers must be >= 1 and <= {MAX_WORKERS}, got {o.workers}")
    if o.address and o.executor != "ray":
        bad_input("--address names a Ray cluster; valid only with --executor ray")
    if not o.cpus_per_run > 0:
        bad_input(f"--cpus-per-run must be > 0, got {o.cpus_per_run}")
    if o.threads is not None and not 1 <= o.threads <= MAX_THREADS:
        bad_input(f"--threads must be >= 1 and <= {MAX_THREADS}, got {o.threads}")
    return replace(o, device=check_device(o.device))


def resume_step(store: ResultStore, run_id: int, cfg: RunConfig, artifacts: Path) -> int:
    """The env step a run resumes from, as the trainer decides it (``training.recorded_checkpoint``): its
    recorded checkpoint's, 0 if it has none or the file is gone."""
    found = recorded_checkpoint(store, run_id, artifacts / cfg.config_hash())
    return found[1] if found else 0


def dry_run(cfgs: Sequence[RunConfig], url: str, artifacts: Path, opts: LaunchOptions | None = None) -> None:
    """List what ``launch`` would do with each run, writing nothing (a missing SQLite file stays missing),
    after the estimate ``launch`` prints for the runs that would train."""
    path = Path(make_url(url).database or "") if make_url(url).get_backend_name() == "sqlite" else None
    store = open_store(url, create=True) if path is None or (path.name and path.exists()) else None
    if store is not None and store.schema == "absent":  # an empty file or server database: no runs yet
        store.close()
        store = None
    t = Table(title=f"dry run: {len(cfgs)} runs")
    for col in ("algo", "env", "seed", "config_hash", "run", "would"):
        t.add_column(col)
    todo: list[RunConfig] = []
    start: dict[str, int] = {}
    for cfg in cfgs:
        rec = store.find_run(cfg.config_hash()) if store else None
        if rec is None:
            would = "run (new)"
        elif rec.status == "COMPLETED":
            would = "skip (completed)"
        elif rec.status == "RUNNING" and not rec.stale:
            would = "skip (running in another process)"
        else:
            # the trainer rewinds to the recorded checkpoint: steps after it are trained again
            at = start[cfg.config_hash()] = resume_step(store, rec.id, cfg, artifacts) if store else 0
            would = f"resume from step {at:,} ({rec.steps_done:,} stored)" if at else "run"
            if rec.stale:
                would += f" (stale: {rec.stale_reason()})"
        if not would.startswith("skip"):
            todo.append(cfg)
        t.add_row(cfg.algo, cfg.env, str(cfg.seed), cfg.config_hash(), str(rec.id) if rec else "-", would)
    n = len(todo)
    if opts is not None:
        announce(todo, opts.workers, opts.executor, start=start, threads=opts.threads)
        if opts.executor != "ray" and (note := precision_notice(todo, opts.device)):
            console.print(note)  # what the real launch would say before training
    out.print(t)
    console.print(f"artifacts directory: {artifacts}")
    console.print(f"{n} of {len(cfgs)} runs would run; nothing was written")


def precision_notice(cfgs: Sequence[RunConfig], device: str) -> str | None:
    """A line for runs whose precision would compute exactly as fp32 on this machine's ``device``
    (``precision.takes_effect``), or None.  Runs on a Ray cluster train on other machines: their
    ``gemm_history`` tag says what computed them."""
    if device.startswith("cuda") and not torch.cuda.is_available():
        return None
    idle = sorted({c.precision for c in cfgs if not precision.takes_effect(c.precision, device)})
    if not idle:
        return None
    modes = "/".join(idle)
    return (f"note: {precision.as_fp32_note(modes, device)}; {modes} needs one of "
            f"{', '.join(precision.REDUCED_UNITS)}; the runs keep the {modes} label, and each records "
            "what computed it in its gemm_history tag")


def check_task_identity(cfgs: Sequence[RunConfig], store: ResultStore | None) -> None:
    """A task's identity is its content: raise ``ValueError`` if one name would stand for two different
    task specs in ``store`` (a stored run's, or another of ``cfgs``), which the reports would pool into one
    Table 2 cell.  Built-in tasks carry no spec; their names are reserved (a task file cannot take one)."""
    mine: dict[str, dict] = {}
    for cfg in cfgs:
        if cfg.spec is None:
            continue
        spec = cfg.to_dict()["spec"]
        if mine.setdefault(cfg.env, spec) != spec:
            raise ValueError(f"two different task files are both named {cfg.env!r}; valid: a task file "
                             "name of its own for each (its `name` key)")
    for name, spec in mine.items():
        for rec in store.list_runs(env=name) if store is not None else ():
            stored = json.loads(rec.config_json).get("spec")
            if stored != spec:
                raise ValueError(
                    f"task {name!r} in this database (run {rec.id}) is a different task from this file's "
                    "(its model, targets or contexts differ), and its runs would be pooled with these; "
                    "valid: give this file a `name` of its own, or use another --db")


def launch(
    cfgs: Sequence[RunConfig], url: str, opts: LaunchOptions,
    tags: Mapping[str, dict[str, str]] | None = None,
) -> None:
    """Run ``cfgs`` (skipping completed ones) and exit 0 / 1 (a run failed) / 130 (interrupted).
    ``tags`` maps a config hash to the labels its run gets (skipped runs too)."""
    device, workers, executor_name = opts.device, opts.workers, opts.executor
    artifacts = resolve_artifacts_dir(opts.artifacts, url)
    check_machine_speed()  # the estimate line's speed (cost.machine_gflops)
    try:  # memory and core-hours each run implies, against bcpo_cli.limits, before anything is written
        check_run_limits(cfgs)
    except ConfigError as e:
        bad_input(str(e))
    if opts.dry_run:
        dry_run(cfgs, url, artifacts, opts)
        return
    if executor_name == "ray":  # before any run is registered: an unreachable cluster writes nothing
        try:
            executor.connect_ray(opts.address)
        except executor.ExecutorUnavailable as e:
            bad_input(str(e))
    try:  # the runs among themselves first: a refusal then leaves a new database file uncreated
        check_task_identity(cfgs, None)
    except ValueError as e:
        bad_input(str(e))
    store = open_store(url, write=True, create=True)
    try:
        check_task_identity(cfgs, store)
    except ValueError as e:
        store.close()
        bad_input(str(e))
    todo: list[RunConfig] = []
    labels: dict[int, str] = {}
    totals: dict[int, int] = {}
    start: dict[str, int] = {}
    for cfg in cfgs:
        rid, skip = register(cfg, store, device, (tags or {}).get(cfg.config_hash()))
        if skip:
            console.print(f"skip run {rid} ({cfg.algo}/{cfg.env}/seed {cfg.seed}): {skip}")
            continue
        todo.append(cfg)
        labels[rid] = f"run {rid} {cfg.algo}/{cfg.env} s{cfg.seed}"
        totals[rid] = cfg.steps
        start[cfg.config_hash()] = resume_step(store, rid, cfg, artifacts)
    store.close()
    if not todo:
        console.print("nothing to do")
        return
    # "5 runs × 500k steps ≈ N core-hours ..." on stderr, for the runs that will train, from where they resume
    announce(todo, workers, executor_name, start=start, threads=opts.threads)
    if executor_name != "ray" and (note := precision_notice(todo, device)):
        console.print(note)
    results: list[RunResult] = []
    try:
        with RunProgress(labels, totals) as ui:
            if executor_name == "ray":
                res = executor.RayResources(opts.cpus_per_run, 1.0 if device.startswith("cuda") else 0.0)
                results = executor.run_ray(todo, url, device, ui.update, ui.finish, opts.address, res,
                                           artifacts=artifacts)
            else:
                n = workers or executor.default_workers(len(todo))
                results = executor.run_local(todo, url, device, n, ui.update, ui.finish,
                                             artifacts=artifacts, threads=opts.threads)
    except KeyboardInterrupt:
        console.print(Text.assemble(("interrupted", "yellow"),
                                    ": runs marked KILLED; re-run the same command to resume"))
        raise typer.Exit(130) from None
    _summary(results)
    if any(r.status == "KILLED" for r in results):
        raise typer.Exit(130)
    if any(r.status == "FAILED" for r in results):
        raise typer.Exit(1)


def _summary(results: Sequence[RunResult]) -> None:
    t = Table(title="runs")
    for col in ("run", "algo", "env", "seed", "status", "steps", "note"):
        t.add_column(col)
    for r in sorted(results, key=lambda r: r.run_id):
        color = {"COMPLETED": "green", "FAILED": "red", "KILLED": "yellow"}.get(r.status, "")
        t.add_row(str(r.run_id), r.algo, r.env, str(r.seed),
                  Text(r.status, style=color), str(r.steps_done), r.detail)
    out.print(t)
