"""``bcpo sweep``: run or inspect a declarative sweep file (see sweeps/)."""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.table import Table

from ..config import ConfigError
from ..experiment import load_sweep
from .common import ArtifactsOption, DBOption, bad_input, open_store, out, resolve_db
from .launch import (
    AddressOption,
    CpusOption,
    DryRunOption,
    ExecutorOption,
    LaunchOptions,
    ThreadsOption,
    check_options,
    launch,
)

app = typer.Typer(help="Run or inspect sweep files.", no_args_is_help=True)


def _load(path: Path):
    try:
        return load_sweep(path)
    except ConfigError as e:
        bad_input(str(e))


@app.command("run")
def run_sweep(
    path: Path = typer.Argument(..., help="Sweep TOML file."),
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
    """Run every cell of the sweep; cells already COMPLETED in the store are skipped."""
    sweep = _load(path)
    url = resolve_db(db)
    opts = check_options(LaunchOptions(device, workers, executor, address, cpus_per_run, dry_run, threads,
                                       artifacts))
    launch(sweep.configs(), url, opts)


@app.command("show")
def show_sweep(
    path: Path = typer.Argument(..., help="Sweep TOML file."),
    db: str | None = DBOption,
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
) -> None:
    """List the sweep's cells and their status in the store."""
    sweep = _load(path)
    store = open_store(db)
    rows = []
    for cfg in sweep.configs():
        rec = store.find_run(cfg.config_hash())
        stale = rec.stale_reason() if rec else None
        rows.append({"algo": cfg.algo, "env": cfg.env, "seed": cfg.seed,
                     "config_hash": cfg.config_hash(), "run_id": rec.id if rec else None,
                     "status": rec.status if rec else "PENDING", "stale": stale})
    if as_json:
        out.print_json(json.dumps(rows))
        return
    t = Table(title=str(path))
    for c in ("algo", "env", "seed", "config_hash", "run_id", "status"):
        t.add_column(c)
    for r in rows:
        status = f"{r['status']} (stale: {r['stale']}; re-run resumes it)" if r["stale"] else r["status"]
        t.add_row(*(str(r[c]) for c in ("algo", "env", "seed", "config_hash", "run_id")), status)
    done = sum(r["status"] == "COMPLETED" for r in rows)
    t.caption = f"{done}/{len(rows)} completed, {sum(bool(r['stale']) for r in rows)} stale"
    out.print(t)
