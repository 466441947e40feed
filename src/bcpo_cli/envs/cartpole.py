"""A continuous CartPole with a 3-D physical context (pole mass, pole length, cart mass).

Dynamics follow the authors' earlier cart-pole (Cao et al. 2022, "Cloud-Edge Training Architecture for
Sim-to-Real Deep RL", code HP-CAO/cloud_edge ``realips/env/gym_physics.py``), with Quanser nominal values
and one deliberate fix: the pole-mass x half-length term is ``m_p * l / 2`` (the textbook term, as in the
later HP-CAO/phy_rl), where cloud_edge wrote ``m_p / 2``.

State ``(x, x_dot, theta, theta_dot)`` with ``theta = 0`` upright. With ``M = m_c + m_p``, ``h = l / 2``
(half the full pole length ``l``) and ``p = m_p * h``::

    temp      = (F + p * theta_dot**2 * sin(theta) - f_c * x_dot) / M
    theta_acc = (g * sin(theta) - cos(theta) * temp - f_p * theta_dot / p)
                / (h * (4/3 - m_p * cos(theta)**2 / M))
    x_acc     = temp - p * theta_acc * cos(theta) / M

integrated by explicit Euler at 30 Hz (``x += tau * x_dot; x_dot += tau * x_acc; ...``).  The force is
``F = force_mag * a`` with ``a`` in [-1, 1] (cloud_edge's ``force_input`` mode, ``force_mag = 5``).

Task (ours; the paper's Table 4 caps episodes at 500 steps): balance, starting near upright.
Observation ``[x, x_dot, sin(theta), cos(theta), theta_dot]`` (cloud_edge ``states2observations``).
Per-step reward in [0, 1]::

    d = || (x + l sin(theta), l cos(theta)) - (0, l) ||      # pole-tip distance to upright-centred tip
    r = exp(-5 d) * (1 - 0.05 a**2)

(cloud_edge's distance score ``exp(-5 d)`` with a small action penalty kept multiplicative so ``r >= 0``),
so 500 is the ceiling of a 500-step episode.  The episode terminates when the cart leaves the track
(``|x| > x_threshold``) or the pole spins faster than ``theta_dot_threshold`` (cloud_edge's failure test),
and is truncated (not terminated) after ``max_episode_steps``.
The context ``kappa`` multiplies pole mass, pole length and cart mass together; with ``params`` (a task
file's ``[[dims]]``, ``envs.tasks.CARTPOLE_PARAMS``) each named parameter has its own scale, the others
stay nominal, and the context is the vector of those scales.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

NOMINAL_POLE_MASS = 0.23  # kg
NOMINAL_POLE_LENGTH = 0.64  # m, full length
NOMINAL_CART_MASS = 0.94  # kg


class ContextualCartPole(gym.Env):
    """Continuous cart-pole balance task whose physics are scaled by ``kappa`` (see module docstring)."""

    metadata = {"render_modes": []}  # noqa: RUF012

    gravity = 9.8
    friction_cart = 10.0  # viscous, N per m/s (cloud_edge default)
    friction_pole = 0.0011
    force_mag = 5.0
    tau = 1.0 / 30.0  # 30 Hz
    x_threshold = 0.3  # m, Quanser track half-length (cloud_edge)
    theta_dot_threshold = 15.0  # rad/s

    def __init__(self, kappa: float | Sequence[float] = 1.0, max_episode_steps: int = 500,
                 params: Sequence[str] = ()) -> None:
        self.max_episode_steps = max_episode_steps
        self.params = tuple(params)
        """The parameters with their own scale (``[[dims]]``); empty: one kappa scales all three."""
        self._t = 0
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(5,), dtype=np.float64)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self._state = np.zeros(4)
        self.set_kappa(kappa)

    # -- context -----------------------------------------------------------------------------------------
    def set_kappa(self, kappa: float | Sequence[float]) -> None:
        """Scale pole mass, pole length and cart mass by ``kappa`` (with ``params``: a point, one scale per
        parameter, or one number for all); takes effect immediately."""
        if self.params:
            scales = np.broadcast_to(np.asarray(kappa, dtype=float), (len(self.params),)).copy()
            if not (scales > 0).all():
                raise ValueError(f"every scale must be > 0, got {scales.tolist()}")
            self.scales = scales
            by = dict(zip(self.params, scales.tolist(), strict=True))
            self.mass_pole = NOMINAL_POLE_MASS * by.get("pole_mass", 1.0)
            self.length = NOMINAL_POLE_LENGTH * by.get("pole_length", 1.0)
            self.mass_cart = NOMINAL_CART_MASS * by.get("cart_mass", 1.0)
            return
        if not kappa > 0:  # type: ignore[operator]
            raise ValueError(f"kappa must be > 0, got {kappa}")
        self.kappa = float(kappa)  # type: ignore[arg-type]
        self.mass_pole = NOMINAL_POLE_MASS * kappa
        self.length = NOMINAL_POLE_LENGTH * kappa
        self.mass_cart = NOMINAL_CART_MASS * kappa

    @property
    def context(self) -> np.ndarray:
        """The physical context vector (pole mass, pole length, cart mass); with ``params``, their scales."""
        if self.params:
            return self.scales.copy()
        return np.array([self.mass_pole, self.length, self.mass_cart])

    # -- gym API -----------------------------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if options and "kappa" in options:
            self.set_kappa(options["kappa"])
        rng = self.np_random
        self._t = 0
        self._state = np.array(
            [
                rng.uniform(-0.05, 0.05),
                rng.uniform(-0.05, 0.05),
                rng.uniform(-0.1, 0.1),
                rng.uniform(-0.1, 0.1),
            ]
        )
        return self._obs(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = float(np.clip(np.asarray(action, dtype=np.float64).reshape(-1)[0], -1.0, 1.0))
        x, x_dot, theta, theta_dot = self._state
        force = self.force_mag * a
        total_mass = self.mass_cart + self.mass_pole
        half = 0.5 * self.length
        pml = self.mass_pole * half
        sin, cos = math.sin(theta), math.cos(theta)
        temp = (force + pml * theta_dot**2 * sin - self.friction_cart * x_dot) / total_mass
        theta_acc = (self.gravity * sin - cos * temp - self.friction_pole * theta_dot / pml) / (
            half * (4.0 / 3.0 - self.mass_pole * cos**2 / total_mass)
        )
        x_acc = temp - pml * theta_acc * cos / total_mass
        x += self.tau * x_dot
        x_dot += self.tau * x_acc
        theta += self.tau * theta_dot
        theta_dot += self.tau * theta_acc
        theta = math.atan2(math.sin(theta), math.cos(theta))
        self._state = np.array([x, x_dot, theta, theta_dot])

        tip_dx = x + self.length * math.sin(theta)
        tip_dy = self.length * math.cos(theta) - self.length
        reward = math.exp(-5.0 * math.hypot(tip_dx, tip_dy)) * (1.0 - 0.05 * a * a)
        terminated = abs(x) > self.x_threshold or abs(theta_dot) > self.theta_dot_threshold
        self._t += 1
        truncated = not terminated and self._t >= self.max_episode_steps
        return self._obs(), reward, bool(terminated), truncated, {}

    def _obs(self) -> np.ndarray:
        x, x_dot, theta, theta_dot = self._state
        return np.array([x, x_dot, math.sin(theta), math.cos(theta), theta_dot])
