"""``bcpo runs prune``: a copy with only what the reports read, from which every report renders the same."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest
from typer.testing import CliRunner

from bcpo_cli.cli import app
from bcpo_cli.reports import bundle
from bcpo_cli.reports.data import REPORT_METRICS, REPORT_SPLITS
from bcpo_cli.store import EvalRow, MetricRow, ResultStore
from bcpo_cli.store.migrations import MIGRATIONS
from reportdb import build

runner = CliRunner()


pytestmark = pytest.mark.usefixtures("quick_bootstrap")


def _full(url: str) -> ResultStore:
    """The synthetic report store plus what a real run also writes and the reports never read."""
    s = build(url)
    for r in s.list_runs(status="COMPLETED"):
        s.record(r.id, [MetricRow("loss/critic", 500, 1.0, 0.0), MetricRow("time/update_s", 500, 0.1, 0.0),
                         MetricRow("time/sps", 500, 99.0, 0.0)],
                 [EvalRow(1000, "test", i, 1.0, [1.0], 5.0, 10) for i in range(4)], steps_done=r.steps)
        s.set_artifact(r.id, "policy", f"/somewhere/{r.id}/policy.pt", r.steps)
    return s


def _outputs(store: ResultStore, out: Path) -> dict[str, bytes]:
    bundle.write_all(store, out, "DB")
    return {p.name: p.read_bytes() for p in sorted(out.iterdir())}


def test_pruned_copy_keeps_exactly_what_reports_read_and_renders_the_same(tmp_path):
    src_url = f"sqlite:///{tmp_path}/full.db"
    full = _full(src_url)
    dst = tmp_path / "pruned.db"
    r = runner.invoke(app, ["runs", "prune", "--db", src_url, "--out", str(dst)])
    assert r.exit_code == 0, r.output
    assert not Path(f"{dst}-wal").exists()  # one self-contained file
    con = sqlite3.connect(dst)
    keys = {k for (k,) in con.execute("SELECT DISTINCT key FROM metrics")}
    splits = {s for (s,) in con.execute("SELECT DISTINCT split FROM evaluations")}
    statuses = {s for (s,) in con.execute("SELECT DISTINCT status FROM runs")}
    ids = [i for (i,) in con.execute("SELECT id FROM runs ORDER BY id")]
    assert con.execute("SELECT count(*) FROM artifacts").fetchone() == (0,)
    applied = {v for (v,) in con.execute("SELECT name FROM schema_migrations")}
    con.close()
    assert "loss/critic" not in keys and "time/update_s" not in keys and "eval/test_return" in keys
    assert "time/sps" in keys  # the cost table's
    assert any(k.startswith("latent/") for k in keys) and "ib/beta" in keys
    src = sqlite3.connect(tmp_path / "full.db")
    src_splits = {s for (s,) in src.execute("SELECT DISTINCT split FROM evaluations")}
    src.close()
    assert "stress" in splits and statuses == {"COMPLETED"}
    assert splits == set(REPORT_SPLITS) & src_splits  # every split a report reads, and only those
    assert ids == [r.id for r in full.list_runs(status="COMPLETED")]  # ids kept
    assert applied == {name for name, _ in MIGRATIONS}  # the current schema
    pruned = ResultStore(f"sqlite:///{dst}", migrate=False)
    a, b = _outputs(full, tmp_path / "a"), _outputs(pruned, tmp_path / "b")
    assert a.keys() == b.keys() and "claims.csv" in a and "stress.png" in a
    assert [n for n in a if a[n] != b[n]] == []  # every table and figure, byte for byte
    full.close()
    pruned.close()


def test_prune_refuses_bad_input_and_writes_nothing(tmp_path):
    src = tmp_path / "full.db"
    _full(f"sqlite:///{src}").close()
    exists = tmp_path / "there.db"
    exists.write_bytes(b"x")
    r = runner.invoke(app, ["runs", "prune", "--db", str(src), "--out", str(exists)])
    assert r.exit_code == 2 and "exists" in r.output and exists.read_bytes() == b"x"
    none, o = str(tmp_path / "none.db"), str(tmp_path / "o.db")
    r = runner.invoke(app, ["runs", "prune", "--db", none, "--out", o])
    assert r.exit_code == 2 and "no database" in r.output and not (tmp_path / "o.db").exists()
    assert not (tmp_path / "none.db").exists()
    r = runner.invoke(app, ["runs", "prune", "--db", str(src), "--out", str(tmp_path / "no" / "o.db")])
    assert r.exit_code == 2 and "does not exist" in r.output


def test_prune_leaves_out_the_runs_of_an_excluded_tag(tmp_path):
    """--exclude-tag arm=old drops exactly the runs tagged so (a superseded arm), keeps the others' rows."""
    src_url = f"sqlite:///{tmp_path}/full.db"
    full = _full(src_url)
    done = [r.id for r in full.list_runs(status="COMPLETED")]
    full.set_tags(done[0], {"arm": "old"})
    full.set_tags(done[1], {"arm": "new"})  # same key, other value: kept
    full.close()
    dst = tmp_path / "pruned.db"
    r = runner.invoke(app, ["runs", "prune", "--db", src_url, "--out", str(dst), "--exclude-tag", "arm=old"])
    assert r.exit_code == 0, r.output
    assert "1 runs by --exclude-tag" in r.output
    con = sqlite3.connect(dst)
    ids = [i for (i,) in con.execute("SELECT id FROM runs ORDER BY id")]
    orphans = con.execute(f"SELECT count(*) FROM metrics WHERE run_id = {done[0]}").fetchone()
    con.close()
    assert ids == done[1:] and orphans == (0,)
    both = runner.invoke(app, ["runs", "prune", "--db", src_url, "--out", str(tmp_path / "both.db"),
                               "--exclude-tag", "arm=old", "--exclude-tag", "arm=new"])
    assert both.exit_code == 0 and "2 runs by --exclude-tag" in both.output, both.output
    con = sqlite3.connect(tmp_path / "both.db")
    assert [i for (i,) in con.execute("SELECT id FROM runs ORDER BY id")] == done[2:]
    con.close()
    typo = runner.invoke(app, ["runs", "prune", "--db", src_url, "--out", str(tmp_path / "t.db"),
                               "--exclude-tag", "arm=olde"])
    assert typo.exit_code == 2 and "valid values of 'arm': new, old" in typo.output, typo.output
    assert not (tmp_path / "t.db").exists()
    star = runner.invoke(app, ["runs", "prune", "--db", src_url, "--out", str(tmp_path / "t.db"),
                               "--exclude-tag", "arm=ol*"])  # list_runs' prefix match would let it through
    assert star.exit_code == 2 and "no run carries it" in star.output, star.output
    assert not (tmp_path / "t.db").exists()
    bad = runner.invoke(app, ["runs", "prune", "--db", src_url, "--out", str(tmp_path / "b.db"),
                              "--exclude-tag", "arm"])
    assert bad.exit_code == 2 and "KEY=VALUE" in bad.output and not (tmp_path / "b.db").exists()


def test_the_report_keys_cover_the_stored_vocabulary_the_reports_need():
    assert {"eval/test_return", "eval/train_return", "ib/beta", "latent/%"} <= set(REPORT_METRICS)


def test_the_cli_lists_every_table_the_bundle_renders():
    from bcpo_cli.cli import report

    assert report.TABLES == bundle.TABLES
    assert report.DIAGNOSTIC_TABLES == bundle.DIAGNOSTIC_TABLES
