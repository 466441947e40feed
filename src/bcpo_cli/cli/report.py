"""``bcpo report``: the paper's tables and figures from the result store (definitions: docs/reports.md)."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.text import Text

from .. import outputs
from ..config import PRECISIONS
from ..limits import MAX_EPISODES
from ..reports.tables import LAST_K
from ..store import ResultStore
from .common import DBOption, bad_input, console, open_for_reading, out, tag_filter, task_filter

TABLES = ("summary", "testing", "training", "sample-efficiency", "vs-paper", "claims", "robustness")
"""Kept equal to reports.bundle.TABLES (a test checks); listed here so --help needs no pandas import."""
DIAGNOSTIC_TABLES = ("enc-ratio", "space-order", "spdrl-alpha", "replay-gap", "replay-ablation", "cost")
"""= reports.bundle.DIAGNOSTIC_TABLES: issue 21's studies and diagnostics, --table only."""
STATS = ("rliable",)
BANDS = ("se", "range", "seeds", "ci")
"""Kept equal to reports.figures.BANDS (a test checks), as TABLES."""


def report(
    table: str | None = typer.Option(
        None, "--table",
        help=f"A table: {', '.join(TABLES)}; or a diagnostic: {', '.join(DIAGNOSTIC_TABLES)}."),
    summary: bool = typer.Option(
        False, "--summary", help="The verdict summary: per task, is BCPO ahead of DR, SAC(κ = 1) and its "
        "best rival, how sure, does it use its code (= --table summary)."),
    figure: str | None = typer.Option(
        None, "--figure", help="A figure: eval-curves, train-curves, stress, beta, embedding, sac-baseline."),
    all_: bool = typer.Option(False, "--all", help="Every table and figure plus index.html into --out DIR."),
    fmt: str = typer.Option("rich", "--format", help="Table format: rich, markdown, latex, csv."),
    stats: str | None = typer.Option(
        None, "--stats", help="rliable: IQM with 95 % bootstrap CIs, pairwise probability of improvement."),
    out_path: Path | None = typer.Option(
        None, "--out", help="Figure file (.png/.pdf) or, with --all, a directory."),
    db: str | None = DBOption,
    algo: str | None = typer.Option(None, "--algo", help="Only this algorithm."),
    env: str | None = typer.Option(None, "--env", help="Only this task."),
    tag: str | None = typer.Option(
        None, "--tag", help="Only runs tagged key, key=value or key=prefix* (default: main runs only)."),
    arm: str | None = typer.Option(
        None, "--arm", help="A comparison arm (runs tagged arm=NAME) in place of the main runs of the "
        "algorithms and tasks it covers, e.g. --arm beta-over-run."),
    precision: str = typer.Option(
        "fp32", "--precision", help=f"Only runs of this precision: {', '.join(PRECISIONS)} (a cell never "
        "mixes runs that computed differently)."),
    last_k: int = typer.Option(
        LAST_K, "--last-k", help="Asymptotic return: mean of a run's last K evaluations."),
    band: str | None = typer.Option(
        None, "--band", help="Figure shading: se (± 1 standard error), range (lowest to highest seed), "
        "seeds (each seed's curve), ci (95 % t-interval); default per figure (docs/reports.md)."),
    warmup_snapshots: bool = typer.Option(
        False, "--warmup-snapshots", help="Fig. 7: also the snapshots taken in the warm-up, before the "
        "encoder's first update."),
    force: bool = typer.Option(
        False, "--force", help="Replace --out files bcpo did not write, and symbolic links (the link itself, "
        "never its target)."),
) -> None:
    """Print a table, draw a figure, or write every table and figure with an index.html."""
    from ..reports import bundle
    from ..reports import formats as fm
    from ..reports import plots as P
    from ..reports.data import NoData, Selection

    chosen = [n for n, v in (("--table", table), ("--summary", summary), ("--figure", figure),
                             ("--all", all_)) if v]
    if len(chosen) != 1:
        bad_input("give exactly one of --table, --summary, --figure or --all"
                  + (f" (got {' and '.join(chosen)})" if chosen else ""))
    if summary:
        table = "summary"
    if table is not None and table not in TABLES + DIAGNOSTIC_TABLES:
        bad_input(f"invalid --table {table!r}; valid: {', '.join(TABLES + DIAGNOSTIC_TABLES)}")
    if figure is not None and figure not in P.FIGURES:
        bad_input(f"invalid --figure {figure!r}; valid: {', '.join(P.FIGURES)}")
    if fmt not in fm.FORMATS:
        bad_input(f"invalid --format {fmt!r}; valid: {', '.join(fm.FORMATS)}")
    if fmt != "rich" and table is None:
        bad_input("--format applies to --table only (--all writes every format)")
    if stats is not None:
        if stats not in STATS:
            bad_input(f"invalid --stats {stats!r}; valid: {', '.join(STATS)}")
        if table not in ("testing", "training"):
            bad_input("--stats rliable goes with --table testing or --table training")
    if band is not None:
        if band not in BANDS:
            bad_input(f"invalid --band {band!r}; valid: {', '.join(BANDS)}")
        if figure is None and not all_:
            bad_input("--band goes with --figure or --all")
    if warmup_snapshots and not (figure == "embedding" or all_):
        bad_input("--warmup-snapshots goes with --figure embedding or --all")
    if not 1 <= last_k <= MAX_EPISODES:
        bad_input(f"--last-k must be >= 1 and <= {MAX_EPISODES:,} (evaluations of a run), got {last_k}")
    tag_filter(tag)
    if precision not in PRECISIONS:
        bad_input(f"unknown --precision {precision!r}; valid: {', '.join(PRECISIONS)}")
    if figure is not None:
        if out_path is None or out_path.suffix.lower() not in P.SUFFIXES:
            bad_input(f"--figure needs --out FILE ending in {' or '.join(P.SUFFIXES)}")
        if not out_path.parent.resolve().is_dir():
            bad_input(f"directory {str(out_path.parent)!r} of --out does not exist")
    if all_ and out_path is None:
        bad_input("--all needs --out DIR")
    try:
        # A figure file is ours when bcpo wrote it (our mark in its metadata), never a database, a
        # document or another program's figure that happens to carry the name.
        if figure is not None and out_path is not None:
            outputs.check(out_path, force=force, ours=outputs.written_by_us, need=outputs.FIGURE_BYTES)
        if all_ and out_path is not None:
            bundle.check_out_dir(out_path, force)
    except outputs.OutputRefused as e:
        bad_input(str(e))
    if table is not None and out_path is not None:
        bad_input("--out goes with --figure or --all; tables print to stdout (redirect them)")
    if table in bundle.STUDIES and (algo, env, arm) != (None, None, None):
        given = ", ".join(f for f, v in (("--algo", algo), ("--env", env), ("--arm", arm)) if v is not None)
        bad_input(f"--table {table} reads its study's runs (tagged {bundle.STUDIES[table][0]}) and takes "
                  f"only --tag; {given} does not apply")

    store = open_for_reading(db)
    env = _check_filters(store, algo, env)
    if arm is not None:
        arms = sorted({store.tags(r.id)["arm"] for r in store.list_runs(tag="arm")})
        if arm not in arms:
            bad_input(f"invalid --arm {arm!r}; valid: {', '.join(arms) or 'none (no run is tagged arm=...)'}")
        if tag is not None:
            bad_input("--arm and --tag exclude each other (--tag selects exactly the tagged runs)")
    sel = Selection(algo, env, tag, arm, precision)
    url = store.url
    try:
        if table == "summary" and fmt == "rich":  # one line per task: wraps at any width, never cuts
            from ..reports import claims as C

            for line in fm.summary_lines(C.summary(store, sel, last_k)):
                out.print(line, highlight=False, markup=False)
        elif table is not None:
            if stats:
                grids, tidy = bundle.stats_grids(store, table, sel, last_k)
            else:
                grids, tidy = bundle.table_grids(store, table, sel, last_k)
            if fmt == "rich":
                for g in grids:
                    out.print(fm.to_rich(g))
            else:
                typer.echo(fm.to_csv(tidy) if fmt == "csv" else fm.render(grids, fmt), nl=False)
        elif figure is not None:
            assert out_path is not None
            fig, _ = bundle.figure(store, figure, sel, band, warmup_snapshots)
            with outputs.replacing(out_path) as tmp:
                P.save(fig, tmp)
            console.print(f"wrote {out_path}")
        else:
            assert out_path is not None
            with console.status("rendering") as status:
                items = bundle.write_all(store, out_path, url, sel, last_k,
                                         progress=lambda s: status.update(f"rendering {s}"), force=force,
                                         band=band, warmup=warmup_snapshots)
            for it in items:
                if it.message:
                    console.print(Text.assemble(("skipped", "yellow"), f" {it.kind} {it.name}: {it.message}"),
                                  highlight=False)
            done = len(items) - sum(bool(i.message) for i in items)
            console.print(f"wrote {done} of {len(items)} outputs and {out_path / 'index.html'}")
            if not done:
                raise typer.Exit(1)
    except NoData as e:
        console.print(Text.assemble(("Nothing to report:", "bold red"), f" {e}"), highlight=False)
        raise typer.Exit(1) from None
    finally:
        store.close()


def _check_filters(store: ResultStore, algo: str | None, env: str | None) -> str | None:
    """Exit 2 on an unknown ``--algo``; the task name ``--env`` means (``task_filter``)."""
    from ..algos import ALGOS

    if algo is not None:
        valid = sorted(set(ALGOS) | {"sac"} | {r.algo for r in store.list_runs()})
        if algo not in valid:
            bad_input(f"invalid --algo {algo!r}; valid: {', '.join(valid)}")
    return task_filter(env, store)
