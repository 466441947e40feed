"""Store: migrations from a blank DB match the models, round trip, rewind, concurrent writers, staleness;
on SQLite and on PostgreSQL (``both_databases``: the postgres case needs $BCPO_TEST_PG_URL)."""

from __future__ import annotations

import multiprocessing as mp
import os
import socket
import subprocess
import sys

import pytest
from sqlalchemy import create_engine, inspect, text

from bcpo_cli.store import (
    EvalRow,
    MetricRow,
    ResultStore,
    RunLost,
    StoreOpenError,
    StoreURLError,
    redact,
    validate_url,
)
from bcpo_cli.store.migrations import MIGRATIONS
from bcpo_cli.store.models import Base

pytestmark = pytest.mark.both_databases


def test_migrate_blank_db_matches_models(db_url):
    store = ResultStore(db_url)
    insp = inspect(create_engine(db_url))
    for table in Base.metadata.sorted_tables:
        got = {c["name"] for c in insp.get_columns(table.name)}
        assert got == {c.name for c in table.columns}, table.name
    with store.engine.connect() as c:
        names = [r[0] for r in c.execute(text("SELECT name FROM schema_migrations"))]
        assert names == [n for n, _ in MIGRATIONS]
        if db_url.startswith("sqlite"):
            assert c.execute(text("PRAGMA journal_mode")).scalar() == "wal"
    # Re-opening applies nothing twice.
    ResultStore(db_url).close()
    store.close()


def test_newer_database_is_refused(db_url):
    ResultStore(db_url).close()
    eng = create_engine(db_url)
    with eng.begin() as c:
        c.execute(text("INSERT INTO schema_migrations VALUES ('9999_future', '2030-01-01')"))
    with pytest.raises(StoreOpenError, match=r"newer bcpo-cli.*9999_future.*upgrade bcpo-cli"):
        ResultStore(db_url)


def _new_run(store: ResultStore, h: str = "abc123") -> int:
    return store.create_run(config_hash=h, algo="dr", env="hopper", seed=0, steps=100,
                            config={"algo": "dr"}, params={"sac.lr": 3e-4, "algo": "dr"},
                            provenance={"host": "h", "device": "cpu"})


def test_round_trip_and_rewind(db_url):
    store = ResultStore(db_url)
    rid = _new_run(store)
    store.start_run(rid)
    store.record(rid, [MetricRow("loss/critic", s, 1.0 / s, 0.0) for s in (10, 20, 30)],
                 [EvalRow(20, "test", 0, 0.5, [0.5], 12.0, 7), EvalRow(30, "test", 0, 0.5, [0.5],
                                                                   14.0, 9)], 30)
    rec = store.get_run(str(rid))
    assert rec.status == "RUNNING" and rec.steps_done == 30 and rec.host == "h"
    assert store.get_run("abc") == rec
    assert store.params(rid) == {"sac.lr": 3e-4, "algo": "dr"}
    assert store.latest_metrics(rid)["loss/critic"] == (30, pytest.approx(1 / 30))
    store.rewind(rid, 20)
    assert [s for s, _ in store.metric_series(rid, "loss/critic")] == [10, 20]
    assert [e["step"] for e in store.evaluations(rid)] == [20]
    store.finish_run(rid, "FAILED", "boom")
    rec = store.get_run(str(rid))
    assert rec.status == "FAILED" and rec.failure_reason == "boom" and rec.ended_at
    store.close()


def test_nan_metric_stored_as_null(db_url):
    store = ResultStore(db_url)
    rid = _new_run(store)
    store.record(rid, [MetricRow("x", 1, float("nan"), 0.0)])
    assert store.metric_series(rid, "x") == [(1, None)]


@pytest.mark.parametrize("url", ["notadriver://u:s3cret@x", "sqlite:///no/such/dir/x.db",
                                 "postgresql+nope://u:s3cret@h/db"])
def test_bad_urls(url):
    with pytest.raises(StoreURLError) as e:
        validate_url(url)
    assert "s3cret" not in str(e.value)


def test_redact_hides_only_the_password():
    assert redact("postgresql+psycopg://me:s3cret@db.example:5432/exp") == \
        "postgresql+psycopg://me:***@db.example:5432/exp"
    assert redact("sqlite:///results.db") == "sqlite:///results.db"


def test_bare_path_is_sqlite(tmp_path):
    assert validate_url(str(tmp_path / "r.db")).startswith("sqlite:///")


WRITERS, BATCHES, ROWS = 8, 20, 50


def _writer(url: str, rid: int, worker: int) -> None:
    """One seed process's write pattern: batches of metrics and evaluations, each with a heartbeat."""
    store = ResultStore(url)
    for b in range(BATCHES):
        store.record(rid, [MetricRow(f"w{worker}", b * ROWS + i, float(i), 0.0) for i in range(ROWS)],
                     [EvalRow(b, "test", 0, 1.0, [1.0], float(b), 10)], b)
    store.close()


def test_eight_concurrent_writers_lose_nothing(db_url):
    """8 processes, each opening the store (migrations included) and writing at once: 0 rows lost and 0
    errors (a "database is locked" or a migration race would exit a writer non-zero)."""
    store = ResultStore(db_url)
    rids = [_new_run(store, f"h{w}") for w in range(WRITERS)]
    store.close()
    ctx = mp.get_context("spawn")
    procs = [ctx.Process(target=_writer, args=(db_url, rids[w], w)) for w in range(WRITERS)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
    assert [p.exitcode for p in procs] == [0] * WRITERS
    store = ResultStore(db_url)
    for w, rid in enumerate(rids):
        assert [s for s, _ in store.metric_series(rid, f"w{w}")] == list(range(BATCHES * ROWS))
        assert len(store.evaluations(rid)) == BATCHES
    store.close()


OPENERS, ROUNDS = 12, 4


def _open_after(barrier, url: str) -> None:
    barrier.wait(30)
    ResultStore(url).close()


def test_concurrent_first_open_migrates_once(db_url, tmp_path):
    """Processes opening a blank database at the same moment all open it and apply each migration exactly
    once.  Twelve openers released together by a barrier, on four new databases: four openers with no
    barrier hit "database is locked" only now and then (switching a new file to WAL gave up at once)."""
    ctx = mp.get_context("fork")  # no interpreter start-up: the barrier releases them all at once
    for i in range(ROUNDS):
        url = db_url if i == 0 or not db_url.startswith("sqlite") else f"sqlite:///{tmp_path / f'r{i}.db'}"
        barrier = ctx.Barrier(OPENERS)
        procs = [ctx.Process(target=_open_after, args=(barrier, url)) for _ in range(OPENERS)]
        for p in procs:
            p.start()
        for p in procs:
            p.join(60)
        assert [p.exitcode for p in procs] == [0] * OPENERS, f"round {i}"
        with create_engine(url).connect() as c:
            names = [r[0] for r in c.execute(text("SELECT name FROM schema_migrations ORDER BY name"))]
        assert names == [n for n, _ in MIGRATIONS]
        if not db_url.startswith("sqlite"):
            break  # one PostgreSQL database per test


def test_first_open_waits_out_a_lock_sqlite_refuses_at_once(tmp_path):
    """The conflict behind the race: while another connection holds the write lock of a new file that is
    not yet in WAL mode, switching it to WAL fails with "database is locked" at once (SQLite skips the
    busy timeout where waiting could deadlock).  The open must wait for the lock instead of failing."""
    import sqlite3
    import threading
    import time

    path = tmp_path / "new.db"
    holder = sqlite3.connect(path, isolation_level=None, check_same_thread=False)
    holder.execute("BEGIN IMMEDIATE")  # another bcpo process migrating the file, mid-transaction
    holder.execute("CREATE TABLE schema_migrations (name VARCHAR(128) PRIMARY KEY, applied_at TIMESTAMP)")
    released = threading.Event()

    def release() -> None:
        time.sleep(1.0)
        holder.execute("COMMIT")
        holder.close()
        released.set()

    threading.Thread(target=release, daemon=True).start()
    store = ResultStore(f"sqlite:///{path}")
    assert released.is_set()
    with store.engine.connect() as c:
        names = [r[0] for r in c.execute(text("SELECT name FROM schema_migrations ORDER BY name"))]
    assert names == [n for n, _ in MIGRATIONS]
    store.close()


def _backdate_heartbeat(store: ResultStore, rid: int, seconds: float) -> None:
    from datetime import timedelta

    from sqlalchemy import update

    from bcpo_cli.store.models import Run
    from bcpo_cli.store.store import utcnow

    with store.engine.begin() as c:
        c.execute(update(Run).where(Run.id == rid).values(
            heartbeat_at=utcnow() - timedelta(seconds=seconds)))


def test_dead_pid_on_this_host_is_stale_at_once(db_url):
    store = ResultStore(db_url)
    rid = _new_run(store)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    store.start_run(rid, {"host": socket.gethostname(), "pid": dead.pid})
    rec = store.get_run(str(rid))
    assert rec.pid == dead.pid and rec.stale
    assert "has exited" in rec.stale_reason()
    store.start_run(rid, {"host": socket.gethostname(), "pid": os.getpid()})  # alive: not stale
    assert not store.get_run(str(rid)).stale
    store.close()


def test_other_host_is_stale_after_the_configurable_heartbeat_limit(db_url, monkeypatch):
    store = ResultStore(db_url)
    rid = _new_run(store)
    store.start_run(rid, {"host": "some-other-node", "pid": 1})
    _backdate_heartbeat(store, rid, 60)
    assert not store.get_run(str(rid)).stale  # default limit 120 s
    monkeypatch.setenv("BCPO_STALE_AFTER", "30")
    rec = store.get_run(str(rid))
    assert rec.stale and "limit 30 s" in rec.stale_reason()
    monkeypatch.setenv("BCPO_STALE_AFTER", "soon")
    with pytest.raises(StoreURLError, match="seconds > 0"):
        store.get_run(str(rid)).stale  # noqa: B018
    store.close()


def test_alive_pid_waits_for_its_heartbeat_limit(db_url):
    """A live pid on this host never shortens the limit: a hung (not dead) process goes stale by age."""
    store = ResultStore(db_url)
    rid = _new_run(store)
    store.start_run(rid, {"host": socket.gethostname(), "pid": os.getpid()})
    _backdate_heartbeat(store, rid, 121)
    assert store.get_run(str(rid)).stale
    store.close()


def test_tags_filter_runs(db_url):
    store = ResultStore(db_url)
    a, b, c = (_new_run(store, h) for h in ("h1", "h2", "h3"))
    store.set_tags(a, {"ablation": "beta:static-0.1"})
    store.set_tags(b, {"ablation": "beta:linear-1e-4-0.1", "owner": "me"})
    store.set_tags(b, {"owner": "you"})  # same key: replaced, not duplicated
    assert store.tags(b) == {"ablation": "beta:linear-1e-4-0.1", "owner": "you"}
    assert store.tags(c) == {}
    ids = lambda t: [r.id for r in store.list_runs(tag=t)]  # noqa: E731
    assert ids("ablation") == [a, b]
    assert ids("ablation=beta:static-0.1") == [a]
    assert ids("ablation=beta:lin*") == [b]
    assert ids("owner=me") == []
    store.close()


def test_0003_adds_pid_to_an_existing_0002_database(db_url):
    """A database made before 0003 keeps its runs and gains ``runs.pid`` on open."""
    from bcpo_cli.store import migrations

    eng = create_engine(db_url)
    with eng.begin() as c:
        assert migrations.migrate(c, stop_before="0003_run_pid") == ["0001_initial", "0002_tags"]
        c.execute(text("INSERT INTO runs (config_hash, algo, env, seed, status, steps, steps_done, "
                       "config_json, created_at) VALUES ('old', 'dr', 'hopper', 0, 'COMPLETED', 10, 10, "
                       "'{}', '2026-01-01 00:00:00')"))
    eng.dispose()
    store = ResultStore(db_url)
    rec = store.get_run("old")
    assert rec.status == "COMPLETED" and rec.pid is None
    assert "pid" in {col["name"] for col in inspect(store.engine).get_columns("runs")}
    store.close()


def test_a_run_without_params_can_be_created(db_url):
    store = ResultStore(db_url)
    rid = store.create_run(config_hash="noparams", algo="dr", env="hopper", seed=0, steps=10, config={},
                           params={}, provenance={})
    assert store.params(rid) == {}
    store.close()


def test_0004_adds_attempt_to_an_existing_0003_database(db_url):
    """A database made before 0004 keeps its runs (attempt 0, so they can still be claimed once)."""
    from bcpo_cli.store import migrations

    eng = create_engine(db_url)
    with eng.begin() as c:
        assert migrations.migrate(c, stop_before="0004_run_attempt")[-1] == "0003_run_pid"
        c.execute(text("INSERT INTO runs (config_hash, algo, env, seed, status, steps, steps_done, "
                       "config_json, created_at) VALUES ('old', 'dr', 'hopper', 0, 'KILLED', 10, 5, "
                       "'{}', '2026-01-01 00:00:00')"))
    eng.dispose()
    store = ResultStore(db_url)
    rec = store.get_run("old")
    assert rec.status == "KILLED" and rec.attempt == 0
    assert store.claim_run(rec, {"host": "h", "pid": 1}) and store.get_run("old").attempt == 1
    store.close()


def _dead_pid() -> int:
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    return dead.pid


def test_claim_is_a_compare_and_set_on_what_the_claimer_read(db_url, monkeypatch):
    """Each case is a claim whose WHERE condition must refuse it (the row changed since it was read);
    dropping any part of the condition lets one of them through."""
    here = socket.gethostname()
    store = ResultStore(db_url)
    rid = _new_run(store)
    get = lambda: store.get_run(str(rid))  # noqa: E731

    queued = get()
    assert queued.attempt == 0 and store.claim_run(queued, {"host": "a", "pid": 1})
    won = get()
    assert (won.status, won.attempt, won.host, won.pid) == ("RUNNING", 1, "a", 1)
    assert not store.claim_run(queued, {"host": "b", "pid": 2})  # read QUEUED, RUNNING now
    assert get() == won  # the loser changed nothing

    # Stale (its process on this host exited): of two claimers that read it, only the first wins.
    store.start_run(rid, {"host": here, "pid": _dead_pid()})
    dead = get()
    assert dead.stale and store.claim_run(dead, {"host": here, "pid": os.getpid()})
    won = get()
    assert not store.claim_run(dead, {"host": "b", "pid": 2})  # the attempt it read is gone
    assert get() == won and won.attempt == dead.attempt + 1

    # Stale by its heartbeat when read, but the process was only paused and wrote one since: kept.
    _backdate_heartbeat(store, rid, 121)
    hung = get()
    assert hung.stale
    store.heartbeat(rid, 7)
    assert not store.claim_run(hung, {"host": "b", "pid": 2})
    assert get().pid == os.getpid() and get().attempt == won.attempt

    # Stale when read, then its process finished it: a COMPLETED run is never claimed.
    _backdate_heartbeat(store, rid, 121)
    hung = get()
    store.finish_run(rid, "COMPLETED")
    assert not store.claim_run(hung, {"host": "b", "pid": 2})
    assert get().status == "COMPLETED"

    # A RUNNING run that is alive is refused without a write.
    store.start_run(rid, {"host": here, "pid": os.getpid()})
    assert not store.claim_run(get(), {"host": "b", "pid": 2}) and get().host == here
    store.close()


def test_writes_of_a_claim_that_was_taken_over_are_refused_and_write_nothing(db_url):
    """A process that stalled past the heartbeat limit finds its run claimed by another: every write it
    makes with its old claim raises ``RunLost`` and changes nothing; the new claim's writes go through."""
    store = ResultStore(db_url)
    rid = _new_run(store)
    get = lambda: store.get_run(str(rid))  # noqa: E731
    assert store.claim_run(get(), {"host": "a", "pid": 1})
    old = get().attempt
    store.record(rid, [MetricRow("loss/critic", 10, 1.0, 0.0)], [EvalRow(10, "test", 0, 0.5, [0.5], 3.0, 4)],
                 10, attempt=old)
    store.set_artifact(rid, "checkpoint", "/ck", 10, attempt=old)
    _backdate_heartbeat(store, rid, 121)
    assert store.claim_run(get(), {"host": "b", "pid": 2})  # "a" stalled; "b" resumes the run
    taken = get()
    assert taken.attempt == old + 1

    def snapshot():
        return (get(), store.metric_series(rid, "loss/critic"), store.evaluations(rid), store.artifacts(rid),
                store.tags(rid))

    before = snapshot()
    stale_writes = [
        lambda: store.record(rid, [MetricRow("loss/critic", 20, 2.0, 0.0)],
                             [EvalRow(20, "test", 0, 0.5, [0.5], 5.0, 4)], 20, attempt=old),
        lambda: store.record(rid, [], [], 20, attempt=old),
        lambda: store.heartbeat(rid, 20, attempt=old),
        lambda: store.rewind(rid, 0, attempt=old),
        lambda: store.set_artifact(rid, "checkpoint", "/other", 20, attempt=old),
        lambda: store.set_artifact(rid, "policy", "/p", 20, attempt=old),
        lambda: store.delete_artifact(rid, "checkpoint", attempt=old),
        lambda: store.set_tags(rid, {"code_history": "stale@20"}, attempt=old),
        lambda: store.finish_run(rid, "KILLED", "interrupted", attempt=old),
        lambda: store.finish_run(rid, "COMPLETED", attempt=old),
    ]
    for write in stale_writes:
        with pytest.raises(RunLost, match=f"claim {taken.attempt}, pid 2 on b"):
            write()
        assert snapshot() == before
    store.record(rid, [MetricRow("loss/critic", 20, 2.0, 0.0)], [], 20, attempt=taken.attempt)
    store.set_tags(rid, {"code_history": "b@10"}, attempt=taken.attempt)
    assert store.tags(rid)["code_history"] == "b@10"
    store.finish_run(rid, "COMPLETED", attempt=taken.attempt)
    assert get().status == "COMPLETED" and get().steps_done == 20
    assert len(store.metric_series(rid, "loss/critic")) == 2
    with pytest.raises(RunLost):  # a claim that never existed is refused too
        store.heartbeat(rid, 20, attempt=taken.attempt + 1)
    store.heartbeat(rid, 20)  # unfenced (tools, post-hoc evaluation): as before
    store.close()


CLAIMERS = 6


def _claimer(url: str, rid: int, barrier, out) -> None:
    """One process resuming a run: read it, wait until every claimer has read it, then claim."""
    store = ResultStore(url)
    seen = store.get_run(str(rid))
    barrier.wait(120)
    try:
        out.put((os.getpid(), store.claim_run(seen, {"host": socket.gethostname(), "pid": os.getpid()})))
    except BaseException as e:  # reported, so the test fails at once with the reason
        out.put((os.getpid(), repr(e)))
        raise
    store.close()


@pytest.mark.parametrize("state", ["QUEUED", "KILLED", "FAILED", "dead pid", "old heartbeat"])
def test_processes_racing_to_claim_one_run_exactly_one_wins(db_url, state):
    store = ResultStore(db_url)
    rid = _new_run(store)
    if state in ("KILLED", "FAILED"):
        store.start_run(rid, {"host": "h", "pid": 1})
        store.finish_run(rid, state, "earlier")
    elif state == "dead pid":
        store.start_run(rid, {"host": socket.gethostname(), "pid": _dead_pid()})
    elif state == "old heartbeat":
        store.start_run(rid, {"host": "some-other-node", "pid": 1})
        _backdate_heartbeat(store, rid, 600)
    before = store.get_run(str(rid))
    assert before.status != "RUNNING" or before.stale
    ctx = mp.get_context("spawn")
    barrier, out = ctx.Barrier(CLAIMERS), ctx.Queue()
    procs = [ctx.Process(target=_claimer, args=(db_url, rid, barrier, out)) for _ in range(CLAIMERS)]
    for p in procs:
        p.start()
    results = [out.get(timeout=90) for _ in procs]
    for p in procs:
        p.join(60)
    assert [p.exitcode for p in procs] == [0] * CLAIMERS
    winners = [pid for pid, won in results if won is True]
    assert len(winners) == 1, results
    after = store.get_run(str(rid))
    assert after.status == "RUNNING" and after.pid == winners[0] and after.attempt == before.attempt + 1
    store.close()


def _registrar(url: str, barrier, out) -> None:
    """One driver registering a config: it finds no run, waits until every registrar has looked, then
    inserts (what ``training.register`` does, with the race made certain)."""
    store = ResultStore(url)
    try:
        assert store.find_run("same") is None
        barrier.wait(120)
        out.put(_new_run(store, "same"))
    except BaseException as e:  # reported, so the test fails at once with the reason
        out.put(repr(e))
        raise
    store.close()


def test_drivers_registering_one_config_at_once_get_one_run(db_url):
    """Six processes insert the same config at once: the unique config hash lets one insert win, and
    every one of them gets that run's id (not an IntegrityError)."""
    store = ResultStore(db_url)  # the schema exists before the race, as it does for a real driver
    ctx = mp.get_context("spawn")
    barrier, out = ctx.Barrier(CLAIMERS), ctx.Queue()
    procs = [ctx.Process(target=_registrar, args=(db_url, barrier, out)) for _ in range(CLAIMERS)]
    for p in procs:
        p.start()
    results = [out.get(timeout=90) for _ in procs]
    for p in procs:
        p.join(60)
    (rec,) = store.list_runs()
    assert results == [rec.id] * CLAIMERS and rec.config_hash == "same" and rec.status == "QUEUED"
    assert store.params(rec.id) == {"sac.lr": 3e-4, "algo": "dr"}
    store.close()


@pytest.mark.both_databases
def test_selectors_never_feed_like_wildcards(db_url):
    """``%`` and ``_`` in a run reference or a ``--tag key=prefix*`` are text, not SQL LIKE wildcards: a
    lone ``%`` picked a run, and ``arm=%*`` matched every arm."""
    s = ResultStore(db_url)
    a = s.create_run(config_hash="abc123", algo="dr", env="cartpole", seed=0, steps=1, config={},
                     params={}, provenance={})
    b = s.create_run(config_hash="abd999", algo="dr", env="cartpole", seed=1, steps=1, config={},
                     params={}, provenance={})
    s.set_tags(a, {"arm": "old_1"})
    s.set_tags(b, {"arm": "oldX1"})
    assert s.get_run("%") is None and s.get_run("ab_") is None and s.get_run("abc").id == a
    assert [r.id for r in s.list_runs(tag="arm=%*")] == []
    assert [r.id for r in s.list_runs(tag="arm=old_*")] == [a]  # "_" is a character, not "any one"
    assert [r.id for r in s.list_runs(tag="arm=old*")] == [a, b]
    s.close()


def test_only_runs_upgrade_migrates_an_older_database(db_url):
    """A database an older bcpo-cli wrote is refused by every other command (reads included: `runs list`
    used to migrate it as a side effect) and migrated by `bcpo runs upgrade`, keeping its runs."""
    import json

    from typer.testing import CliRunner

    from bcpo_cli.cli import app
    from bcpo_cli.store import migrations

    eng = create_engine(db_url)
    with eng.begin() as c:
        migrations.migrate(c, stop_before="0004_run_attempt")
        c.execute(text("INSERT INTO runs (config_hash, algo, env, seed, status, steps, steps_done, "
                       "config_json, created_at) VALUES ('old', 'dr', 'hopper', 0, 'COMPLETED', 10, 10, "
                       "'{}', '2026-01-01 00:00:00')"))
    cli = CliRunner()
    r = cli.invoke(app, ["runs", "list", "--db", db_url])
    assert r.exit_code == 2 and "needs schema migrations ['0004_run_attempt']" in r.output
    with eng.connect() as c:
        assert "attempt" not in {col["name"] for col in inspect(c).get_columns("runs")}
    r = cli.invoke(app, ["runs", "upgrade", "--db", db_url])
    assert r.exit_code == 0 and "applied 0004_run_attempt" in r.output, r.output
    r = cli.invoke(app, ["runs", "upgrade", "--db", db_url])
    assert r.exit_code == 0 and "up to date" in r.output
    r = cli.invoke(app, ["runs", "list", "--json", "--db", db_url])
    assert r.exit_code == 0 and [row["config_hash"] for row in json.loads(r.output)] == ["old"]
    eng.dispose()


def test_a_runs_table_bcpo_did_not_create_is_never_written(db_url):
    """A database with a ``runs`` table and no bcpo schema is another program's (on a server too, where
    other tables are fine: a server database is shared); bcpo refuses it instead of adding its schema."""
    eng = create_engine(db_url)
    with eng.begin() as c:
        c.execute(text("CREATE TABLE runs (id INTEGER PRIMARY KEY, owner TEXT)"))
    with pytest.raises(StoreOpenError, match="is not a bcpo database"):
        ResultStore(db_url)
    with eng.connect() as c:
        assert not inspect(c).has_table("schema_migrations")
    eng.dispose()


def test_other_tables_refuse_a_sqlite_file_but_not_a_server_database(db_url):
    """A SQLite *file* with other tables is another program's and refused; a server database is shared,
    so other tables there are fine (only a ``runs`` table bcpo did not create is refused)."""
    eng = create_engine(db_url)
    with eng.begin() as c:
        c.execute(text("CREATE TABLE notes (x INTEGER)"))
    if db_url.startswith("sqlite"):
        with pytest.raises(StoreOpenError, match="it holds tables notes and no bcpo schema"):
            ResultStore(db_url)
        with eng.connect() as c:
            assert not inspect(c).has_table("schema_migrations")
    else:
        store = ResultStore(db_url)
        assert store.schema == "current" and store.migrated[0] == "0001_initial"
        store.close()
    eng.dispose()
