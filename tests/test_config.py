"""Configs: strict loading, paper defaults, baselines files equal the defaults, content hash."""

from __future__ import annotations

from pathlib import Path

import pytest

from bcpo_cli.algos import ALGOS
from bcpo_cli.config import ConfigError, EvalConfig, SACConfig, build, load_overrides
from bcpo_cli.experiment import load_sweep, make_run_config

ROOT = Path(__file__).resolve().parents[1]


def test_sac_defaults_are_table4():
    c = SACConfig()
    assert (c.gamma, c.lr, c.buffer_size, c.batch_size, c.tau, c.alpha) == (
        0.99, 3e-4, 500_000, 256, 0.005, 0.1)
    assert (c.target_update_interval, c.updates_per_step, c.warmup_steps) == (1, 1, 3000)
    assert (EvalConfig().interval, EvalConfig().episodes) == (5000, 50)


def test_unknown_key_is_an_error_naming_valid_keys():
    with pytest.raises(ConfigError, match=r"unknown key.*'lrate'.*valid:.*\blr\b"):
        build(SACConfig, {"lrate": 1e-3}, "sac")


def test_wrong_types_are_errors():
    with pytest.raises(ConfigError, match="integer"):
        build(SACConfig, {"batch_size": 2.5}, "sac")
    with pytest.raises(ConfigError, match="number"):
        build(SACConfig, {"lr": "fast"}, "sac")
    with pytest.raises(ConfigError, match="gamma"):
        build(SACConfig, {"gamma": 1.5}, "sac")


def test_bad_toml_and_unknown_section(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("[sac\nlr = 1")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_overrides(p)
    p.write_text("[optimizer]\nlr = 1e-3\n")
    with pytest.raises(ConfigError, match="unknown section"):
        load_overrides(p)


@pytest.mark.parametrize("algo", sorted(ALGOS))
def test_baselines_file_equals_builtin_defaults(algo):
    """baselines/<algo>.toml documents the defaults; loading it must not change the run."""
    path = ROOT / "baselines" / f"{algo}.toml"
    assert path.exists(), f"every algorithm needs a baselines/{algo}.toml"
    sac = load_overrides(ROOT / "baselines" / "sac.toml")
    own = load_overrides(path)
    for env in ("cartpole", "hopper"):
        default = make_run_config(algo, env, 0, 1000)
        loaded = make_run_config(algo, env, 0, 1000, {**sac, **own})
        assert loaded == default
        assert loaded.config_hash() == default.config_hash()


def test_hash_is_stable_and_sensitive():
    a = make_run_config("dr", "hopper", 0, 1000)
    assert a.config_hash() == make_run_config("dr", "hopper", 0, 1000).config_hash()
    assert a.config_hash() != make_run_config("dr", "hopper", 1, 1000).config_hash()
    assert a.config_hash() != make_run_config("dr", "hopper", 0, 1000,
                                              {"sac": {"lr": 1e-3}}).config_hash()
    # An explicit value equal to the resolved default names the same run.
    same = make_run_config("dr", "hopper", 0, 1000, {"sac": {"hidden": [256, 256]}})
    assert same.config_hash() == a.config_hash()
    assert make_run_config("dr", "ant", 0, 1000).sac.hidden == (256, 256, 256)


def test_smoke_sweep_loads_and_strict(tmp_path):
    sweep = load_sweep(ROOT / "sweeps" / "smoke.toml")
    assert len(sweep.configs()) == len(sweep.algos) * len(sweep.envs) * len(sweep.seeds)
    bad = tmp_path / "s.toml"
    bad.write_text('algos = ["dr"]\nenvs = ["hopper"]\nsteeps = 10\n')
    with pytest.raises(ConfigError, match="steeps"):
        load_sweep(bad)


def test_table5_encoder_sizes_are_resolved_before_hashing():
    implicit = make_run_config("pearl", "hopper", 0, 1000)
    explicit = make_run_config("pearl", "hopper", 0, 1000,
                               {"algo": {"latent": 4, "encoder_hidden": [512, 512, 128]}})
    assert implicit.algo_params.latent == 4 and implicit.config_hash() == explicit.config_hash()
    assert make_run_config("mse", "cartpole", 0, 1000).algo_params.encoder_hidden == (256, 256, 64)


def _config_classes():
    from bcpo_cli.config import EnvConfig

    return [("sac", SACConfig), ("eval", EvalConfig), ("env", EnvConfig),
            *(("algo", spec.config_cls) for spec in ALGOS.values())]


def _fields_of(kind):
    """(section, class, field name) for every field of every config class whose type is ``kind``:
    float, or a tuple of names or fractions."""
    import dataclasses
    import typing

    out = []
    for where, cls in _config_classes():
        for name, hint in typing.get_type_hints(cls).items():
            if name not in {f.name for f in dataclasses.fields(cls)}:
                continue
            if kind == "float" and hint is float:
                out.append((where, cls, name))
            named = typing.get_origin(hint) is tuple and typing.get_args(hint)[0] in (str, float)
            if kind == "tuple" and named:
                out.append((where, cls, name))
    return out


@pytest.mark.parametrize("bad", [float("inf"), float("-inf"), float("nan")])
@pytest.mark.parametrize("where,cls,name", _fields_of("float"), ids=lambda x: getattr(x, "__name__", x))
def test_every_float_field_must_be_finite(where, cls, name, bad):
    """``[sac] lr = inf`` passed ``lr > 0`` and the run then diverged; every float field of every config
    class (sac, eval, env, each algorithm's) refuses inf and nan."""
    with pytest.raises(ConfigError, match=rf"{where}\.{name} must be a finite number"):
        build(cls, {name: bad}, where)


@pytest.mark.parametrize("where,cls,name", _fields_of("tuple"), ids=lambda x: getattr(x, "__name__", x))
def test_every_list_of_names_or_fractions_lists_each_once(where, cls, name):
    """``[eval] splits = ["test", "test"]`` validated, then crashed on a UNIQUE constraint at the first
    evaluation: a list of names (splits, bodies) or fractions (snapshots) may not repeat an entry."""
    default = getattr(cls(), name)
    value = [default[0], default[0]] if default else ["test", "test"] if name == "splits" else ["torso"] * 2
    with pytest.raises(ConfigError, match=rf"{where}\.{name} lists .* more than once"):
        build(cls, {name: value}, where)


def test_the_field_lists_cover_the_known_cases():
    floats = {(w, n) for w, _, n in _fields_of("float")}
    tuples = {(w, n) for w, _, n in _fields_of("tuple")}
    assert {("sac", "lr"), ("sac", "gamma"), ("algo", "enc_lr")} <= floats
    assert {("eval", "splits"), ("env", "scaled_bodies"), ("algo", "snapshots")} <= tuples


@pytest.mark.parametrize("algo,over,needle", [
    ("dr", {"low": 2.0, "high": 1.0}, "algo.low must be > 0 and < algo.high"),
    ("dr", {"low": 0.0}, "algo.low must be > 0 and < algo.high"),
    ("obsaug", {"low": -1.0}, "algo.low must be > 0 and < algo.high"),
    ("rr", {"start": -1}, "algo.start must be >= 0"),
])
def test_algorithm_ranges(algo, over, needle):
    with pytest.raises(ConfigError, match=needle.replace(".", r"\.")):
        build(ALGOS[algo].config_cls, over, "algo")


def test_log_std_bounds_are_ordered():
    with pytest.raises(ConfigError, match=r"log_std_min must be < sac\.log_std_max"):
        build(SACConfig, {"log_std_min": 3.0}, "sac")


def test_the_registry_binds_a_name_to_its_config_and_builder_once(monkeypatch):
    from bcpo_cli import algos

    monkeypatch.setattr(algos, "ALGOS", dict(algos.ALGOS))

    def build_probe(cfg, task, device):
        return "probe"

    assert algos.register("probe", SACConfig, "a probe")(build_probe) is build_probe
    assert algos.ALGOS["probe"] == algos.AlgoSpec("probe", SACConfig, build_probe, "a probe")
    with pytest.raises(ValueError, match="algorithm 'probe' registered twice"):
        algos.register("probe", EvalConfig, "again")(build_probe)
    assert algos.ALGOS["probe"].config_cls is SACConfig
    assert list(ALGOS) == ["dr", "bcpo", "rr", "space", "spdrl", "mse", "obsaug", "pearl", "sac"]
