"""Contextual tasks as data: which model, what kappa scales, the context sets and the network sizes.

One structure, ``TaskSpec``, describes every task: the paper's six (built in, ``bcpo_cli.envs.TASKS``),
a task file (TOML, ``load_task_file``; format in ``docs/tasks.md``) and a Python task registered under
the ``bcpo_cli.tasks`` entry-point group (``ENTRY_POINT_GROUP``).  ``resolve_task`` turns what a user
types after ``--env`` into one.  Context sets default to the paper's (Sec. 7.1 "Task and context
specifications"); sizes default to the paper's rule by observation size (``paper_sizes``: Table 3's SAC
layers, Table 5's encoder and embedding).

This module imports nothing else of ``bcpo_cli`` (the environment layer's rule).
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import itertools
import math
import stat
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import tomllib

from .targets import TARGET_KINDS, Dim, Target

# Context sets of the paper (Sec. 7.1 "Task and context specifications").
TRAIN_RANGE: tuple[float, float] = (0.75, 2.0)
TEST_RANGE: tuple[float, float] = (0.5, 2.5)
STRESS_RANGE: tuple[float, float] = (0.1, 5.0)
MUJOCO_DISCRETE: tuple[float, ...] = (0.75, 1.08, 1.42, 1.75)
CARTPOLE_DISCRETE: tuple[float, ...] = tuple(float(k) for k in np.linspace(0.75, 2.0, 8))

ENTRY_POINT_GROUP = "bcpo_cli.tasks"
"""Entry points of this group name Python tasks: ``name = "package.module:factory"``, where
``factory(kappa: float, max_episode_steps: int) -> gymnasium.Env`` returns an env with ``set_kappa(k)``
(taking effect at the next reset at the latest), a ``context`` property (a 1-D array whose first entry is
proportional to kappa) and episodes truncated at ``max_episode_steps`` (docs/tasks.md)."""

BUILTINS: tuple[str, ...] = ("cartpole", "pendulum")
"""Non-MuJoCo models a task file may name with ``builtin = ...``: the paper's contextual CartPole (kappa
scales pole mass, pole length and cart mass) and gymnasium's Pendulum (kappa scales the pendulum mass)."""

HASH_NEUTRAL = "hash_neutral"
"""Field metadata key of a field added after runs were stored whose default reproduces those runs: the
run's hash leaves it out while it holds its default (``bcpo_cli.config.NEUTRAL`` is this key)."""

CARTPOLE_PARAMS: tuple[str, ...] = ("pole_mass", "pole_length", "cart_mass")
"""What a ``builtin = "cartpole"`` task's ``[[dims]]`` may name: the paper's three CartPole parameters,
which a one-dimensional CartPole scales together (``envs.cartpole``)."""
MAX_DIMS = 8
"""Most dimensions of a task's context."""
MAX_CONTEXT_POINTS = 1024
"""Most points of a task's discrete training set (the product of its dims' discrete values, or its own
list): BCPO labels with one cell, SPaCE and RR keep one instance, PEARL one replay buffer per point, so
the run's memory grows with this number."""
PAIR_POINTS = 10
"""Grid points per axis of the 2-D stress grid (``stress_pair``) unless the file sets ``pair_points``."""
MAX_PAIR_POINTS = 50


class TaskError(ValueError):
    """A task name, task file or target is invalid; the message says what is valid."""


@dataclass(frozen=True)
class TaskSpec:
    """Everything that defines one contextual task (paper Table 3 for the built-in ones; the hidden
    layers are the SAC policy's, ``encoder_hidden``/``latent`` Table 5's encoder and embedding).

    Exactly one of ``gym_id`` (a gymnasium MuJoCo id, scaled by ``targets``), ``builtin`` (a key of
    ``BUILTINS``) and ``entry_point`` (a ``bcpo_cli.tasks`` entry point) says how the env is built."""

    name: str
    gym_id: str | None
    obs_dim: int
    act_dim: int
    context_dim: int
    hidden: tuple[int, ...]
    targets: tuple[Target, ...]
    discrete_train: tuple[float, ...]
    max_episode_steps: int = 500
    builtin: str = ""
    entry_point: str = ""
    train_range: tuple[float, float] = TRAIN_RANGE
    test_range: tuple[float, float] = TEST_RANGE
    stress_range: tuple[float, float] = STRESS_RANGE
    encoder_hidden: tuple[int, ...] = (512, 512, 128)
    latent: int = 4
    dims: tuple[Dim, ...] = field(default=(), metadata={HASH_NEUTRAL: True})
    """Independent context dimensions (a task file's ``[[dims]]``); empty: one kappa scales ``targets``
    (every built-in task, and a file without dims, whose runs keep their hashes)."""
    points: tuple[tuple[float, ...], ...] = field(default=(), metadata={HASH_NEUTRAL: True})
    """A task with dims: its discrete training set as listed points (empty: the product of the dims'
    discrete values, ``discrete_points``)."""
    stress_pair: tuple[str, ...] = field(default=(), metadata={HASH_NEUTRAL: True})
    """A task with dims: the two dims ``bcpo stress`` also rolls out on a 2-D grid (empty: none)."""
    pair_points: int = field(default=PAIR_POINTS, metadata={HASH_NEUTRAL: True})
    """Points per axis of that grid."""

    @property
    def ndim(self) -> int:
        """Dimensions of the context: the dims' count, or 1 (one kappa)."""
        return len(self.dims) or 1

    @property
    def dim_names(self) -> tuple[str, ...]:
        return tuple(d.name for d in self.dims) or ("kappa",)

    def box(self, split: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(lows, highs), one per dimension, of the ``train``, ``test`` or ``stress`` set."""
        if self.dims:
            ranges = [getattr(d, split) for d in self.dims]
        else:
            ranges = [{"train": self.train_range, "test": self.test_range,
                       "stress": self.stress_range}[split]]
        return tuple(r[0] for r in ranges), tuple(r[1] for r in ranges)

    @property
    def discrete_points(self) -> tuple[tuple[float, ...], ...]:
        """The discrete training set as points (one value each without dims)."""
        if not self.dims:
            return tuple((k,) for k in self.discrete_train)
        return self.points or tuple(itertools.product(*(d.discrete for d in self.dims)))

    @property
    def default_bodies(self) -> tuple[str, ...]:
        """The bodies whose mass kappa scales (``env.scaled_bodies`` overrides them), if any."""
        return next((t.names for t in self.targets if t.kind == "body_mass"), ())

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TaskSpec:
        """The spec of a stored run (``dataclasses.asdict`` of one): lists back to tuples."""
        kw = {f.name: d[f.name] for f in dataclasses.fields(cls) if f.name in d}
        kw["targets"] = _stored_targets(kw.get("targets", ()))
        for k in ("hidden", "discrete_train", "train_range", "test_range", "stress_range",
                  "encoder_hidden", "stress_pair"):
            if k in kw:
                kw[k] = tuple(kw[k])
        if "points" in kw:
            kw["points"] = tuple(tuple(p) for p in kw["points"])
        if "dims" in kw:
            kw["dims"] = tuple(Dim(d["name"], _stored_targets(d["targets"]), tuple(d["train"]),
                                   tuple(d["discrete"]), tuple(d["test"]), tuple(d["stress"]))
                               for d in kw["dims"])
        return cls(**kw)


def _stored_targets(ts: Sequence[Any]) -> tuple[Target, ...]:
    return tuple(Target(t["kind"], tuple(t.get("names", ()))) for t in ts)


def paper_sizes(obs_dim: int) -> tuple[tuple[int, ...], tuple[int, ...], int]:
    """(SAC hidden layers, encoder hidden layers, embedding size) of the paper task nearest in
    observation size: CartPole's (obs 5) below 8, Hopper/Walker2d/HalfCheetah's (11-17) below 64, Ant's
    (105) below 200, Humanoid's (348) above (Table 3's SAC layers, Table 5's encoder and embedding)."""
    if obs_dim < 8:
        return (256, 256), (256, 256, 64), 2
    if obs_dim < 64:
        return (256, 256), (512, 512, 128), 4
    if obs_dim < 200:
        return (256, 256, 256), (512, 512, 128), 15
    return (256, 256, 256), (512, 512, 128), 30


NAME_CHARS = 32
"""Characters of a task's name: ``runs.env`` is VARCHAR(32), which PostgreSQL enforces and SQLite does not
(limits.TASK_NAME_CHARS; the envs package imports nothing of ours)."""


def check_gym_id(gym_id: str) -> None:
    """Refuse a ``gym_id`` that would run code nobody asked for: gymnasium's ``module:Env-v0`` form
    imports ``module`` (from the working directory, too) before making the env, so a task file, or a task
    spec stored in a database someone sent, could execute anything.  Only an id already registered with
    gymnasium is made; a user's own env comes in as an installed ``entry_point`` (docs/tasks.md)."""
    if ":" in gym_id:
        raise TaskError(f"gym_id {gym_id!r} names a module to import ({gym_id.partition(':')[0]!r}), which "
                        "would run its code; valid: a registered gymnasium id such as Hopper-v5, or your "
                        f"own env as an installed {ENTRY_POINT_GROUP} entry point (docs/tasks.md)")


# -- task files --------------------------------------------------------------------------------------------
_TOP = ("name", "description", "gym_id", "builtin", "entry_point", "max_episode_steps", "targets",
        "dims", "contexts", "sizes")
_CONTEXTS = ("train", "discrete", "test", "stress")
_DIM = ("name", "targets", *_CONTEXTS)
_DIM_CONTEXTS = ("points", "stress_pair", "pair_points")
"""[contexts] of a file with [[dims]] (each dim has its own sets)."""
_SIZES = ("hidden", "encoder_hidden", "latent")
_TARGET = ("kind", "names")


def _range(v: Any, where: str) -> tuple[float, float]:
    if (not isinstance(v, list) or len(v) != 2
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)):
        raise TaskError(f"{where} must be a range [low, high] of two numbers, got {v!r}")
    low, high = float(v[0]), float(v[1])
    if not (math.isfinite(low) and math.isfinite(high)) or not 0 < low < high:
        raise TaskError(f"{where} = {v!r} is empty or reversed; valid: [low, high] with 0 < low < high")
    return low, high


def _values(v: Any, where: str, inside: tuple[float, float]) -> tuple[float, ...]:
    if (not isinstance(v, list) or not v
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)):
        raise TaskError(f"{where} must be a non-empty list of kappa values, got {v!r}")
    vals = tuple(float(x) for x in v)
    bad = [x for x in vals if not (math.isfinite(x) and inside[0] <= x <= inside[1])]
    if bad:
        raise TaskError(f"{where}: {bad} outside the training range; valid: values in "
                        f"[{inside[0]}, {inside[1]}]")
    if len(set(vals)) != len(vals):
        raise TaskError(f"{where} lists a value more than once; give each once")
    return vals


def _sizes(v: Any, where: str) -> tuple[int, ...]:
    if (not isinstance(v, list) or not v
            or not all(isinstance(x, int) and not isinstance(x, bool) and 0 < x <= 65536 for x in v)):
        raise TaskError(f"{where} must be a non-empty list of layer widths in [1, 65536], got {v!r}")
    return tuple(v)


def _strict(d: Mapping[str, Any], valid: Sequence[str], where: str) -> None:
    unknown = sorted(set(d) - set(valid))
    if unknown:
        raise TaskError(f"{where}: unknown key(s) {unknown}; valid: {', '.join(valid)}")


TOML_MAX_BYTES = 1 << 20
"""Largest config, task or sweep file read (1 MiB; the repository's largest is a few KB)."""


def read_toml(p: Path, what: str, error: type[ValueError], suffix: str = "") -> dict[str, Any]:
    """The parsed TOML file ``p``, or ``error`` saying in one line why not (``what``: "task file",
    "config file", "sweep file"): missing, a directory, not a regular file (a FIFO would block the read
    forever, a device never end it), larger than TOML_MAX_BYTES, unreadable (a link loop too), not TOML.
    ``suffix`` is added to a TOML syntax error's message."""
    try:
        st = p.stat()  # follows links: a loop is an OSError (ELOOP) here, not a raw traceback later
        if stat.S_ISDIR(st.st_mode):
            raise IsADirectoryError
        if not stat.S_ISREG(st.st_mode):
            raise error(f"{what} {str(p)!r} is not a regular file (a pipe, device or socket); valid: a "
                        "TOML file")
        if st.st_size > TOML_MAX_BYTES:
            raise error(f"{what} {str(p)!r} has {st.st_size:,} bytes; valid: at most {TOML_MAX_BYTES:,}")
        return tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise error(f"{what} {str(p)!r} does not exist") from None
    except IsADirectoryError:
        raise error(f"{what} {str(p)!r} is a directory; valid: a TOML file") from None
    except OSError as e:  # unreadable (permissions, I/O error)
        raise error(f"{what} {str(p)!r} cannot be read ({e.strerror or e})") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise error(f"{what} {str(p)!r} is not valid TOML: {e}{suffix}") from None


def load_task_file(path: str | Path) -> TaskSpec:
    """Read and validate a task file (format: ``docs/tasks.md``); the model is built once to check the
    targets' names and to read the observation and action sizes.  Raises ``TaskError``."""
    p = Path(path)
    raw = read_toml(p, "task file", TaskError)
    try:
        return task_from_mapping(raw, default_name=p.stem)
    except TaskError as e:
        raise TaskError(f"{p}: {e}") from None


def task_from_mapping(raw: Mapping[str, Any], default_name: str) -> TaskSpec:
    """A validated ``TaskSpec`` from a task file's parsed TOML (``load_task_file``)."""
    _strict(raw, _TOP, "top level")
    name = raw.get("name", default_name)
    if not isinstance(name, str) or not name or not all(c.isalnum() or c in "-_." for c in name):
        raise TaskError(f"name must be 1+ characters of letters, digits, - _ ., got {name!r}")
    if len(name) > NAME_CHARS:
        raise TaskError(f"name {name!r} has {len(name)} characters; valid: at most {NAME_CHARS} (the "
                        "database's task column, on every backend)")
    if name in BUILTIN_NAMES:
        raise TaskError(f"name {name!r} is a built-in task's; choose another (built-in: "
                        f"{', '.join(BUILTIN_NAMES)})")
    kinds = [k for k in ("gym_id", "builtin", "entry_point") if k in raw]
    if len(kinds) != 1:
        raise TaskError("give exactly one of gym_id (a MuJoCo v5 id), builtin "
                        f"({', '.join(BUILTINS)}) or entry_point (a {ENTRY_POINT_GROUP} entry point)")
    for k in kinds:
        if not isinstance(raw[k], str) or not raw[k]:
            raise TaskError(f"{k} must be a non-empty string, got {raw[k]!r}")
    if "gym_id" in raw:
        check_gym_id(raw["gym_id"])
    cap = raw.get("max_episode_steps", 500)
    if isinstance(cap, bool) or not isinstance(cap, int) or not 1 <= cap <= 100_000:
        raise TaskError(f"max_episode_steps must be an integer in [1, 100000], got {cap!r}")

    ctx = raw.get("contexts", {})
    if not isinstance(ctx, Mapping):
        raise TaskError("[contexts] must be a table")
    if "dims" in raw:
        spec = _dims_task(raw, ctx, name, cap)
        return with_sizes(spec, raw.get("sizes", {}))
    targets = _targets(raw.get("targets"), "gym_id" in raw)
    _strict(ctx, _CONTEXTS, "[contexts]")
    train = _range(ctx["train"], "contexts.train") if "train" in ctx else TRAIN_RANGE
    test = _range(ctx["test"], "contexts.test") if "test" in ctx else TEST_RANGE
    stress = _range(ctx["stress"], "contexts.stress") if "stress" in ctx else STRESS_RANGE
    discrete = (_values(ctx["discrete"], "contexts.discrete", train) if "discrete" in ctx
                else default_discrete(train, raw.get("builtin") == "cartpole"))

    spec = TaskSpec(name=name, gym_id=raw.get("gym_id"), obs_dim=0, act_dim=0, context_dim=0,
                    hidden=(), targets=targets, discrete_train=discrete, max_episode_steps=cap,
                    builtin=raw.get("builtin", ""), entry_point=raw.get("entry_point", ""),
                    train_range=train, test_range=test, stress_range=stress, encoder_hidden=(),
                    latent=0)
    if spec.builtin and spec.builtin not in BUILTINS:
        raise TaskError(f"unknown builtin {spec.builtin!r}; valid: {', '.join(BUILTINS)}")
    spec = with_sizes(spec, raw.get("sizes", {}))
    return spec


def _dims_task(raw: Mapping[str, Any], ctx: Mapping[str, Any], name: str, cap: int) -> TaskSpec:
    """A task file with ``[[dims]]``: each dim its own targets and sets (``Dim``); [contexts] may list the
    discrete points, the pair of dims of the 2-D stress grid and its size."""
    if "targets" in raw:
        raise TaskError("with [[dims]], each dim lists its own targets; move the top-level [[targets]] "
                        "into the dims")
    builtin = raw.get("builtin", "")
    if "gym_id" not in raw and builtin != "cartpole":
        raise TaskError("[[dims]] apply to gym_id (MuJoCo) tasks and builtin = \"cartpole\"; an "
                        "entry_point or other builtin task has one kappa (its own set_kappa)")
    v = raw["dims"]
    if not isinstance(v, list) or not v or not all(isinstance(d, Mapping) for d in v):
        raise TaskError("dims must be [[dims]] tables, each with a name (and targets for a gym_id task)")
    if len(v) > MAX_DIMS:
        raise TaskError(f"{len(v)} dims; valid: at most {MAX_DIMS}")
    _strict(ctx, _DIM_CONTEXTS, "[contexts] (with [[dims]]: each dim has its own train, discrete, test "
                                "and stress)")
    dims: list[Dim] = []
    for i, d in enumerate(v):
        where = f"dims[{i}]"
        _strict(d, _DIM, where)
        dname = d.get("name")
        if not isinstance(dname, str) or not dname or not all(c.isalnum() or c in "-_" for c in dname) \
                or len(dname) > 24:
            raise TaskError(f"{where}.name must be 1-24 characters of letters, digits, - _, got {dname!r}")
        if dname in [x.name for x in dims]:
            raise TaskError(f"{where}: dim name {dname!r} is used twice; give each dim its own name")
        where = f"dims[{i}] ({dname})"
        if builtin == "cartpole":
            if dname not in CARTPOLE_PARAMS:
                raise TaskError(f"{where}: a cartpole dim is named by the parameter it scales; valid: "
                                f"{', '.join(CARTPOLE_PARAMS)}")
            if "targets" in d:
                raise TaskError(f"{where}: a cartpole dim scales its named parameter and takes no targets")
            targets: tuple[Target, ...] = ()
        else:
            if "targets" not in d:
                raise TaskError(f"{where} has no targets; valid: targets = [{{kind = \"body_mass\", "
                                f"names = [\"torso\"]}}], kinds {', '.join(TARGET_KINDS)}")
            try:
                targets = _targets(d["targets"], True)
            except TaskError as e:
                raise TaskError(f"{where}: {e}") from None
        train = _range(d["train"], f"{where}.train") if "train" in d else TRAIN_RANGE
        discrete = (_values(d["discrete"], f"{where}.discrete", train) if "discrete" in d
                    else default_discrete(train, False))
        dims.append(Dim(dname, targets,
                        train, discrete,
                        _range(d["test"], f"{where}.test") if "test" in d else TEST_RANGE,
                        _range(d["stress"], f"{where}.stress") if "stress" in d else STRESS_RANGE))
    seen: dict[tuple[str, str], str] = {}
    for dim in dims:
        for t in dim.targets:
            for n in t.names or ("",):
                if (t.kind, n) in seen:
                    raise TaskError(f"dims {seen[t.kind, n]!r} and {dim.name!r} both scale {t.kind} "
                                    f"{n or '(the vector)'}; each field may belong to one dim")
                seen[t.kind, n] = dim.name
    points: tuple[tuple[float, ...], ...] = ()
    if "points" in ctx:
        points = _points(ctx["points"], dims)
    else:
        n = math.prod(len(dim.discrete) for dim in dims)
        if n > MAX_CONTEXT_POINTS:
            raise TaskError(f"the dims' discrete values make {n:,} points (their product); valid: at most "
                            f"{MAX_CONTEXT_POINTS:,} (one cell, instance or replay buffer each): list "
                            "fewer discrete values per dim, or the points themselves in [contexts] points")
    pair: tuple[str, ...] = ()
    if "stress_pair" in ctx:
        pair = tuple(ctx["stress_pair"]) if isinstance(ctx["stress_pair"], list) else ()
        names = [dim.name for dim in dims]
        if len(pair) != 2 or len(set(pair)) != 2 or not all(x in names for x in pair):
            raise TaskError(f"contexts.stress_pair must name two different dims, got "
                            f"{ctx['stress_pair']!r}; valid names: {', '.join(names)}")
    pair_points = ctx.get("pair_points", PAIR_POINTS)
    if isinstance(pair_points, bool) or not isinstance(pair_points, int) \
            or not 2 <= pair_points <= MAX_PAIR_POINTS:
        raise TaskError(f"contexts.pair_points must be an integer in [2, {MAX_PAIR_POINTS}], got "
                        f"{pair_points!r}")
    spec = TaskSpec(name=name, gym_id=raw.get("gym_id"), obs_dim=0, act_dim=0, context_dim=0, hidden=(),
                    targets=tuple(t for dim in dims for t in dim.targets), discrete_train=(),
                    max_episode_steps=cap, builtin=builtin, train_range=dims[0].train,
                    test_range=dims[0].test, stress_range=dims[0].stress, encoder_hidden=(), latent=0,
                    dims=tuple(dims), points=points, stress_pair=pair, pair_points=pair_points)
    if spec.builtin and spec.builtin not in BUILTINS:
        raise TaskError(f"unknown builtin {spec.builtin!r}; valid: {', '.join(BUILTINS)}")
    return spec


def _points(v: Any, dims: Sequence[Dim]) -> tuple[tuple[float, ...], ...]:
    d = len(dims)
    if (not isinstance(v, list) or not v or not all(
            isinstance(p, list) and len(p) == d
            and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in p) for p in v)):
        raise TaskError(f"contexts.points must be a non-empty list of points of {d} numbers each (one per "
                        f"dim: {', '.join(x.name for x in dims)}), got {v!r}")
    if len(v) > MAX_CONTEXT_POINTS:
        raise TaskError(f"contexts.points lists {len(v):,} points; valid: at most {MAX_CONTEXT_POINTS:,}")
    pts = tuple(tuple(float(x) for x in p) for p in v)
    for p in pts:
        out = [f"{dim.name} = {x:g} not in [{dim.train[0]:g}, {dim.train[1]:g}]"
               for dim, x in zip(dims, p, strict=True)
               if not (math.isfinite(x) and dim.train[0] <= x <= dim.train[1])]
        if out:
            raise TaskError(f"contexts.points: {list(p)} is outside the training box ({'; '.join(out)})")
    if len(set(pts)) != len(pts):
        raise TaskError("contexts.points lists a point more than once; give each once")
    return pts


def _targets(v: Any, mujoco: bool) -> tuple[Target, ...]:
    if not mujoco:
        if v is not None:
            raise TaskError("targets apply to gym_id (MuJoCo) tasks only; a builtin or entry_point task "
                            "scales what its own set_kappa scales")
        return ()
    if not isinstance(v, list) or not v or not all(isinstance(t, Mapping) for t in v):
        raise TaskError("a gym_id task needs [[targets]] tables, e.g. [[targets]] kind = \"body_mass\" "
                        f"names = [\"torso\"]; valid kinds: {', '.join(TARGET_KINDS)}")
    out = []
    for i, t in enumerate(v):
        _strict(t, _TARGET, f"targets[{i}]")
        kind = t.get("kind")
        if kind not in TARGET_KINDS:
            raise TaskError(f"targets[{i}].kind = {kind!r} is unknown; valid: {', '.join(TARGET_KINDS)}")
        names = t.get("names", [])
        if not isinstance(names, list) or not all(isinstance(n, str) and n for n in names):
            raise TaskError(f"targets[{i}].names must be a list of MuJoCo names, got {names!r}")
        if kind == "gravity" and names:
            raise TaskError(f"targets[{i}]: gravity takes no names (it scales the whole vector)")
        if kind != "gravity" and not names:
            raise TaskError(f"targets[{i}]: {kind} needs names = [...] of the elements to scale")
        if len(set(names)) != len(names):
            raise TaskError(f"targets[{i}].names lists a name more than once; give each once")
        out.append(Target(kind, tuple(names)))
    if len({t.kind for t in out}) != len(out):
        raise TaskError("each target kind may appear once; list all its names in one [[targets]] table")
    return tuple(out)


def default_discrete(train: tuple[float, float], cartpole: bool) -> tuple[float, ...]:
    """The discrete training set when a file gives none: the paper's set for the paper's range (8 values
    for CartPole, 4 for MuJoCo, Table 5), otherwise as many values evenly over ``train``."""
    if train == TRAIN_RANGE:
        return CARTPOLE_DISCRETE if cartpole else MUJOCO_DISCRETE
    return tuple(float(k) for k in np.linspace(train[0], train[1], 8 if cartpole else 4))


def with_sizes(spec: TaskSpec, sizes: Any) -> TaskSpec:
    """Build the env once (which validates the targets' names) to read its sizes, and fill the network
    sizes from ``sizes`` (a task file's [sizes]) or the paper's rule (``paper_sizes``)."""
    if not isinstance(sizes, Mapping):
        raise TaskError("[sizes] must be a table")
    _strict(sizes, _SIZES, "[sizes]")
    try:
        env = build_env(dataclasses.replace(spec, hidden=(1,), encoder_hidden=(1,), latent=1), 1.0)
    except ValueError as e:  # a target's unknown name (the model's own lookup), or a TaskError
        raise TaskError(str(e)) from None
    try:
        obs, _ = env.reset(seed=0)
        obs_dim, act_dim = int(obs.shape[0]), int(env.action_space.shape[0])
        context_dim = int(env.context.shape[0])
    finally:
        env.close()
    hidden, enc, latent = paper_sizes(obs_dim)
    if "latent" in sizes:
        latent = sizes["latent"]
        if isinstance(latent, bool) or not isinstance(latent, int) or not 1 <= latent <= 1024:
            raise TaskError(f"sizes.latent must be an integer in [1, 1024], got {latent!r}")
    return dataclasses.replace(
        spec, obs_dim=obs_dim, act_dim=act_dim, context_dim=context_dim,
        hidden=_sizes(sizes["hidden"], "sizes.hidden") if "hidden" in sizes else hidden,
        encoder_hidden=(_sizes(sizes["encoder_hidden"], "sizes.encoder_hidden")
                        if "encoder_hidden" in sizes else enc),
        latent=latent)


# -- entry points --------------------------------------------------------------------------------------------
def entry_point_names() -> list[str]:
    return sorted({ep.name for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)})


def load_factory(name: str) -> Callable[..., Any]:
    """The factory of entry point ``name`` of ``bcpo_cli.tasks``."""
    eps = [ep for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP) if ep.name == name]
    if not eps:
        valid = entry_point_names()
        raise TaskError(f"no {ENTRY_POINT_GROUP} entry point {name!r}; installed: "
                        f"{', '.join(valid) if valid else 'none'}")
    try:  # a third party's module: whatever it raises on import (or a sys.exit) is its error, said so
        factory = eps[0].load()
    except (Exception, SystemExit) as e:
        raise TaskError(f"entry point {name!r} ({eps[0].value}) could not be loaded: "
                        f"{type(e).__name__}: {_one_line(e)}") from None
    if not callable(factory):
        raise TaskError(f"entry point {name!r} ({eps[0].value}) is not callable; it must be a factory "
                        "(kappa, max_episode_steps) -> gymnasium.Env")
    return factory


def entry_point_task(name: str) -> TaskSpec:
    """A ``bcpo_cli.tasks`` entry point as a task with the paper's context sets and sizes."""
    if name in BUILTIN_NAMES:
        raise TaskError(f"entry point {name!r} has a built-in task's name; rename it")
    spec = TaskSpec(name=name, gym_id=None, obs_dim=0, act_dim=0, context_dim=0, hidden=(), targets=(),
                    discrete_train=MUJOCO_DISCRETE, entry_point=name, encoder_hidden=(), latent=0)
    return with_sizes(spec, {})


# -- building --------------------------------------------------------------------------------------------
def build_env(spec: TaskSpec, kappa: float | Sequence[float] = 1.0, *,
              bodies: Sequence[str] | None = None, max_episode_steps: int | None = None) -> Any:
    """The gymnasium env of ``spec`` at ``kappa`` (``bodies`` overrides the body-mass target's names).  A
    task with dims takes a point (one scale per dim) or one number, which scales every dim."""
    import gymnasium as gym

    from .cartpole import ContextualCartPole
    from .mujoco_mass import ScaledMujocoEnv, ScaledPendulum, model_warnings

    horizon = max_episode_steps or spec.max_episode_steps
    if bodies is not None and spec.dims:
        raise TaskError(f"{spec.name} has [[dims]]: each dim names its own bodies, so env.scaled_bodies "
                        "does not apply")
    if spec.builtin == "cartpole":
        return ContextualCartPole(kappa, max_episode_steps=horizon,
                                  params=tuple(d.name for d in spec.dims))
    if spec.entry_point:
        return _entry_point_env(spec.entry_point, kappa, horizon)
    if spec.builtin == "pendulum":
        return ScaledPendulum(gym.make("Pendulum-v1", max_episode_steps=horizon,
                                       disable_env_checker=True), kappa)
    assert spec.gym_id is not None
    check_gym_id(spec.gym_id)  # a spec read back from a database is checked here, before any import
    try:
        with model_warnings():
            base = gym.make(spec.gym_id, max_episode_steps=horizon, disable_env_checker=True)
    except gym.error.Error as e:
        mujoco_ids = sorted(k for k, v in gym.registry.items()
                            if k.endswith("-v5") and "mujoco" in str(v.entry_point))
        raise TaskError(f"gym_id {spec.gym_id!r} cannot be made ({e}); valid MuJoCo ids: "
                        f"{', '.join(mujoco_ids)}") from None
    if not hasattr(base.unwrapped, "model"):
        base.close()
        raise TaskError(f"gym_id {spec.gym_id!r} is not a MuJoCo env; targets scale MuJoCo models "
                        f"(for others use builtin = one of {', '.join(BUILTINS)} or an entry_point)")
    targets = spec.targets
    if bodies is not None:
        if not spec.default_bodies:
            raise TaskError(f"{spec.name} scales no body mass, so env.scaled_bodies does not apply")
        targets = tuple(Target(t.kind, tuple(bodies)) if t.kind == "body_mass" else t for t in targets)
    return ScaledMujocoEnv(base, targets, kappa, dims=tuple(d.targets for d in spec.dims))


def _one_line(e: BaseException) -> str:
    return (str(e).strip().splitlines() or [""])[0][:300]


def _entry_point_env(name: str, kappa: float, horizon: int | None) -> Any:
    """The env entry point ``name`` makes at ``kappa``, checked to be what training needs: made without
    raising or exiting, with ``set_kappa``/``context``/``reset``/``step``, a continuous (Box) action space
    and a flat Box observation space (SAC acts in [-1, 1]^n and its networks take one vector)."""
    from gymnasium import spaces

    factory = load_factory(name)
    try:
        env = factory(kappa=kappa, max_episode_steps=horizon)
    except (Exception, SystemExit) as e:
        raise TaskError(f"entry point {name!r} raised {type(e).__name__} when called as "
                        f"factory(kappa={kappa}, max_episode_steps={horizon}): {_one_line(e)}") from None
    missing = [a for a in ("set_kappa", "context", "reset", "step", "action_space", "observation_space")
               if not hasattr(env, a)]
    if missing:
        raise TaskError(f"entry point {name!r} returned {type(env).__name__}, without {missing}; a "
                        "contextual task is a gymnasium.Env with set_kappa(k) and a context property "
                        "(docs/tasks.md)")
    if not isinstance(env.action_space, spaces.Box):
        raise TaskError(f"entry point {name!r}'s env has action space {env.action_space}; valid: a "
                        "continuous gymnasium.spaces.Box (SAC's actions; a discrete task needs a wrapper)")
    if not isinstance(env.observation_space, spaces.Box) or len(env.observation_space.shape) != 1:
        raise TaskError(f"entry point {name!r}'s env has observation space {env.observation_space}; valid: "
                        "a one-dimensional gymnasium.spaces.Box")
    return env


BUILTIN_NAMES: tuple[str, ...] = ("cartpole", "hopper", "walker2d", "halfcheetah", "ant", "humanoid",
                                  "pendulum")
"""The names of the built-in tasks (``bcpo_cli.envs.TASKS``); a file or entry point may not reuse one."""
