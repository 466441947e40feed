"""``[algo.<name>]`` tables in a sweep file: [algo] keys for one algorithm only (issue 21: BCPO's
beta_horizon and encoder ratio in a sweep that also runs the baselines)."""

from __future__ import annotations

import pytest

from bcpo_cli.config import ConfigError
from bcpo_cli.experiment import load_sweep


def _sweep(tmp_path, body: str):
    p = tmp_path / "s.toml"
    p.write_text('algos = ["bcpo", "dr"]\nenvs = ["cartpole"]\nseeds = 1\nsteps = 1000\n' + body)
    return load_sweep(p)


def test_per_algo_table_applies_to_its_algorithm_only(tmp_path):
    s = _sweep(tmp_path, "[algo.bcpo]\nbeta_horizon = 500000\nenc_ratio = 10.0\n[sac]\nwarmup_steps = 100\n")
    cfgs = {c.algo: c for c in s.configs()}
    assert cfgs["bcpo"].algo_params.beta_horizon == 500_000 and cfgs["bcpo"].algo_params.enc_ratio == 10.0
    assert not hasattr(cfgs["dr"].algo_params, "beta_horizon")
    assert cfgs["dr"].sac.warmup_steps == cfgs["bcpo"].sac.warmup_steps == 100
    plain = _sweep(tmp_path, "[sac]\nwarmup_steps = 100\n")
    assert {c.algo: c.config_hash() for c in plain.configs()}["dr"] == cfgs["dr"].config_hash()
    assert {c.algo: c.config_hash() for c in plain.configs()}["bcpo"] != cfgs["bcpo"].config_hash()


def test_per_algo_table_errors(tmp_path):
    with pytest.raises(ConfigError, match=r"\[algo.pearl\] names no algorithm of the sweep; valid: "
                                          r"\[algo.bcpo\], \[algo.dr\]"):
        _sweep(tmp_path, "[algo.pearl]\nkl_weight = 0.1\n")
    with pytest.raises(ConfigError, match="beta_horizonn"):
        _sweep(tmp_path, "[algo.bcpo]\nbeta_horizonn = 5\n")
