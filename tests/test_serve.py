"""``bcpo serve``: the API against the store and the report (Starlette's TestClient), its safety (read-only,
token, Host check, no password, a vanishing database), and the pages in Debian's headless Chromium
(Playwright): every run listed, the Hopper panel's numbers equal to ``bcpo report``'s and to the raw
rows, no request to another host, and a training run's new metric rows on the open page within 2 s."""

from __future__ import annotations

import csv
import hashlib
import io
import os
import shutil
import socket
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

pytest.importorskip("starlette", reason="bcpo serve needs the serve extra (in the test extra)")
from starlette.testclient import TestClient

from bcpo_cli.cli import app as cli_app
from bcpo_cli.cli.serve import is_loopback
from bcpo_cli.serve.app import create_app

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "results.db.example"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.fixture()
def example(tmp_path) -> Path:
    db = tmp_path / "ex.db"
    shutil.copy(EXAMPLE, db)
    return db


def _client(db: Path, **kw) -> TestClient:
    return TestClient(create_app(f"sqlite:///{db}", **kw), base_url="http://127.0.0.1")


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def _raw(db: Path, sql: str, *args) -> list[tuple]:
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        return con.execute(sql, args).fetchall()
    finally:
        con.close()


def _report_testing_csv(db: Path, env: str) -> dict[str, str]:
    """``bcpo report --table testing --format csv``'s mean per algorithm, as printed."""
    r = CliRunner().invoke(cli_app, ["report", "--table", "testing", "--format", "csv", "--env", env,
                                     "--db", str(db)])
    assert r.exit_code == 0, r.output
    return {row["algo"]: row["mean"] for row in csv.DictReader(io.StringIO(r.output))
            if row["env"] == env and row["mean"] not in ("", "nan")}


def _as_printed(value: float, printed: str) -> bool:
    """``value`` rounds to the report's printed number (at the digits it prints)."""
    digits = len(printed.split(".")[1]) if "." in printed else 0
    return round(value, digits) == pytest.approx(float(printed), abs=10 ** -(digits + 3))


# -- the API ------------------------------------------------------------------------------------------
def test_runs_api_lists_every_run_with_its_last_evaluation(example):
    with _client(example) as c:
        rows = c.get("/api/runs").json()["runs"]
        every = [i for (i,) in _raw(example, "SELECT id FROM runs ORDER BY id")]
        assert sorted(r["id"] for r in rows) == every
        rid = 3
        (last,) = _raw(example, "SELECT value FROM metrics WHERE run_id=? AND key='eval/test_return' "
                       "ORDER BY step DESC LIMIT 1", rid)[0]
        assert next(r for r in rows if r["id"] == rid)["test_return"] == pytest.approx(last)
        q = {"env": "hopper", "status": "COMPLETED", "algo": "bcpo"}
        hop = c.get("/api/runs", params=q).json()["runs"]
        want = _raw(example, "SELECT id FROM runs WHERE env='hopper' AND status='COMPLETED' AND algo='bcpo'")
        assert sorted(r["id"] for r in hop) == sorted(i for (i,) in want) and hop
        tagged = c.get("/api/runs", params={"tag": "arm=beta-over-run"}).json()["runs"]
        want = _raw(example, "SELECT run_id FROM tags WHERE key='arm' AND value='beta-over-run'")
        assert sorted(r["id"] for r in tagged) == sorted(i for (i,) in want) and tagged


def test_the_hopper_experiment_is_the_reports_and_the_raw_rows(example):
    with _client(example) as c:
        d = c.get("/api/experiments/hopper").json()
    report = _report_testing_csv(example, "hopper")
    cells = {r["algo"]: r["mean"] for r in d["table2"] if r["mean"] is not None}
    assert set(cells) == set(report) and "bcpo" in cells
    assert all(_as_printed(cells[a], report[a]) for a in cells), (cells, report)
    # the panel's last point: the mean over COMPLETED main-run seeds of each run's last test return,
    # recomputed here from the rows
    final = d["test"]["final"]["bcpo"]
    ids = [i for (i,) in _raw(example, "SELECT id FROM runs r WHERE env='hopper' AND algo='bcpo' AND "
                                       "status='COMPLETED' AND NOT EXISTS (SELECT 1 FROM tags t WHERE "
                                       "t.run_id=r.id AND t.key IN ('arm','ablation','study'))")]
    vals = [_raw(example, "SELECT value FROM metrics WHERE run_id=? AND key='eval/test_return' AND step=?",
                 i, final["step"])[0][0] for i in ids]
    assert final["n"] == len(ids) and final["mean"] == pytest.approx(sum(vals) / len(vals), rel=1e-12)


def test_experiment_tables_are_the_reports_summary_and_claims(example):
    with _client(example) as c:
        t = c.get("/api/experiments/hopper/tables").json()
    assert "The answer at a glance" in t["summary"] and "Hopper" in t["summary"]
    assert "BCPO ahead of DR" in t["claims"]


def test_run_page_data_and_a_metric_curve(example):
    with _client(example) as c:
        d = c.get("/api/runs/3").json()
        (n,) = _raw(example, "SELECT count(*) FROM metrics WHERE run_id=3")[0]
        assert d["metric_rows"] == n and d["algo"] == "bcpo"
        f = c.get("/api/runs/3/metric", params={"key": "eval/test_return"}).json()
        want = _raw(example, "SELECT step, value FROM metrics WHERE run_id=3 AND key='eval/test_return' "
                             "ORDER BY step")
        assert f["data"][0]["x"] == [s for s, _ in want]
        assert f["data"][0]["y"] == pytest.approx([v for _, v in want])
        assert c.get("/api/runs/99999").status_code == 404


def test_a_long_curve_is_thinned_but_keeps_its_ends(example, monkeypatch):
    from bcpo_cli.serve import views

    monkeypatch.setattr(views, "MAX_POINTS", 7)
    (key, n), = _raw(example, "SELECT key, count(*) AS n FROM metrics WHERE run_id=3 GROUP BY key "
                              "ORDER BY n DESC, key LIMIT 1")
    with _client(example) as c:
        f = c.get("/api/runs/3/metric", params={"key": key}).json()
    want = _raw(example, "SELECT step FROM metrics WHERE run_id=3 AND key=? ORDER BY step", key)
    x = f["data"][0]["x"]
    assert n > 14 and 4 <= len(x) <= 8 and x[0] == want[0][0] and x[-1] == want[-1][0]
    assert x == sorted(set(x))


def test_figures_download_as_png_and_pdf(example):
    with _client(example) as c:
        png = c.get("/api/figures/eval-curves.png", params={"env": "hopper"})
        pdf = c.get("/api/figures/stress.pdf")
        assert png.status_code == 200 and png.content[:8] == b"\x89PNG\r\n\x1a\n"
        assert pdf.status_code == 200 and pdf.content[:5] == b"%PDF-"
        bad = c.get("/api/figures/nope.png")
        assert bad.status_code == 400 and "eval-curves" in bad.json()["error"]


@pytest.mark.parametrize("path, valid", [("/api/experiments/hopper?band=wide", "se"),
                                         ("/api/experiments/hopper?precision=fp8", "fp32"),
                                         ("/api/experiments/moon", "hopper")])
def test_bad_parameters_are_400_naming_what_is_valid(example, path, valid):
    with _client(example) as c:
        r = c.get(path)
    assert r.status_code == 400 and valid in r.json()["error"]


def test_the_server_never_writes_to_the_store(example):
    before = _sha(example)
    with _client(example) as c:
        for p in ("/", "/api/runs", "/api/runs/3", "/api/experiments/hopper",
                  "/api/experiments/hopper/tables", "/api/version", "/api/tasks"):
            assert c.get(p).status_code == 200, p
        assert c.post("/api/runs").status_code == 405
        assert c.delete("/api/runs/3").status_code == 405
        state = c.app.state.bcpo
        with pytest.raises(Exception, match=r"readonly|read-only|read only"):
            with state.store().engine.begin() as conn:
                conn.exec_driver_sql("DELETE FROM runs")
    assert _sha(example) == before
    assert not (example.parent / "ex.db-wal").exists()


def test_a_vanishing_database_is_an_error_on_the_page_not_a_crash(example):
    with _client(example) as c:
        assert c.get("/api/runs").status_code == 200
        example.rename(example.with_suffix(".moved"))
        r = c.get("/api/runs")
        assert r.status_code == 503 and "gone" in r.json()["error"]
        assert c.get("/").status_code == 200  # the page itself still loads, and shows the error
        example.with_suffix(".moved").rename(example)
        assert c.get("/api/runs").status_code == 200  # and recovers when it is back


def test_an_unreachable_server_database_never_shows_its_password():
    url = "postgresql+psycopg://alice:s3cr3tpw@127.0.0.1:1/nope"
    pytest.importorskip("psycopg")
    with TestClient(create_app(url), base_url="http://127.0.0.1") as c:
        r = c.get("/api/runs")
        info = c.get("/api/info")
    assert r.status_code == 503 and "s3cr3tpw" not in r.text and "cannot" in r.json()["error"]
    assert "s3cr3tpw" not in info.text


def test_token_is_required_and_kept_in_a_cookie(example):
    with _client(example, token="tok-123456789", loopback_only=False) as c:
        assert c.get("/api/runs").status_code == 401
        assert c.get("/api/runs", params={"token": "wrong-one-123"}).status_code == 401
        r = c.get("/", params={"token": "tok-123456789"})
        assert r.status_code == 200 and "HttpOnly" in r.headers["set-cookie"]
        assert c.get("/api/runs").status_code == 200  # the cookie now
    with _client(example, token="tok-123456789", loopback_only=False) as c:
        assert c.get("/api/runs", headers={"Authorization": "Bearer tok-123456789"}).status_code == 200


def test_loopback_server_answers_only_loopback_host_headers(example):
    with _client(example) as c:
        assert c.get("/api/version").status_code == 200
        assert c.get("/api/version", headers={"Host": "evil.example:8050"}).status_code == 400
        assert c.get("/api/version", headers={"Host": "localhost:8050"}).status_code == 200


def test_every_response_forbids_other_origins(example):
    with _client(example) as c:
        for p in ("/", "/api/runs", "/static/app.js"):
            csp = c.get(p).headers["content-security-policy"]
            assert "default-src 'self'" in csp and "script-src 'self'" in csp and "connect-src 'self'" in csp
        js = c.get("/static/plotly.min.js")
        assert js.status_code == 200 and len(js.content) > 1_000_000


def test_is_loopback():
    assert is_loopback("127.0.0.1") and is_loopback("localhost") and is_loopback("::1")
    assert is_loopback("127.0.0.2")
    assert not is_loopback("0.0.0.0") and not is_loopback("10.0.0.1") and not is_loopback("example.org")


@pytest.mark.parametrize("args, message", [(["--port", "0"], "1-65535"), (["--port", "70000"], "1-65535"),
                                           (["--token", "short"], "at least 8")])
def test_serve_bad_input_exits_2(example, args, message):
    r = CliRunner().invoke(cli_app, ["serve", "--db", str(example), *args])
    assert r.exit_code == 2 and message in r.output


def test_serve_refuses_a_missing_database_and_a_busy_port(tmp_path, example):
    r = CliRunner().invoke(cli_app, ["serve", "--db", str(tmp_path / "none.db")])
    assert r.exit_code == 2 and "no database" in r.output and not (tmp_path / "none.db").exists()
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = CliRunner().invoke(cli_app, ["serve", "--db", str(example), "--port", str(port)])
    assert r.exit_code == 2 and "--port" in r.output


# -- the pages in a browser ---------------------------------------------------------------------------
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """``bcpo serve`` in a subprocess, the real CLI, until the test ends."""

    def __init__(self, db: Path, tmp: Path) -> None:
        self.port = _free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log = tmp / f"serve-{self.port}.log"
        self.proc = subprocess.Popen([sys.executable, "-m", "bcpo_cli", "serve", "--db", str(db), "--port",
                                      str(self.port)], stdout=self.log.open("w"), stderr=subprocess.STDOUT)
        import urllib.request

        deadline = time.monotonic() + 120
        while True:
            try:
                urllib.request.urlopen(self.url + "/api/version", timeout=5)
                return
            except OSError:
                if self.proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"bcpo serve did not start: {self.log.read_text()}") from None
                time.sleep(0.2)

    def stop(self) -> None:
        self.proc.terminate()
        self.proc.wait(timeout=20)


@pytest.fixture()
def browser():
    if CHROMIUM is None:
        pytest.skip("headless Chromium is not installed (Debian: apt-get install chromium; .ci/run does)")
    sync_api = pytest.importorskip("playwright.sync_api", reason="Playwright is in the test extra")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        yield b
        b.close()


def test_pages_in_chromium_list_every_run_and_show_the_reports_numbers(example, tmp_path, browser):
    server = Server(example, tmp_path)
    try:
        page = browser.new_page()
        hosts: set[str] = set()
        page.on("request", lambda r: hosts.add(r.url.split("/")[2]))
        page.goto(server.url + "/")
        page.wait_for_selector("body[data-loaded=runs]", timeout=60_000)
        ids = page.eval_on_selector_all("#runs tbody tr", "rs => rs.map(r => r.dataset.runId)")
        shown = sorted(int(i) for i in ids)
        assert shown == [i for (i,) in _raw(example, "SELECT id FROM runs ORDER BY id")]

        page.goto(server.url + "/experiments/hopper")
        page.wait_for_selector("body[data-loaded=experiment]", timeout=60_000)
        page.wait_for_selector("#panel-test .js-plotly-plot", timeout=60_000)
        mean = float(page.get_attribute("#table2 tr[data-algo=bcpo] td.mean", "data-value"))
        assert _as_printed(mean, _report_testing_csv(example, "hopper")["bcpo"])
        final = page.locator("#panel-test .final[data-algo=bcpo]")
        assert final.count() == 1 and int(final.get_attribute("data-n")) >= 3
        # the drawn BCPO line is the panel's own data
        drawn = page.evaluate("() => { const g = document.querySelector('#panel-test .js-plotly-plot');"
                              " const t = g.data.find(d => d.name === 'BCPO (ours)' && d.mode === 'lines');"
                              " return t.y[t.y.length - 1]; }")
        assert drawn == pytest.approx(float(final.get_attribute("data-mean")), rel=1e-12)
        page.wait_for_selector("#claims table", timeout=60_000)
        page.goto(server.url + "/runs/3")
        page.wait_for_selector("#metric-plot.js-plotly-plot", timeout=60_000)
        assert hosts == {f"127.0.0.1:{server.port}"}
    finally:
        server.stop()


def test_a_training_runs_new_metric_rows_show_within_two_seconds(tmp_path, browser):
    db = tmp_path / "live.db"
    env = {**os.environ, "BCPO_ARTIFACTS": str(tmp_path / "artifacts")}
    cmd = [sys.executable, "-m", "bcpo_cli", "train", "--algo", "dr", "--env", "cartpole", "--seeds", "1",
           "--threads", "1", "--db", str(db)]
    # the database exists (with its first run) before the server shows it
    subprocess.run([*cmd, "--steps", "200"], check=True, env=env, capture_output=True, timeout=300)
    server = Server(db, tmp_path)
    trainer = None
    try:
        page = browser.new_page()
        page.goto(server.url + "/")
        page.wait_for_selector("body[data-loaded=runs]", timeout=60_000)
        trainer = subprocess.Popen([*cmd, "--steps", "6000", "--seed-start", "1"], env=env,
                                   stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
        page.wait_for_selector("#runs tr[data-run-id='2']", timeout=120_000)  # the new run appears
        page.goto(server.url + "/runs/2")
        page.wait_for_selector("body[data-loaded=run]", timeout=60_000)
        lags, seen = [], -1
        deadline = time.monotonic() + 240
        while trainer.poll() is None and time.monotonic() < deadline and len(lags) < 4:
            (n,) = _raw(db, "SELECT count(*) FROM metrics WHERE run_id=2")[0]
            if n > seen:
                t0 = time.monotonic()
                page.wait_for_function(f"() => +document.querySelector('#metric-rows').dataset.rows >= {n}",
                                       timeout=10_000, polling=50)
                if seen >= 0:
                    lags.append(time.monotonic() - t0)
                seen = n
            time.sleep(0.05)
        assert len(lags) >= 2, f"the run wrote too few metric batches to time ({lags})"
        assert max(lags) <= 2.0, f"new rows showed after {lags} s"
    finally:
        if trainer is not None and trainer.poll() is None:
            trainer.terminate()
            trainer.wait(timeout=60)
        server.stop()


# -- under writers, and on PostgreSQL -----------------------------------------------------------------
WRITER = """
import sys, time
from bcpo_cli.store import ResultStore
from bcpo_cli.store.store import MetricRow
s = ResultStore(sys.argv[1])
rid = s.create_run(config_hash=sys.argv[2], algo="dr", env="cartpole", seed=int(sys.argv[3]), steps=10**6,
                   config={"algo": "dr", "env": "cartpole"}, params={}, provenance={})
s.start_run(rid)
step, end = 0, time.monotonic() + float(sys.argv[4])
while time.monotonic() < end:
    step += 100
    rows = [MetricRow(k, step, float(step), time.time()) for k in ("a", "b", "c", "d")]
    s.record(rid, rows, steps_done=step)
print(step)
"""


@pytest.mark.both_databases
def test_pages_answer_while_three_trainings_write(db_url, tmp_path):
    """Three processes writing metric batches as fast as they can (the store's busy timeout and WAL, or
    PostgreSQL's MVCC): every page request meanwhile answers 200, and the runs' rows grow."""
    from bcpo_cli.store import ResultStore

    ResultStore(db_url).close()  # the schema
    writers = [subprocess.Popen([sys.executable, "-c", WRITER, db_url, f"{i:064x}", str(i), "6"],
                                stdout=subprocess.PIPE, text=True) for i in range(3)]
    seen: set[int] = set()
    codes = []
    try:
        with TestClient(create_app(db_url), base_url="http://127.0.0.1") as c:
            end = time.monotonic() + 5
            while time.monotonic() < end:
                for p in ("/api/version", "/api/runs", "/api/tasks"):
                    r = c.get(p)
                    codes.append(r.status_code)
                    if p == "/api/runs" and r.status_code == 200:
                        seen |= {row["steps_done"] for row in r.json()["runs"]}
    finally:
        steps = [int(w.communicate(timeout=60)[0]) for w in writers]
    assert all(w.returncode == 0 for w in writers) and min(steps) > 0
    assert set(codes) == {200}, codes
    assert len(seen) > 3  # the page saw the writers' progress as it happened


@pytest.mark.both_databases
def test_the_served_connection_cannot_write_on_either_database(db_url):
    from bcpo_cli.store import ResultStore

    ResultStore(db_url).close()
    with TestClient(create_app(db_url), base_url="http://127.0.0.1") as c:
        assert c.get("/api/runs").status_code == 200
        store = c.app.state.bcpo.store()
        with pytest.raises(Exception, match=r"(?i)read.?only"):
            with store.engine.begin() as conn:
                conn.exec_driver_sql("INSERT INTO tags (run_id, key, value) VALUES (1, 'x', 'y')")


def test_the_experiment_changes_when_a_run_is_retagged_not_with_every_row(example):
    """The task page counts main COMPLETED runs (as the report does): retagging a run out of the main runs
    changes it at once; a metric row a training writes does not recompute it."""
    import sqlite3 as sq

    with _client(example) as c:
        before = c.get("/api/experiments/hopper").json()["table2"]
        bcpo = [i for (i,) in _raw(example, "SELECT id FROM runs r WHERE env='hopper' AND algo='bcpo' AND "
                                            "status='COMPLETED' AND NOT EXISTS (SELECT 1 FROM tags t WHERE "
                                            "t.run_id=r.id AND t.key IN ('arm','ablation','study'))")]
        con = sq.connect(example)
        con.execute("INSERT INTO metrics (run_id, key, step, value, wall_time) VALUES (?, 'x/y', 1, 0, 0)",
                    (bcpo[0],))
        con.commit()
        v1 = c.get("/api/version").json()
        assert c.get("/api/experiments/hopper").json()["table2"] == before
        con.execute("INSERT INTO tags (run_id, key, value) VALUES (?, 'arm', 'elsewhere')", (bcpo[0],))
        con.commit()
        con.close()
        v2 = c.get("/api/version").json()
        assert v2["done"] != v1["done"]
        after = {r["algo"]: r["n"] for r in c.get("/api/experiments/hopper").json()["table2"]}
        assert after["bcpo"] == len(bcpo) - 1
