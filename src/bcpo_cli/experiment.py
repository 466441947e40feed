"""Turning user input (CLI flags, a ``--config`` TOML file, a sweep file) into validated ``RunConfig``s.

Defaults that depend on the task (hidden layers, episode cap, scaled bodies) are resolved here, before
hashing, so an explicit value equal to the default names the same run as leaving it out.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .algos import ALGOS
from .config import (
    ConfigError,
    EnvConfig,
    EvalConfig,
    RunConfig,
    RunOptions,
    SACConfig,
    build,
    check_sections,
    load_overrides,
)
from .encoders import encoder_shape
from .envs import TASKS, TaskError, TaskSpec, is_task_file, make_env, resolve_task
from .envs.tasks import read_toml
from .limits import MAX_SEED, MAX_SEEDS, MAX_STEPS


def check_algo(algo: str) -> str:
    if algo not in ALGOS:
        raise ConfigError(f"unknown algorithm {algo!r}; valid: {', '.join(ALGOS)}")
    return algo


def check_env(env: str | TaskSpec) -> TaskSpec:
    """The task ``env`` names (a built-in name, a task file, an entry point), or ``ConfigError``."""
    try:
        return resolve_task(env)
    except TaskError as e:
        raise ConfigError(str(e)) from None


def make_run_config(
    algo: str, env: str | TaskSpec, seed: int, steps: int,
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
) -> RunConfig:
    """A fully resolved, validated ``RunConfig`` (raises ``ConfigError`` with what is valid).  ``env``:
    a built-in task's name, a task file's path, an entry point's name or a resolved ``TaskSpec``."""
    check_algo(algo)
    task = check_env(env)
    builtin = TASKS.get(task.name) == task
    if not 0 < steps <= MAX_STEPS:
        raise ConfigError(f"steps must be a positive integer <= {MAX_STEPS:,}, got {steps}")
    ov = check_sections(overrides or {}, "overrides")  # an unknown section is an error, as in a file
    sac = build(SACConfig, ov.get("sac"), "sac")
    if not sac.hidden:
        sac = dataclasses.replace(sac, hidden=task.hidden)
    ev = build(EvalConfig, ov.get("eval"), "eval")
    ec = build(EnvConfig, ov.get("env"), "env")
    if not ec.max_episode_steps:
        ec = dataclasses.replace(ec, max_episode_steps=task.max_episode_steps)
    if ec.scaled_bodies and not builtin:
        raise ConfigError(f"env.scaled_bodies applies to the built-in MuJoCo tasks; {task.name} scales "
                          "its task file's targets (set the names there)")
    if ec.scaled_bodies and not task.default_bodies:
        raise ConfigError(f"env.scaled_bodies applies to MuJoCo tasks only, not {task.name}")
    if ec.scaled_bodies:
        try:
            make_env(task, bodies=ec.scaled_bodies).close()
        except ValueError as e:
            raise ConfigError(f"env.scaled_bodies: {e}") from None
    elif task.default_bodies and builtin:
        ec = dataclasses.replace(ec, scaled_bodies=task.default_bodies)
    params = build(ALGOS[algo].config_cls, ov.get("algo"), "algo")
    params = _resolve_task_defaults(params, task, ov.get("algo") or {})
    run = build(RunOptions, ov.get("run"), "run")
    return RunConfig(algo=algo, env=task.name, seed=seed, steps=steps, sac=sac, eval=ev, task=ec,
                     algo_params=params, precision=run.precision, spec=None if builtin else task)


def config_from_dict(d: Mapping[str, Any]) -> RunConfig:
    """The ``RunConfig`` of a stored run (``runs.config_json``, i.e. ``RunConfig.to_dict()``), validated
    like user input.  Keys added to a config class since the run was stored take their defaults."""
    try:
        ov = {"sac": d["sac"], "eval": d["eval"], "env": d["task"], "algo": d["algo_params"] or {},
              "run": {"precision": d.get("precision", "fp32")}}
        env = TaskSpec.from_dict(d["spec"]) if d.get("spec") else d["env"]
        return make_run_config(d["algo"], env, int(d["seed"]), int(d["steps"]), ov)
    except (KeyError, TypeError) as e:
        raise ConfigError(f"stored run config is incomplete ({e})") from None


def _resolve_task_defaults(params: Any, task: TaskSpec, given: Mapping[str, Any]) -> Any:
    """Fill an algorithm config's task-dependent defaults, so writing them out names the same run:
    ``encoder_hidden = ()`` / ``latent = 0`` ("Table 5's value") with the task's encoder sizes, and a
    training range ``low``/``high`` the user did not set (``given``) with the task's (the paper's
    [0.75, 2.0] for the built-in tasks, a task file's ``contexts.train`` otherwise)."""
    names = {f.name for f in dataclasses.fields(params)}
    shape = encoder_shape(task)
    repl: dict[str, Any] = {}
    if "encoder_hidden" in names and not params.encoder_hidden:
        repl["encoder_hidden"] = shape.hidden
    if "latent" in names and not params.latent:
        repl["latent"] = shape.latent
    for key, value in zip(("low", "high"), task.train_range, strict=True):
        if key in names and key not in given:
            repl[key] = value
        elif key in names and task.dims and getattr(params, key) != value:  # (a stored run: its own fill)
            raise ConfigError(f"algo.{key} sets a one-dimensional training range, and task {task.name} has "
                              f"dims ({', '.join(task.dim_names)}), each with its own; valid: set each "
                              "dim's train range in the task file")
    return dataclasses.replace(params, **repl) if repl else params


def load_config_file(path: str | Path | None) -> dict[str, dict[str, Any]]:
    return load_overrides(path) if path else {}


@dataclass(frozen=True)
class Sweep:
    """A declarative grid: every algo x env x seed, sharing steps and section overrides."""

    algos: tuple[str, ...]
    envs: tuple[str, ...]
    """Task names, or task files' paths (as resolved against the sweep file's folder, ``_sweep_env``)."""
    seeds: tuple[int, ...]
    steps: int
    overrides: Mapping[str, Mapping[str, Any]]
    per_algo: Mapping[str, Mapping[str, Any]] = dataclasses.field(default_factory=dict)
    """``[algo.<name>]`` tables: [algo] keys for one algorithm only (over the plain [algo] keys)."""

    def configs(self) -> list[RunConfig]:
        return [
            make_run_config(a, e, s, self.steps, self.overrides_for(a))
            for a in self.algos for e in self.envs for s in self.seeds
        ]

    def overrides_for(self, algo: str) -> Mapping[str, Mapping[str, Any]]:
        if algo not in self.per_algo:
            return self.overrides
        return {**self.overrides, "algo": {**self.overrides.get("algo", {}), **self.per_algo[algo]}}


def _split_per_algo(sections: dict[str, Any], algos: tuple[str, ...], p: Path,
                    ) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """Take the ``[algo.<name>]`` sub-tables out of [algo]; each must name an algorithm of the sweep."""
    algo = dict(sections.get("algo", {})) if isinstance(sections.get("algo"), Mapping) else None
    if algo is None:
        return sections, {}
    per = {k: dict(v) for k, v in algo.items() if isinstance(v, Mapping)}
    bad = sorted(set(per) - set(algos))
    if bad:
        raise ConfigError(f"{p}: [algo.{bad[0]}] names no algorithm of the sweep; valid: "
                          f"{', '.join(f'[algo.{a}]' for a in algos)}")
    rest = {k: v for k, v in algo.items() if k not in per}
    out = {k: v for k, v in sections.items() if k != "algo"} | ({"algo": rest} if rest else {})
    return out, per


_SWEEP_KEYS = ("algos", "envs", "seeds", "steps")


def _names(v: Any, key: str, p: Path) -> list[str]:
    if not isinstance(v, list) or not v or not all(isinstance(x, str) for x in v):
        raise ConfigError(f"{p}: {key} must be a non-empty list of names, e.g. {key} = [\"dr\"], got {v!r}")
    dup = sorted({x for x in v if v.count(x) > 1})
    if dup:
        raise ConfigError(f"{p}: {key} lists {dup} more than once; give each once")
    return v


def _seeds(v: Any, p: Path) -> tuple[int, ...]:
    """``seeds = N`` (seeds 0 .. N-1, N >= 1) or an explicit list of distinct seeds >= 0."""
    valid = f"valid: a count >= 1 and <= {MAX_SEEDS:,}, or a list of seeds >= 0 and <= {MAX_SEED:,}"
    if isinstance(v, int) and not isinstance(v, bool):
        if not 1 <= v <= MAX_SEEDS:
            raise ConfigError(f"{p}: seeds = {v} is invalid; {valid}")
        return tuple(range(v))
    if not isinstance(v, list) or not v or not all(isinstance(s, int) and not isinstance(s, bool)
                                                   for s in v):
        raise ConfigError(f"{p}: seeds must be a count >= 1 or a list of integer seeds >= 0, got {v!r}")
    bad = [s for s in v if s < 0]
    if bad:
        raise ConfigError(f"{p}: negative seed(s) {bad}; valid: seeds >= 0")
    if len(v) > MAX_SEEDS or max(v) > MAX_SEED:
        raise ConfigError(f"{p}: {len(v)} seeds up to {max(v)}; {valid}")
    dup = sorted({s for s in v if v.count(s) > 1})
    if dup:
        raise ConfigError(f"{p}: seed(s) {dup} listed more than once; give each once")
    return tuple(v)


def _steps(v: Any, p: Path) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not 0 < v <= MAX_STEPS:
        raise ConfigError(f"{p}: steps must be a positive integer <= {MAX_STEPS:,}, got {v!r}")
    return v


def _sweep_env(e: str, p: Path) -> str:
    """A sweep's ``envs`` entry, validated: a task file's path is taken as given when it exists there
    (relative to the working directory), else relative to the sweep file's folder."""
    if is_task_file(e) and not Path(e).exists() and (p.parent / e).exists():
        e = str(p.parent / e)
    check_env(e)
    return e


def load_sweep(path: str | Path) -> Sweep:
    """Read a sweep TOML: top-level ``algos envs seeds steps`` and optional
    ``[sac] [eval] [env] [algo] [run]``, plus ``[algo.<name>]`` tables whose keys apply to that algorithm
    only (``[algo.bcpo] enc_ratio = 5``)."""
    p = Path(path)
    raw = read_toml(p, "sweep file", ConfigError, " (each key may appear once)")
    top = {k: v for k, v in raw.items() if not isinstance(v, Mapping)}
    sections = {k: v for k, v in raw.items() if isinstance(v, Mapping)}
    unknown = sorted(set(top) - set(_SWEEP_KEYS))
    if unknown:
        raise ConfigError(f"{p}: unknown key(s) {unknown}; valid: {', '.join(_SWEEP_KEYS)}")
    missing = [k for k in ("algos", "envs") if k not in top]
    if missing:
        raise ConfigError(f"{p}: missing key(s) {missing}; a sweep needs algos and envs "
                          f"(valid keys: {', '.join(_SWEEP_KEYS)})")
    algos = tuple(check_algo(a) for a in _names(top["algos"], "algos", p))
    sections, per_algo = _split_per_algo(sections, algos, p)
    sweep = Sweep(
        algos=algos,
        envs=tuple(_sweep_env(e, p) for e in _names(top["envs"], "envs", p)),
        seeds=_seeds(top.get("seeds", 1), p),
        steps=_steps(top.get("steps", 500_000), p),
        overrides=check_sections(sections, str(p)),
        per_algo=per_algo,
    )
    sweep.configs()  # validate every cell now, before anything runs
    return sweep
