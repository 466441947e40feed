"""Frozen, documented configuration dataclasses with the paper's defaults, and a strict loader.

Every run is described by one ``RunConfig``.  Its canonical JSON (sorted keys, defaults resolved per task)
is hashed into ``config_hash``, which identifies the run in the store: re-running the same config skips a
COMPLETED run and resumes an interrupted one.  Loading a mapping (a TOML file) with an unknown section or
key raises ``ConfigError`` naming the valid keys; nothing is silently accepted.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from . import limits
from .envs import TASKS, TaskSpec
from .envs.tasks import read_toml

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration value, key or file is invalid; the message says what is valid."""


NEUTRAL = "hash_neutral"
"""Field metadata key: a field added after runs were stored, whose default reproduces the behaviour those
runs had (``field(default=0, metadata={NEUTRAL: True})``), is left out of the hash while it holds its
default, so upgrading bcpo-cli keeps a stored run's identity (its sweep cell stays done, a re-run
resumes it) and only a non-default value makes a new run.  ``config_json`` stores every field."""


@dataclass(frozen=True)
class SACConfig:
    """Soft Actor-Critic hyperparameters, paper Table 4 (shared by every algorithm)."""

    gamma: float = 0.99
    """Discount factor."""
    lr: float = 3e-4
    """Adam learning rate of actor and critics."""
    buffer_size: int = 500_000
    """Replay capacity (transitions)."""
    batch_size: int = 256
    tau: float = 0.005
    """Polyak coefficient of the target critics."""
    alpha: float = 0.1
    """Fixed entropy coefficient."""
    target_update_interval: int = 1
    updates_per_step: int = 1
    """Gradient steps per environment step."""
    warmup_steps: int = 3000
    """Uniform-random-action steps before learning starts (no updates before)."""
    hidden: tuple[int, ...] = ()
    """Hidden layers of actor and critics; empty = the task's default (Table 3)."""
    log_std_min: float = -5.0
    log_std_max: float = 2.0

    def __post_init__(self) -> None:
        check(0 < self.gamma <= 1, "sac.gamma must be in (0, 1]")
        check(self.lr > 0, "sac.lr must be > 0")
        check(self.buffer_size > 0 and self.batch_size > 0, "sac buffer/batch sizes must be > 0")
        check_count("sac.buffer_size", self.buffer_size, 1, limits.MAX_STEPS)
        check_count("sac.batch_size", self.batch_size, 1, limits.MAX_WIDTH)
        check(0 < self.tau <= 1, "sac.tau must be in (0, 1]")
        check(self.alpha >= 0, "sac.alpha must be >= 0")
        check(self.target_update_interval >= 1, "sac.target_update_interval must be >= 1")
        check_count("sac.updates_per_step", self.updates_per_step, 1, limits.MAX_UPDATES_PER_STEP)
        check_count("sac.warmup_steps", self.warmup_steps, 0, limits.MAX_STEPS)
        check(self.log_std_min < self.log_std_max, "sac.log_std_min must be < sac.log_std_max")
        check(all(0 < h <= limits.MAX_WIDTH for h in self.hidden),
              f"sac.hidden sizes must be > 0 and <= {limits.MAX_WIDTH:,}")


@dataclass(frozen=True)
class EvalConfig:
    """Evaluation protocol, paper Table 4: every 5,000 steps and at the end, 50 deterministic rollouts."""

    interval: int = 5000
    """Environment steps between evaluations."""
    episodes: int = 50
    """Rollouts per split (contexts are a stratified sample of the split, see ``contexts``)."""
    splits: tuple[str, ...] = ("train", "test")
    """``train`` = the algorithm's training contexts, ``test`` = kappa in [0.5, 2.5]."""

    def __post_init__(self) -> None:
        check(self.interval > 0, "eval.interval must be > 0")
        check(self.episodes > 0, "eval.episodes must be > 0")
        check_count("eval.episodes", self.episodes, 1, limits.MAX_EPISODES)
        bad = [s for s in self.splits if s not in ("train", "test", "stress")]
        check(not bad, f"eval.splits {bad} invalid; valid: train, test, stress")


@dataclass(frozen=True)
class EnvConfig:
    """Per-task environment options."""

    max_episode_steps: int = 0
    """Episode cap; 0 = the task's default (500 for the paper's tasks, Table 4; 200 for Pendulum)."""
    scaled_bodies: tuple[str, ...] = ()
    """MuJoCo bodies whose mass and inertia kappa scales; empty = the task default (the torso)."""

    def __post_init__(self) -> None:
        check_count("env.max_episode_steps", self.max_episode_steps, 0, limits.MAX_STEPS)


PRECISIONS = ("fp32", "medium")
"""How a run's matrix products are computed (``[run] precision``, ``--precision``):

* ``fp32`` -- float32 throughout (every run before the setting existed; the default);
* ``medium`` -- float32 tensors, the GEMMs in reduced precision where the hardware has it
  (``torch.set_float32_matmul_precision("medium")``: oneDNN's bf16 kernels on a CPU with AVX512-BF16 or
  AMX, TF32 on an Ampere+ GPU); weights, optimiser state, losses and reductions stay float32.

(A ``bf16`` mode, bf16 operands with float32 master weights, needs bf16 GEMMs written into the
hand-written backward passes of fastsac / fastib: ``torch.autocast`` does not reach their ``out=``
products.)"""


@dataclass(frozen=True)
class RunOptions:
    """``[run]``: how the run computes, beyond what it computes."""

    precision: str = "fp32"
    """One of ``PRECISIONS``."""

    def __post_init__(self) -> None:
        check(self.precision in PRECISIONS,
              f"run.precision must be one of {', '.join(PRECISIONS)}, got {self.precision!r}")


@dataclass(frozen=True)
class RunConfig:
    """Everything that determines one training run (its content hash identifies it)."""

    algo: str
    env: str
    seed: int = 0
    steps: int = 500_000
    sac: SACConfig = field(default_factory=SACConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    task: EnvConfig = field(default_factory=EnvConfig)
    algo_params: Any = None
    """The algorithm's own frozen config dataclass (see ``bcpo_cli.algos``)."""
    precision: str = field(default="fp32", metadata={NEUTRAL: True})
    """``RunOptions.precision`` (``PRECISIONS``): part of the run's identity; every run stored before the
    setting keeps its hash as ``fp32``."""
    spec: TaskSpec | None = field(default=None, metadata={NEUTRAL: True})
    """A task that is not built in (a task file or a ``bcpo_cli.tasks`` entry point, issue 25): its
    resolved content, stored and hashed, so an edited task file makes new runs; ``env`` is its name.
    None: the built-in task ``env`` (``envs.TASKS``), whose runs keep their hashes."""

    @property
    def taskspec(self) -> TaskSpec:
        """The task this run trains on."""
        return self.spec if self.spec is not None else TASKS[self.env]

    def __post_init__(self) -> None:
        check(self.steps > 0, "steps must be > 0")
        check_count("steps", self.steps, 1, limits.MAX_STEPS)
        check_count("seed", self.seed, 0, limits.MAX_SEED)
        RunOptions(self.precision)

    def to_dict(self) -> dict[str, Any]:
        return _plain(dataclasses.asdict(self))

    def canonical_json(self) -> str:
        """The hashed form: ``to_dict`` without hash-neutral fields at their default (``NEUTRAL``)."""
        return json.dumps(_hashed(self), sort_keys=True, separators=(",", ":"))

    def config_hash(self) -> str:
        """SHA-256 of the canonical JSON (first 16 hex digits)."""
        return hashlib.sha256(self.canonical_json().encode()).hexdigest()[:16]


def check(ok: bool, msg: str) -> None:
    """Raise ``ConfigError(msg)`` unless ``ok`` (for ``__post_init__`` validation)."""
    if not ok:
        raise ConfigError(msg)


def check_count(name: str, value: int, low: int, high: int, why: str = "") -> int:
    """``value`` if ``low <= value <= high`` (bounds of ``bcpo_cli.limits``), else ``ConfigError`` naming
    the valid range."""
    if not low <= value <= high:
        raise ConfigError(f"{name} must be >= {low} and <= {high:,}{why}, got {value}")
    return value


def _hashed(x: Any) -> Any:
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {f.name: _hashed(getattr(x, f.name)) for f in dataclasses.fields(x)
                if not (f.metadata.get(NEUTRAL) and getattr(x, f.name) == f.default)}
    if isinstance(x, (list, tuple)):  # a task's targets: a tuple of dataclasses
        return [_hashed(v) for v in x]
    return _plain(x)


def _plain(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x


def flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"sac": {"lr": 3e-4}}`` -> ``{"sac.lr": 3e-4}`` (the ``params`` table's keys)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def build(cls: type[T], data: Mapping[str, Any] | None, where: str) -> T:
    """Construct dataclass ``cls`` from ``data`` strictly: unknown keys and wrong types are errors."""
    data = dict(data or {})
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(
            f"unknown key(s) {unknown} in [{where}]; valid: {', '.join(sorted(fields))}"
        )
    kwargs = {k: _coerce(v, hints[k], f"{where}.{k}") for k, v in data.items()}
    for k, v in kwargs.items():
        _check_value(v, f"{where}.{k}")
    try:
        return cls(**kwargs)
    except TypeError as e:
        raise ConfigError(f"[{where}]: {e}") from None


def _check_value(value: Any, where: str) -> None:
    """The checks every field of every config class shares, beyond its own ``__post_init__`` ranges: a
    float is finite (TOML spells ``inf`` and ``nan``; ``lr = inf`` passes ``lr > 0`` and the run then
    diverges), and a list of names or fractions lists each once (``splits = ["test", "test"]`` would
    store each evaluation twice; layer sizes such as ``hidden = [256, 256]`` may repeat)."""
    items = value if isinstance(value, tuple) else (value,)
    bad = [x for x in items if isinstance(x, float) and not math.isfinite(x)]
    if bad:
        raise ConfigError(f"{where} must be a finite number, got {bad[0]!r}")
    # Bounded, whatever the setting (its own __post_init__ then narrows it): enc_ratio = 1e300 passed
    # `>= 0` and the cost estimate printed a 300-digit number of core-hours.
    for x in items:
        if isinstance(x, int) and not isinstance(x, bool) and abs(x) > limits.MAX_SETTING_INT:
            raise ConfigError(f"{where} must be an integer of magnitude <= {limits.MAX_SETTING_INT:,}, "
                              f"got {_short(x)}")
        if isinstance(x, float) and abs(x) > limits.MAX_SETTING_FLOAT:
            raise ConfigError(f"{where} must be a number of magnitude <= {limits.MAX_SETTING_FLOAT:,.0f}, "
                              f"got {x!r}")
    if isinstance(value, tuple) and any(isinstance(x, (str, float)) for x in value):
        dup = sorted({x for x in value if value.count(x) > 1}, key=str)
        if dup:
            raise ConfigError(f"{where} lists {dup} more than once; give each once")


MAX_FLOAT_INT = 10**300
"""An integer past this is no float a setting could mean (10**400 overflowed the conversion)."""


def _short(value: Any) -> str:
    """A value for a message: a 400-digit integer as its first digits and its length."""
    text = repr(value)
    return text if len(text) <= 40 else f"{text[:20]}... ({len(text)} characters)"


def _coerce(value: Any, hint: Any, where: str) -> Any:
    origin = typing.get_origin(hint)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where} must be a list, got {value!r}")
        (elem, *_rest) = typing.get_args(hint) or (Any,)
        return tuple(_coerce(v, elem, where) for v in value)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if value is None:
            return None
        return _coerce(value, args[0], where)
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false, got {value!r}")
        return value
    if hint is int:
        if (isinstance(value, bool) or not isinstance(value, (int, float))
                or (isinstance(value, float) and not math.isfinite(value)) or int(value) != value):
            raise ConfigError(f"{where} must be an integer, got {_short(value)}")
        return int(value)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where} must be a number, got {_short(value)}")
        if isinstance(value, int) and abs(value) > MAX_FLOAT_INT:
            raise ConfigError(f"{where} must be a finite number, got {_short(value)}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} must be a string, got {value!r}")
        return value
    return value


OVERRIDE_SECTIONS = ("sac", "eval", "env", "algo", "run")


def load_overrides(path: str | Path) -> dict[str, dict[str, Any]]:
    """Read a TOML config file of sections ``[sac] [eval] [env] [algo] [run]`` (all optional)."""
    p = Path(path)
    raw = read_toml(p, "config file", ConfigError)
    return check_sections(raw, str(p))


def check_sections(raw: Mapping[str, Any], where: str) -> dict[str, dict[str, Any]]:
    unknown = sorted(set(raw) - set(OVERRIDE_SECTIONS))
    if unknown:
        raise ConfigError(
            f"{where}: unknown section(s) {unknown}; valid: {', '.join(OVERRIDE_SECTIONS)}"
        )
    out: dict[str, dict[str, Any]] = {}
    for k, v in raw.items():
        if not isinstance(v, Mapping):
            raise ConfigError(f"{where}: [{k}] must be a table of keys")
        out[k] = dict(v)
    return out
