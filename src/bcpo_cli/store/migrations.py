"""Ordered, named schema migrations, applied on open inside one write transaction.

Each migration is a frozen snapshot of the DDL it applies (never edited once released); the models in
``models.py`` describe the *result* and a test checks that migrating a blank DB yields exactly them.
Applied names are recorded in ``schema_migrations``.  On SQLite the transaction is ``BEGIN IMMEDIATE``,
so processes opening one DB at once migrate it once, in turn (MLflow's concurrent-migration failure).
"""

from __future__ import annotations

from collections.abc import Callable
from datetime import datetime, timezone

from sqlalchemy import (
    Boolean,
    Column,
    Connection,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    MetaData,
    String,
    Table,
    Text,
    inspect,
    text,
)

Migration = tuple[str, Callable[[Connection], None]]


class SchemaTooNew(RuntimeError):
    """The database has migrations this version does not know (a newer bcpo-cli wrote it)."""


def _m0001_initial(conn: Connection) -> None:
    md = MetaData()
    Table(
        "runs", md,
        Column("id", Integer, primary_key=True, autoincrement=True),
        Column("config_hash", String(64), nullable=False, unique=True, index=True),
        Column("algo", String(32), nullable=False, index=True),
        Column("env", String(32), nullable=False, index=True),
        Column("seed", Integer, nullable=False),
        Column("status", String(16), nullable=False, index=True),
        Column("steps", Integer, nullable=False),
        Column("steps_done", Integer, nullable=False),
        Column("config_json", Text, nullable=False),
        Column("created_at", DateTime, nullable=False),
        Column("started_at", DateTime),
        Column("ended_at", DateTime),
        Column("heartbeat_at", DateTime),
        Column("git_commit", String(64)),
        Column("git_dirty", Boolean),
        Column("versions", Text),
        Column("host", String(255)),
        Column("device", String(32)),
        Column("failure_reason", Text),
    )
    Table(
        "params", md,
        Column("run_id", Integer, ForeignKey("runs.id", ondelete="CASCADE"), primary_key=True),
        Column("key", String(128), primary_key=True),
        Column("value", Text, nullable=False),
    )
    Table(
        "metrics", md,
        Column("id", Integer, primary_key=True, autoincrement=True),
        Column("run_id", Integer, ForeignKey("runs.id", ondelete="CASCADE"), nullable=False),
        Column("key", String(128), nullable=False),
        Column("step", Integer, nullable=False),
        Column("value", Float),
        Column("wall_time", Float, nullable=False),
        Index("ix_metrics_run_key_step", "run_id", "key", "step", unique=True),
    )
    Table(
        "evaluations", md,
        Column("id", Integer, primary_key=True, autoincrement=True),
        Column("run_id", Integer, ForeignKey("runs.id", ondelete="CASCADE"), nullable=False),
        Column("step", Integer, nullable=False),
        Column("split", String(16), nullable=False),
        Column("episode", Integer, nullable=False),
        Column("kappa", Float, nullable=False),
        Column("context", Text, nullable=False),
        Column("episode_return", Float, nullable=False),
        Column("length", Integer, nullable=False),
        Index("ix_evaluations_run_step", "run_id", "step", "split"),
    )
    Table(
        "artifacts", md,
        Column("id", Integer, primary_key=True, autoincrement=True),
        Column("run_id", Integer, ForeignKey("runs.id", ondelete="CASCADE"), nullable=False,
               index=True),
        Column("kind", String(32), nullable=False),
        Column("path", Text, nullable=False),
        Column("step", Integer, nullable=False),
        Column("created_at", DateTime, nullable=False),
    )
    md.create_all(conn)


def _m0002_tags(conn: Connection) -> None:
    md = MetaData()
    Table("runs", md, Column("id", Integer, primary_key=True))  # for the foreign key; exists already
    tags = Table(
        "tags", md,
        Column("run_id", Integer, ForeignKey("runs.id", ondelete="CASCADE"), primary_key=True),
        Column("key", String(64), primary_key=True),
        Column("value", String(255), nullable=False),
    )
    md.create_all(conn, tables=[tags])


def _m0003_run_pid(conn: Connection) -> None:
    # The process training a RUNNING run (with ``runs.host``, set when it starts): on the same host a
    # dead pid marks the run stale at once, without waiting for its heartbeat to age.
    conn.execute(text("ALTER TABLE runs ADD COLUMN pid INTEGER"))


def _m0004_run_attempt(conn: Connection) -> None:
    # How many times a process has claimed the run (first start = 1, each resume + 1).  Claiming compares
    # it with the value the claimer read, so of two processes resuming one stale run only one wins.
    conn.execute(text("ALTER TABLE runs ADD COLUMN attempt INTEGER NOT NULL DEFAULT 0"))


MIGRATIONS: list[Migration] = [
    ("0001_initial", _m0001_initial),
    ("0002_tags", _m0002_tags),
    ("0003_run_pid", _m0003_run_pid),
    ("0004_run_attempt", _m0004_run_attempt),
]


def _ensure_table(conn: Connection) -> None:
    conn.execute(
        text(
            "CREATE TABLE IF NOT EXISTS schema_migrations "
            "(name VARCHAR(128) PRIMARY KEY, applied_at TIMESTAMP NOT NULL)"
        )
    )


def applied(conn: Connection) -> list[str]:
    if not inspect(conn).has_table("schema_migrations"):
        return []
    return [r[0] for r in conn.execute(text("SELECT name FROM schema_migrations ORDER BY name"))]


def pending(conn: Connection) -> list[str]:
    """Migrations not yet applied (raises ``SchemaTooNew`` if the database knows more than we do)."""
    done = set(applied(conn))
    unknown = done - {n for n, _ in MIGRATIONS}
    if unknown:
        raise SchemaTooNew(
            f"the database was written by a newer bcpo-cli (schema migrations {sorted(unknown)} are "
            f"unknown to this one); upgrade bcpo-cli"
        )
    return [n for n, _ in MIGRATIONS if n not in done]


def migrate(conn: Connection, stop_before: str | None = None) -> list[str]:
    """Apply pending migrations in order (inside the caller's transaction); return their names."""
    _ensure_table(conn)
    todo = set(pending(conn))
    ran = []
    for name, fn in MIGRATIONS:
        if name == stop_before:
            break
        if name not in todo:
            continue
        fn(conn)
        conn.execute(
            text("INSERT INTO schema_migrations (name, applied_at) VALUES (:n, :t)"),
            {"n": name, "t": datetime.now(timezone.utc).replace(tzinfo=None)},
        )
        ran.append(name)
    return ran
