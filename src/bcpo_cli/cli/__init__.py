"""The ``bcpo`` command: a thin shell over the library, one module per command group."""

from __future__ import annotations

import inspect

import typer

from . import ablate, bench, evaluate, report, runs, serve, sweep, task, train, window


def _refuse_repeated_options(parse_args):  # type: ignore[no-untyped-def]
    """Click keeps the last value of an option given twice (`report --env cartpole --env hopper` reported
    Hopper alone, silently): every command refuses a second value of an option that takes one (exit 2).
    Options that take several (``multiple``) and flags are left alone."""
    def takes_one(p) -> bool:  # type: ignore[no-untyped-def]  # click's Option, vendored or not
        return (getattr(p, "param_type_name", "") == "option" and not getattr(p, "multiple", False)
                and not getattr(p, "is_flag", False) and not getattr(p, "count", False))

    def checked(self, ctx, args):  # type: ignore[no-untyped-def]
        single = {name: p for p in self.params if takes_one(p) for name in (*p.opts, *p.secondary_opts)}
        given: dict[str, list[str]] = {}
        for a in args:
            if a == "--":
                break
            name = a.split("=", 1)[0] if a.startswith("--") else a
            if name in single:
                given.setdefault(max(single[name].opts, key=len), []).append(name)
        for opt, names in given.items():
            if len(names) > 1:
                raise typer.BadParameter(f"{opt} given {len(names)} times; valid: once (it takes one "
                                         "value)", ctx=ctx)
        return parse_args(self, ctx, args)

    return checked


typer.core.TyperCommand.parse_args = _refuse_repeated_options(typer.core.TyperCommand.parse_args)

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
app.command("serve")(serve.serve)
app.add_typer(runs.app, name="runs")
app.add_typer(sweep.app, name="sweep")
app.add_typer(task.app, name="task")


def _one_line_summaries(t: typer.Typer) -> None:
    """Give each command its docstring's first paragraph as one line for the commands panel of
    ``--help``: Typer's rich mode keeps a paragraph's single line breaks there, which split a summary
    mid-sentence ("on a kappa grid far" / "beyond training")."""
    for info in t.registered_commands:
        if info.short_help is None and info.callback is not None and info.callback.__doc__:
            info.short_help = " ".join(inspect.cleandoc(info.callback.__doc__).split("\n\n")[0].split())
    for group in t.registered_groups:
        if group.typer_instance is not None:
            _one_line_summaries(group.typer_instance)


_one_line_summaries(app)


TRACEBACK_ENV = "BCPO_TRACEBACK"
"""Set to 1 to see the traceback of an unexpected error (for a bug report) instead of its one line."""


def main() -> None:
    """The console script.  An error that no command turned into its own message is a bug: it prints one
    line naming the exception (its database secrets masked, ``common.hide_secrets``) and how to see the
    traceback, and exits 1, never a raw traceback that could quote a URL or a user's file."""
    import os
    import sys

    from .common import hide_secrets

    try:
        app()
    except Exception as e:  # SystemExit and KeyboardInterrupt pass (typer's exit codes, Ctrl-C)
        if os.environ.get(TRACEBACK_ENV) == "1":
            raise
        if (env := environment_failure(e)) is not None:  # the machine's fault, not bcpo's
            print(f"Error: {hide_secrets(env)}; the command stopped there (every file it finished is "
                  "whole, a partial one is removed): fix that and re-run it", file=sys.stderr)
            sys.exit(1)
        first = hide_secrets(str(e).strip().splitlines()[0] if str(e).strip() else "")
        print(f"Error: unexpected {type(e).__name__}: {first} (a bug in bcpo-cli; {TRACEBACK_ENV}=1 shows "
              "the traceback)", file=sys.stderr)
        sys.exit(1)


def environment_failure(e: BaseException) -> str | None:
    """What failed, in one line, if ``e`` is the filesystem's or the database server's refusal (a full
    disk, a lost mount, a quota) rather than a bug: an ``OSError``, or a database error saying the disk
    is full or failed; or any error raised while handling one (matplotlib's PDF writer, cut short by
    ENOSPC, fails again with an AttributeError while closing its file)."""
    seen: BaseException | None = e
    for _ in range(8):  # the chain of exceptions that were being handled when this one was raised
        if seen is None:
            return None
        if (found := _environment_failure(seen)) is not None:
            return found
        seen = seen.__cause__ or seen.__context__
    return None


def _environment_failure(e: BaseException) -> str | None:
    if isinstance(e, OSError):
        where = f" ({e.filename})" if getattr(e, "filename", None) else ""
        return f"{e.strerror or type(e).__name__}{where}"
    orig = getattr(e, "orig", None)
    text = str(orig if orig is not None else "").strip().splitlines()
    if text and any(k in text[0] for k in ("disk is full", "disk I/O error", "No space left")):
        return f"the database could not be written: {text[0]}"
    return None
