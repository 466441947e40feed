"""Scaled MuJoCo tasks: gymnasium v5 models whose chosen bodies weigh ``kappa`` x nominal (the paper's), or
whose friction, gravity, damping or gear kappa scales (a task file's ``targets``, ``envs.tasks``).

The paper (Sec. 7.1, Fig. 3) varies "a global kappa on only the red-highlighted links in each agent (e.g.
torso for HalfCheetah)".  Before each reset we assign ``body_mass`` and ``body_inertia`` of the scaled
bodies from a saved nominal copy (so scales never compound) and call ``mujoco.mj_setConst``; without it
``body_subtreemass``, ``dof_invweight0`` and ``actuator_acc0`` stay at their nominal values and the
solver's regularisation disagrees with the new masses.  ``mj_setConst`` works at ``qpos0`` and overwrites
``mjData``, hence "before reset".  Inertia is scaled with the mass (uniform density scaling).
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from .targets import Target

_KINDS: dict[str, tuple[str, Any, str]] = {
    # kind: (mjModel fields it scales, the object type its names are looked up in, plural for messages)
    "body_mass": ("body_mass body_inertia", mujoco.mjtObj.mjOBJ_BODY, "bodies"),
    "geom_friction": ("geom_friction", mujoco.mjtObj.mjOBJ_GEOM, "geoms"),
    "gravity": ("", None, ""),
    "joint_damping": ("dof_damping", mujoco.mjtObj.mjOBJ_JOINT, "joints"),
    "actuator_gear": ("actuator_gear", mujoco.mjtObj.mjOBJ_ACTUATOR, "actuators"),
}


class MujocoWarning(UserWarning):
    """A warning MuJoCo raised while compiling a task's model (see ``model_warnings``)."""


# gymnasium's own half_cheetah.xml sets <compiler settotalmass="14">, which MuJoCo 4 deprecates.  MuJoCo's
# default handler prints that on stdout and appends it to MUJOCO_LOG.TXT in the working directory, so
# every HalfCheetah run left a log file in the user's directory, for an asset the user did not write.
_DROPPED = ("compiler attribute 'settotalmass' is deprecated",)


@contextmanager
def model_warnings() -> Iterator[None]:
    """While a model compiles: MuJoCo's warnings become Python ``MujocoWarning``s (shown, filterable,
    and no MUJOCO_LOG.TXT), except gymnasium's own settotalmass deprecation, which is dropped."""
    got: list[str] = []
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(got.append)
    try:
        yield
    finally:
        mujoco.set_mju_user_warning(previous)
        for message in got:
            if not message.startswith(_DROPPED):
                warnings.warn(f"MuJoCo: {message}", MujocoWarning, stacklevel=3)


def _names(model: Any, obj: Any, n: int) -> list[str]:
    return [mujoco.mj_id2name(model, obj, i) or "" for i in range(n)]


def _rows(model: Any, kind: str, names: Sequence[str]) -> np.ndarray:
    """The rows of ``kind``'s field(s) that ``names`` select, or ValueError listing the valid names."""
    _, obj, plural = _KINDS[kind]
    if kind == "body_mass":
        valid = _names(model, obj, model.nbody)[1:]  # body 0 is the world
    elif kind == "geom_friction":
        valid = _names(model, obj, model.ngeom)
    elif kind == "joint_damping":
        valid = _names(model, obj, model.njnt)
    else:  # actuators, also by the joint they drive (gymnasium's Hopper and Ant leave them unnamed)
        acts = _names(model, obj, model.nu)
        joints = _names(model, mujoco.mjtObj.mjOBJ_JOINT, model.njnt)
        by_joint = {joints[model.actuator_trnid[i, 0]]: i for i in range(model.nu)
                    if model.actuator_trntype[i] == mujoco.mjtTrn.mjTRN_JOINT}
        valid = [a for a in acts if a] + [j for j in by_joint if j and j not in acts]
    unknown = [n for n in names if n not in valid]
    if unknown:
        raise ValueError(f"unknown {plural} {unknown}; this model has {[v for v in valid if v]}")
    if kind == "actuator_gear":
        ids = [acts.index(n) if n in acts else by_joint[n] for n in names]
    else:
        ids = [mujoco.mj_name2id(model, obj, n) for n in names]
    if kind == "joint_damping":  # every degree of freedom of each joint (6 for a free joint, 3 ball)
        return np.flatnonzero(np.isin(model.dof_jntid, ids))
    return np.array(ids, dtype=int)


class ScaledMujocoEnv(gym.Wrapper):
    """Wrap a gymnasium MuJoCo env so that ``set_kappa`` scales ``targets`` before the next reset.

    Each target (``bcpo_cli.envs.targets.Target``) multiplies one kind of model field of its named elements
    by kappa, all from a saved nominal copy; several targets scale together (one kappa).  With ``dims``
    (one tuple of targets per context dimension, a task file's ``[[dims]]``) each dimension's targets
    scale by its own entry of the context point, and ``context`` is that point; no element may belong to
    two dims (the task file refuses it), so each field is nominal x its one dim's scale."""

    def __init__(self, env: gym.Env, targets: Sequence[Any], kappa: float | Sequence[float] = 1.0,
                 dims: Sequence[Sequence[Any]] = ()) -> None:
        super().__init__(env)
        model = env.unwrapped.model  # type: ignore[attr-defined]
        self.dims = tuple(tuple(g) for g in dims)
        self.targets = tuple(t for g in self.dims for t in g) if self.dims else tuple(targets)
        groups = self.dims or (self.targets,)
        self._groups = [[(t.kind, None if t.kind == "gravity" else _rows(model, t.kind, t.names))
                         for t in g] for g in groups]
        """Per dimension: (kind, the rows of its field(s) it scales) of each of its targets."""
        self._nominal = {f: getattr(model, f).copy() for t in self.targets
                         for f in _KINDS[t.kind][0].split()}
        self._gravity0 = model.opt.gravity.copy()
        self.scales = np.ones(len(groups))
        self.set_kappa(kappa)

    @property
    def bodies(self) -> tuple[str, ...]:
        return next((t.names for t in self.targets if t.kind == "body_mass"), ())

    def set_kappa(self, kappa: float | Sequence[float]) -> None:
        """Choose the scale applied at the next ``reset``: one number, or (with ``dims``) a point of one
        scale per dimension (a number then scales every dimension)."""
        if self.dims:
            scales = np.broadcast_to(np.asarray(kappa, dtype=float), self.scales.shape).copy()
            if not (scales > 0).all():
                raise ValueError(f"every scale must be > 0, got {scales.tolist()}")
            self.scales, self.kappa = scales, tuple(scales.tolist())
        else:
            if not kappa > 0:  # type: ignore[operator]
                raise ValueError(f"kappa must be > 0, got {kappa}")
            self.kappa = float(kappa)  # type: ignore[arg-type]
            self.scales = np.array([self.kappa])
        self._pending = True

    @property
    def context(self) -> np.ndarray:
        return self.scales.copy()

    def _apply(self) -> None:
        model = self.env.unwrapped.model  # type: ignore[attr-defined]
        data = self.env.unwrapped.data  # type: ignore[attr-defined]
        for f, nominal in self._nominal.items():
            getattr(model, f)[:] = nominal
        model.opt.gravity[:] = self._gravity0
        for group, scale in zip(self._groups, self.scales.tolist(), strict=True):
            for kind, rows in group:
                if kind == "gravity":
                    model.opt.gravity[:] = self._gravity0 * scale
                    continue
                for f in _KINDS[kind][0].split():
                    getattr(model, f)[rows] = self._nominal[f][rows] * scale
        # Masses, gears and damping enter body_subtreemass, dof_invweight0 and actuator_acc0, which only
        # mj_setConst recomputes (at qpos0, overwriting mjData: hence before reset).
        mujoco.mj_setConst(model, data)
        self._pending = False

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        if options and "kappa" in options:
            self.set_kappa(options["kappa"])
        if self._pending:
            self._apply()
        return self.env.reset(seed=seed)


class MassScaledEnv(ScaledMujocoEnv):
    """The paper's tasks: ``bodies`` (the torso, Sec. 7.1 Fig. 3) weigh ``kappa`` x nominal."""

    def __init__(self, env: gym.Env, bodies: Sequence[str], kappa: float = 1.0) -> None:
        super().__init__(env, (Target("body_mass", tuple(bodies)),), kappa)


class ScaledPendulum(gym.Wrapper):
    """gymnasium ``Pendulum-v1`` with its mass ``m`` scaled by kappa: a sanity-check task, not the paper's."""

    def __init__(self, env: gym.Env, kappa: float = 1.0) -> None:
        super().__init__(env)
        self._m0 = float(env.unwrapped.m)  # type: ignore[attr-defined]
        self.set_kappa(kappa)

    def set_kappa(self, kappa: float) -> None:
        if not kappa > 0:
            raise ValueError(f"kappa must be > 0, got {kappa}")
        self.kappa = float(kappa)
        self.env.unwrapped.m = self._m0 * self.kappa  # type: ignore[attr-defined]

    @property
    def context(self) -> np.ndarray:
        return np.array([self.kappa])

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        if options and "kappa" in options:
            self.set_kappa(options["kappa"])
        return self.env.reset(seed=seed)
