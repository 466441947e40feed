"""The CLI through Typer's CliRunner: help everywhere, bad input exits 2 writing nothing, real runs."""

from __future__ import annotations

import json
import math
import sqlite3
from pathlib import Path

import pytest
from typer.testing import CliRunner

from bcpo_cli.cli import app

runner = CliRunner()
ROOT = Path(__file__).resolve().parents[1]


def _invoke(*args: str):
    return runner.invoke(app, list(args), catch_exceptions=False)


@pytest.mark.parametrize("cmd", [[], ["train"], ["runs"], ["runs", "list"], ["runs", "show"],
                                 ["sweep"], ["sweep", "run"], ["sweep", "show"]])
def test_every_command_has_help(cmd):
    r = _invoke(*cmd, "--help")
    assert r.exit_code == 0 and "Usage" in r.output and len(r.output) > 100


@pytest.mark.parametrize("group", [[], ["runs"], ["sweep"]])
def test_the_commands_panel_gives_each_summary_unbroken(group, monkeypatch):
    """Each command's row in ``--help`` holds its docstring's first paragraph as one run of text (Typer
    kept the docstring's line breaks: 'on a kappa grid far' / 'beyond training' on two rows)."""
    import inspect
    import re

    import typer.main

    monkeypatch.setenv("COLUMNS", "400")  # wide enough that no summary wraps
    out = runner.invoke(app, [*group, "--help"], catch_exceptions=False).output
    rows = [re.sub(r"^[│ ]+|[│ ]+$", "", line) for line in out.splitlines()]
    cmd = typer.main.get_command(app)
    for name in group:
        cmd = cmd.commands[name]
    for name, sub in cmd.commands.items():
        first = " ".join(inspect.cleandoc(sub.callback.__doc__ or sub.help or "").split("\n\n")[0].split())
        assert any(r.startswith(name) and r[len(name):].strip() == first for r in rows), (name, first, out)


def _tiny_config(tmp_path: Path) -> Path:
    p = tmp_path / "tiny.toml"
    p.write_text('[sac]\nwarmup_steps = 100\nbatch_size = 32\nhidden = [32, 32]\n'
                 '[eval]\ninterval = 100\nepisodes = 2\n[env]\nmax_episode_steps = 100\n')
    return p


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--algo", "nope", "--env", "hopper"], "valid: dr"),
        (["--algo", "dr", "--env", "mars"], "valid: cartpole, hopper"),
        (["--algo", "dr", "--env", "hopper", "--steps", "0"], "positive"),
        (["--algo", "dr", "--env", "hopper", "--steps", "-5"], "positive"),
        (["--algo", "dr", "--env", "hopper", "--seeds", "0"], "--seeds"),
        (["--algo", "dr", "--env", "hopper", "--db", "bogus://x"], "SQLAlchemy URL"),
        (["--algo", "dr", "--env", "hopper", "--db", "sqlite:///no/dir/r.db"], "does not exist"),
        (["--algo", "dr", "--env", "hopper", "--device", "tpu"], "valid: cpu"),
        (["--algo", "dr", "--env", "hopper", "--executor", "slurm"], "valid: local, ray"),
        (["--algo", "dr", "--env", "hopper", "--config", "missing.toml"], "does not exist"),
    ],
)
def test_bad_input_exits_2_and_writes_nothing(tmp_path, monkeypatch, args, needle):
    monkeypatch.chdir(tmp_path)
    r = _invoke("train", *args)
    assert r.exit_code == 2, r.output
    assert needle in r.output.replace("\n", " ")
    assert list(tmp_path.iterdir()) == []


def test_unparsable_and_unknown_key_config_exit_2(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "bad.toml").write_text("[sac\n")
    (tmp_path / "typo.toml").write_text("[sac]\nlearning_rate = 1e-3\n")
    for f, needle in (("bad.toml", "not valid TOML"), ("typo.toml", "learning_rate")):
        r = _invoke("train", "--algo", "dr", "--env", "cartpole", "--config", f)
        assert r.exit_code == 2 and needle in r.output
    assert not (tmp_path / "results.db").exists()


def test_train_then_list_and_show(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cfg = _tiny_config(tmp_path)
    r = _invoke("train", "--algo", "dr", "--env", "cartpole", "--seeds", "2", "--steps", "200",
                "--config", str(cfg), "--workers", "1")
    assert r.exit_code == 0, r.output
    assert (tmp_path / "results.db").exists()
    runs = json.loads(_invoke("runs", "list", "--json").output)
    assert [(x["seed"], x["status"]) for x in runs] == [(0, "COMPLETED"), (1, "COMPLETED")]
    assert runs[0]["eval_test_return"] is not None
    shown = json.loads(_invoke("runs", "show", str(runs[0]["id"]), "--json").output)
    assert shown["params"]["sac.warmup_steps"] == 100 and shown["config"]["algo"] == "dr"
    assert "loss/critic" in shown["latest_metrics"]
    assert {e["split"] for e in shown["evaluations"]} == {"train", "test"}
    assert _invoke("runs", "show", "999").exit_code == 2
    # plain sqlite3 reads it
    con = sqlite3.connect(tmp_path / "results.db")
    assert con.execute("select count(*) from evaluations").fetchone()[0] == 2 * 2 * 2 * 2
    # re-running skips completed seeds
    again = _invoke("train", "--algo", "dr", "--env", "cartpole", "--seeds", "2", "--steps", "200",
                    "--config", str(cfg))
    assert again.exit_code == 0 and "already completed" in again.output
    assert "COMPLETED" in _invoke("runs", "list").output


def test_parallel_seeds_in_worker_processes(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = _invoke("train", "--algo", "dr", "--env", "cartpole", "--seeds", "2", "--steps", "200",
                "--config", str(_tiny_config(tmp_path)), "--workers", "2")
    assert r.exit_code == 0, r.output
    runs = json.loads(_invoke("runs", "list", "--json").output)
    assert sorted(x["status"] for x in runs) == ["COMPLETED", "COMPLETED"]


def test_sweep_show_and_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    sweep = tmp_path / "s.toml"
    sweep.write_text('algos = ["dr"]\nenvs = ["cartpole"]\nseeds = 1\nsteps = 150\n'
                     '[sac]\nwarmup_steps = 50\nbatch_size = 16\nhidden = [16]\n'
                     '[eval]\ninterval = 150\nepisodes = 1\n')
    missing = _invoke("sweep", "show", str(sweep), "--json")  # a reader never creates the database
    assert missing.exit_code == 2 and "does not exist" in missing.output
    assert not (tmp_path / "results.db").exists()
    before = json.loads(_invoke("sweep", "show", str(sweep), "--json", "--db", "sqlite://").output)
    assert [c["status"] for c in before] == ["PENDING"]
    assert _invoke("sweep", "run", str(sweep), "--workers", "1").exit_code == 0
    after = json.loads(_invoke("sweep", "show", str(sweep), "--json").output)
    assert [c["status"] for c in after] == ["COMPLETED"]
    bad = tmp_path / "bad.toml"
    bad.write_text('algos = ["dr"]\nenvs = ["cartpole"]\nseedz = 1\n')
    assert _invoke("sweep", "run", str(bad)).exit_code == 2


def test_repo_smoke_sweep_is_valid():
    r = _invoke("sweep", "show", str(ROOT / "sweeps" / "smoke.toml"), "--db", "sqlite://")
    assert r.exit_code == 0


def test_ray_executor_runs_seeds(tmp_path, monkeypatch):
    """Only where the optional `ray` extra is installed (it is not part of the test extra)."""
    pytest.importorskip("ray")
    monkeypatch.chdir(tmp_path)
    r = _invoke("train", "--algo", "dr", "--env", "cartpole", "--seeds", "2", "--steps", "200",
                "--config", str(_tiny_config(tmp_path)), "--executor", "ray")
    assert r.exit_code == 0, r.output
    runs = json.loads(_invoke("runs", "list", "--json").output)
    assert sorted(x["status"] for x in runs) == ["COMPLETED", "COMPLETED"]


def test_repo_paper_sweep_is_the_full_grid_and_dry_run_writes_nothing(tmp_path):
    r = _invoke("sweep", "run", str(ROOT / "sweeps" / "paper.toml"), "--dry-run",
                "--db", f"sqlite:///{tmp_path / 'p.db'}")
    assert r.exit_code == 0, r.output
    assert "270 of 270 runs would run; nothing was written" in " ".join(r.output.split())
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name, n", [("cartpole-small", 45), ("hopper-small", 27)])
def test_repo_reduced_budget_sweeps(tmp_path, name, n):
    """Issue 12's sweeps: 9 algorithms x 5 seeds (CartPole, 30k steps) or x 3 seeds (Hopper, 60k)."""
    from bcpo_cli.experiment import load_sweep

    cfgs = load_sweep(ROOT / "sweeps" / f"{name}.toml").configs()
    assert len(cfgs) == n and len({c.algo for c in cfgs}) == 9
    assert {c.steps for c in cfgs} == {30_000 if name.startswith("cartpole") else 60_000}
    assert {(c.eval.interval, c.eval.episodes) for c in cfgs} == {(5000, 50)}  # Table 4


def test_dry_run_and_sweep_show_mark_stale_runs(db_url, tmp_path):
    import socket
    import subprocess
    import sys

    from bcpo_cli.experiment import load_sweep
    from bcpo_cli.store import ResultStore
    from bcpo_cli.training import register

    sweep = tmp_path / "s.toml"
    sweep.write_text('algos = ["dr"]\nenvs = ["cartpole"]\nseeds = 2\nsteps = 150\n')
    a, _ = load_sweep(sweep).configs()
    store = ResultStore(db_url)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    rid, _ = register(a, store, "cpu")
    store.start_run(rid, {"host": socket.gethostname(), "pid": dead.pid})  # killed with kill -9
    store.close()
    before = Path(store.sqlite_path).read_bytes()
    shown = json.loads(_invoke("sweep", "show", str(sweep), "--db", db_url, "--json").output)
    assert [(c["status"], c["stale"]) for c in shown] == [
        ("RUNNING", f"process {dead.pid} on this host has exited"), ("PENDING", None)]
    dry = " ".join(_invoke("sweep", "run", str(sweep), "--db", db_url, "--dry-run").output.split())
    assert "run (stale: process" in dry and "run (new)" in dry and "2 of 2 runs would run" in dry
    assert Path(store.sqlite_path).read_bytes() == before  # the dry run registered nothing


def test_no_password_from_a_db_url_is_shown_or_stored(tmp_path, monkeypatch, request):
    """A real PostgreSQL URL with a password (the throwaway server trusts local sockets, so any password
    connects): neither the CLI's output nor anything stored (runs, params, artifacts) contains it."""
    import sqlalchemy as sa

    from conftest import drop_db, fresh_db_url

    url = fresh_db_url("postgres", tmp_path)
    request.addfinalizer(lambda: drop_db(url))
    secret = "s3cret-Pw-42"
    with_pw = sa.engine.make_url(url).set(password=secret).render_as_string(hide_password=False)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("BCPO_ARTIFACTS", str(tmp_path / "art"))
    cfg = _tiny_config(tmp_path)
    outputs = [_invoke("train", "--algo", "dr", "--env", "cartpole", "--steps", "100", "--config", str(cfg),
                       "--db", with_pw, "--workers", "1")]
    assert outputs[0].exit_code == 0, outputs[0].output
    outputs += [_invoke("runs", "list", "--db", with_pw), _invoke("runs", "show", "1", "--db", with_pw),
                _invoke("runs", "show", "1", "--json", "--db", with_pw),
                _invoke("train", "--algo", "dr", "--env", "cartpole", "--steps", "100", "--db",
                        with_pw.replace("/bcpo_test", "/no_such_db"))]
    assert outputs[-1].exit_code == 2 and "***" in outputs[-1].output
    for r in outputs:
        assert secret not in r.output
    eng = sa.create_engine(url)
    with eng.connect() as c:
        for table in ("runs", "params", "artifacts", "metrics", "tags"):
            dump = repr(c.execute(sa.text(f"SELECT * FROM {table}")).all())
            assert secret not in dump, table
    eng.dispose()
    files = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert files and not any(secret.encode() in p.read_bytes() for p in files)
def test_window_command_grows_k_and_prints_the_fano_bounds():
    """``bcpo window`` (Remark 4.2): one row per k with the probe error and both Fano bounds; stops at
    the first k with P_e <= delta (delta = 0.99 is met at k = 1), exits 1 when no k reaches delta."""
    r = runner.invoke(app, ["window", "--env", "cartpole", "--delta", "0.99", "--max-k", "3",
                                 "--episodes", "1", "--horizon", "20", "--per-context", "8"])
    assert r.exit_code == 0, r.output
    assert "P_e(O)" in r.output and "k = 1:" in r.output and "processing gap <=" in r.output
    r = runner.invoke(app, ["window", "--env", "cartpole", "--delta", "0.0001", "--max-k", "2",
                                 "--episodes", "1", "--horizon", "20", "--per-context", "8"])
    assert r.exit_code == 1 and "no k <= 2" in r.output
    rows = [line.split() for line in r.output.splitlines() if line.strip()[:1].isdigit()]
    assert [int(row[0]) for row in rows] == [1, 2]
    err = float(rows[0][1])
    assert float(rows[0][2]) == pytest.approx((1 - err) * math.log(8) - math.log(2), abs=2e-3)


def test_runs_tag_sets_replaces_and_removes_labels_that_filters_then_select(tmp_path):
    """`bcpo runs tag` after the fact: --set attaches (a key present takes the new value), --remove takes
    off, and `runs list --tag` / the store see exactly that; other runs and other tags are untouched."""
    from bcpo_cli.store import ResultStore

    url = f"sqlite:///{tmp_path / 'r.db'}"
    store = ResultStore(url)
    ids = [store.create_run(config_hash=str(i) * 16, algo="dr", env="cartpole", seed=i, steps=100,
                            config={"algo": "dr"}, params={}, provenance={}) for i in range(3)]
    store.set_tags(ids[0], {"keep": "me", "arm": "first"})
    r = _invoke("runs", "tag", str(ids[0]), "1111", "--set", "arm=old", "--set", "note=x",
                "--db", url)
    assert r.exit_code == 0, r.output
    assert "arm=old (was first)" in r.output and "seed 1" in r.output
    assert store.tags(ids[0]) == {"arm": "old", "keep": "me", "note": "x"}
    assert store.tags(ids[1]) == {"arm": "old", "note": "x"} and store.tags(ids[2]) == {}
    listed = json.loads(_invoke("runs", "list", "--tag", "arm=old", "--json", "--db", url).output)
    assert [row["id"] for row in listed] == ids[:2]
    r = _invoke("runs", "tag", str(ids[0]), str(ids[1]), "--remove", "note", "--remove", "keep", "--db", url)
    assert r.exit_code == 0 and "had no keep" in r.output, r.output
    assert store.tags(ids[0]) == {"arm": "old"} and store.tags(ids[1]) == {"arm": "old"}


def test_runs_tag_writes_all_runs_or_none(tmp_path):
    """A database that refuses the second run's tag (a trigger standing in for a failure midway) leaves the
    first run untagged too: the runs are tagged in one transaction."""
    from bcpo_cli.store import ResultStore

    db = tmp_path / "r.db"
    url = f"sqlite:///{db}"
    store = ResultStore(url)
    ids = [store.create_run(config_hash=str(i) * 16, algo="dr", env="cartpole", seed=i, steps=100,
                            config={"algo": "dr"}, params={}, provenance={}) for i in range(2)]
    store.set_tags(ids[0], {"arm": "first"})
    store.close()
    con = sqlite3.connect(db)
    con.execute(f"CREATE TRIGGER refuse BEFORE INSERT ON tags WHEN NEW.run_id = {ids[1]} "
                "BEGIN SELECT RAISE(ABORT, 'disk says no'); END")
    con.commit()
    con.close()
    r = _invoke("runs", "tag", str(ids[0]), str(ids[1]), "--set", "arm=old", "--db", url)
    assert r.exit_code == 1 and "disk says no" in r.output and "no run was changed" in r.output, r.output
    store = ResultStore(url)
    assert store.tags(ids[0]) == {"arm": "first"} and store.tags(ids[1]) == {}


def test_commands_that_only_read_leave_a_committed_database_byte_identical(tmp_path):
    """`runs list`, `runs show`, `sweep show` and `report` on a SQLite file in rollback-journal mode (as
    `runs prune` writes results.db.example) change no byte of it and leave no -wal/-shm beside it: they
    used to switch it to WAL, which rewrites the header, so the committed example showed as modified."""
    import hashlib

    from bcpo_cli.store import ResultStore

    db = tmp_path / "example.db"
    store = ResultStore(f"sqlite:///{db}")
    store.create_run(config_hash="ab" * 8, algo="dr", env="cartpole", seed=0, steps=100,
                     config={"algo": "dr"}, params={}, provenance={})
    store.close()
    con = sqlite3.connect(db)
    con.execute("PRAGMA journal_mode=DELETE")
    con.close()
    before = hashlib.sha256(db.read_bytes()).hexdigest()
    sweep = tmp_path / "s.toml"
    sweep.write_text('algos = ["dr"]\nenvs = ["cartpole"]\nseeds = 1\nsteps = 100\n')
    url = f"sqlite:///{db}"
    for args in (["runs", "list"], ["runs", "show", "1"], ["sweep", "show", str(sweep)],
                 ["report", "--table", "testing"]):
        r = _invoke(*args, "--db", url)
        assert r.exit_code in (0, 1), (args, r.output)  # report: no COMPLETED run yet, said plainly
        assert hashlib.sha256(db.read_bytes()).hexdigest() == before, args
    assert sorted(p.name for p in tmp_path.iterdir()) == ["example.db", "s.toml"]


@pytest.mark.parametrize("value", ["[/x]", "v[v2]", "[bold]x[/bold]"])
def test_markup_in_user_strings_is_printed_as_text(tmp_path, monkeypatch, value):
    """A tag value, a stored string or an --out name holding rich markup ("[/x]" crashed rich, "[v2]"
    vanished from "wrote fig[v2].png") is printed as the text it is, by every command that shows it."""
    from bcpo_cli import training
    from bcpo_cli.experiment import make_run_config
    from conftest import tiny_overrides

    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("BCPO_DB", raising=False)
    url = f"sqlite:///{tmp_path / 'results.db'}"
    res = training.run(make_run_config("dr", "cartpole", 0, 300, tiny_overrides()), url)
    assert res.status == "COMPLETED"
    invoke = lambda *a: CliRunner().invoke(app, [*a, "--db", url])  # noqa: E731
    r = invoke("runs", "tag", "1", "--set", f"note={value}")
    assert r.exit_code == 0 and value in r.output, r.output
    r = invoke("runs", "show", "1")
    assert r.exit_code == 0 and value in r.output, r.output
    r = invoke("runs", "list", "--tag", f"note={value}")
    assert r.exit_code == 0 and "COMPLETED" in r.output, r.output
    r = invoke("report", "--table", "testing", "--tag", f"note={value}")
    assert r.exit_code == 0, r.output
    r = invoke("report", "--figure", "eval-curves", "--out", "fig[v2].png")
    assert r.exit_code == 0 and "wrote fig[v2].png" in r.output and (tmp_path / "fig[v2].png").is_file()


def _commands(cmd, path=()):
    """Every leaf command of the click tree under ``cmd``, with its path of names."""
    subs = getattr(cmd, "commands", None)
    if not subs:
        yield path, cmd
        return
    for name, sub in subs.items():
        yield from _commands(sub, (*path, name))


def test_no_command_keeps_only_the_last_of_a_repeated_option():
    """An option that takes one value, given twice, is refused (exit 2) by every command: click kept the
    last one (`report --env cartpole --env hopper` reported Hopper alone).  Walks the whole CLI."""
    import typer

    root = typer.main.get_command(app)
    checked = 0
    for path, cmd in _commands(root):
        for p in cmd.params:
            if (getattr(p, "param_type_name", "") != "option" or p.multiple or p.is_flag or p.count
                    or p.name == "help"):
                continue
            opt = max(p.opts, key=len)
            r = _invoke(*path, opt, "x", f"{opt}=y")
            assert r.exit_code == 2 and "given 2 times" in r.output, (path, opt, r.output)
            checked += 1
    assert checked > 50  # every command's valued options, not a handful
