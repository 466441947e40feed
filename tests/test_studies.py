"""Studies are planned before they run: each ``studies/<name>/PLAN.md`` (metric, noise margin, rules) is
committed before the first run tagged ``study=<name>`` was created."""

from __future__ import annotations

import subprocess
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
