from __future__ import annotations

import os

import pytest

os.environ.setdefault("PYTHONHASHSEED", "0")


@pytest.fixture()
def db_url(tmp_path, monkeypatch) -> str:
    """A fresh SQLite file per test; checkpoints go beside it."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("BCPO_DB", raising=False)
    monkeypatch.delenv("BCPO_ARTIFACTS", raising=False)
    return f"sqlite:///{tmp_path / 'results.db'}"


def tiny_overrides(**sac) -> dict:
    """Settings that make a run reach updates within a few hundred steps."""
    return {
        "sac": {"warmup_steps": 100, "batch_size": 32, "hidden": [32, 32], **sac},
        "eval": {"interval": 150, "episodes": 2},
        "env": {"max_episode_steps": 100},
    }


def interrupted_and_resumed(cfg, db_url: str, stop_at: int = 450):
    """Train ``cfg`` uninterrupted into a reference DB, and into ``db_url`` with a Ctrl-C at ``stop_at``
    followed by a re-run; returns (reference url, reference run id, resumed run id)."""
    from bcpo_cli import training

    ref_url = db_url.replace("results.db", "ref.db")
    ref = training.run(cfg, ref_url)

    def stop(info):
        if info["step"] >= stop_at:
            raise KeyboardInterrupt

    assert training.run(cfg, db_url, progress=stop).status == "KILLED"
    res = training.run(cfg, db_url)
    assert res.status == "COMPLETED"
    return ref_url, ref.run_id, res.run_id
