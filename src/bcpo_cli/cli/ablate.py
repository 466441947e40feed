"""``bcpo ablate``: the paper's ablations as ordinary stored runs.  ``--beta`` is the IB-weight ablation of
Fig. 6 (the variants are data in ``bcpo_cli.ablation``): every variant is a BCPO run tagged
``ablation=beta:<name>``, launched like ``bcpo train`` (completed runs are skipped, interrupted ones resume).
"""

from __future__ import annotations

from pathlib import Path

import typer

from ..ablation import BETA_VARIANTS, TAG_KEY
from ..config import ConfigError
from ..envs import TASKS
from ..experiment import load_config_file, make_run_config
from .common import ArtifactsOption, DBOption, bad_input, resolve_db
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

_BETA_KEYS = ("beta_schedule", "beta_start", "beta_end")


def ablate(
    beta: bool = typer.Option(False, "--beta", help="The IB-weight (beta) ablation of Fig. 6."),
    env: str = typer.Option("cartpole", "--env", help=f"Task: {', '.join(TASKS)} or a task file (.toml)."),
    seeds: int = typer.Option(3, "--seeds", help="Seeds per variant (Fig. 6: three)."),
    seed_start: int = typer.Option(0, "--seed-start", help="First seed."),
    steps: int = typer.Option(500_000, "--steps", help="Environment steps per run (paper: 500k)."),
    variant: list[str] | None = typer.Option(
        None, "--variant",
        help=f"Only these variants (repeatable): {', '.join(v.name for v in BETA_VARIANTS)}.",
    ),
    config: Path | None = typer.Option(None, "--config", help="TOML overrides shared by every variant."),
    db: str | None = DBOption,
    device: str = typer.Option("cpu", "--device", help="Torch device: cpu or cuda."),
    workers: int | None = typer.Option(None, "--workers", help="Parallel local processes."),
    executor: str = ExecutorOption,
    address: str | None = AddressOption,
    cpus_per_run: float = CpusOption,
    dry_run: bool = DryRunOption,
    threads: int | None = ThreadsOption,
    artifacts: str | None = ArtifactsOption,
) -> None:
    """Train the ablation's variants of BCPO (each a normal run, tagged ablation=beta:<name>)."""
    if not beta:
        bad_input("choose an ablation; valid: --beta (the IB weight beta, Fig. 6)")
    check_seeds(seeds, seed_start)
    names = [v.name for v in BETA_VARIANTS]
    unknown = [v for v in variant or [] if v not in names]
    if unknown:
        bad_input(f"unknown --variant {unknown}; valid: {', '.join(names)}")
    chosen = [v for v in BETA_VARIANTS if not variant or v.name in variant]
    try:
        overrides = load_config_file(config)
        clash = [k for k in overrides.get("algo", {}) if k in _BETA_KEYS]
        if clash:
            raise ConfigError(f"{config}: [algo] {clash} are set by the ablation's variants; remove them")
        cfgs, tags = [], {}
        for v in chosen:
            ov = {**overrides, "algo": {**overrides.get("algo", {}), **v.overrides()}}
            for s in range(seed_start, seed_start + seeds):
                cfg = make_run_config("bcpo", env, s, steps, ov)
                cfgs.append(cfg)
                tags[cfg.config_hash()] = {TAG_KEY: v.tag}
    except ConfigError as e:
        bad_input(str(e))
    opts = check_options(LaunchOptions(device, workers, executor, address, cpus_per_run, dry_run, threads,
                                       artifacts))
    launch(cfgs, resolve_db(db), opts, tags)
