"""``bcpo report`` end to end through the CLI, on the synthetic store and on an old smoke-sweep database."""

from __future__ import annotations

import io
import shutil
import sqlite3
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from bcpo_cli.cli import app
from reportdb import SIX_TASKS, build, build_six

EXAMPLE = Path(__file__).parent / "data" / "smoke-0001.db"
"""The smoke sweep (sweeps/smoke.toml) at schema 0001, before tags: what an old database looks like."""
EXPECTED = Path(__file__).parent / "data"


pytestmark = pytest.mark.usefixtures("quick_bootstrap")


@pytest.fixture()
def db(db_url):
    build(db_url).close()
    return db_url


def invoke(*args: str):
    return CliRunner().invoke(app, ["report", *args], catch_exceptions=False)


def test_latex_table_through_the_cli(db):
    r = invoke("--table", "testing", "--format", "latex", "--db", db)
    assert r.exit_code == 0
    assert r.stdout == (EXPECTED / "testing_table.tex").read_text(encoding="utf-8")


def test_csv_and_markdown_and_rich(db):
    r = invoke("--table", "training", "--format", "csv", "--db", db)
    t = pd.read_csv(io.StringIO(r.stdout))
    row = t[(t.algo == "bcpo") & (t.env == "cartpole")].iloc[0]
    assert row["mean"] == pytest.approx(352.0) and row["rank"] == 2 and row["context"] == "discrete"
    r = invoke("--table", "sample-efficiency", "--format", "markdown", "--db", db)
    assert "| DR | 600 (0.86×) | 800 (1.14×) |" in r.stdout
    r = invoke("--table", "testing", "--db", db, "--env", "cartpole")
    assert r.exit_code == 0 and "320.00² ± 0.03" in r.stdout and "Hopper" not in r.stdout


def test_rliable_stats(db):
    r = invoke("--table", "testing", "--stats", "rliable", "--format", "csv", "--db", db)
    assert r.exit_code == 0
    t = pd.read_csv(io.StringIO(r.stdout))
    assert set(t.stat) == {"iqm", "poi"}
    # cartpole only (rr has no COMPLETED hopper run); dr (400 +- 10) beats mse (80 +- 10) on every seed
    p = t[(t.stat == "poi") & (t.x == "dr") & (t.y == "mse")].iloc[0]
    assert p.value == 1.0


@pytest.mark.filterwarnings("error::FutureWarning")
def test_rliable_stats_of_one_algorithm_have_no_pairs(db):
    """One algorithm: its IQM and no P(X > Y) row (no pair), without pandas' deprecated concat of an empty
    frame (a FutureWarning, an error here)."""
    r = invoke("--table", "testing", "--stats", "rliable", "--format", "csv", "--algo", "dr", "--db", db)
    assert r.exit_code == 0, r.output
    t = pd.read_csv(io.StringIO(r.stdout))
    assert list(t.stat) == ["iqm"] and list(t.x) == ["dr"]


def test_figure_png_and_pdf(db, tmp_path):
    for suffix in (".png", ".pdf"):
        out = tmp_path / f"stress{suffix}"
        r = invoke("--figure", "stress", "--out", str(out), "--db", db)
        assert r.exit_code == 0 and out.stat().st_size > 5000


def test_all_writes_every_output_and_index(db, tmp_path):
    out = tmp_path / "report"
    r = invoke("--all", "--out", str(out), "--db", db)
    assert r.exit_code == 0, r.output
    page = (out / "index.html").read_text(encoding="utf-8")
    for name in ("eval-curves", "train-curves", "stress", "beta", "embedding", "sac-baseline"):
        assert (out / f"{name}.png").is_file() and (out / f"{name}.pdf").is_file()
        assert f'<img src="{name}.png"' in page
        assert f"bcpo report --figure {name} --out {name}.pdf --db {db}" in page
    for name in ("testing", "training", "sample-efficiency", "rliable-testing"):
        for ext in ("md", "tex", "csv", "txt"):
            assert (out / f"{name}.{ext}").is_file()
    assert f"bcpo report --table testing --format latex --db {db}" in page
    assert "Not produced" not in page


def test_all_renders_a_column_for_every_task_with_runs(db_url, tmp_path):
    """Issue 24: all six paper tasks' columns, in the tables, the paper comparison and the claims (the
    asymptotic return, last 5 evaluations of A * step / 1000, is 0.8 A: BCPO 80 (i + 1), DR 72 (i + 1))."""
    build_six(db_url).close()
    out = tmp_path / "report"
    r = invoke("--all", "--out", str(out), "--db", db_url)
    assert r.exit_code == 0, r.output
    t = pd.read_csv(out / "testing.csv")
    assert sorted(t.env.unique()) == sorted(SIX_TASKS)
    for i, env in enumerate(SIX_TASKS):
        got = t[t.env == env].set_index("algo")["mean"]
        assert got.to_dict() == pytest.approx({"bcpo": 80.0 * (i + 1), "dr": 72.0 * (i + 1)}), env
    md = (out / "testing.md").read_text(encoding="utf-8")
    head = next(ln for ln in md.splitlines() if ln.startswith("| Method"))
    assert [h.strip() for h in head.split("|")[2:-1]] == ["CartPole", "Hopper", "Walker", "Cheetah", "Ant",
                                                          "Humanoid"], head
    # two methods a column: too few to rank (tables.RANK_MIN_METHODS), so no cell is marked
    assert "| BCPO (ours) | 80.00 ± 0.12 | 160.00 ± 0.06 | 240.00 ± 0.04 |" in md, md
    assert "Not ranked: CartPole, Hopper, Walker, Cheetah, Ant, Humanoid" in md
    vs = invoke("--table", "vs-paper", "--format", "csv", "--db", db_url)
    assert vs.exit_code == 0 and {"walker2d", "humanoid"} <= set(pd.read_csv(io.StringIO(vs.stdout)).env)
    claims = invoke("--table", "claims", "--format", "csv", "--db", db_url)
    assert claims.exit_code == 0, claims.output
    assert set(SIX_TASKS) <= set(pd.read_csv(io.StringIO(claims.stdout)).env), claims.stdout


def test_all_on_an_old_smoke_sweep_database(tmp_path):
    db = tmp_path / "example.db"
    shutil.copy(EXAMPLE, db)
    before = tables_of(db)
    out = tmp_path / "report"
    r = invoke("--all", "--out", str(out), "--db", str(db))
    assert r.exit_code == 0, r.output
    page = (out / "index.html").read_text(encoding="utf-8")
    # the smoke sweep has no stress rows, no ablation and no sac runs: said, not crashed
    # (the stress figure and the robustness table both say to run bcpo stress)
    assert page.count("Not produced") == 4 and "bcpo stress" in page and "bcpo ablate --beta" in page
    assert "Asymptotic return" in (out / "testing.md").read_text(encoding="utf-8")
    t = pd.read_csv(out / "testing.csv")
    assert sorted(t.algo.unique()) == sorted(["bcpo", "dr", "rr", "space", "spdrl", "mse", "obsaug", "pearl"])
    assert (t.n == 1).all()
    assert tables_of(db) == before and "tags" not in before  # a report never migrates the store


def tables_of(path: Path) -> list[str]:
    with sqlite3.connect(path) as c:
        return sorted(r[0] for r in c.execute("SELECT name FROM sqlite_master WHERE type = 'table'"))


def test_no_data_exits_1_with_a_message(db_url, tmp_path):
    build(db_url, sac=False).close()
    out = tmp_path / "sac.png"
    r = invoke("--figure", "sac-baseline", "--out", str(out), "--db", db_url)
    assert r.exit_code == 1 and "bcpo train --algo sac" in " ".join(r.output.split()) and not out.exists()


@pytest.mark.parametrize("args, needle", [
    (["--table", "nope"], "valid: summary, testing, training, sample-efficiency"),
    (["--table", "testing", "--format", "html"], "valid: rich, markdown, latex, csv"),
    (["--figure", "nope", "--out", "x.png"], "valid: eval-curves"),
    (["--figure", "stress"], "--out FILE ending in .png or .pdf"),
    (["--figure", "stress", "--out", "x.svg"], ".png or .pdf"),
    (["--all"], "--all needs --out DIR"),
    ([], "exactly one of"),
    (["--table", "testing", "--figure", "stress"], "exactly one of"),
    (["--table", "sample-efficiency", "--stats", "rliable"], "--stats rliable goes with"),
    (["--table", "testing", "--stats", "bayes"], "valid: rliable"),
    (["--table", "testing", "--algo", "ppo"], "valid: bcpo"),
    (["--table", "testing", "--env", "mars"], "valid: cartpole"),
    (["--table", "testing", "--last-k", "0"], "--last-k must be >= 1"),
    (["--figure", "stress", "--out", "x.png", "--band", "sd"], "valid: se, range, seeds, ci"),
    (["--table", "testing", "--band", "se"], "--band goes with --figure or --all"),
    (["--figure", "stress", "--out", "x.png", "--warmup-snapshots"], "--warmup-snapshots goes with"),
])
def test_bad_input_exits_2_and_writes_nothing(db, tmp_path, monkeypatch, args, needle):
    monkeypatch.chdir(tmp_path)
    r = invoke(*args, "--db", db)
    assert r.exit_code == 2 and needle in " ".join(r.output.split())
    assert not any(p.suffix in (".png", ".pdf", ".svg") for p in tmp_path.iterdir())


def test_a_report_never_creates_a_database(tmp_path):
    missing = tmp_path / "nothing.db"
    r = invoke("--table", "testing", "--db", str(missing))
    assert r.exit_code == 2 and "no database at" in r.output and not missing.exists()


def test_band_choices_match_the_figures_module():
    from bcpo_cli.cli import report
    from bcpo_cli.reports import figures

    assert report.BANDS == tuple(figures.BANDS)


def test_band_and_warmup_snapshots_through_the_cli(db, tmp_path):
    for args in (["--figure", "eval-curves", "--band", "seeds"],
                 ["--figure", "embedding", "--warmup-snapshots"]):
        out = tmp_path / f"{args[1]}.png"
        r = invoke(*args, "--out", str(out), "--db", db)
        assert r.exit_code == 0 and out.read_bytes()[:4] == b"\x89PNG"
