"""``bcpo task check``: proof that a task's context takes effect, and takes the effect it names.

Contextual-RL users report contexts that silently do nothing or the wrong thing (CARL #126 and #137;
brax #446: randomisation drawn once when the env is wrapped, not per episode; CARL's Brax friction set in
one column only).  For a task's context at each end of its stress range (a task with dims: each dim at
its own stress ends, the other dims nominal, one row per dim) this measures:

1. **Fields** (MuJoCo tasks): every field the targets scale, and what MuJoCo derives from them at
   ``mj_setConst`` (subtree masses, inverse weights, actuator acceleration), against a model compiled
   from the task's XML with the same elements edited by hand in an ``mujoco.MjSpec`` (a body's mass
   through its geoms' density or mass, as uniform density scales mass and inertia together; a geom's
   friction; a joint's damping; an actuator's gear; gravity): the largest absolute difference, which
   must be at most ``FIELD_TOL``.  A non-MuJoCo task has no such model (n/a); its resets are checked on
   its context vector.
2. **Resets**: the fields after ``set_kappa(a)``, reset, ``set_kappa(b)``, reset, reset are nominal × a,
   then nominal × b twice (no compounding across resets, a new context at each): largest difference.
3. **Dynamics**: the same actions from the same start (env seed) at κ = 1 and at each end: the largest
   distance between the two observation sequences over ``STEPS`` steps (or until either episode ends),
   which must exceed ``DIVERGENCE_MIN``: a context that changes no trajectory (the friction of a geom
   that never touches anything) does nothing.

Imports nothing of bcpo-cli outside ``envs``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .targets import Target
from .tasks import TaskError, TaskSpec, build_env

FIELD_TOL = 1e-9
"""Largest absolute difference allowed between a scaled field and the hand-edited model's."""
DIVERGENCE_MIN = 1e-6
"""A context end whose observations stay within this distance of κ = 1's changes nothing."""
STEPS = 200
"""Steps of the dynamics check (fewer when an episode ends first)."""
DERIVED = ("body_subtreemass", "dof_invweight0", "body_invweight0", "actuator_acc0")
"""Fields MuJoCo computes from the scaled ones (mj_setConst), compared too."""
_FIELDS = {"body_mass": ("body_mass", "body_inertia"), "geom_friction": ("geom_friction",),
           "joint_damping": ("dof_damping",), "actuator_gear": ("actuator_gear",), "gravity": ()}


@dataclass(frozen=True)
class DimCheck:
    """What ``check_task`` measured for one context dimension."""

    name: str
    what: str
    ends: tuple[float, float]
    field_error: float
    """Largest |scaled - hand-edited| over the fields (nan: the task has no MuJoCo model)."""
    reset_error: float
    divergence: tuple[float, float]
    """Largest observation distance from κ = 1's trajectory at each end."""
    steps: int

    @property
    def fields_ok(self) -> bool:
        return math.isnan(self.field_error) or self.field_error <= FIELD_TOL

    @property
    def takes_effect(self) -> bool:
        return min(self.divergence) > DIVERGENCE_MIN

    @property
    def resets_ok(self) -> bool:
        return self.reset_error <= FIELD_TOL

    @property
    def ok(self) -> bool:
        return self.fields_ok and self.resets_ok and self.takes_effect


def _model(env: Any) -> Any:
    return getattr(env.unwrapped, "model", None)


def _snapshot(env: Any) -> dict[str, np.ndarray]:
    """Every field a context may scale, as copies (MuJoCo), or a non-MuJoCo env's own parameters."""
    model = _model(env)
    if model is None:
        return {"context": np.asarray(env.context, dtype=float).copy()}
    return _model_fields(model)


def _model_fields(model: Any) -> dict[str, np.ndarray]:
    """Copies of every field a target scales, the derived ones and gravity, of an ``mjModel``."""
    out = {f: np.array(getattr(model, f)) for fs in _FIELDS.values() for f in fs}
    out.update({f: np.array(getattr(model, f)) for f in DERIVED})
    out["gravity"] = np.array(model.opt.gravity)
    return out


def _diff(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> float:
    return max(float(np.abs(a[k] - b[k]).max()) if a[k].size else 0.0 for k in a)


def _at(env: Any, kappa: Any, seed: int = 0) -> Any:
    env.set_kappa(kappa)
    return env.reset(seed=seed)[0]


def reference_fields(targets: Sequence[Target], env: Any, kappa: float) -> dict[str, np.ndarray]:
    """The fields of a model compiled from the task's XML with every target edited by hand (x kappa)."""
    import mujoco

    s = mujoco.MjSpec.from_file(env.unwrapped.fullpath)
    for t in targets:
        if t.kind == "gravity":
            s.option.gravity = np.array(s.option.gravity) * kappa
        for name in t.names:
            if t.kind == "body_mass":
                body = s.body(name)
                if body.explicitinertial:
                    body.mass *= kappa
                    body.inertia = np.array(body.inertia) * kappa
                for g in body.geoms:  # uniform density: mass and inertia scale together
                    if np.isfinite(g.mass) and g.mass > 0:
                        g.mass *= kappa
                    else:
                        g.density *= kappa
            elif t.kind == "geom_friction":
                s.geom(name).friction = np.array(s.geom(name).friction) * kappa
            elif t.kind == "joint_damping":
                s.joint(name).damping = np.array(s.joint(name).damping) * kappa
            elif t.kind == "actuator_gear":
                acts = [a for a in s.actuators if a.name == name] or [a for a in s.actuators
                                                                      if a.target == name]
                for a in acts:
                    a.gear = np.array(a.gear) * kappa
    return _model_fields(s.compile())


def _trajectory(env: Any, kappa: Any, actions: np.ndarray) -> np.ndarray:
    obs = [np.asarray(_at(env, kappa), dtype=float)]
    for a in actions:
        o, _, term, trunc, _ = env.step(a)
        obs.append(np.asarray(o, dtype=float))
        if term or trunc:
            break
    return np.stack(obs)


def check_task(spec: TaskSpec, steps: int = STEPS) -> list[DimCheck]:
    """Fields, resets and dynamics of ``spec``'s context at its stress ends, one row per dimension (a
    task with dims: each dim at its own stress ends, the others nominal); ``steps = 0`` skips the
    dynamics (``divergence`` nan), as ``bcpo train`` does before a file task."""
    env = build_env(spec)
    try:
        return [_check_dim(spec, env, j, steps) for j in (range(len(spec.dims)) if spec.dims else [None])]
    finally:
        env.close()


def _check_dim(spec: TaskSpec, env: Any, j: int | None, steps: int) -> DimCheck:
    """One row of ``check_task``: dimension ``j`` of a task with dims, or (None) the task's one kappa."""
    dim = spec.dims[j] if j is not None else None
    name, targets = (dim.name, dim.targets) if dim else ("kappa", spec.targets)
    lo, hi = dim.stress if dim else spec.stress_range

    def point(k: float) -> Any:  # the context with this dimension at k, every other one nominal
        if j is None:
            return k
        p = [1.0] * len(spec.dims)
        p[j] = k
        return tuple(p)

    mujoco_task = _model(env) is not None and bool(targets)
    # 1. fields against the hand-edited model (a non-MuJoCo task has none: n/a)
    _at(env, 1.0)
    nominal = _snapshot(env)
    errors = []
    for k in (lo, hi):
        _at(env, point(k))
        if mujoco_task:
            errors.append(_diff(_snapshot(env), reference_fields(targets, env, k)))
    field_error = max(errors) if errors else float("nan")
    # 2. resets: no compounding, a new context at each reset
    _at(env, point(lo))
    after_a = _snapshot(env)
    _at(env, point(hi))
    after_b = _snapshot(env)
    env.reset(seed=1)
    again = _snapshot(env)

    def want(k: float) -> dict[str, np.ndarray]:  # the hand-edited model's fields, else nominal x point
        if mujoco_task:
            return reference_fields(targets, env, k)
        return {"context": nominal["context"] * np.asarray(point(k))}

    want_b = want(hi)
    reset_error = max(_diff(after_a, want(lo)), _diff(after_b, want_b), _diff(again, want_b))
    what = _what(spec, targets, dim.name if dim else "")
    if steps == 0:
        return DimCheck(name, what, (lo, hi), field_error, reset_error, (math.nan, math.nan), 0)
    # 3. dynamics: the same actions from the same start at the nominal context and at each end
    rng = np.random.default_rng(0)
    space = env.action_space
    actions = rng.uniform(space.low, space.high, size=(steps, *space.shape)).astype(space.dtype)
    base = _trajectory(env, 1.0, actions)
    div = []
    for k in (lo, hi):
        other = _trajectory(env, point(k), actions)
        n = min(len(base), len(other))
        div.append(float(np.linalg.norm(base[:n] - other[:n], axis=1).max()))
    return DimCheck(name, what, (lo, hi), field_error, reset_error, (div[0], div[1]), len(base) - 1)


def _what(spec: TaskSpec, targets: Sequence[Target], param: str = "") -> str:
    if targets:
        return "; ".join(f"{t.kind} {', '.join(t.names) or '(vector)'}" for t in targets)
    if param:  # a built-in model's own parameter (a cartpole dim)
        return f"{spec.builtin} {param}"
    return spec.builtin or spec.entry_point or spec.name


def check_context(spec: TaskSpec) -> None:
    """Checks 1 and 2 (fields, resets) of ``spec``, raising ``TaskError`` naming what fails: ``bcpo train``
    runs them before it trains a file task or an entry point (a context that scales the wrong field or
    compounds across resets would train on dynamics other than the ones it names)."""
    for r in check_task(spec, steps=0):
        if not r.fields_ok:
            raise TaskError(f"task {spec.name}: its context {r.name} ({r.what}) does not scale the fields "
                            f"a hand-edited model has (largest difference {r.field_error:.3g}); "
                            f"`bcpo task check` shows the measurement")
        if not r.resets_ok:
            raise TaskError(f"task {spec.name}: after a reset its context {r.name} leaves fields other than "
                            f"the context's (largest difference {r.reset_error:.3g}: compounding across "
                            "resets, or not applied at reset); `bcpo task check` shows the measurement")
