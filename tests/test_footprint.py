"""The memory a run implies (``bcpo_cli.footprint``): measured on the meta device, equal to the real
agent's, and refused before anything starts when it cannot fit."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch

from bcpo_cli import footprint
from bcpo_cli.algos import ALGOS
from bcpo_cli.config import ConfigError
from bcpo_cli.experiment import make_run_config


@pytest.mark.parametrize("algo", sorted(ALGOS))
def test_the_meta_count_is_the_real_agents(algo):
    """The agent built on ``meta`` holds as many values as the one that trains (every algorithm)."""
    cfg = make_run_config(algo, "cartpole", 0, 2000, {"sac": {"hidden": [24, 24]}})
    real = ALGOS[algo].build(cfg, cfg.taskspec, torch.device("cpu"))
    meta = footprint._agent_values(json.dumps(cfg.to_dict(), sort_keys=True))
    assert meta == footprint._numel(real.state_dict())


def test_replay_bytes_known_answer():
    """CartPole: obs 5, act 1, context 3 -> 2*5 + 1 + 3 + 3 = 17 float32 values and an int64 a row; the
    buffer holds min(buffer_size, steps) rows."""
    cfg = make_run_config("dr", "cartpole", 0, 1000, {"sac": {"buffer_size": 700}})
    t = cfg.taskspec
    assert (t.obs_dim, t.act_dim, t.context_dim) == (5, 1, 3)
    assert footprint.replay_bytes(cfg) == 700 * (17 * 4 + 8)
    assert footprint.replay_bytes(dataclasses.replace(cfg, steps=500)) == 500 * (17 * 4 + 8)


def test_a_run_that_does_not_fit_is_refused_and_one_that_does_passes(monkeypatch):
    cfg = make_run_config("dr", "cartpole", 0, 1000, {"sac": {"hidden": [64, 64]}})
    need = footprint.run_memory_bytes(cfg)
    monkeypatch.setenv("BCPO_MEMORY_BYTES", str(int(need / 0.9) + 1000))
    footprint.check_memory([cfg])
    monkeypatch.setenv("BCPO_MEMORY_BYTES", str(int(need / 0.9) - 1000))
    with pytest.raises(ConfigError, match="would need about"):
        footprint.check_memory([cfg])
    monkeypatch.setenv("BCPO_MEMORY_BYTES", "lots")
    with pytest.raises(ConfigError, match="BCPO_MEMORY_BYTES must be a positive integer"):
        footprint.check_memory([cfg])


def test_wider_networks_need_more_memory_by_the_square():
    """Doubling both hidden widths of a deep-enough net multiplies the hidden-to-hidden weights by 4: the
    agent part grows by more than 3x (not linearly: a count of layers, say, would grow 1x)."""
    def agent_part(w: int) -> int:
        cfg = make_run_config("dr", "cartpole", 0, 1000, {"sac": {"hidden": [w, w, w]}})
        return footprint.run_memory_bytes(cfg) - footprint.replay_bytes(cfg)

    assert agent_part(512) > 3 * agent_part(256)


def test_a_run_that_cannot_be_built_ends_failed_not_running(tmp_path, monkeypatch):
    """Whatever the memory check misses (a device out of memory, a broken env): the run is FAILED with the
    reason, never left RUNNING behind a traceback."""
    from bcpo_cli import training
    from bcpo_cli.store import ResultStore

    def no_memory(*a, **k):
        raise MemoryError("cannot allocate 17179869184 bytes")

    monkeypatch.setitem(ALGOS, "dr", dataclasses.replace(ALGOS["dr"], build=no_memory))
    url = f"sqlite:///{tmp_path / 'r.db'}"
    res = training.run(make_run_config("dr", "cartpole", 0, 100, {}), url, artifacts=tmp_path / "a")
    assert res.status == "FAILED" and "MemoryError: cannot allocate" in res.detail
    store = ResultStore(url)
    rec = store.list_runs()[0]
    assert rec.status == "FAILED" and "could not start: MemoryError" in rec.failure_reason
    store.close()


def test_the_limits_docs_bad_input_quotes_are_the_code_s():
    """docs/bad-input.md states the bounds in prose; they are these constants, not remembered ones."""
    from pathlib import Path

    from bcpo_cli import limits, outputs

    doc = " ".join((Path(__file__).resolve().parents[1] / "docs" / "bad-input.md").read_text().split())
    assert f"integer of magnitude ≤ {limits.MAX_SETTING_INT:,} " in doc
    assert f"real of magnitude ≤ {limits.MAX_SETTING_FLOAT:,.0f} " in doc
    assert f"{limits.MAX_RUN_MEMORY_FRACTION:.0%} of this machine's memory" in doc.replace("90 %", "90%")
    assert f"under {limits.MAX_RUN_CORE_HOURS:,} core-hours" in doc
    assert f"a figure {outputs.FIGURE_BYTES // 2**20} MB" in doc
    assert f"`report --all` {outputs.REPORT_BYTES // 2**20} MB" in doc
    assert f"writes {outputs.PROBE_BYTES // 1024} KiB" in doc
