"""The screenshots of ``bcpo serve`` in the docs, taken in headless Chromium:

    python scripts/serve_screenshots.py [--out docs/serve]

* ``runs-live.png``: the runs page while ``bcpo train --algo dr --env cartpole --seeds 2`` trains into a
  new database (taken once both runs are RUNNING with a measured rate);
* ``hopper.png``: the Hopper experiment page of ``results.db.example`` (a copy: the server never writes,
  but the example stays untouched either way).
"""

from __future__ import annotations

import argparse
import os
import shutil
import socket
import sqlite3
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _serve(db: Path) -> tuple[subprocess.Popen, str]:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    url = f"http://127.0.0.1:{port}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "bcpo_cli", "serve", "--db", str(db), "--port", str(port)],
        stdout=subprocess.DEVNULL,
    )
    for _ in range(600):
        try:
            urllib.request.urlopen(url + "/api/version", timeout=5)
            return proc, url
        except OSError:
            time.sleep(0.2)
    raise RuntimeError("bcpo serve did not start")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "serve")
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    from playwright.sync_api import sync_playwright

    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    with tempfile.TemporaryDirectory() as tmp, sync_playwright() as p:
        b = p.chromium.launch(executable_path=chromium, args=["--no-sandbox"])
        live = Path(tmp) / "live.db"
        env = {**os.environ, "BCPO_ARTIFACTS": str(Path(tmp) / "artifacts")}
        train = [
            sys.executable,
            "-m",
            "bcpo_cli",
            "train",
            "--algo",
            "dr",
            "--env",
            "cartpole",
            "--seeds",
            "2",
            "--steps",
            "30000",
            "--workers",
            "2",
            "--threads",
            "1",
            "--db",
            str(live),
        ]
        trainer = subprocess.Popen(train, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            while not live.exists():
                time.sleep(0.5)
            server, url = _serve(live)
            try:
                page = b.new_page(viewport={"width": 1280, "height": 360})
                page.goto(url + "/")
                deadline = time.monotonic() + 600
                while time.monotonic() < deadline:  # both RUNNING, each with a measured rate
                    con = sqlite3.connect(f"file:{live}?mode=ro", uri=True)
                    n = con.execute(
                        "SELECT count(*) FROM runs WHERE status='RUNNING' AND steps_done > 6000"
                    ).fetchone()[0]
                    con.close()
                    rates = page.eval_on_selector_all("#runs td.rate", "ts => ts.map(t => t.textContent)")
                    if n == 2 and len(rates) == 2 and all(r[:1].isdigit() for r in rates):
                        break
                    time.sleep(1)
                time.sleep(1.5)
                page.screenshot(path=str(a.out / "runs-live.png"))
            finally:
                server.terminate()
        finally:
            trainer.terminate()
            trainer.wait(timeout=60)
        ex = Path(tmp) / "example.db"
        shutil.copy(ROOT / "results.db.example", ex)
        server, url = _serve(ex)
        try:
            page = b.new_page(viewport={"width": 1280, "height": 900})
            page.goto(url + "/experiments/hopper")
            page.wait_for_selector("body[data-loaded=experiment]", timeout=120_000)
            time.sleep(1)
            page.screenshot(path=str(a.out / "hopper.png"), full_page=True)
        finally:
            server.terminate()
        b.close()
    print(f"wrote {a.out / 'runs-live.png'} and {a.out / 'hopper.png'}")


if __name__ == "__main__":
    main()
