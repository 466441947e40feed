"""``bcpo train``: train one algorithm on one task for N seeds."""

from __future__ import annotations

from pathlib import Path

import typer

from ..algos import ALGOS
from ..config import ConfigError
from ..envs import TASKS
from ..experiment import load_config_file, make_run_config
from .common import DBOption, bad_input, resolve_db
from .launch import check_device, launch


def train(
    algo: str = typer.Option(..., "--algo", help=f"Algorithm: {', '.join(ALGOS)}."),
    env: str = typer.Option(..., "--env", help=f"Task: {', '.join(TASKS)}."),
    seeds: int = typer.Option(1, "--seeds", help="Number of seeds (0 .. N-1 from --seed-start)."),
    seed_start: int = typer.Option(0, "--seed-start", help="First seed."),
    steps: int = typer.Option(500_000, "--steps", help="Environment steps per run (paper: 500k)."),
    config: Path | None = typer.Option(
        None, "--config", help="TOML file with [sac] [eval] [env] [algo] overrides."
    ),
    db: str | None = DBOption,
    device: str = typer.Option("cpu", "--device", help="Torch device: cpu or cuda."),
    workers: int | None = typer.Option(
        None, "--workers", help="Parallel local processes (default: min(seeds, cores))."
    ),
    executor: str = typer.Option("local", "--executor", help="local or ray."),
) -> None:
    """Train ALGO on ENV for N seeds; completed runs are skipped, interrupted ones resume."""
    if seeds < 1:
        bad_input(f"--seeds must be >= 1, got {seeds}")
    try:
        overrides = load_config_file(config)
        cfgs = [
            make_run_config(algo, env, s, steps, overrides)
            for s in range(seed_start, seed_start + seeds)
        ]
    except ConfigError as e:
        bad_input(str(e))
    url = resolve_db(db)
    launch(cfgs, url, device=check_device(device), workers=workers, executor_name=executor)
