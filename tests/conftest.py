from __future__ import annotations

import os
import uuid

import pytest

os.environ.setdefault("PYTHONHASHSEED", "0")

PG_ENV = "BCPO_TEST_PG_URL"
"""URL of a PostgreSQL server the tests may create databases on (``.ci/run`` starts a throwaway one)."""
BACKENDS = ("sqlite", "postgres")


def pytest_configure(config):
    if os.environ.get("PYTEST_XDIST_WORKER"):
        # `-n auto`: one worker per core, so one torch thread per worker.  torch's default (a thread per
        # core in every worker) oversubscribed 2 cores 2x and made the suite only 1.4x faster than one
        # process.  Runs inside tests still pick their own threads (cores.CoreShare, --threads).
        import torch

        torch.set_num_threads(1)
    config.addinivalue_line(
        "markers", "both_databases: run the test's `db_url` on SQLite and on PostgreSQL ($BCPO_TEST_PG_URL)"
    )


def pytest_generate_tests(metafunc):
    """Tests (or modules) marked ``both_databases`` get ``db_url`` once per backend."""
    if "db_url" in metafunc.fixturenames and metafunc.definition.get_closest_marker("both_databases"):
        metafunc.parametrize("db_url", BACKENDS, indirect=True)


def fresh_db_url(backend: str, tmp_path, name: str = "results") -> str:
    """A new, empty database: a SQLite file in ``tmp_path``, or a new database on the Postgres server."""
    if backend == "sqlite":
        return f"sqlite:///{tmp_path / (name + '.db')}"
    admin = os.environ.get(PG_ENV)
    if not admin:
        pytest.skip(f"PostgreSQL case: set ${PG_ENV} to a server URL (.ci/run starts one)")
    pytest.importorskip("psycopg", reason="PostgreSQL case: the driver is in the test extra (pip install "
                        "-e '.[test]')")
    import sqlalchemy as sa

    dbname = f"bcpo_test_{uuid.uuid4().hex[:12]}"
    eng = sa.create_engine(admin, isolation_level="AUTOCOMMIT")
    with eng.connect() as c:
        c.exec_driver_sql(f'CREATE DATABASE "{dbname}"')
    eng.dispose()
    return sa.engine.make_url(admin).set(database=dbname).render_as_string(hide_password=False)


def drop_db(url: str) -> None:
    import sqlalchemy as sa

    u = sa.engine.make_url(url)
    if u.get_backend_name() != "postgresql":
        return
    eng = sa.create_engine(os.environ[PG_ENV], isolation_level="AUTOCOMMIT")
    with eng.connect() as c:
        c.exec_driver_sql(f'DROP DATABASE IF EXISTS "{u.database}" WITH (FORCE)')
    eng.dispose()


@pytest.fixture()
def db_url(request, tmp_path, monkeypatch) -> str:
    """A fresh database per test (SQLite file by default; a new PostgreSQL database for the postgres
    case of tests marked ``both_databases``); checkpoints go into ``tmp_path``."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("BCPO_DB", raising=False)
    monkeypatch.delenv("BCPO_ARTIFACTS", raising=False)
    monkeypatch.delenv("BCPO_STALE_AFTER", raising=False)
    backend = getattr(request, "param", "sqlite")
    url = fresh_db_url(backend, tmp_path)
    if backend == "postgres":
        monkeypatch.setenv("BCPO_ARTIFACTS", str(tmp_path / "results.artifacts"))
        request.addfinalizer(lambda: drop_db(url))
    return url


@pytest.fixture()
def other_db_url(request, db_url, tmp_path) -> str:
    """A second fresh database of the same backend as ``db_url`` (a reference run, say)."""
    backend = "sqlite" if db_url.startswith("sqlite") else "postgres"
    url = fresh_db_url(backend, tmp_path, "other")
    request.addfinalizer(lambda: drop_db(url))
    return url


def tiny_overrides(**sac) -> dict:
    """Settings that make a run reach updates within a few hundred steps."""
    return {
        "sac": {"warmup_steps": 100, "batch_size": 32, "hidden": [32, 32], **sac},
        "eval": {"interval": 150, "episodes": 2},
        "env": {"max_episode_steps": 100},
    }


def interrupted_and_resumed(cfg, db_url: str, stop_at: int = 450, ref_url: str | None = None):
    """Train ``cfg`` uninterrupted into a reference DB, and into ``db_url`` with a Ctrl-C at ``stop_at``
    followed by a re-run; returns (reference url, reference run id, resumed run id).  One torch thread
    throughout: the core budget would pick the threads by the host's load, and a small encoder's output
    layer is not thread-invariant (test_encoders_small_output_layer_is_thread_invariant), so a loaded
    host could make the reference and the resumed run differ for a reason that is not resuming."""
    from bcpo_cli import training

    ref_url = ref_url or db_url.replace("results.db", "ref.db")
    ref = training.run(cfg, ref_url, threads=1)

    def stop(info):
        if info["step"] >= stop_at:
            raise KeyboardInterrupt

    assert training.run(cfg, db_url, progress=stop, threads=1).status == "KILLED"
    res = training.run(cfg, db_url, threads=1)
    assert res.status == "COMPLETED"
    return ref_url, ref.run_id, res.run_id


@pytest.fixture()
def quick_bootstrap(monkeypatch):
    """Few bootstrap repetitions for rliable (the CIs' end points move; what the tests check does not)."""
    from bcpo_cli.reports import stats

    monkeypatch.setattr(stats, "IQM_REPS", 300)
    monkeypatch.setattr(stats, "POI_REPS", 50)


def assert_spdl_gradients(update, args: tuple, points: list) -> None:
    """Run SPDRL's ``update(*args)`` (``spdrl_update`` or ``spdrl_update_diag``) with scipy's
    ``minimize`` spied on, and check the analytic gradients it hands trust-constr, of the objective and
    of the KL trust-region constraint, against finite differences (``scipy.optimize.check_grad``) at
    each of ``points`` (x = means, then log stds)."""
    import numpy as np
    from scipy.optimize import check_grad

    from bcpo_cli.algos import spdrl as mod

    captured = {}
    real = mod.minimize

    def spy(fun, x0, **kw):
        captured["f"], captured["con"] = fun, kw["constraints"][0]
        return real(fun, x0, **kw)

    mod.minimize = spy
    try:
        update(*args)
    finally:
        mod.minimize = real
    f, con = captured["f"], captured["con"]
    for x in points:
        x = np.asarray(x, dtype=float)
        err = check_grad(lambda y: f(y)[0], lambda y: f(y)[1], x)
        assert err < 1e-5 * max(1.0, np.abs(f(x)[1]).max()), (x, err)
        cerr = check_grad(lambda y: con.fun(y), lambda y: con.jac(y)[0], x)
        assert cerr < 1e-5 * max(1.0, np.abs(con.jac(x)).max()), (x, cerr)
