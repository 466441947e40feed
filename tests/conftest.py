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
