"""``bcpo runs``: list and inspect stored runs; ``prune`` writes a small copy for sharing."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import typer
from rich.table import Table
from rich.text import Text
from sqlalchemy.exc import SQLAlchemyError

from ..eta import format_eta, run_progress
from ..store import RunRecord, redact
from .common import (
    DBOption,
    algo_filter,
    bad_input,
    check_tag_key,
    console,
    open_existing_store,
    open_for_reading,
    open_store,
    out,
    parse_tags,
    resolve_db,
    tag_filter,
    task_filter,
)

app = typer.Typer(help="List and inspect stored runs; write a pruned copy.", no_args_is_help=True)

STATUSES = ("QUEUED", "RUNNING", "COMPLETED", "FAILED", "KILLED")


@app.command("list")
def list_runs(
    db: str | None = DBOption,
    algo: str | None = typer.Option(None, "--algo", help="Only this algorithm."),
    env: str | None = typer.Option(None, "--env", help="Only this task."),
    status: str | None = typer.Option(None, "--status", help=f"Only this status: {STATUSES}."),
    tag: str | None = typer.Option(None, "--tag", help="Only runs tagged key, key=value or key=prefix*."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
) -> None:
    """List runs with their status, progress and last test return; RUNNING runs also with their training
    rate (env steps/s) and ETA, from the store alone (so from any terminal or host watching it)."""
    if status and status.upper() not in STATUSES:
        bad_input(f"invalid --status {status!r}; valid: {', '.join(STATUSES)}")
    store = open_store(db)
    recs = store.list_runs(algo=algo_filter(algo), env=task_filter(env, store),
                           status=status.upper() if status else None, tag=tag_filter(tag))
    rows = []
    now = time.time()
    for r in recs:
        p = run_progress(store, r, now) if r.status == "RUNNING" else None
        last = store.latest_metrics(r.id)
        test = last.get("eval/test_return", (None, None))[1]
        train = last.get("eval/train_return", (None, None))[1]
        rows.append({"id": r.id, "config_hash": r.config_hash, "algo": r.algo, "env": r.env,
                     "seed": r.seed, "status": r.status, "steps_done": r.steps_done,
                     "steps": r.steps, "eval_train_return": train, "eval_test_return": test,
                     "created_at": r.created_at.isoformat(timespec="seconds"),
                     "rate_sps": p.rate if p else None, "eta_s": p.eta if p else None,
                     "progress_note": p.note if p else None})
    if as_json:
        out.print_json(json.dumps(rows))
        return
    # Fits an 80-column terminal without cutting a cell to "…": rate and ETA only while some run is
    # RUNNING (they are "-" for every other run), one space between columns, no box.
    live = any(r["status"] == "RUNNING" for r in rows)
    cols = ["id", "algo", "env", "seed", "status", "steps", *(["sps", "ETA"] if live else []), "train",
            "test"]
    t = Table(title=f"{len(rows)} runs", caption="train, test: the last evaluation's mean return",
              box=None, padding=(0, 1), collapse_padding=True, pad_edge=False, header_style="bold")
    for c in cols:
        t.add_column(c, no_wrap=True, justify="right" if c in ("id", "seed", "sps", "train", "test")
                     else "left")
    for r in rows:
        running = r["status"] == "RUNNING"
        rate = (f"{r['rate_sps']:.3g}" if r["rate_sps"] is not None else r["progress_note"] or "?") \
            if running else "-"
        eta = format_eta(r["eta_s"]) if running and r["progress_note"] != "stale" else "-"
        t.add_row(str(r["id"]), r["algo"], r["env"], str(r["seed"]), r["status"],
                  _steps(r["steps_done"], r["steps"]), *([rate, eta] if live else []),
                  _ret(r["eval_train_return"]), _ret(r["eval_test_return"]))
    out.print(t)


def task_of(config: dict[str, Any]) -> dict[str, Any] | None:
    """The task a stored run trained on: its stored resolved content (a task file or entry point), or
    the built-in task's definition in this version (``envs.TASKS``)."""
    import dataclasses

    from ..envs import TASKS

    if config.get("spec"):
        return dict(config["spec"])
    spec = TASKS.get(str(config.get("env")))
    return dataclasses.asdict(spec) if spec is not None else None


ONE_KAPPA_FIELDS = ("discrete_train", "train_range", "test_range", "stress_range")
DIMS_FIELDS = ("dims", "points", "stress_pair", "pair_points")


def _targets_value(v: list[dict[str, Any]]) -> str:
    return "; ".join(f"{t['kind']}" + (f" of {', '.join(t['names'])}" if t["names"] else "") for t in v)


def _task_value(v: Any) -> str:
    if isinstance(v, list) and v and isinstance(v[0], dict):
        if "kind" in v[0]:  # targets
            return _targets_value(v)
        # dims: each with its targets (none for a built-in model's parameter) and its own sets
        return " | ".join(f"{d['name']}: {_targets_value(d['targets']) or 'its parameter'}; train "
                          f"{d['train']}, discrete {d['discrete']}, test {d['test']}, stress {d['stress']}"
                          for d in v)
    return str(v) if v not in ("", None, []) else "-"


@app.command("show")
def show_run(
    run: str = typer.Argument(..., help="Run id or a unique prefix of its config hash."),
    db: str | None = DBOption,
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
) -> None:
    """Show one run: provenance, params, latest metrics and evaluation summary."""
    store = open_store(db)
    rec = store.get_run(run)
    if rec is None:
        bad_input(f"no run {run!r}; see `bcpo runs list` for ids and hashes")
    detail = rec.to_json()
    detail["params"] = store.params(rec.id)
    detail["latest_metrics"] = {k: {"step": s, "value": v}
                                for k, (s, v) in store.latest_metrics(rec.id).items()}
    detail["evaluations"] = store.evaluation_summary(rec.id)
    detail["tags"] = store.tags(rec.id)
    detail["task"] = task_of(json.loads(rec.config_json))
    detail["precision"] = json.loads(rec.config_json).get("precision", "fp32")  # stored before it: fp32
    detail["artifacts"] = [
        {"kind": k, "path": p, "step": s, "bytes": _size(_on_disk(k, Path(p)))}
        for k, p, s in store.artifacts(rec.id)
    ]
    if as_json:
        out.print_json(json.dumps(detail, default=str))
        return
    head = Table(show_header=False, title=f"run {rec.id}")
    for k in ("config_hash", "algo", "env", "seed", "status", "steps_done", "steps", "created_at",
              "started_at", "ended_at", "git_commit", "git_dirty", "host", "device", "precision",
              "failure_reason"):
        head.add_row(k, str(detail.get(k)))
    out.print(head)
    if detail["tags"]:
        out.print("tags: " + ", ".join(f"{k}={v}" for k, v in detail["tags"].items()), highlight=False)
    if detail["task"]:
        t = Table(show_header=False, title=f"task {rec.env}")
        # a task with dims: each dim's sets stand for the one-kappa ones; without: no dims fields
        hidden = (ONE_KAPPA_FIELDS if detail["task"].get("dims") else DIMS_FIELDS)
        for k, v in detail["task"].items():
            if k not in hidden:
                t.add_row(k, _task_value(v))
        out.print(t)
    a = Table(title="artifacts")
    for c in ("kind", "step", "size", "path"):
        a.add_column(c)
    for art in detail["artifacts"]:
        size = "missing" if art["bytes"] is None else _human(art["bytes"])
        a.add_row(art["kind"], str(art["step"]), size, art["path"])
    out.print(a)
    m = Table(title="latest metrics")
    for c in ("key", "step", "value"):
        m.add_column(c)
    for k, v in detail["latest_metrics"].items():
        m.add_row(k, str(v["step"]), _fmt(v["value"]))
    out.print(m)
    e = Table(title="evaluations")
    for c in ("step", "split", "mean", "min", "max", "n"):
        e.add_column(c)
    for r in detail["evaluations"]:
        e.add_row(str(r["step"]), r["split"], _fmt(r["mean_return"]), _fmt(r["min_return"]),
                  _fmt(r["max_return"]), str(r["episodes"]))
    out.print(e)


@app.command("tag")
def tag_runs(
    runs: list[str] = typer.Argument(..., help="Run ids or unique prefixes of config hashes."),
    set_: list[str] | None = typer.Option(
        None, "--set", help="KEY=VALUE to attach (repeatable); a key the run has takes the new value."),
    remove: list[str] | None = typer.Option(None, "--remove", help="KEY to take off (repeatable)."),
    db: str | None = DBOption,
) -> None:
    """Label runs after they ran (a superseded comparison arm: --set arm=old), or take labels off;
    select them with --tag in runs list, report, stress and eval."""
    sets = parse_tags(set_ or [], "--set")
    keys: list[str] = []
    for key in remove or []:
        if not key.strip() or "=" in key:
            bad_input(f"--remove takes a KEY (no '='), got {key!r}")
        keys.append(key.strip())
    if not sets and not keys:
        bad_input("nothing to do: give --set KEY=VALUE and/or --remove KEY")
    for key in keys:
        check_tag_key(key, "--remove")
    if both := sorted(set(sets) & set(keys)):
        bad_input(f"--set and --remove both name {', '.join(both)}; valid: each key once")
    if starred := [f"{k}={v}" for k, v in sets.items() if "*" in v]:
        bad_input(f"--set {starred[0]!r}: a value cannot hold '*' (--tag key=prefix* reads it as a pattern)")
    store = open_existing_store(db)
    recs: dict[int, RunRecord] = {}
    for ref in runs:  # every run is found before any is written
        rec = store.get_run(ref)
        if rec is None:
            bad_input(f"no run {ref!r}; see `bcpo runs list` for ids and hashes")
        recs[rec.id] = rec
    try:
        done = store.retag(list(recs), sets, keys)  # one transaction: all runs or none
    except SQLAlchemyError as e:
        console.print(Text.assemble(("error:", "red"), " the database refused the write, so no run was "
                                    f"changed: {getattr(e, 'orig', None) or e}"), highlight=False)
        raise typer.Exit(1) from None
    for rec in recs.values():
        before, gone = done[rec.id]
        said = [f"{k}={v}" + (f" (was {before[k]})" if k in before and before[k] != v else "")
                for k, v in sets.items()]
        said += [f"removed {k}" for k in gone] + [f"had no {k}" for k in keys if k not in gone]
        out.print(f"run {rec.id} ({rec.algo}/{rec.env}/seed {rec.seed}): {'; '.join(said)}", highlight=False)


@app.command("prune")
def prune(
    out_path: Path = typer.Option(..., "--out", help="The new SQLite file to write (must not exist)."),
    db: str | None = DBOption,
    force: bool = typer.Option(
        False, "--force", help="Replace an existing --out file or link (never the source database)."),
    exclude_tag: list[str] | None = typer.Option(
        None, "--exclude-tag", help="KEY=VALUE: leave out the runs with this tag (repeatable), e.g. a "
        "superseded comparison arm."),
) -> None:
    """Write a copy of the store with only what `bcpo report` reads: COMPLETED runs with their params and
    tags, the metrics the reports use, and the stress evaluations (the source is not changed)."""
    from .. import outputs
    from ..reports.data import REPORT_METRICS, REPORT_SPLITS
    from ..store.prune import prune_copy

    try:
        outputs.check(out_path, force=force)
    except outputs.OutputRefused as e:
        bad_input(str(e))
    if not out_path.parent.resolve().is_dir():
        bad_input(f"directory {str(out_path.parent)!r} of --out does not exist")
    exclude = []
    for item in exclude_tag or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip() or not value.strip():
            bad_input(f"--exclude-tag must be KEY=VALUE with both parts non-empty, got {item!r}")
        exclude.append((key.strip(), value.strip()))
    store = open_for_reading(db)
    # --force replaces the link or file at --out, never the database it is pruning
    if store.sqlite_path == out_path.parent.resolve() / out_path.name:
        store.close()
        bad_input(f"--out {str(out_path)!r} is the source database; valid: a new file")
    if (src := store.sqlite_path) is not None:  # the copy is at most the source's size: room for it?
        try:
            outputs.check_writable(out_path.parent, "--out", need=src.stat().st_size)
        except outputs.OutputRefused as e:
            store.close()
            bad_input(str(e))
    for key, value in exclude:  # a typo would silently keep the arm it meant to leave out
        known = sorted({store.tags(r.id)[key] for r in store.list_runs(tag=key)})
        if value not in known:  # exact values only: prune matches exactly ("arm=beta*" is no pattern)
            store.close()
            bad_input(f"--exclude-tag {key}={value}: no run carries it; valid values of {key!r}: "
                      f"{', '.join(known) or 'none (no run has the tag)'}")
    try:
        with console.status("copying"):
            st = prune_copy(store, out_path, REPORT_METRICS, REPORT_SPLITS, replace=force,
                            exclude=tuple(exclude))
    finally:
        store.close()
    console.print(f"wrote {out_path} ({_human(st.bytes)}): {st.runs} COMPLETED runs, {st.metrics} metric "
                  f"rows, {st.evaluations} evaluation rows; left out {st.dropped_runs - st.excluded} "
                  f"unfinished runs{f', {st.excluded} runs by --exclude-tag' if exclude else ''}, "
                  f"{st.dropped_metrics} metric rows, {st.dropped_evaluations} evaluation rows",
                  highlight=False)


def _on_disk(kind: str, p: Path) -> Path:
    """What an artifact occupies: a checkpoint records its state file, but its replay chunks beside it
    are most of its bytes (the run's directory holds nothing else while it is unfinished)."""
    return p.parent if kind == "checkpoint" and p.suffix == ".pt" else p


def _size(p: Path) -> int | None:
    """Bytes on disk of a file or a directory's files; None if it is gone."""
    if p.is_file():
        return p.stat().st_size
    if p.is_dir():
        return sum(f.stat().st_size for f in p.rglob("*") if f.is_file())
    return None


def _human(n: int) -> str:
    size, unit = float(n), "B"
    for unit in ("B", "KB", "MB", "GB"):
        if size < 1024 or unit == "GB":
            break
        size /= 1024
    return f"{n} B" if unit == "B" else f"{size:.1f} {unit}"


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.4g}"


def _ret(v: float | None) -> str:
    """A return in at most 6 characters: one decimal below 1,000, whole numbers above (never 1.2e+04)."""
    return "-" if v is None else f"{v:.1f}" if abs(v) < 1000 else f"{v:.0f}"


def _steps(done: int, total: int) -> str:
    """Progress as done/total, in thousands from 100k steps on (21k/500k), so it stays 12 characters."""
    if total < 100_000:
        return f"{done}/{total}"
    return f"{done / 1000:.1f}".removesuffix(".0") + "k/" + f"{total / 1000:.1f}".removesuffix(".0") + "k"


@app.command("upgrade")
def upgrade(db: str | None = DBOption) -> None:
    """Apply the schema migrations a database written by an older bcpo-cli lacks (commands that only read
    refuse such a database: an upgrade, which older versions cannot open, is never a side effect)."""
    store = open_existing_store(db, upgrade=True)
    done = store.migrated
    store.close()
    where = resolve_db(db)
    if done:
        out.print(f"upgraded {redact(where)}: applied {', '.join(done)}", highlight=False)
    else:
        out.print(f"{redact(where)} is up to date; nothing to do", highlight=False)
