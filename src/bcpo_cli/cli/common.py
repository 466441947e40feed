"""Shared CLI pieces: the ``--db`` and ``--artifacts`` options, input errors (exit 2), progress display."""

from __future__ import annotations

import importlib.util
import os
import sys
import time
from pathlib import Path
from typing import Any, NoReturn

import typer
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
)
from rich.text import Text
from sqlalchemy.engine import make_url

from ..eta import RunClock, format_eta
from ..limits import TAG_KEY_CHARS, TAG_VALUE_CHARS
from ..store import (
    ResultStore,
    StoreOpenError,
    StoreURLError,
    heartbeat_limit,
    redact,
    scrub,
    validate_url,
)
from ..training import ARTIFACTS_ENV, CODE_TAG, GEMM_TAG, resolve_artifacts

DEFAULT_DB = "sqlite:///results.db"
# Messages are not hard-wrapped when stderr is a pipe or a file (a cron job's log, a test): a line break
# rich inserted at $COLUMNS would split a message mid-phrase for whoever greps it.
# markup=False: every string printed is text, whatever it holds ("[/x]" in a tag, a failure reason, a
# path): rich would read it as markup and crash or drop it.  Styled parts are rich Text objects.
console = Console(stderr=True, soft_wrap=not sys.stderr.isatty(), markup=False)
out = Console(markup=False)

DBOption = typer.Option(
    None, "--db",
    help="SQLAlchemy database URL (or a path to a SQLite file). "
    "Default: $BCPO_DB, else sqlite:///results.db in the current directory.",
)

ArtifactsOption = typer.Option(
    None, "--artifacts", metavar="DIR",
    help="Directory for checkpoints and final policies (created if missing; on a cluster, a path on a "
    "filesystem shared by every node). Default: $BCPO_ARTIFACTS, else <db>.artifacts/ beside a SQLite "
    "file, else ./bcpo-artifacts.",
)


_URLS: list[str] = []
"""The database URL of the command running (``resolve_db``): its secrets never reach a message."""


def hide_secrets(text: str) -> str:
    """``text`` with every secret of the command's database URLs masked (``store.scrub``)."""
    for url in _URLS:
        text = scrub(text, url)
    return text


def bad_input(msg: str) -> NoReturn:
    """Report invalid input and exit with code 2 (nothing has been written)."""
    # As plain text: messages quote user input and TOML sections ("[algo]", "A:B:N") that rich would
    # otherwise read as markup or emoji codes.  One line whatever the terminal's width (soft_wrap).
    console.print(Text.assemble(("Error: ", "bold red"), hide_secrets(msg)), highlight=False, soft_wrap=True)
    raise typer.Exit(2)


def task_filter(env: str | None, store: ResultStore) -> str | None:
    """The task name an ``--env`` filter of stored runs means: a built-in task, a task's name as stored,
    an installed entry point, or a task file (its ``name``); anything else exits 2 naming the valid."""
    from ..envs import TASKS, TaskError, is_task_file, resolve_task
    from ..envs.tasks import entry_point_names

    if env is None:
        return None
    if is_task_file(env):
        try:
            return resolve_task(env).name
        except TaskError as e:
            bad_input(str(e))
    stored = sorted({r.env for r in store.list_runs()} - set(TASKS))
    if env in TASKS or env in stored or env in entry_point_names():
        return env
    bad_input(f"invalid --env {env!r}; valid: {', '.join([*TASKS, *stored])}, or a task file (.toml)")


RESERVED_TAGS = {CODE_TAG: "training writes it (the code that made the run's rows, its provenance)",
                 GEMM_TAG: "training writes it (what computed the run's matrix products)"}
"""Tags the trainer owns (``training.CODE_TAG``): no command takes them from a user."""


def check_tag_key(key: str, option: str) -> None:
    """Exit 2 unless ``key`` may be given by a user: not one the trainer owns, within the store's length."""
    if key in RESERVED_TAGS:
        bad_input(f"{option}: tag {key!r} cannot be set or removed by hand: {RESERVED_TAGS[key]}")
    if len(key) > TAG_KEY_CHARS:
        bad_input(f"{option}: tag key {key[:20]!r}... has {len(key)} characters; valid: at most "
                  f"{TAG_KEY_CHARS}")


def parse_tags(items: list[str], option: str = "--tag") -> dict[str, str]:
    """``KEY=VALUE`` items of ``option`` as a mapping; a malformed item, a repeated key, a key the trainer
    owns, or a key or value longer than the store holds (on every backend alike) is bad input."""
    out: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip() or not value.strip():
            bad_input(f"{option} must be KEY=VALUE with both parts non-empty, got {item!r}")
        key, value = key.strip(), value.strip()
        if key in out:
            bad_input(f"{option} {key!r} is given twice")
        check_tag_key(key, option)
        if len(value) > TAG_VALUE_CHARS:
            bad_input(f"{option} {key}=...: the value has {len(value)} characters; valid: at most "
                      f"{TAG_VALUE_CHARS}")
        out[key] = value
    return out


def tag_filter(tag: str | None) -> str | None:
    """A ``--tag`` filter of stored runs (``key``, ``key=value`` or ``key=prefix*``); one without a key
    matches nothing, so it exits 2 rather than list or evaluate no runs."""
    if tag is not None and not tag.partition("=")[0].strip():
        bad_input(f"invalid --tag {tag!r}; valid: key, key=value or key=prefix*")
    return tag


def algo_filter(algo: str | None) -> str | None:
    """An ``--algo`` filter of stored runs: a registered algorithm, else exit 2 naming them."""
    from ..algos import ALGOS

    if algo is not None and algo not in ALGOS:
        bad_input(f"unknown algorithm {algo!r}; valid: {', '.join(ALGOS)}")
    return algo


def require_extra(module: str, extra: str, what: str) -> None:
    """Exit 2 naming the extra to install if the optional dependency ``module`` is missing: called before
    anything is written (a missing Ray must not leave QUEUED runs behind)."""
    if importlib.util.find_spec(module) is None:
        bad_input(f"{what} needs {module}, which is not installed; install the {extra} extra: "
                  f"pip install 'bcpo-cli[{extra}]'")


def resolve_db(db: str | None) -> str:
    url = db or os.environ.get("BCPO_DB") or DEFAULT_DB
    _URLS[:] = [url]  # this command's database: a process running several commands masks only its own
    try:
        return validate_url(url)
    except StoreURLError as e:
        bad_input(str(e))


def resolve_artifacts_dir(option: str | None, url: str) -> Path:
    """The absolute artifacts root for the database ``url`` (exit 2 if it cannot be a directory)."""
    root = resolve_artifacts(option, sqlite_file(url))
    given = "--artifacts" if option else f"${ARTIFACTS_ENV}" if os.environ.get(ARTIFACTS_ENV) else None
    # The nearest existing ancestor must be a directory, or the directory can never be created.
    existing = next(p for p in (root, *root.parents) if p.exists())
    if not existing.is_dir():
        what = f"{given} {str(root)!r}" if given else f"artifacts directory {str(root)!r}"
        bad_input(f"{what}: {str(existing)!r} is not a directory; valid: a directory path (created if "
                  "missing; on a cluster, on a filesystem shared by every node)")
    return root


def open_store(db: str | None, *, write: bool = False, create: bool = False, upgrade: bool = False,
               older: bool = False) -> ResultStore:
    """Open the store (exit 2 if it is corrupt, unreachable, not bcpo's, too new, or read-only when
    ``write``).  A reader never writes: it never creates a file (a mistyped path is an error, not an empty
    database), never switches a file to WAL and never migrates (a database an older bcpo-cli wrote is
    refused with the command that upgrades it).  A writer refuses in-memory SQLite, whose rows would vanish
    when the command exits.  A new or empty database (no bcpo tables) is refused unless ``create``: a
    writer then adds bcpo's schema (train, sweep run), a reader sees ``store.schema == "absent"``.  A
    database an older bcpo-cli wrote is migrated only with ``upgrade`` (``bcpo runs upgrade``): every other
    command refuses it, so an upgrade, which older versions cannot read, is never a side effect; a reader
    built to read older schemas as they are (reports, prune) passes ``older``."""
    url = resolve_db(db)
    path = sqlite_file(url)
    if write and path is None and make_url(url).get_backend_name() == "sqlite":
        bad_input(f"--db {redact(url)} is an in-memory database: every row would be lost when the command "
                  "ends; valid: a SQLite file path or a server URL")
    if not write and path is not None and not path.exists():
        bad_input(f"database {str(path)!r} does not exist; pass --db with an existing results database "
                  "(only commands that write create one)")
    try:
        heartbeat_limit()  # a malformed $BCPO_STALE_AFTER is bad input too
        store = ResultStore(url, migrate=False, create=create)  # reads the schema, writes nothing
        if store.schema == "behind" and not (upgrade or (older and not write)):
            store.close()
            bad_input(f"{redact(url)} was written by an older bcpo-cli and needs schema migrations "
                      f"{store.pending}; upgrade it once with `bcpo runs upgrade --db {redact(url)}` "
                      "(after which older versions cannot open it)")
        if write and not store.read_only:
            store.close()
            store = ResultStore(url, create=create)  # WAL mode, and the schema of a new database
        if write:
            store.require_writable()
        if store.schema != "absent":
            store.check_readable()
        return store
    except (StoreURLError, StoreOpenError) as e:
        bad_input(str(e))


def open_existing_store(db: str | None, *, upgrade: bool = False) -> ResultStore:
    """Open a database that must already exist and hold bcpo's schema (commands that amend results: eval,
    stress, runs tag): a SQLite path that is not there, an empty file or a fresh server database is an
    input error, not a database to create."""
    path = sqlite_file(resolve_db(db))
    if path is not None and not path.is_file():
        bad_input(f"database {str(path)!r} does not exist; pass --db with an existing results database")
    return open_store(db, write=True, create=False, upgrade=upgrade)


def sqlite_file(url: str) -> Path | None:
    u = make_url(url)
    if u.get_backend_name() == "sqlite" and u.database not in (None, "", ":memory:"):
        return Path(u.database).expanduser()
    return None


class RunProgress:
    """One rich progress bar per run: steps, steps/s and the last evaluation returns."""

    def __init__(self, labels: dict[int, str], totals: dict[int, int]) -> None:
        self.progress = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[sps]:>7} sps"),
            TextColumn("{task.fields[ev]}"),
            TextColumn("{task.fields[phase]}"),
            TimeElapsedColumn(),
            TextColumn("ETA {task.fields[eta]}"),
            console=console,
            refresh_per_second=4,
        )
        self.tasks: dict[int, TaskID] = {
            rid: self.progress.add_task(labels[rid], total=totals[rid], sps="-", ev="", phase="", eta="?")
            for rid in labels
        }
        # The ETA is the training phase's rate only (bcpo_cli.eta): rich's own estimate averaged the fast
        # warm-up in and froze through BCPO's encoder pre-training.
        self.clocks = {rid: RunClock(totals[rid], 0) for rid in labels}

    def __enter__(self) -> RunProgress:
        self.progress.__enter__()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.progress.__exit__(*exc)

    def finish(self, result: Any) -> None:
        """Show a finished run at its final step (Ray reports progress by polling, so may lag)."""
        tid = self.tasks.get(result.run_id)
        if tid is not None:
            self.progress.update(tid, completed=result.steps_done)

    def update(self, info: dict[str, Any]) -> None:
        tid = self.tasks.get(info.get("run_id", -1))
        if tid is None:
            return
        ev = " ".join(
            f"{k.removesuffix('_return')}={v:.1f}" for k, v in info.items() if k.endswith("_return")
        )
        sps = info.get("sps")
        clock = self.clocks[info["run_id"]]
        clock.warmup = int(info.get("warmup", clock.warmup))
        phase, eta = clock.observe(info["step"], time.monotonic(), bool(info.get("pretraining")))
        self.progress.update(
            tid, completed=info["step"], sps=f"{sps:.0f}" if sps else "-",
            ev=f"eval {ev}" if ev else "", phase=phase, eta=format_eta(eta),
        )


def open_for_reading(db: str | None) -> ResultStore:
    """Open the store read-only in spirit (reports, prune): never create a database file, never migrate;
    a database of an older schema is read as it is (the reports read what it has)."""
    url = resolve_db(db)
    path = sqlite_file(url)
    if make_url(url).get_backend_name() == "sqlite":
        if path is None:
            bad_input("this command needs a database with runs, not an in-memory SQLite")
        if not path.is_file():
            bad_input(f"no database at {make_url(url).database!r}; pass --db (a SQLite path or "
                      "SQLAlchemy URL) or set $BCPO_DB")
    return open_store(db, older=True)


def check_machine_speed() -> None:
    """A ``$BCPO_MACHINE_GFLOPS`` that is no speed (``cost.pinned_gflops``) is bad input, before any write."""
    from ..cost import pinned_gflops

    try:
        pinned_gflops()
    except ValueError as e:
        bad_input(str(e))
