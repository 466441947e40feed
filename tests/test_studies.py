"""Studies are planned before they run: each ``studies/<name>/PLAN.md`` (metric, noise margin, rules) is
committed before the first run tagged ``study=<name>`` was created."""

from __future__ import annotations

import math
import shutil
import sqlite3
import subprocess
import tarfile
from datetime import datetime, timezone
from pathlib import Path

import pytest

from bcpo_cli.store import ResultStore

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "results.db.example"
PLANS = sorted(ROOT.glob("studies/*/PLAN.md"))


def plan_committed_at(plan: Path) -> datetime | None:
    """When ``plan`` was first committed (UTC), from git; None if it is not committed."""
    out = subprocess.run(["git", "log", "--diff-filter=A", "--follow", "--format=%cI", "--",
                          str(plan.relative_to(ROOT))], cwd=ROOT, capture_output=True, text=True)
    stamps = [s for s in out.stdout.split() if s]
    return datetime.fromisoformat(stamps[-1]).astimezone(timezone.utc) if stamps else None


def runs_before(store: ResultStore, study: str, when: datetime) -> list[int]:
    """The runs tagged ``study=<study>`` created before ``when`` (the store keeps UTC, naive)."""
    naive = when.astimezone(timezone.utc).replace(tzinfo=None)
    return [r.id for r in store.list_runs(tag=f"study={study}") if r.created_at < naive]


def test_runs_before_known_answer(tmp_path):
    store = ResultStore(f"sqlite:///{tmp_path / 'r.db'}")
    for i, day in enumerate(("2026-01-01 00:00:00", "2026-03-01 00:00:00")):
        rid = store.create_run(config_hash=f"h{i}", algo="dr", env="cartpole", seed=i, steps=1, config={},
                               params={}, provenance={})
        store.set_tags(rid, {"study": "s"})
        with store.engine.begin() as c:
            c.exec_driver_sql(f"UPDATE runs SET created_at = '{day}' WHERE id = {rid}")
    plan = datetime(2026, 2, 1, tzinfo=timezone.utc)
    assert runs_before(store, "s", plan) == [1] and runs_before(store, "other", plan) == []
    store.close()


@pytest.mark.skipif(not (ROOT / ".git").exists(), reason="needs the repository's git history")
@pytest.mark.parametrize("plan", PLANS, ids=[p.parent.name for p in PLANS])
def test_every_plan_precedes_its_studys_runs(plan):
    when = plan_committed_at(plan)
    assert when is not None, f"{plan} is not committed: a plan lands before its runs"
    store = ResultStore(f"sqlite:///{EXAMPLE}", migrate=False)
    early = runs_before(store, plan.parent.name, when)
    store.close()
    assert not early, f"runs {early} were created before {plan.relative_to(ROOT)} was committed ({when})"


def _study_module(name: str, file: str):
    import importlib.util

    path = ROOT / "studies" / name / file
    spec = importlib.util.spec_from_file_location(f"study_{name.replace('-', '_')}", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_hopper_ratio_beta_rules_known_answers():
    """The plan's rules 1-4 and its default-ratio rule on arms built to meet each (SE 1 per arm of 4:
    noise = 2 · sqrt(2) ≈ 2.83 between two arms)."""
    import numpy as np

    m = _study_module("hopper-ratio-beta", "summarize.py")
    base = np.array([-1.0, -1.0, 1.0, 1.0]) * math.sqrt(3)  # mean 0, SE 1 at n 4
    assert m._se(base) == pytest.approx(1.0)
    arms = lambda a, b, c: {"A": base + a, "B": base + b, "C": base + c}  # noqa: E731
    assert m.rule(arms(10, 0, 10)).startswith("rule 1")
    assert m.rule(arms(0, 0, 10)).startswith("rule 2")
    assert m.rule(arms(0, 2, 1)).startswith("rule 3")
    assert m.rule(arms(10, 0, 20)).startswith("rule 4")  # both 1's first part and 2
    assert m.rule(arms(0, 10, 0)).startswith("rule 4")  # B above A
    assert m.default_ratio(arms(3, 0, 0)).startswith("20 (A − B = +3.0 > noise 2.8)")
    assert m.default_ratio(arms(0, 0.5, 0)).startswith("stays 5")
    assert m.default_ratio(arms(2, 0, 0)).startswith("20, not resolved at this n")
    assert m.arm_of("bcpo", {"arm": "hopper-ratio-20"}) == "A" and m.arm_of("bcpo", {}) == "B"
    assert m.arm_of("bcpo", {"arm": "beta-over-run"}) == "C" and m.arm_of("bcpo", {"arm": "other"}) is None
    assert m.arm_of("dr", {}) == "DR" and m.arm_of("sac", {}) == "SAC"
    assert m.arm_of("dr", {"arm": "x"}) is None


def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_a_carry_round_trips_the_database_and_every_artifact_file_by_file(tmp_path):
    """``studies/carry.sh``: save copies the working database and the artifact tree into the study's
    ``carry/artifacts/`` (a tree, which git must not ignore, so that git stores an unchanged checkpoint or
    policy once), restore puts both back; a carry saved as one ``artifacts.tar`` (before) still
    restores."""
    study, work, back = tmp_path / "study", tmp_path / "work", tmp_path / "back"
    study.mkdir()
    (work / "working.artifacts" / "run-a").mkdir(parents=True)
    (work / "working.artifacts" / "run-a" / "state-1.pt").write_bytes(b"\x00checkpoint")
    (work / "working.artifacts" / "run-b").mkdir()
    (work / "working.artifacts" / "run-b" / "policy.pt").write_bytes(b"policy")
    con = sqlite3.connect(work / "working.db")
    con.execute("create table runs (id integer)")
    con.execute("insert into runs values (7)")
    con.commit()
    con.close()
    script = str(ROOT / "studies" / "carry.sh")

    def carry(w: Path, what: str) -> None:
        subprocess.run(["bash", script, str(study), str(w), what], check=True, capture_output=True)

    carry(work, "save")
    assert _tree(study / "carry" / "artifacts") == _tree(work / "working.artifacts")
    assert not (study / "carry" / "artifacts.tar").exists()
    (work / "working.artifacts" / "run-a" / "state-1.pt").unlink()  # a later save drops what is gone
    carry(work, "save")
    assert "run-a/state-1.pt" not in _tree(study / "carry" / "artifacts")
    kept = subprocess.run(["git", "check-ignore", "-q", "studies/x/carry/artifacts/run/policy.pt"], cwd=ROOT)
    assert kept.returncode == 1, "git ignores a carried artifact tree: a commit would leave it behind"
    carry(back, "restore")
    assert _tree(back / "working.artifacts") == _tree(work / "working.artifacts")
    assert sqlite3.connect(back / "working.db").execute("select id from runs").fetchall() == [(7,)]

    old = tmp_path / "old"  # the archive form
    shutil.rmtree(study / "carry" / "artifacts")
    with tarfile.open(study / "carry" / "artifacts.tar", "w") as t:
        t.add(work / "working.artifacts", arcname="working.artifacts")
    carry(old, "restore")
    assert _tree(old / "working.artifacts") == _tree(work / "working.artifacts")
