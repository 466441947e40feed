"""Learnability (slow): our SAC solves Pendulum-v1 within 15,000 steps (SB3 reaches about -95)."""

from __future__ import annotations

import pytest

from bcpo_cli import training
from bcpo_cli.experiment import make_run_config
from bcpo_cli.store import ResultStore


@pytest.mark.slow
def test_sac_learns_pendulum(db_url):
    cfg = make_run_config(
        "dr", "pendulum", 0, 15_000,
        {"sac": {"warmup_steps": 1000}, "eval": {"interval": 5000, "episodes": 10,
                                                "splits": ["train"]},
         "algo": {"low": 1.0, "high": 1.0}},
    )
    assert cfg.task.max_episode_steps == 200  # gymnasium's Pendulum-v1 horizon
    res = training.run(cfg, db_url)
    assert res.status == "COMPLETED"
    final = ResultStore(db_url).latest_metrics(res.run_id)["eval/train_return"][1]
    print(f"Pendulum-v1 mean evaluation return after 15k steps: {final:.1f}")
    assert final > -250
