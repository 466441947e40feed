"""A database URL's password is never printed, stored or written to a file: every command that takes
``--db``, given a URL with a password, says nothing of it (``store.redact`` renders every URL shown)."""

from __future__ import annotations

import os
import traceback
from pathlib import Path

import pytest
import sqlalchemy as sa
from typer.testing import CliRunner

from bcpo_cli.cli import app
from bcpo_cli.store import redact
from conftest import PG_ENV, drop_db, fresh_db_url

SECRET = "s3cretPW"
UNREACHABLE = f"postgresql+psycopg://me:{SECRET}@127.0.0.1:9/db"
TINY = ('[sac]\nwarmup_steps = 100\nbatch_size = 32\nhidden = [32, 32]\n'
        '[eval]\ninterval = 150\nepisodes = 2\n[env]\nmax_episode_steps = 100\n')
SWEEP = 'algos = ["dr"]\nenvs = ["cartpole"]\nseeds = 1\nsteps = 300\n' + TINY

COMMANDS = [  # every command that takes --db
    ["train", "--algo", "dr", "--env", "cartpole", "--steps", "300", "--config", "tiny.toml"],
    ["eval", "--contexts", "test", "--episodes", "2"],
    ["stress", "--kappa", "0.5:2:2", "--episodes", "1"],
    ["ablate", "--beta", "--variant", "static-0.1", "--seeds", "1", "--steps", "300",
     "--config", "tiny.toml"],
    ["report", "--table", "testing"],
    ["report", "--figure", "eval-curves", "--out", "fig.png"],
    ["report", "--all", "--out", "rep"],
    ["runs", "list"],
    ["runs", "show", "1"],
    ["runs", "prune", "--out", "pruned.db"],
    ["sweep", "show", "s.toml"],
    ["sweep", "run", "s.toml"],
]


@pytest.mark.parametrize("url, shown", [
    (f"postgresql+psycopg://me:{SECRET}@h:5432/db", "postgresql+psycopg://me:***@h:5432/db"),
    (f"postgresql+psycopg://me:{SECRET}%40x@h/db", "postgresql+psycopg://me:***@h/db"),
    (f"postgresql+psycopg://me@h/db?password={SECRET}", "postgresql+psycopg://me@h/db?password=***"),
    (f"postgresql+psycopg://me@h/db?sslpassword={SECRET}&sslmode=require",
     "postgresql+psycopg://me@h/db?sslmode=require&sslpassword=***"),
    ("postgresql+psycopg://me@h/db", "postgresql+psycopg://me@h/db"),
    ("sqlite:///results.db", "sqlite:///results.db"),
    # unparsable or ambiguous: only the scheme is shown, never a part of the password
    (f"postgresql+psycopg://h:notaport/db?password={SECRET}", "postgresql+psycopg://<URL not shown>"),
    (f"postgresql+psycopg://me:{SECRET}@x@h/db", "postgresql+psycopg://<URL not shown>"),
    (f"sqlite://me:{SECRET}@/", "sqlite://<URL not shown>"),
])
def test_redact_masks_every_form_of_a_password(url, shown):
    assert redact(url) == shown


def _files_text(root: Path) -> str:
    return "".join(p.read_bytes().decode("latin-1") for p in root.rglob("*") if p.is_file())


def _run_all(url: str, tmp: Path) -> dict[str, str]:
    """Each command's stdout, stderr and (if it raised) traceback, by command line."""
    (tmp / "tiny.toml").write_text(TINY)
    (tmp / "s.toml").write_text(SWEEP)
    seen = {}
    for cmd in COMMANDS:
        r = CliRunner().invoke(app, [*cmd, "--db", url])
        exc = ("".join(traceback.format_exception(r.exception))
               if r.exception and not isinstance(r.exception, SystemExit) else "")
        seen[" ".join(cmd)] = r.output + exc
    return seen


@pytest.mark.parametrize("url, secret", [
    (UNREACHABLE, SECRET),
    # a query-string password beside a port that does not parse: the whole URL was in the error
    (f"postgresql+psycopg://127.0.0.1:notaport/db?user=me&password={SECRET}", SECRET),
    # a raw '@' in the password: the part after it was printed as the host
    (f"postgresql+psycopg://me:{SECRET}@x@127.0.0.1:9/db", "x@127"),
    # a password in an in-memory SQLite URL: printed by the in-memory refusal and SQLAlchemy's own error
    (f"sqlite://me:{SECRET}@/", SECRET),
], ids=["unreachable", "query-bad-port", "raw-at", "sqlite-memory"])
def test_no_command_shows_the_password_of_an_unreachable_server(tmp_path, monkeypatch, url, secret):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("BCPO_DB", raising=False)
    monkeypatch.setenv("BCPO_ARTIFACTS", str(tmp_path / "artifacts"))
    seen = _run_all(url, tmp_path)
    leaks = [c for c, text in seen.items() if SECRET in text or secret in text]
    assert not leaks, {c: seen[c][-400:] for c in leaks}
    assert SECRET not in _files_text(tmp_path)
    if url != UNREACHABLE:
        return
    # the commands that open the database (not the report ones: another engineer's tracebacks) name it
    for cmd in ("runs list", " ".join(COMMANDS[0])):
        assert "me:***@127.0.0.1:9" in seen[cmd], seen[cmd]


@pytest.mark.skipif(not os.environ.get(PG_ENV), reason=f"needs a PostgreSQL server: set ${PG_ENV}")
def test_no_command_shows_or_stores_the_password_of_a_real_server(tmp_path, monkeypatch):
    """The throwaway server trusts local sockets, so a password in the URL is accepted and ignored: every
    command runs for real, and neither its output, nor a file it writes (index.html's commands, the
    pruned copy), nor a row in the database holds the password."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("BCPO_DB", raising=False)
    monkeypatch.setenv("BCPO_ARTIFACTS", str(tmp_path / "artifacts"))
    plain = fresh_db_url("postgres", tmp_path)
    try:
        url = sa.engine.make_url(plain).set(password=SECRET).render_as_string(hide_password=False)
        seen = _run_all(url, tmp_path)
        assert "COMPLETED" in seen["runs list"], seen
        assert (tmp_path / "rep" / "index.html").is_file() and (tmp_path / "pruned.db").is_file()
        leaks = [c for c, text in seen.items() if SECRET in text]
        assert not leaks, {c: seen[c][-400:] for c in leaks}
        assert SECRET not in _files_text(tmp_path)
        assert "***" in (tmp_path / "rep" / "index.html").read_text()
        eng = sa.create_engine(plain)
        with eng.connect() as c:
            for table in sa.inspect(eng).get_table_names():
                rows = c.execute(sa.text(f'SELECT * FROM "{table}"')).fetchall()
                assert SECRET not in repr(rows), table
        eng.dispose()
    finally:
        drop_db(plain)


def test_an_unexpected_error_is_one_line_with_the_secrets_masked(monkeypatch, capsys):
    """``bcpo``'s console script never prints a raw traceback: an exception no command turned into a
    message is one line (exit 1) with every secret of the command's database URL masked."""
    import bcpo_cli.cli as cli
    from bcpo_cli.cli import common

    url = f"postgresql+psycopg://me:{SECRET}@h/db"
    monkeypatch.setattr(common, "_URLS", [url])

    def boom():
        raise RuntimeError(f"driver said: could not log in to {url} with {SECRET}\nsecond line")

    monkeypatch.setattr(cli, "app", boom)
    monkeypatch.delenv(cli.TRACEBACK_ENV, raising=False)
    with pytest.raises(SystemExit) as e:
        cli.main()
    err = capsys.readouterr().err
    assert e.value.code == 1 and SECRET not in err and "second line" not in err
    assert err.count("\n") == 1 and "RuntimeError" in err and "me:***@h/db" in err
    monkeypatch.setenv(cli.TRACEBACK_ENV, "1")
    with pytest.raises(RuntimeError):
        cli.main()


def test_scrub_masks_secrets_and_short_ones_only_as_whole_tokens():
    from bcpo_cli.store import scrub

    url = f"postgresql+psycopg://me:{SECRET}@h/db?sslpassword=k3yPW"
    text = f"at {url}: auth {SECRET} failed, key k3yPW"
    assert scrub(text, url) == "at postgresql+psycopg://me:***@h/db?sslpassword=***: auth *** failed, key ***"
    short = "postgresql+psycopg://u:p@h/db"
    got = scrub("psycopg: password 'p' refused; pip install", short)
    assert got == "psycopg: password '***' refused; pip install"
