"""Carry issue 24's working database and its unfinished runs from one session's machine to the next.

A session lasts at most three hours and its machine is not kept: only what is committed survives. A BCPO
Walker2d run at 60k steps takes longer than a session here (5-7 env steps/s on the 2026-12-23 box), so
its checkpoint has to travel too, or every session would start it over.

    python studies/issue24/carry.py save      # at a session's end, after stopping the runs (SIGTERM)
    python studies/issue24/carry.py save --live   # mid-session, runs still going: insurance
    python studies/issue24/carry.py restore   # at the next session's start, before re-running the sweeps

``save`` writes a compact copy of the working database (``VACUUM INTO``: every run and row, KILLED runs
and ``time/*`` metrics included, which ``bcpo runs prune`` leaves out) to ``working.db.gz`` here (gzip:
a quarter of the size, and every session commits a new copy), and
copies into ``inflight/<config hash>/`` the checkpoint directory of every KILLED run that records a
checkpoint (its state file and the replay chunks it names; nothing else is kept in that directory after
a checkpoint commits) and the final policy of every COMPLETED issue-24 run not yet stress-tested.
``restore`` puts both back where the runs expect them (the artifacts root beside the database; the store
records absolute paths, so the root must be the same). Re-running the sweeps then resumes every KILLED
run from its checkpoint, exactly.
"""

from __future__ import annotations

import argparse
import gzip
import shutil
import sqlite3
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ENVS = ("walker2d", "halfcheetah", "ant", "humanoid")


def _runs(con: sqlite3.Connection) -> tuple[list[tuple[str, str]], list[str]]:
    """((hash, state file name) of each KILLED or RUNNING run with a recorded checkpoint, hashes of the
    unstressed COMPLETED issue-24 runs)."""
    killed = [(h, Path(path).name) for h, path in con.execute(
        "SELECT r.config_hash, a.path FROM runs r JOIN artifacts a ON a.run_id = r.id "
        "WHERE r.status IN ('KILLED', 'RUNNING') AND a.kind = 'checkpoint'")]
    marks = ",".join("?" * len(ENVS))
    unstressed = [h for (h,) in con.execute(
        f"SELECT r.config_hash FROM runs r WHERE r.status = 'COMPLETED' AND r.env IN ({marks}) AND NOT "
        "EXISTS (SELECT 1 FROM evaluations e WHERE e.run_id = r.id AND e.split = 'stress')", ENVS)]
    return killed, unstressed


def save(db: Path, here: Path, live: bool = False) -> None:
    """``live``: save while runs are RUNNING (insurance against a session cut off before its end).  The
    snapshot is read first and the checkpoints it records are copied after, so a RUNNING run's copied
    directory holds at least the files its recorded checkpoint names (each checkpoint writes new names and
    only deletes an older state file after the store records the newer), unless a newer checkpoint
    committed in between and removed them: then that run starts over, as one with no checkpoint does.
    On restore a RUNNING row's heartbeat is old, so the next sweep takes it as stale and resumes it."""
    artifacts = db.with_suffix(".artifacts")
    running = sqlite3.connect(db).execute("SELECT count(*) FROM runs WHERE status = 'RUNNING'").fetchone()
    if running[0] and not live:
        sys.exit(f"{running[0]} runs are RUNNING: stop them first (SIGTERM to each sweep's process group), "
                 "or save --live")
    plain = here / "working.db"
    plain.unlink(missing_ok=True)
    sqlite3.connect(db).execute("VACUUM INTO ?", (str(plain),))
    con = sqlite3.connect(plain)
    killed, unstressed = _runs(con)  # from the snapshot: the checkpoint names it records
    con.close()
    out = here / "working.db.gz"
    with plain.open("rb") as src, gzip.GzipFile(out, "wb", compresslevel=9, mtime=0) as dst:
        shutil.copyfileobj(src, dst)  # mtime 0: the same database gives the same bytes
    plain.unlink()
    inflight = here / "inflight"
    shutil.rmtree(inflight, ignore_errors=True)
    dropped = []
    for h, state in killed:
        if not (artifacts / h / state).is_file():  # left out on purpose (or lost): the run starts over
            dropped.append(h)
            continue
        shutil.copytree(artifacts / h, inflight / h, ignore=shutil.ignore_patterns("*.tmp", ".write-test"))
    for h in unstressed:
        (inflight / h).mkdir(parents=True, exist_ok=True)
        shutil.copy2(artifacts / h / "policy.pt", inflight / h / "policy.pt")
    size = sum(f.stat().st_size for f in inflight.rglob("*") if f.is_file()) if inflight.exists() else 0
    if dropped:
        print(f"not carried (no checkpoint file; they start over): {', '.join(dropped)}")
    print(f"{out.name} {out.stat().st_size / 1e6:.1f} MB; {len(killed) - len(dropped)} KILLED runs' "
          "checkpoints and "
          f"{len(unstressed)} unstressed policies in inflight/ ({size / 1e6:.1f} MB)")


def restore(db: Path, here: Path) -> None:
    artifacts = db.with_suffix(".artifacts")
    if db.exists():
        sys.exit(f"{db} exists: move it away first (restore never overwrites a working database)")
    packed = here / "working.db.gz"
    if packed.exists():
        with gzip.open(packed, "rb") as src, db.open("xb") as dst:
            shutil.copyfileobj(src, dst)
    else:  # carried before the copy was compressed
        shutil.copy2(here / "working.db", db)
    inflight = here / "inflight"
    n = 0
    for d in sorted(inflight.iterdir()) if inflight.exists() else []:
        shutil.copytree(d, artifacts / d.name, dirs_exist_ok=True)
        n += 1
    print(f"restored {db} and {n} run directories under {artifacts}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=["save", "restore"])
    ap.add_argument("--db", type=Path, default=Path("/work/results-small.db"),
                    help="the working SQLite file; its artifacts root is <db>.artifacts beside it")
    ap.add_argument("--dir", type=Path, default=HERE, help="where working.db.gz and inflight/ live")
    ap.add_argument("--live", action="store_true", help="save while runs are RUNNING (see save())")
    a = ap.parse_args()
    if a.what == "save":
        save(a.db, a.dir, a.live)
    else:
        restore(a.db, a.dir)
