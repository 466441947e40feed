"""How fast ``bcpo serve`` answers a big store: make a synthetic one, then time its pages in Chromium.

    python scripts/serve_scale.py make /tmp/big.db --runs 1000 --rows 10000000
    python scripts/serve_scale.py time /tmp/big.db [--rounds 3]

``make`` writes a store of the current schema whose runs copy the configs and parameters of the
example database's main runs (so every report reads them as real runs), spread over the example's
algorithms and tasks with new seeds: most COMPLETED, ten RUNNING, each with eval curves every 5,000 of
60,000 steps, a stress evaluation (20 κ × 5 episodes) and training metrics every 100 steps up to
``--rows`` metric rows in all.  ``time`` starts ``bcpo serve`` on it and loads the runs page and the
Hopper experiment page in headless Chromium, ``--rounds`` times each, printing the seconds from the
navigation to the page's data drawn (``body[data-loaded]``, every plot rendered), and with ``--write``
records them in docs/serve/scale.md with the store's size, the machine and its load (other processes
running change the numbers).
"""

from __future__ import annotations

import argparse
import json
import random
import shutil
import socket
import sqlite3
import subprocess
import sys
import time
import urllib.request
from datetime import datetime, timedelta
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "results.db.example"
TRAIN_KEYS = (
    "loss/critic",
    "loss/actor",
    "loss/alpha",
    "sac/alpha",
    "sac/q_mean",
    "sac/q_std",
    "sac/entropy",
    "sac/target_q",
    "grad/critic_norm",
    "grad/actor_norm",
    "train/episode_length",
    "train/reward",
    "buffer/size",
    "time/update_s",
    "time/env_s",
    "train/episode_return",
)
STEPS, EVAL_EVERY, SPS_EVERY = 60_000, 5_000, 1_000


def make(out: Path, runs: int, rows: int, seed: int = 0) -> None:
    from bcpo_cli.store import ResultStore

    if out.exists():
        sys.exit(f"{out} exists; remove it or pass another path")
    ResultStore(f"sqlite:///{out}").close()  # the schema, by the migrations
    rng = random.Random(seed)
    src = sqlite3.connect(f"file:{EXAMPLE}?mode=ro", uri=True)
    templates = src.execute(
        "SELECT id, algo, env, config_json FROM runs r WHERE status='COMPLETED' AND NOT EXISTS "
        "(SELECT 1 FROM tags t WHERE t.run_id=r.id) GROUP BY algo, env ORDER BY env, algo"
    ).fetchall()
    params = {
        rid: src.execute("SELECT key, value FROM params WHERE run_id=?", (rid,)).fetchall()
        for rid, *_ in templates
    }
    con = sqlite3.connect(out)
    con.execute("PRAGMA journal_mode=WAL")
    con.execute("PRAGMA synchronous=OFF")
    per_run = rows // runs
    evals = STEPS // EVAL_EVERY
    fixed = 2 * evals + STEPS // SPS_EVERY
    points = max((per_run - fixed) // len(TRAIN_KEYS), 1)
    every = max(STEPS // points, 1)
    now = datetime.utcnow()
    written = 0
    t0 = time.time()
    for i in range(runs):
        tid, algo, env, cfg = templates[i % len(templates)]
        seed_i = 100 + i // len(templates)
        running = i >= runs - 10
        status = "RUNNING" if running else "COMPLETED"
        done = rng.randrange(10_000, STEPS) if running else STEPS
        start = now - timedelta(hours=2)
        beat = now if running else None
        ended = None if running else start + timedelta(hours=1)
        c = json.loads(cfg)
        c["seed"] = seed_i
        cur = con.execute(
            "INSERT INTO runs (config_hash, algo, env, seed, status, steps, steps_done, config_json,"
            " created_at, started_at, ended_at, heartbeat_at, host, device, pid, attempt) VALUES"
            " (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)",
            (
                f"{rng.getrandbits(256):064x}",
                algo,
                env,
                seed_i,
                status,
                STEPS,
                done,
                json.dumps(c),
                start,
                start,
                ended,
                beat,
                "synthetic",
                "cpu",
                None,
                1,
            ),
        )
        rid = cur.lastrowid
        con.executemany(
            "INSERT INTO params (run_id, key, value) VALUES (?,?,?)",
            [(rid, k, json.dumps(seed_i) if k == "seed" else v) for k, v in params[tid]],
        )
        base = rng.uniform(100, 1000)
        wall0 = start.timestamp()
        m = []
        for s in range(EVAL_EVERY, done + 1, EVAL_EVERY):
            for k in ("eval/test_return", "eval/train_return"):
                m.append((rid, k, s, base * s / STEPS + rng.gauss(0, base * 0.1), wall0 + s / 20))
        for s in range(SPS_EVERY, done + 1, SPS_EVERY):
            m.append((rid, "time/sps", s, rng.uniform(15, 30), wall0 + s / 20))
        for k in TRAIN_KEYS:
            v = rng.gauss(0, 1)
            for s in range(every, done + 1, every):
                v += rng.gauss(0, 0.1)
                m.append((rid, k, s, v, wall0 + s / 20))
        con.executemany("INSERT INTO metrics (run_id, key, step, value, wall_time) VALUES (?,?,?,?,?)", m)
        written += len(m)
        if not running:
            ev = [
                (
                    rid,
                    STEPS,
                    "stress",
                    e,
                    k,
                    json.dumps([k]),
                    base * (1 - abs(k - 1) / 5) + rng.gauss(0, 30),
                    500,
                )
                for k in [round(0.1 + j * 4.9 / 19, 6) for j in range(20)]
                for e in range(5)
            ]
            con.executemany(
                "INSERT INTO evaluations (run_id, step, split, episode, kappa, context, episode_return,"
                " length) VALUES (?,?,?,?,?,?,?,?)",
                ev,
            )
        if i % 100 == 99:
            con.commit()
            print(f"{i + 1} runs, {written:,} metric rows, {time.time() - t0:.0f} s", flush=True)
    con.commit()
    con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    con.close()
    print(f"wrote {out}: {runs} runs, {written:,} metric rows ({out.stat().st_size / 1e9:.2f} GB)")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def timed(db: Path, rounds: int, write: Path | None = None) -> None:
    import os
    import platform

    from playwright.sync_api import sync_playwright

    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    n_runs, n_rows = (
        con.execute("SELECT count(*) FROM runs").fetchone()[0],
        con.execute("SELECT max(id) FROM metrics").fetchone()[0],
    )
    con.close()
    load = os.getloadavg()[0]
    results: list[tuple[str, list[float]]] = []
    port = _free_port()
    url = f"http://127.0.0.1:{port}"
    proc = subprocess.Popen([sys.executable, "-m", "bcpo_cli", "serve", "--db", str(db), "--port", str(port)])
    try:
        for _ in range(600):
            try:
                urllib.request.urlopen(url + "/api/version", timeout=5)
                break
            except OSError:
                time.sleep(0.2)
        chromium = shutil.which("chromium") or shutil.which("chromium-browser")
        with sync_playwright() as p:
            b = p.chromium.launch(executable_path=chromium, args=["--no-sandbox"])
            for name, path, ready in (
                ("runs page", "/", "body[data-loaded=runs]"),
                ("Hopper experiment page", "/experiments/hopper", "body[data-loaded=experiment]"),
            ):
                times = []
                for r in range(rounds):
                    page = b.new_page()
                    t = time.perf_counter()
                    page.goto(url + path)
                    page.wait_for_selector(ready, timeout=120_000)
                    times.append(time.perf_counter() - t)
                    n = (
                        page.eval_on_selector_all("#runs tbody tr", "rs => rs.length")
                        if path == "/"
                        else None
                    )
                    page.close()
                    print(
                        f"{name} round {r + 1}: {times[-1]:.2f} s" + (f" ({n} rows)" if n is not None else "")
                    )
                print(f"{name}: first {times[0]:.2f} s, median {sorted(times)[len(times) // 2]:.2f} s")
                results.append((name, times))
            b.close()
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    if write is not None:
        cpu = platform.processor() or platform.machine()
        lines = [
            "# bcpo serve at scale (written by scripts/serve_scale.py)",
            "",
            f"A synthetic store of {n_runs:,} runs and {n_rows:,} metric rows (`serve_scale.py make`), "
            f"timed {time.strftime('%Y-%m-%d')} on {os.cpu_count()} cores ({cpu}), 1-min load "
            f"{load:.1f} when it started, in headless Chromium: seconds from the navigation to the "
            "page's data drawn (the first load computes and caches; later ones reuse it until the "
            "store changes).",
            "",
            "| page | first load | each load |",
            "|---|---|---|",
        ]
        lines += [f"| {name} | {t[0]:.2f} s | {', '.join(f'{x:.2f}' for x in t)} s |" for name, t in results]
        write.write_text("\n".join(lines) + "\n")
        print(f"wrote {write}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    m = sub.add_parser("make")
    m.add_argument("db", type=Path)
    m.add_argument("--runs", type=int, default=1000)
    m.add_argument("--rows", type=int, default=10_000_000)
    t = sub.add_parser("time")
    t.add_argument("db", type=Path)
    t.add_argument("--rounds", type=int, default=3)
    t.add_argument("--write", action="store_true", help="record the times in docs/serve/scale.md")
    a = ap.parse_args()
    if a.cmd == "make":
        make(a.db, a.runs, a.rows)
    else:
        timed(a.db, a.rounds, ROOT / "docs" / "serve" / "scale.md" if a.write else None)


if __name__ == "__main__":
    main()
