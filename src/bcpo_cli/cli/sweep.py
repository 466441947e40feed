"""``bcpo sweep``: run or inspect a declarative sweep file (see sweeps/)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import typer
from rich.table import Table

from ..config import ConfigError, RunConfig
from ..experiment import load_sweep
from .common import ArtifactsOption, DBOption, bad_input, check_machine_speed, open_store, out, resolve_db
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
    estimate: bool = typer.Option(
        False, "--estimate", help="Instead: the estimated core-hours and wall hours per task and algorithm "
        "from measured rates (bcpo_cli.cost); reads no database."),
    cores: int | None = typer.Option(
        None, "--cores", help="--estimate: cores to run on (default: this host's; with --executor ray, "
        "the Ray cluster's CPUs)."),
    executor: str = typer.Option(
        "local", "--executor",
        help="--estimate: local (worker processes sharing the cores) or ray (one run per CPU)."),
) -> None:
    """List the sweep's cells and their status in the store (or, with --estimate, what they cost)."""
    sweep = _load(path)
    if estimate:
        _show_estimate(path, sweep.configs(), cores, executor, as_json)
        return
    store = open_store(db, create=True)  # an empty database: every cell PENDING
    if store.schema == "absent":
        store.close()
    rows = []
    for cfg in sweep.configs():
        rec = store.find_run(cfg.config_hash()) if store.schema != "absent" else None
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


MAX_CORES = 1_000_000
"""Upper bound of ``--cores`` (a count a user types, as ``bcpo_cli.limits``)."""


def _show_estimate(path: Path, cfgs: Sequence[RunConfig], cores: int | None, executor: str,
                   as_json: bool) -> None:
    from ..cores import host_cores
    from ..cost import batch_precision, machine_gflops, machine_rates, measured_note, sweep_estimate

    if executor not in ("local", "ray"):
        bad_input(f"invalid --executor {executor!r}; valid: local, ray")
    if cores is not None and not 1 <= cores <= MAX_CORES:
        bad_input(f"--cores must be >= 1 and <= {MAX_CORES:,}, got {cores}")
    n = cores or host_cores()
    check_machine_speed()
    # the shipped rates of the sweep's precision at this machine's speed (cost.scale_to_machine)
    rates = machine_rates(batch_precision(cfgs))
    groups, total = sweep_estimate(cfgs, n, ray=executor == "ray", rates=rates)
    where = f"{n} CPUs of a Ray cluster (one run per CPU)" if executor == "ray" else f"{n} cores here"
    if as_json:
        out.print_json(json.dumps({"cores": n, "executor": executor, "rates": measured_note(rates),
                                   "machine_gflops": machine_gflops(),
                                   "groups": [g.__dict__ for g in groups],
                                   "total": {"runs": total.runs, "core_hours": total.core_hours,
                                             "wall_hours": total.wall_hours,
                                             "missing": [list(m) for m in total.missing]}}))
        return
    t = Table(title=f"{path}: estimate on {where}")
    for c in ("task", "algo", "runs", "steps", "core-h/run", "core-h", f"hours on {n}"):
        t.add_column(c, justify="right" if c not in ("task", "algo") else "left")
    f = lambda v: "?" if v is None else f"{v:,.1f}"  # noqa: E731
    for g in groups:
        t.add_row(g.env, g.algo, str(g.runs), f"{g.steps:,}", f(g.core_hours_per_run), f(g.core_hours),
                  f(g.wall_hours))
    t.add_section()
    t.add_row("all", "", str(len(cfgs)), "", "", f(total.core_hours), f(total.wall_hours))
    missing = f"; no measured rate for {', '.join('/'.join(m) for m in total.missing)} (left out)" \
        if total.missing else ""
    t.caption = (f"hours on {n}: each task/algorithm alone, and the whole sweep in its order; "
                 f"{measured_note(rates)}{missing}")
    out.print(t)
