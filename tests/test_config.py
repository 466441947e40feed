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


def test_an_unknown_section_in_the_python_api_is_an_error_naming_the_valid_ones():
    """``make_run_config`` checks its overrides as a config file's sections are checked: a misspelt
    section (``[bcpo]`` for ``[algo]``) would otherwise run the defaults silently."""
    with pytest.raises(ConfigError, match=r"unknown section.*'bcpo'.*valid: sac, eval, env, algo, run"):
        make_run_config("bcpo", "hopper", 0, 60_000, {"bcpo": {"negatives": 2}})
    cfg = make_run_config("bcpo", "hopper", 0, 60_000, {"algo": {"negatives": 2}})
    assert cfg.algo_params.negatives == 2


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


_BCPO_1 = "algo.enc_batch must be >= 2, enc_lr > 0"
_BCPO_2 = "algo.enc_ratio must be in [0, 1,000], n_pretrain >= 0"
_BCPO_3 = "algo.enc_batch and negatives must be <= 65,536"
_BCPO_4 = "algo.recency in (0, 1], min_recent >= 1"
_BCPO_CUR = "algo.eps_ctx > 0, curriculum_ema in (0, 1], curriculum_floor in [0, 1]"
_BCPO_DIAG = "algo.diag_interval >= 0, probe_per_context >= 2"
_SPDRL_S = "algo sigma0/std_lower_bound must be > 0"
_SPDRL_IT = "algo.steps_per_iter >= 0 (0 = run / iterations), iterations >= 1, buffer_size >= 1"
_SPDRL_MIN = "algo.min_episodes in [1, buffer_size], min_steps >= 0"
_PEARL_1 = "algo.latent, kl_weight >= 0; lr, recent_steps > 0"
_PEARL_H = "algo.encoder_hidden sizes must be > 0 and <= 65,536"
_PEARL_W = "algo.latent and contexts_per_task must be <= 65,536"
_MSE_2 = "algo.lr and algo.encoder_hidden sizes must be > 0"
_LATENT = "algo.sac_latent / act_latent must be 'mean' or 'sample'"
_MASS = "algo.low must be > 0 and < algo.high (kappa scales a mass)"
# (algo, the last valid value, the first invalid one beyond it, the message): each bound of every
# algorithm's own checks, on both sides, and each operand of a check that joins several
ALGO_BOUNDS = [
    ("bcpo", {"enc_batch": 2}, {"enc_batch": 1}, _BCPO_1),
    ("bcpo", {"enc_lr": 1e-9}, {"enc_lr": 0.0}, _BCPO_1),
    ("bcpo", {"enc_ratio": 0.0}, {"enc_ratio": -0.5}, _BCPO_2),
    ("bcpo", {"enc_ratio": 1000.0}, {"enc_ratio": 1000.5}, _BCPO_2),
    ("bcpo", {"n_pretrain": 0}, {"n_pretrain": -1}, _BCPO_2),
    ("bcpo", {"enc_batch": 65_536}, {"enc_batch": 65_537}, _BCPO_3),
    ("bcpo", {"negatives": 65_536}, {"negatives": 65_537}, _BCPO_3),
    ("bcpo", {"recency": 1e-6}, {"recency": 0.0}, _BCPO_4),
    ("bcpo", {"recency": 1.0}, {"recency": 1.01}, _BCPO_4),
    ("bcpo", {"min_recent": 1}, {"min_recent": 0}, _BCPO_4),
    ("bcpo", {"beta_start": 0.0}, {"beta_start": -1e-9}, "algo.beta_start/end must be >= 0"),
    ("bcpo", {"beta_end": 0.0}, {"beta_end": -1e-9}, "algo.beta_start/end must be >= 0"),
    ("bcpo", {"beta_schedule": "geometric"}, {"beta_schedule": "step"},
     "algo.beta_schedule must be one of linear, constant, cosine, geometric"),
    ("bcpo", {"beta_horizon": 0}, {"beta_horizon": -1},
     "algo.beta_horizon must be >= 0 (0 = the run's own length)"),
    ("bcpo", {"negatives": 0}, {"negatives": -1}, "algo.negatives must be >= 0"),
    ("bcpo", {"iw_clip": 0.0}, {"iw_clip": -0.1}, "algo.iw_clip must be in [0, 1) (0 = off)"),
    ("bcpo", {"iw_clip": 0.99}, {"iw_clip": 1.0}, "algo.iw_clip must be in [0, 1) (0 = off)"),
    ("bcpo", {"sac_latent": "mean"}, {"sac_latent": "mode"}, _LATENT),
    ("bcpo", {"act_latent": "mean"}, {"act_latent": "mode"}, _LATENT),
    ("bcpo", {"eps_ctx": 1e-6}, {"eps_ctx": 0.0}, _BCPO_CUR),
    ("bcpo", {"curriculum_ema": 1e-6}, {"curriculum_ema": 0.0}, _BCPO_CUR),
    ("bcpo", {"curriculum_ema": 1.0}, {"curriculum_ema": 1.01}, _BCPO_CUR),
    ("bcpo", {"curriculum_floor": 0.0}, {"curriculum_floor": -0.01}, _BCPO_CUR),
    ("bcpo", {"curriculum_floor": 1.0}, {"curriculum_floor": 1.01}, _BCPO_CUR),
    ("bcpo", {"ctx_explore": 1e-6}, {"ctx_explore": 0.0}, "algo.ctx_explore must be in (0, 1]"),
    ("bcpo", {"ctx_explore": 1.0}, {"ctx_explore": 1.01}, "algo.ctx_explore must be in (0, 1]"),
    ("bcpo", {"diag_interval": 0}, {"diag_interval": -1}, _BCPO_DIAG),
    ("bcpo", {"probe_per_context": 2}, {"probe_per_context": 1}, _BCPO_DIAG),
    ("bcpo", {"snapshots": [0.0, 1.0]}, {"snapshots": [0.5, 1.01]}, "algo.snapshots are fractions in [0, 1]"),
    ("bcpo", {"snapshots": [0.0]}, {"snapshots": [-0.01]}, "algo.snapshots are fractions in [0, 1]"),
    ("spdrl", {"low": 1.99}, {"low": 2.0}, "algo.low must be < algo.high"),
    ("spdrl", {"sigma0": 1e-6}, {"sigma0": 0.0}, _SPDRL_S),
    ("spdrl", {"std_lower_bound": 1e-6}, {"std_lower_bound": 0.0}, _SPDRL_S),
    ("spdrl", {"eps": 1e-9}, {"eps": 0.0}, "algo.eps must be > 0"),
    ("spdrl", {"zeta": 0.0}, {"zeta": -0.1}, "algo.zeta must be >= 0"),
    ("spdrl", {"alpha_offset": 0}, {"alpha_offset": -1}, "algo offsets must be >= 0"),
    ("spdrl", {"offset": 0}, {"offset": -1}, "algo offsets must be >= 0"),
    ("spdrl", {"steps_per_iter": 0}, {"steps_per_iter": -1}, _SPDRL_IT),
    ("spdrl", {"iterations": 1}, {"iterations": 0}, _SPDRL_IT),
    ("spdrl", {"buffer_size": 1, "min_episodes": 1}, {"buffer_size": 0, "min_episodes": 1}, _SPDRL_IT),
    ("spdrl", {"min_episodes": 1}, {"min_episodes": 0}, _SPDRL_MIN),
    ("spdrl", {"min_episodes": 1000}, {"min_episodes": 1001}, _SPDRL_MIN),
    ("spdrl", {"min_steps": 0}, {"min_steps": -1}, _SPDRL_MIN),
    ("spdrl", {"value": "critic"}, {"value": "advantage"}, "algo.value must be return or critic"),
    ("space", {"eta": 0.0}, {"eta": -0.1}, "algo.eta must be >= 0"),
    ("space", {"kappa": 1}, {"kappa": 0}, "algo.kappa must be >= 1"),
    ("space", {"order": "rel-improvement"}, {"order": "random"},
     "algo.order 'random' invalid; valid: absolute, improvement, rel-improvement"),
    ("space", {"iteration": "fixed"}, {"iteration": "never"}, "algo.iteration must be adaptive or fixed"),
    ("space", {"fixed_steps": 1}, {"fixed_steps": 0}, "algo.fixed_steps must be >= 1"),
    ("space", {"probe_steps": 0}, {"probe_steps": -1}, "algo.probe_steps must be >= 0"),
    ("pearl", {"latent": 0}, {"latent": -1}, _PEARL_1),
    ("pearl", {"kl_weight": 0.0}, {"kl_weight": -0.1}, _PEARL_1),
    ("pearl", {"lr": 1e-9}, {"lr": 0.0}, _PEARL_1),
    ("pearl", {"recent_steps": 1}, {"recent_steps": 0}, _PEARL_1),
    ("pearl", {"contexts_per_task": 1}, {"contexts_per_task": 0}, "algo.contexts_per_task must be >= 1"),
    ("pearl", {"encoder_hidden": [1]}, {"encoder_hidden": [8, 0]}, _PEARL_H),
    ("pearl", {"encoder_hidden": [65_536]}, {"encoder_hidden": [65_537]}, _PEARL_H),
    ("pearl", {"latent": 65_536}, {"latent": 65_537}, _PEARL_W),
    ("pearl", {"contexts_per_task": 65_536}, {"contexts_per_task": 65_537}, _PEARL_W),
    ("mse", {"low": 1.99}, {"low": 2.0}, "algo.high must be > algo.low"),
    ("mse", {"lr": 1e-9}, {"lr": 0.0}, _MSE_2),
    ("mse", {"encoder_hidden": [1]}, {"encoder_hidden": [8, 0]}, _MSE_2),
    ("obsaug", {"low": 1e-6}, {"low": 0.0}, _MASS),
    ("obsaug", {"low": 1.99}, {"low": 2.0}, _MASS),
    ("dr", {"low": 1e-6}, {"low": 0.0}, _MASS),
    ("dr", {"low": 1.99}, {"low": 2.0}, _MASS),
    ("rr", {"start": 0}, {"start": -1}, "algo.start must be >= 0 (an index into the discrete set)"),
]


@pytest.mark.parametrize(("algo", "ok", "bad", "message"), ALGO_BOUNDS,
                         ids=[f"{a}-{'-'.join(b)}-{next(iter(b.values()))}" for a, _, b, _ in ALGO_BOUNDS])
def test_each_algorithm_bound_holds_on_both_sides_with_its_message(algo, ok, bad, message):
    cls = ALGOS[algo].config_cls
    assert build(cls, ok, "algo") == cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in ok.items()})
    with pytest.raises(ConfigError) as e:
        build(cls, bad, "algo")
    assert str(e.value) == message
