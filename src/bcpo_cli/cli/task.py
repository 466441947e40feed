"""``bcpo task check TASK``: does the task's context take effect, and the effect it names?
(``bcpo_cli.envs.check``.)  Exit 0 when every dimension passes, 1 when one does nothing or scales the
wrong field, 2 on a bad task name or file."""

from __future__ import annotations

import json
import math

import typer
from rich.table import Table

from ..envs import TaskError
from ..envs.check import DIVERGENCE_MIN, FIELD_TOL, STEPS, check_task
from ..experiment import check_env
from .common import bad_input, out

app = typer.Typer(help="Check a task: its context's fields, resets and effect on the dynamics.",
                  no_args_is_help=True)


@app.command("check")
def check(
    task: str = typer.Argument(..., help="A built-in task name or a task file (.toml)."),
    steps: int = typer.Option(STEPS, "--steps", help="Steps of the dynamics check."),
    as_json: bool = typer.Option(False, "--json", help="Machine-readable output."),
) -> None:
    """Measure, at the ends of the task's stress range, every scaled field against a hand-edited model,
    the fields after each reset, and how far the same actions' trajectory moves from κ = 1's."""
    if not 1 <= steps <= 100_000:
        bad_input(f"--steps must be >= 1 and <= 100,000, got {steps}")
    try:
        spec = check_env(task)
        rows = check_task(spec, steps)
    except (TaskError, ValueError) as e:
        bad_input(str(e))
    if as_json:
        out.print_json(json.dumps([{**r.__dict__, "ok": r.ok, "takes_effect": r.takes_effect}
                                   for r in rows], default=str))
    else:
        t = Table(title=f"task {spec.name}: each context dimension at its stress ends"
                        + (" (the other dims nominal)" if len(rows) > 1 else ""))
        for c in ("dimension", "scales", "ends", "field error", "reset error",
                  "divergence (low, high end)", "verdict"):
            t.add_column(c, overflow="fold", no_wrap=c == "verdict")  # folds, never "…"
        for r in rows:
            field = "n/a" if math.isnan(r.field_error) else f"{r.field_error:.2g}"
            verdict = ("ok" if r.ok else "does nothing" if not r.takes_effect else "wrong fields")
            t.add_row(r.name, r.what, f"{r.ends[0]:g}, {r.ends[1]:g}", field, f"{r.reset_error:.2g}",
                      f"{r.divergence[0]:.3g}, {r.divergence[1]:.3g} ({r.steps} steps)", verdict)
        out.print(t)
        out.print(f"field and reset errors must be <= {FIELD_TOL:g} (against a model compiled from the "
                  f"task's XML with each target edited by hand); a divergence <= {DIVERGENCE_MIN:g} "
                  "from κ = 1's trajectory under the same actions means the context changes nothing.",
                  highlight=False)
    bad = [r.name for r in rows if not r.ok]
    if bad:
        if not as_json:
            out.print(f"failed: {', '.join(bad)}", highlight=False)
        raise typer.Exit(1)
