"""The ``bcpo`` command: a thin shell over the library, one module per command group."""

from __future__ import annotations

import typer

from . import ablate, bench, evaluate, report, runs, sweep, train, window

app = typer.Typer(
    name="bcpo",
    help="Train, store and report contextual-RL experiments (BCPO and its baselines).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
app.command("train")(train.train)
app.command("eval")(evaluate.eval_cmd)
app.command("stress")(evaluate.stress_cmd)
app.command("ablate")(ablate.ablate)
app.command("report")(report.report)
app.command("window")(window.window)
app.command("bench")(bench.bench_cmd)
app.add_typer(runs.app, name="runs")
app.add_typer(sweep.app, name="sweep")


def main() -> None:
    app()
