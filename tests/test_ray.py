"""The smoke sweep's grid (every algorithm, both tasks, shortened) on a local Ray cluster started the way
Ray's testing tips say for 2-core CI (``ray.init(num_cpus=2)``), into SQLite (workers send their rows to
the single-writer actor) and into PostgreSQL (workers write to the server themselves).  Skipped where the
optional ``ray`` extra is not installed (``.ci/run`` installs it)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import tomllib
from typer.testing import CliRunner

from bcpo_cli.cli import app
from bcpo_cli.store import ResultStore

ray = pytest.importorskip("ray")
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def ray_cluster():
    if ray.is_initialized():  # another test's executor left one (started with every core)
        ray.shutdown()
    ray.init(num_cpus=2, include_dashboard=False, object_store_memory=200 * 2**20, log_to_driver=False)
    yield
    ray.shutdown()


def _short_smoke_sweep(tmp_path: Path) -> Path:
    smoke = tomllib.loads((ROOT / "sweeps" / "smoke.toml").read_text())
    p = tmp_path / "smoke-short.toml"
    p.write_text(f"algos = {json.dumps(smoke['algos'])}\nenvs = {json.dumps(smoke['envs'])}\n"
                 f"seeds = {smoke['seeds']}\nsteps = 100\n"
                 "[sac]\nwarmup_steps = 50\nbatch_size = 16\nhidden = [16, 16]\n"
                 "[eval]\ninterval = 100\nepisodes = 1\n[env]\nmax_episode_steps = 50\n")
    return p


@pytest.mark.both_databases
def test_smoke_sweep_on_ray(ray_cluster, db_url, tmp_path):
    """Artifacts go where the driver says: ``--artifacts`` (SQLite case), or ``$BCPO_ARTIFACTS`` (the
    postgres case: conftest sets it after ``ray.init``, so only the driver has it, as on a cluster)."""
    sweep = _short_smoke_sweep(tmp_path)
    args = ["sweep", "run", str(sweep), "--executor", "ray", "--db", db_url]
    if db_url.startswith("sqlite"):
        root = tmp_path / "ray-artifacts"
        args += ["--artifacts", str(root)]
    else:
        root = Path(os.environ["BCPO_ARTIFACTS"])
    r = CliRunner().invoke(app, args, catch_exceptions=False)
    assert r.exit_code == 0, r.output
    store = ResultStore(db_url)
    recs = store.list_runs()
    for x in recs:
        path, _ = store.artifact(x.id, "policy")
        assert Path(path) == root / x.config_hash / "policy.pt" and Path(path).is_file()
    assert len(recs) == 16 and {x.status for x in recs} == {"COMPLETED"}
    assert {(x.algo, x.env) for x in recs} == {(a, e) for a in tomllib.loads(sweep.read_text())["algos"]
                                               for e in ("cartpole", "hopper")}
    assert all(x.pid and x.pid != os.getpid() for x in recs)  # trained in Ray workers
    assert all({e["step"] for e in store.evaluations(x.id)} == {100} for x in recs)
    shown = json.loads(CliRunner().invoke(app, ["sweep", "show", str(sweep), "--db", db_url,
                                                "--json"]).output)
    assert {c["status"] for c in shown} == {"COMPLETED"}
