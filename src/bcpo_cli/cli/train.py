"""``bcpo train``: train one algorithm on one task for N seeds."""

from __future__ import annotations

from pathlib import Path

import typer

from ..algos import ALGOS
from ..config import PRECISIONS, ConfigError
from ..envs import TASKS, TaskError
from ..envs.check import check_context
from ..experiment import check_env, load_config_file, make_run_config
from .common import ArtifactsOption, DBOption, bad_input, parse_tags, resolve_db
from .launch import (
    AddressOption,
    CpusOption,
    DryRunOption,
    ExecutorOption,
    LaunchOptions,
    ThreadsOption,
    check_options,
    check_seeds,
    launch,
)


def train(
    algo: str = typer.Option(..., "--algo", help=f"Algorithm: {', '.join(ALGOS)}."),
    env: str = typer.Option(
        ..., "--env", help=f"Task: {', '.join(TASKS)}, a task file (.toml, docs/tasks.md) or an installed "
        "bcpo_cli.tasks entry point."),
    seeds: int = typer.Option(1, "--seeds", help="Number of seeds (0 .. N-1 from --seed-start)."),
    seed_start: int = typer.Option(0, "--seed-start", help="First seed."),
    steps: int = typer.Option(500_000, "--steps", help="Environment steps per run (paper: 500k)."),
    config: Path | None = typer.Option(
        None, "--config", help="TOML file with [sac] [eval] [env] [algo] [run] overrides."
    ),
    precision: str | None = typer.Option(
        None, "--precision", help=f"GEMM precision: {', '.join(PRECISIONS)} (default fp32, or the config "
        "file's [run] precision); part of the run's identity."),
    db: str | None = DBOption,
    device: str = typer.Option("cpu", "--device", help="Torch device: cpu or cuda."),
    workers: int | None = typer.Option(
        None, "--workers",
        help="Parallel local processes (default: cores to 2x cores, to keep every core busy to the end)."
    ),
    executor: str = ExecutorOption,
    address: str | None = AddressOption,
    cpus_per_run: float = CpusOption,
    dry_run: bool = DryRunOption,
    threads: int | None = ThreadsOption,
    artifacts: str | None = ArtifactsOption,
    tag: list[str] | None = typer.Option(
        None, "--tag", help="KEY=VALUE label for every run (repeatable); select with `bcpo runs list --tag`."
    ),
) -> None:
    """Train ALGO on ENV for N seeds; completed runs are skipped, interrupted ones resume."""
    check_seeds(seeds, seed_start)
    try:
        overrides = load_config_file(config)
        if precision is not None:  # the option wins over the file's [run] precision
            overrides = {**overrides, "run": {**overrides.get("run", {}), "precision": precision}}
        task = check_env(env)  # a task file is read once, for every seed
        if TASKS.get(task.name) != task:  # a task file or entry point: does its context take effect?
            check_context(task)
        cfgs = [
            make_run_config(algo, task, s, steps, overrides)
            for s in range(seed_start, seed_start + seeds)
        ]
    except (ConfigError, TaskError) as e:
        bad_input(str(e))
    labels = parse_tags(tag or [])
    opts = check_options(LaunchOptions(device, workers, executor, address, cpus_per_run, dry_run, threads,
                                       artifacts))
    launch(cfgs, resolve_db(db), opts, {c.config_hash(): labels for c in cfgs} if labels else None)
