"""Mass-scaled MuJoCo tasks: gymnasium v5 locomotion envs whose chosen bodies weigh ``kappa`` x nominal.

The paper (Sec. 7.1, Fig. 3) varies "a global kappa on only the red-highlighted links in each agent (e.g.
torso for HalfCheetah)".  Before each reset we assign ``body_mass`` and ``body_inertia`` of the scaled
bodies from a saved nominal copy (so scales never compound) and call ``mujoco.mj_setConst``; without it
``body_subtreemass``, ``dof_invweight0`` and ``actuator_acc0`` stay at their nominal values and the
solver's regularisation disagrees with the new masses.  ``mj_setConst`` works at ``qpos0`` and overwrites
``mjData``, hence "before reset".  Inertia is scaled with the mass (uniform density scaling).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np


class MassScaledEnv(gym.Wrapper):
    """Wrap a gymnasium MuJoCo env so that ``set_kappa`` rescales ``bodies`` before the next reset."""

    def __init__(self, env: gym.Env, bodies: Sequence[str], kappa: float = 1.0) -> None:
        super().__init__(env)
        model = env.unwrapped.model  # type: ignore[attr-defined]
        names = [model.body(i).name for i in range(model.nbody)]
        unknown = [b for b in bodies if b not in names]
        if unknown:
            raise ValueError(f"unknown bodies {unknown}; this model has {names[1:]}")
        self.bodies = tuple(bodies)
        self._ids = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in bodies])
        self._mass0 = model.body_mass.copy()
        self._inertia0 = model.body_inertia.copy()
        self.kappa = float(kappa)
        self._pending = True

    def set_kappa(self, kappa: float) -> None:
        """Choose the mass scale applied at the next ``reset``."""
        if not kappa > 0:
            raise ValueError(f"kappa must be > 0, got {kappa}")
        self.kappa = float(kappa)
        self._pending = True

    @property
    def context(self) -> np.ndarray:
        return np.array([self.kappa])

    def _apply(self) -> None:
        model = self.env.unwrapped.model  # type: ignore[attr-defined]
        data = self.env.unwrapped.data  # type: ignore[attr-defined]
        model.body_mass[:] = self._mass0
        model.body_inertia[:] = self._inertia0
        model.body_mass[self._ids] = self._mass0[self._ids] * self.kappa
        model.body_inertia[self._ids] = self._inertia0[self._ids] * self.kappa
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
