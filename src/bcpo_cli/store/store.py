"""``ResultStore``: the one class that reads and writes the result database.

SQLite is opened in WAL mode with a busy timeout (readers never block the writer) and every write is one
``BEGIN IMMEDIATE`` transaction, taking the write lock up front so concurrent seed processes queue instead
of failing with "database is locked" mid-transaction (sqlite.org/wal.html; MLflow PR #6490).  Writers batch
rows (the training loop flushes metrics at evaluations and every few seconds), never one row per commit.
Any other SQLAlchemy URL (PostgreSQL for clusters, where SQLite must not sit on NFS) works unchanged.
"""

from __future__ import annotations

import json
import math
import os
import random
import re
import socket
import time
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import Any

from sqlalchemy import (
    Connection,
    Engine,
    create_engine,
    delete,
    event,
    func,
    insert,
    inspect,
    select,
    true,
    update,
)
from sqlalchemy.engine import make_url
from sqlalchemy.exc import (
    ArgumentError,
    DatabaseError,
    IntegrityError,
    NoSuchModuleError,
    OperationalError,
)

from . import migrations
from .migrations import SchemaTooNew
from .models import Artifact, Evaluation, Metric, Param, Run, Tag

OPEN_RETRY_SECONDS = 60.0
"""How long opening a SQLite file retries a "database is locked" that SQLite returned without waiting."""
STALE_AFTER = timedelta(seconds=120)
"""Default heartbeat limit: a RUNNING run of another host whose heartbeat is older is considered dead."""
STALE_ENV = "BCPO_STALE_AFTER"
"""Environment variable overriding the heartbeat limit, in seconds (e.g. ``600`` for slow shared DBs)."""
RESUMABLE = ("QUEUED", "KILLED", "FAILED")
"""Statuses a process may claim a run from without further checks (a RUNNING one must be stale)."""


class StoreURLError(ValueError):
    """The database URL is malformed or names an unavailable driver."""


class StoreOpenError(ValueError):
    """The database cannot be used: corrupt, unreachable, written by a newer version, or read-only."""


class RunLost(RuntimeError):
    """A fenced write found the run claimed by another process since this one claimed it (its
    ``attempt`` moved on): this process stalled past the heartbeat limit and the run is resumed elsewhere.
    The write was not made; the process must stop without writing anything more for the run."""


HIDDEN = "<URL not shown>"
"""What a URL that does not parse unambiguously shows after its scheme: no part of it can be told from a
password."""


def _scheme_only(url: str) -> str:
    scheme, sep, _ = url.partition("://")
    return f"{scheme}://{HIDDEN}" if sep else HIDDEN


def _ambiguous(url: str) -> bool:
    """Whether ``url``'s credentials cannot be told from its host: a raw ``@`` anywhere but once before
    the host (SQLAlchemy splits at the last ``@`` of the whole URL, so one in a password, path or query
    moves the host into the password and part of the password into the host)."""
    scheme, _, rest = url.partition("://")
    cut = re.search(r"[/?#]", rest)
    netloc, tail = (rest[:cut.start()], rest[cut.start():]) if cut else (rest, "")
    if scheme.startswith("sqlite"):  # a file path may hold '@'; credentials are refused apart
        return netloc.count("@") > 1
    return netloc.count("@") > 1 or "@" in tail


def redact(url: str) -> str:
    """``url`` with its password (if any) replaced by ``***``: the only form of a URL ever shown or logged.
    libpq also takes passwords as query parameters (``?password=...``, ``sslpassword``): masked too.  A
    URL that does not parse, or parses ambiguously (a raw ``@`` in the password: the part after it would
    show as the host; credentials in a SQLite URL, which takes none), shows only its scheme."""
    if "://" not in url:
        return url  # a bare path: a SQLite file
    try:
        u = make_url(url)
    except (ArgumentError, ValueError):
        return _scheme_only(url)
    if _ambiguous(url) or (u.get_backend_name() == "sqlite" and (u.username or u.password)):
        return _scheme_only(url)
    secret = {k: "bcpo-masked" for k in u.query if "password" in k.lower()}
    return u.update_query_dict(secret).render_as_string(hide_password=True).replace("bcpo-masked", "***")


def url_secrets(url: str) -> list[str]:
    """The strings of ``url`` that must never be shown: its password (as typed and decoded), the values
    of its password query parameters, its whole credentials part (everything before the host's last
    ``@``, which holds a raw ``@`` in a password)."""
    if "://" not in url:
        return []
    out = []
    rest = url.partition("://")[2]
    netloc = rest.split("/", 1)[0]
    if "@" in netloc:
        cred = netloc.rpartition("@")[0]
        out += [cred, cred.partition(":")[2]]
    for part in rest.partition("?")[2].split("&"):
        k, _, v = part.partition("=")
        if "password" in k.lower():
            out.append(v)
    try:
        u = make_url(url)
        if u.password:
            out.append(str(u.password))
        out += [str(v) for k, v in u.query.items() if "password" in k.lower()]
    except (ArgumentError, ValueError):
        pass
    secrets = {s for s in out if s}
    return sorted(secrets, key=len, reverse=True)  # the longest first: a URL before its password


SHORT_SECRET = 4
"""Secrets shorter than this are masked only as whole tokens (``scrub``)."""


def scrub(text: str, url: str) -> str:
    """``text`` with ``url`` shown as ``redact`` shows it and every one of its secrets masked: for
    messages that quote a URL or a driver's own error (SQLAlchemy's "Invalid SQLite URL: ..." quotes it
    whole)."""
    text = text.replace(url, redact(url))
    for s in url_secrets(url):
        if len(s) >= SHORT_SECRET:
            text = text.replace(s, "***")
        else:  # a short one only where it stands alone: "p" must not mask every p of a message
            text = re.sub(rf"(?<![A-Za-z0-9]){re.escape(s)}(?![A-Za-z0-9])", "***", text)
    return text


def _missing_driver(u: Any, e: ImportError) -> str:
    name = f"{u.get_backend_name()}+{u.get_driver_name()}"
    what = f"database driver {e.name or u.get_driver_name()!r} for {name} URLs is not installed"
    if name == "postgresql+psycopg":
        return f"{what}; install the postgres extra: pip install 'bcpo-cli[postgres]'"
    if u.get_backend_name() == "postgresql":
        return (f"{what}; valid: a postgresql+psycopg://... URL with the postgres extra (pip install "
                f"'bcpo-cli[postgres]'), or install {e.name or u.get_driver_name()}")
    return f"{what}; install it (pip install {e.name or u.get_driver_name()})"


def heartbeat_limit() -> timedelta:
    """``$BCPO_STALE_AFTER`` seconds, else ``STALE_AFTER``; raises ``StoreURLError`` naming what is valid."""
    raw = os.environ.get(STALE_ENV)
    if raw is None or raw == "":
        return STALE_AFTER
    try:
        secs = float(raw)
    except ValueError:
        secs = -1.0
    if not (math.isfinite(secs) and secs > 0):
        raise StoreURLError(f"${STALE_ENV}={raw!r} is invalid; valid: a number of seconds > 0 (default 120)")
    return timedelta(seconds=secs)


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` exists on this host (a pid we may not signal still exists)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except OSError:
        return False
    return True


def utcnow() -> datetime:
    return datetime.now(timezone.utc).replace(tzinfo=None)


def validate_url(url: str) -> str:
    """Parse ``url`` (SQLAlchemy URL or a bare path, taken as SQLite); raise ``StoreURLError``."""
    if "://" not in url:
        url = f"sqlite:///{url}"
    if _ambiguous(url):
        raise StoreURLError(
            f"invalid database URL {redact(url)!r}: it holds a raw '@' besides the one before the host, so "
            "the host cannot be told from the password; valid: percent-encode '@' as %40"
        )
    try:
        u = make_url(url)
        dialect = u.get_dialect()
    except (ArgumentError, NoSuchModuleError, ValueError) as e:
        raise StoreURLError(
            f"invalid database URL {redact(url)!r} ({type(e).__name__}); expected a SQLAlchemy URL such "
            "as sqlite:///results.db or postgresql+psycopg://user@host/db"
        ) from None
    if u.get_backend_name() == "sqlite" and (u.username or u.password or u.host):
        raise StoreURLError(f"invalid database URL {redact(url)!r}: a SQLite URL takes no user, password or "
                            "host; valid: sqlite:///relative/path.db or sqlite:////absolute/path.db")
    try:  # the driver of an optional extra (psycopg): create_engine would raise a raw ModuleNotFoundError
        dialect.import_dbapi()
    except ImportError as e:
        raise StoreURLError(_missing_driver(u, e)) from None
    if u.get_backend_name() == "sqlite" and u.database not in (None, "", ":memory:"):
        parent = Path(u.database).expanduser().resolve().parent
        if not parent.is_dir():
            raise StoreURLError(f"directory {str(parent)!r} of the SQLite database does not exist")
    return url


@dataclass(frozen=True)
class RunRecord:
    id: int
    config_hash: str
    algo: str
    env: str
    seed: int
    status: str
    steps: int
    steps_done: int
    created_at: datetime
    started_at: datetime | None
    ended_at: datetime | None
    heartbeat_at: datetime | None
    failure_reason: str | None
    git_commit: str | None
    git_dirty: bool | None
    host: str | None
    device: str | None
    versions: str | None
    config_json: str
    pid: int | None = None
    attempt: int = 0

    @property
    def stale(self) -> bool:
        return self.stale_reason() is not None

    @property
    def process_exited(self) -> bool:
        """A RUNNING run whose process on this host no longer exists (it can never write again)."""
        return (self.status == "RUNNING" and self.host == socket.gethostname() and self.pid is not None
                and not pid_alive(self.pid))

    def stale_reason(self) -> str | None:
        """Why a RUNNING run is dead (resumable), or None while it may still be alive: on this host its
        process has exited; anywhere, its heartbeat is older than ``heartbeat_limit()``."""
        if self.status != "RUNNING":
            return None
        if self.process_exited:
            return f"process {self.pid} on this host has exited"
        if self.heartbeat_at is None:
            return "no heartbeat"
        age, limit = utcnow() - self.heartbeat_at, heartbeat_limit()
        if age > limit:
            return f"no heartbeat for {age.total_seconds():.0f} s (limit {limit.total_seconds():.0f} s)"
        return None

    def to_json(self) -> dict[str, Any]:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        for k, v in d.items():
            if isinstance(v, datetime):
                d[k] = v.isoformat()
        d["config"] = json.loads(d.pop("config_json"))
        d["versions"] = json.loads(self.versions) if self.versions else None
        return d


@dataclass(frozen=True)
class MetricRow:
    key: str
    step: int
    value: float
    wall_time: float


@dataclass(frozen=True)
class EvalRow:
    step: int
    split: str
    episode: int
    kappa: float
    context: Sequence[float]
    episode_return: float
    length: int


class ResultStore:
    """Intention-revealing access to runs, params, metrics, evaluations and artifacts."""

    def __init__(self, url: str, *, migrate: bool = True, create: bool = True,
                 read_only: bool = False) -> None:
        """Open ``url``; with ``migrate``, apply pending migrations (creating the schema in a new or empty
        database only if ``create``).  ``read_only`` opens a connection that cannot write, whatever the
        file's permissions: SQLite's ``mode=ro``, PostgreSQL's ``default_transaction_read_only``
        (``bcpo serve``).  Whatever the arguments, a database that holds tables of another
        program, or that a newer bcpo-cli wrote, is refused (``StoreOpenError``) before anything touches
        it: ``schema_state`` reads it on a plain connection, which leaves the file's bytes alone."""
        self.url = validate_url(url)
        path = self.sqlite_path
        self.read_only = read_only or (path is not None and path.exists() and not _writable(path))
        """A SQLite file without write permission, or ``read_only`` asked: opened read-only, so listing
        works and writing refuses."""
        self.schema, self.pending = schema_state(self.url, self.read_only, self._name())
        """``absent`` (no file, or no tables), ``behind`` (migrations in ``pending``) or ``current``."""
        if self.schema == "absent" and not create:
            raise StoreOpenError(f"{self._name()} holds no bcpo results (no bcpo tables); pass --db with "
                                 "a results database (`bcpo train` creates one)")
        self.migrated: list[str] = []
        """The migrations this open applied."""
        # A reader (migrate=False: reports, prune) leaves the file's journal mode alone: switching it to
        # WAL rewrites the header, which would dirty a committed example database just by reading it.
        self.engine: Engine = _make_engine(self.url, self.read_only, wal=migrate)
        if self.read_only and self.pending:
            self.engine.dispose()
            raise StoreOpenError(f"{self._name()} is read-only and needs schema migrations {self.pending}; "
                                 "make it writable once to upgrade it")
        try:
            if migrate and not self.read_only and self.pending:
                self._migrate()
        except SchemaTooNew as e:
            self.engine.dispose()
            raise StoreOpenError(f"{self._name()}: {e}") from None
        except DatabaseError as e:
            self.engine.dispose()
            raise StoreOpenError(_open_error(self._name(), e)) from None

    def _migrate(self) -> None:
        """Apply pending migrations, one process at a time.  SQLite answers some lock conflicts with
        "database is locked" at once, without waiting out the busy timeout: when waiting could deadlock
        (a connection holding a read lock wants to write while another holds the write lock; switching a
        new file to WAL is such an upgrade).  Processes opening one new file together (a sweep's first
        workers) then failed now and then; the open is retried until ``OPEN_RETRY_SECONDS``."""
        deadline = time.monotonic() + OPEN_RETRY_SECONDS
        while True:
            try:
                with self._write() as conn:
                    if conn.dialect.name == "postgresql":  # one migrating process at a time
                        conn.exec_driver_sql("SELECT pg_advisory_xact_lock(2026121410)")
                    self.migrated = migrations.migrate(conn)
                self.schema, self.pending = "current", []
                return
            except OperationalError as e:
                if "database is locked" not in str(e.orig) or time.monotonic() > deadline:
                    raise
                self.engine.dispose()  # a fresh connection: its journal mode is read again
                time.sleep(random.uniform(0.01, 0.1))

    def _name(self) -> str:
        p = self.sqlite_path
        return f"SQLite file {str(p)!r}" if p is not None else f"database {redact(self.url)!r}"

    def check_readable(self) -> None:
        """Raise ``StoreOpenError`` unless the database can be read through: a server that is unreachable
        or refuses the password, or a SQLite file that is corrupt or truncated (``PRAGMA quick_check``
        reads every page: a truncated file answered the first queries, then failed mid-report)."""
        try:
            with self._read() as c:
                if c.dialect.name != "sqlite":
                    c.exec_driver_sql("SELECT 1")
                    return
                verdict = c.exec_driver_sql("PRAGMA quick_check(1)").scalar()
        except DatabaseError as e:
            raise StoreOpenError(_open_error(self._name(), e)) from None
        if verdict != "ok":
            raise StoreOpenError(f"{self._name()} is not a bcpo database or is corrupt ({verdict}); "
                                 "pass another --db")

    def require_writable(self) -> None:
        """Raise ``StoreOpenError`` (before anything is written) if this store cannot be written."""
        if self.read_only:
            raise StoreOpenError(
                f"{self._name()} is read-only (no write permission); make it writable or pass another --db"
            )

    @property
    def sqlite_path(self) -> Path | None:
        u = make_url(self.url)
        if u.get_backend_name() == "sqlite" and u.database not in (None, "", ":memory:"):
            return Path(u.database).expanduser().resolve()
        return None

    def close(self) -> None:
        self.engine.dispose()

    @contextmanager
    def _write(self) -> Iterator[Connection]:
        with self.engine.connect().execution_options(bcpo_write=True) as conn, conn.begin():
            yield conn

    @contextmanager
    def _read(self) -> Iterator[Connection]:
        with self.engine.connect() as conn, conn.begin():
            yield conn

    @staticmethod
    def _update_run(c: Connection, run_id: int, attempt: int | None, **values: Any) -> None:
        """UPDATE the run's row; with ``attempt`` (the claim a training process holds), only while the run
        is still that claim's, else raise ``RunLost`` and the caller's transaction writes nothing.

        The fence is the write itself, so it is atomic with the rest of the transaction: SQLite holds its
        write lock from ``BEGIN IMMEDIATE``; PostgreSQL's row lock makes a racing ``claim_run`` wait for
        this commit and then re-check its own WHERE clause (the fencing token of Kleppmann's "How to do
        distributed locking"; the claim's ``attempt`` is the token)."""
        q = update(Run).where(Run.id == run_id)
        if attempt is not None:
            q = q.where(Run.attempt == attempt)
        if c.execute(q.values(**values)).rowcount == 1 or attempt is None:
            return
        now = c.execute(select(Run.attempt, Run.host, Run.pid).where(Run.id == run_id)).first()
        raise RunLost(
            f"run {run_id} was taken over by another process (claim {now[0]}, pid {now[2]} on {now[1]}) "
            f"while this one held claim {attempt}" if now else f"run {run_id} no longer exists"
        )

    # -- run lifecycle -----------------------------------------------------------------------------------
    def find_run(self, config_hash: str) -> RunRecord | None:
        with self._read() as c:
            row = c.execute(select(Run).where(Run.config_hash == config_hash)).first()
        return _record(row) if row else None

    def create_run(
        self, *, config_hash: str, algo: str, env: str, seed: int, steps: int, config: dict,
        params: dict[str, Any], provenance: dict[str, Any],
    ) -> int:
        """Insert a QUEUED run with its flattened params; returns the run id.  If another process inserted
        the same ``config_hash`` between the caller's ``find_run`` and this insert (two drivers started
        together), the unique index lets exactly one insert win and this returns the winner's id."""
        try:
            return self._insert_run(config_hash=config_hash, algo=algo, env=env, seed=seed, steps=steps,
                                    config=config, params=params, provenance=provenance)
        except IntegrityError:
            rec = self.find_run(config_hash)
            if rec is None:
                raise
            return rec.id

    def _insert_run(
        self, *, config_hash: str, algo: str, env: str, seed: int, steps: int, config: dict,
        params: dict[str, Any], provenance: dict[str, Any],
    ) -> int:
        with self._write() as c:
            rid = c.execute(
                insert(Run).values(
                    config_hash=config_hash, algo=algo, env=env, seed=seed, status="QUEUED",
                    steps=steps, steps_done=0, config_json=json.dumps(config, sort_keys=True),
                    created_at=utcnow(), **provenance,
                )
            ).inserted_primary_key[0]
            if params:  # an executemany of no rows is an error
                c.execute(
                    insert(Param),
                    [{"run_id": rid, "key": k, "value": json.dumps(v)} for k, v in params.items()],
                )
        return int(rid)

    def claim_run(self, seen: RunRecord, provenance: dict[str, Any] | None = None) -> bool:
        """Mark the run RUNNING for the calling process (``provenance``: its host and pid) if it is still
        as the caller saw it in ``seen`` and resumable then: QUEUED, KILLED or FAILED, or a stale RUNNING.
        Returns whether this process won the run; ``False`` changes nothing.

        A compare-and-set: the UPDATE's WHERE clause requires the ``attempt`` the caller read (every
        claim increments it), so of several processes racing for one run exactly one row update succeeds
        (SQLite serialises the writes; PostgreSQL re-checks the WHERE clause on the row it waited for).
        A run that was stale by its heartbeat must still be (its process may have been only paused); one
        whose process exited on this host cannot have written since."""
        if seen.status == "COMPLETED" or (seen.status == "RUNNING" and not seen.stale):
            return False
        now = utcnow()
        still_stale = (true() if seen.process_exited else
                       Run.heartbeat_at.is_(None) | (Run.heartbeat_at < now - heartbeat_limit()))
        resumable = Run.status.in_(RESUMABLE) | ((Run.status == "RUNNING") & still_stale)
        with self._write() as c:
            won = c.execute(
                update(Run).where(Run.id == seen.id, Run.attempt == seen.attempt, resumable).values(
                    status="RUNNING", started_at=now, heartbeat_at=now, ended_at=None,
                    failure_reason=None, attempt=Run.attempt + 1, **(provenance or {}),
                )
            ).rowcount
        return won == 1

    def start_run(self, run_id: int, provenance: dict[str, Any] | None = None) -> None:
        """Mark a run RUNNING unconditionally (tests and tools faking a training process); training
        itself starts with ``claim_run``, which never takes a run from a live process."""
        now = utcnow()
        with self._write() as c:
            c.execute(
                update(Run).where(Run.id == run_id).values(
                    status="RUNNING", started_at=now, heartbeat_at=now, ended_at=None,
                    failure_reason=None, attempt=Run.attempt + 1, **(provenance or {}),
                )
            )

    # The writes of a training process below take ``attempt``, the claim it won (``claim_run``: the
    # attempt it read + 1), and raise ``RunLost`` instead of writing once another process has claimed the
    # run; ``None`` writes unconditionally (tools, post-hoc evaluation, tests).
    def heartbeat(self, run_id: int, steps_done: int, *, attempt: int | None = None) -> None:
        with self._write() as c:
            self._update_run(c, run_id, attempt, heartbeat_at=utcnow(), steps_done=steps_done)

    def finish_run(
        self, run_id: int, status: str, reason: str | None = None, *, attempt: int | None = None,
    ) -> None:
        if status not in ("COMPLETED", "FAILED", "KILLED"):
            raise ValueError(f"not a final status: {status}")
        with self._write() as c:
            self._update_run(c, run_id, attempt, status=status, ended_at=utcnow(), heartbeat_at=utcnow(),
                             failure_reason=reason)

    def rewind(self, run_id: int, step: int, *, attempt: int | None = None) -> None:
        """Forget metrics and evaluations after ``step`` (resuming from a checkpoint taken there)."""
        with self._write() as c:
            self._update_run(c, run_id, attempt, steps_done=step)
            c.execute(delete(Metric).where(Metric.run_id == run_id, Metric.step > step))
            c.execute(delete(Evaluation).where(Evaluation.run_id == run_id, Evaluation.step > step))

    # -- results -----------------------------------------------------------------------------------------
    def record(
        self, run_id: int, metrics: Iterable[MetricRow] = (), evals: Iterable[EvalRow] = (),
        steps_done: int | None = None, *, attempt: int | None = None,
    ) -> None:
        """Write a batch of metrics and evaluation rollouts in one transaction (plus a heartbeat)."""
        with self._write() as c:
            values: dict[str, Any] = {"heartbeat_at": utcnow()}
            if steps_done is not None:
                values["steps_done"] = steps_done
            self._update_run(c, run_id, attempt, **values)  # first: a lost claim inserts nothing
            _insert_results(c, run_id, metrics, evals)

    def replace_evaluation(
        self, run_id: int, step: int, split: str, evals: Sequence[EvalRow], metrics: Sequence[MetricRow],
    ) -> None:
        """Store a post-hoc evaluation (``bcpo eval`` / ``bcpo stress``) in one transaction: the rollouts
        of (run, step, split) and the given metric keys at ``step`` replace any earlier ones, so running
        the same evaluation again never adds duplicates."""
        if any(r.step != step or r.split != split for r in evals) or any(m.step != step for m in metrics):
            raise ValueError("every row must be at the given step (and rollouts at the given split)")
        with self._write() as c:
            c.execute(delete(Evaluation).where(Evaluation.run_id == run_id, Evaluation.step == step,
                                               Evaluation.split == split))
            if metrics:
                c.execute(delete(Metric).where(Metric.run_id == run_id, Metric.step == step,
                                               Metric.key.in_([m.key for m in metrics])))
            _insert_results(c, run_id, metrics, evals)

    def set_artifact(
        self, run_id: int, kind: str, path: str, step: int, *, attempt: int | None = None,
    ) -> None:
        """Record the latest artifact of ``kind`` (replacing the previous record of that kind)."""
        with self._write() as c:
            if attempt is not None:
                self._update_run(c, run_id, attempt, heartbeat_at=utcnow())
            c.execute(delete(Artifact).where(Artifact.run_id == run_id, Artifact.kind == kind))
            c.execute(insert(Artifact).values(run_id=run_id, kind=kind, path=path, step=step,
                                              created_at=utcnow()))

    def delete_artifact(self, run_id: int, kind: str, *, attempt: int | None = None) -> None:
        with self._write() as c:
            if attempt is not None:
                self._update_run(c, run_id, attempt, heartbeat_at=utcnow())
            c.execute(delete(Artifact).where(Artifact.run_id == run_id, Artifact.kind == kind))

    def artifacts(self, run_id: int) -> list[tuple[str, str, int]]:
        """Every artifact of a run as (kind, path, step)."""
        with self._read() as c:
            q = select(Artifact.kind, Artifact.path, Artifact.step).where(Artifact.run_id == run_id)
            return [(k, p, int(s)) for k, p, s in c.execute(q.order_by(Artifact.kind))]

    def artifact(self, run_id: int, kind: str) -> tuple[str, int] | None:
        with self._read() as c:
            row = c.execute(
                select(Artifact.path, Artifact.step).where(Artifact.run_id == run_id,
                                                           Artifact.kind == kind)
            ).first()
        return (row[0], int(row[1])) if row else None

    # -- tags --------------------------------------------------------------------------------------------
    def set_tags(self, run_id: int, tags: dict[str, str], *, attempt: int | None = None) -> None:
        """Attach ``key=value`` labels to a run (a key already present takes the new value); with
        ``attempt``, fenced by that claim like every other write of a training process."""
        if not tags:
            return
        with self._write() as c:
            if attempt is not None:
                self._update_run(c, run_id, attempt, heartbeat_at=utcnow())
            c.execute(delete(Tag).where(Tag.run_id == run_id, Tag.key.in_(list(tags))))
            c.execute(insert(Tag), [{"run_id": run_id, "key": k, "value": str(v)}
                                    for k, v in tags.items()])

    def retag(self, run_ids: Sequence[int], sets: dict[str, str], keys: Sequence[str],
              ) -> dict[int, tuple[dict[str, str], list[str]]]:
        """Set ``sets`` and delete ``keys`` on every run of ``run_ids`` in one transaction, so a failure
        midway leaves every run as it was (``bcpo runs tag``); returns per run its tags before and the
        ``keys`` it had."""
        out: dict[int, tuple[dict[str, str], list[str]]] = {}
        with self._write() as c:
            for rid in dict.fromkeys(run_ids):
                before = {k: v for k, v in c.execute(select(Tag.key, Tag.value).where(Tag.run_id == rid))}
                drop = [*sets, *keys]
                if drop:
                    c.execute(delete(Tag).where(Tag.run_id == rid, Tag.key.in_(drop)))
                if sets:
                    c.execute(insert(Tag), [{"run_id": rid, "key": k, "value": str(v)}
                                            for k, v in sets.items()])
                out[rid] = (before, sorted(k for k in keys if k in before))
        return out

    def tags(self, run_id: int) -> dict[str, str]:
        with self._read() as c:
            rows = c.execute(select(Tag.key, Tag.value).where(Tag.run_id == run_id).order_by(Tag.key))
            return {k: v for k, v in rows}

    # -- queries -----------------------------------------------------------------------------------------
    def list_runs(
        self, *, algo: str | None = None, env: str | None = None, status: str | None = None,
        ids: Sequence[int] | None = None, tag: str | None = None,
    ) -> list[RunRecord]:
        """Runs in id order, filtered by algorithm, task, status, ids, and ``tag`` (``key`` = has the
        key, ``key=value`` = exactly that value, ``key=prefix*`` = a value starting with prefix)."""
        q = select(Run).order_by(Run.id)
        if tag:
            key, _, value = tag.partition("=")
            sub = select(Tag.run_id).where(Tag.key == key)
            if value.endswith("*"):
                sub = sub.where(Tag.value.startswith(value[:-1], autoescape=True))  # % and _ are text
            elif value:
                sub = sub.where(Tag.value == value)
            q = q.where(Run.id.in_(sub))
        if algo:
            q = q.where(Run.algo == algo)
        if env:
            q = q.where(Run.env == env)
        if status:
            q = q.where(Run.status == status.upper())
        if ids is not None:
            q = q.where(Run.id.in_(list(ids)))
        with self._read() as c:
            return [_record(r) for r in c.execute(q)]

    def get_run(self, ref: str) -> RunRecord | None:
        """A run by numeric id or by (a unique prefix of) its config hash; None for anything else.  An id
        is ASCII digits within int64 (``str.isdigit`` also takes "٣" and "²", which ``int`` reads as 3
        or refuses, and a longer number overflows the driver); a hash prefix is ASCII."""
        with self._read() as c:
            if ref.isascii() and ref.isdecimal() and int(ref) < 2**63:
                row = c.execute(select(Run).where(Run.id == int(ref))).first()
                if row:
                    return _record(row)
            if not ref or not ref.isascii():
                return None
            rows = c.execute(select(Run).where(Run.config_hash.startswith(ref, autoescape=True))).all()
        return _record(rows[0]) if len(rows) == 1 else None

    def params(self, run_id: int) -> dict[str, Any]:
        with self._read() as c:
            rows = c.execute(select(Param.key, Param.value).where(Param.run_id == run_id))
            return {k: json.loads(v) for k, v in rows}

    def latest_metrics(self, run_id: int) -> dict[str, tuple[int, float | None]]:
        """Each metric key's value at its last step."""
        last = (
            select(Metric.key, func.max(Metric.step).label("s"))
            .where(Metric.run_id == run_id).group_by(Metric.key).subquery()
        )
        q = select(Metric.key, Metric.step, Metric.value).join(
            last, (Metric.key == last.c.key) & (Metric.step == last.c.s)
        ).where(Metric.run_id == run_id).order_by(Metric.key)
        with self._read() as c:
            return {k: (int(s), v) for k, s, v in c.execute(q)}

    def metric_series(self, run_id: int, key: str) -> list[tuple[int, float | None]]:
        with self._read() as c:
            q = select(Metric.step, Metric.value).where(Metric.run_id == run_id, Metric.key == key)
            return [(int(s), v) for s, v in c.execute(q.order_by(Metric.step))]

    def metric_times(self, run_id: int, key: str, after_step: int = -1) -> list[tuple[int, float]]:
        """(step, wall_time) of the run's ``key`` rows after ``after_step``, in step order (the stored
        points ``bcpo runs list`` measures a running run's rate between, ``bcpo_cli.eta``)."""
        q = (select(Metric.step, Metric.wall_time)
             .where(Metric.run_id == run_id, Metric.key == key, Metric.step > after_step)
             .order_by(Metric.step))
        with self._read() as c:
            return [(int(s), float(t)) for s, t in c.execute(q)]

    def evaluation_summary(self, run_id: int) -> list[dict[str, Any]]:
        """Mean/min/max return and count per (step, split)."""
        q = (
            select(Evaluation.step, Evaluation.split, func.avg(Evaluation.episode_return),
                   func.min(Evaluation.episode_return), func.max(Evaluation.episode_return),
                   func.count())
            .where(Evaluation.run_id == run_id)
            .group_by(Evaluation.step, Evaluation.split)
            .order_by(Evaluation.step, Evaluation.split)
        )
        with self._read() as c:
            return [
                {"step": s, "split": sp, "mean_return": m, "min_return": lo, "max_return": hi,
                 "episodes": n}
                for s, sp, m, lo, hi, n in c.execute(q)
            ]

    def evaluations(self, run_id: int) -> list[dict[str, Any]]:
        """Every stored evaluation rollout of a run, in order."""
        q = (
            select(Evaluation.step, Evaluation.split, Evaluation.episode, Evaluation.kappa,
                   Evaluation.context, Evaluation.episode_return, Evaluation.length)
            .where(Evaluation.run_id == run_id).order_by(Evaluation.id)
        )
        with self._read() as c:
            return [
                {"step": s, "split": sp, "episode": ep, "kappa": k, "context": json.loads(ctx),
                 "episode_return": ret, "length": ln}
                for s, sp, ep, k, ctx, ret, ln in c.execute(q)
            ]


def _insert_results(
    c: Connection, run_id: int, metrics: Iterable[MetricRow], evals: Iterable[EvalRow],
) -> None:
    m = [
        {"run_id": run_id, "key": r.key, "step": r.step,
         "value": r.value if math.isfinite(r.value) else None, "wall_time": r.wall_time}
        for r in metrics
    ]
    e = [
        {"run_id": run_id, "step": r.step, "split": r.split, "episode": r.episode,
         "kappa": r.kappa, "context": json.dumps([round(float(x), 6) for x in r.context]),
         "episode_return": r.episode_return, "length": r.length}
        for r in evals
    ]
    if m:
        c.execute(insert(Metric), m)
    if e:
        c.execute(insert(Evaluation), e)


def _record(row: Any) -> RunRecord:
    m = row._mapping
    return RunRecord(**{k: m[k] for k in RunRecord.__dataclass_fields__})


def _writable(path: Path) -> bool:
    """No write permission bit, or no write access: read-only (root ignores the bits, we do not)."""
    return bool(path.stat().st_mode & 0o222) and os.access(path, os.W_OK)


def _open_error(name: str, e: DatabaseError) -> str:
    msg = str(e.orig).strip().splitlines()[0] if e.orig is not None else type(e).__name__
    if "not a database" in msg or "malformed" in msg:
        return f"{name} is not a bcpo database or is corrupt ({msg}); pass another --db"
    if isinstance(e, OperationalError) and name.startswith("SQLite"):
        return f"cannot open {name} ({msg}); valid: a path to a SQLite file in an existing directory"
    if isinstance(e, OperationalError):
        return f"cannot open {name} ({msg}); check that the server is running and the URL is right"
    return f"cannot use {name} ({msg})"


def schema_state(url: str, read_only: bool, name: str) -> tuple[str, list[str]]:
    """What the database at ``url`` holds, read on a connection that changes nothing (no WAL switch):
    ``("absent", all)`` for no file or no tables, ``("behind", pending)``, ``("current", [])``.  Raises
    ``StoreOpenError`` for a database that is not bcpo's: a SQLite file with other tables and no bcpo
    schema (a file is one program's), a ``schema_migrations`` table of another tool (Rails names one so),
    a server database with a ``runs`` table bcpo did not create, a newer bcpo-cli's schema, or an
    unreadable file."""
    every = [n for n, _ in migrations.MIGRATIONS]
    u = make_url(url)
    sqlite = u.get_backend_name() == "sqlite"
    if sqlite and (u.database in (None, "", ":memory:") or not Path(u.database).expanduser().exists()):
        return "absent", every
    engine = _make_engine(url, read_only, wal=False)
    try:
        with engine.connect() as c:
            tables = set(inspect(c).get_table_names())
            if "schema_migrations" not in tables:
                ours = tables & {"runs", "params", "metrics", "evaluations", "artifacts", "tags"}
                if (sqlite and tables) or ours:
                    shown = ", ".join(sorted(tables)[:5]) + (", …" if len(tables) > 5 else "")
                    raise StoreOpenError(f"{name} is not a bcpo database (it holds tables {shown} and no "
                                         "bcpo schema); bcpo never writes into it: pass another --db")
                return "absent", every
            cols = {col["name"] for col in inspect(c).get_columns("schema_migrations")}
            done = set(migrations.applied(c)) if "name" in cols else set()
            if every[0] not in done:
                raise StoreOpenError(f"{name} is not a bcpo database (its schema_migrations table is "
                                     "another program's); bcpo never writes into it: pass another --db")
            return ("behind", p) if (p := migrations.pending(c)) else ("current", [])
    except SchemaTooNew as e:
        raise StoreOpenError(f"{name}: {e}") from None
    except DatabaseError as e:
        raise StoreOpenError(_open_error(name, e)) from None
    finally:
        engine.dispose()


def _make_engine(url: str, read_only: bool = False, wal: bool = True) -> Engine:
    if make_url(url).get_backend_name() != "sqlite":
        # read-only: every transaction of the session refuses writes on the server's side
        pg = make_url(url).get_backend_name() == "postgresql"
        args = {"options": "-c default_transaction_read_only=on"} if read_only and pg else {}
        return create_engine(url, pool_pre_ping=True, hide_parameters=True, connect_args=args)
    if read_only:
        path = make_url(url).database
        url = f"sqlite:///file:{path}?mode=ro&uri=true"
    engine = create_engine(url, connect_args={"timeout": 60}, hide_parameters=True)

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_conn: Any, _record: Any) -> None:
        dbapi_conn.isolation_level = None  # let the "begin" hook below emit BEGIN itself
        cur = dbapi_conn.cursor()
        cur.execute("PRAGMA busy_timeout=60000")
        if make_url(url).database not in (None, "", ":memory:") and not read_only and wal:
            cur.execute("PRAGMA journal_mode=WAL")
        cur.execute("PRAGMA synchronous=NORMAL")
        cur.execute("PRAGMA foreign_keys=ON")
        cur.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn: Connection) -> None:
        mode = "IMMEDIATE" if conn.get_execution_options().get("bcpo_write") else "DEFERRED"
        conn.exec_driver_sql(f"BEGIN {mode}")

    return engine
