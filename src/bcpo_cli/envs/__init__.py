"""Contextual environments.  This package imports nothing else of ``bcpo_cli`` (layering rule).

``make_env(task, kappa)`` returns a gymnasium env with ``set_kappa(k)`` (applied at the next reset, or
immediately for CartPole), a ``context`` property (the physical context vector) and episodes capped at
``max_episode_steps`` (gymnasium's ``TimeLimit`` for MuJoCo, the env itself for CartPole) so that
*truncated* and *terminated* stay apart.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from .cartpole import ContextualCartPole
from .mujoco_mass import MassScaledEnv, ScaledPendulum

# Context sets of the paper (Sec. 7.1 "Task and context specifications").
TRAIN_RANGE: tuple[float, float] = (0.75, 2.0)
TEST_RANGE: tuple[float, float] = (0.5, 2.5)
STRESS_RANGE: tuple[float, float] = (0.1, 5.0)
MUJOCO_DISCRETE: tuple[float, ...] = (0.75, 1.08, 1.42, 1.75)
CARTPOLE_DISCRETE: tuple[float, ...] = tuple(float(k) for k in np.linspace(0.75, 2.0, 8))


@dataclass(frozen=True)
class TaskSpec:
    """Static facts of one task (paper Table 3; hidden layers are the SAC policy's)."""

    name: str
    gym_id: str | None
    obs_dim: int
    act_dim: int
    context_dim: int
    hidden: tuple[int, ...]
    default_bodies: tuple[str, ...]
    discrete_train: tuple[float, ...]
    max_episode_steps: int = 500


TASKS: dict[str, TaskSpec] = {
    "cartpole": TaskSpec("cartpole", None, 5, 1, 3, (256, 256), (), CARTPOLE_DISCRETE),
    "hopper": TaskSpec("hopper", "Hopper-v5", 11, 3, 1, (256, 256), ("torso",), MUJOCO_DISCRETE),
    "walker2d": TaskSpec(
        "walker2d", "Walker2d-v5", 17, 6, 1, (256, 256), ("torso",), MUJOCO_DISCRETE
    ),
    "halfcheetah": TaskSpec(
        "halfcheetah", "HalfCheetah-v5", 17, 6, 1, (256, 256), ("torso",), MUJOCO_DISCRETE
    ),
    "ant": TaskSpec("ant", "Ant-v5", 105, 8, 1, (256, 256, 256), ("torso",), MUJOCO_DISCRETE),
    "humanoid": TaskSpec(
        "humanoid", "Humanoid-v5", 348, 17, 1, (256, 256, 256), ("torso",), MUJOCO_DISCRETE
    ),
    # Not a paper task: a fast sanity check for SAC itself (the slow learnability test uses it).
    "pendulum": TaskSpec("pendulum", "Pendulum-v1", 3, 1, 1, (256, 256), (), MUJOCO_DISCRETE, 200),
}

PAPER_TASKS: tuple[str, ...] = ("cartpole", "hopper", "walker2d", "halfcheetah", "ant", "humanoid")


def make_env(
    task: str,
    kappa: float = 1.0,
    *,
    bodies: Sequence[str] | None = None,
    max_episode_steps: int | None = None,
) -> gym.Env:
    """Build ``task`` with mass scale ``kappa``; ``bodies`` overrides the scaled MuJoCo bodies."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; valid: {', '.join(TASKS)}")
    spec = TASKS[task]
    horizon = max_episode_steps or spec.max_episode_steps
    if task == "cartpole":
        return ContextualCartPole(kappa, max_episode_steps=horizon)
    assert spec.gym_id is not None
    base = gym.make(spec.gym_id, max_episode_steps=horizon, disable_env_checker=True)
    if task == "pendulum":
        return ScaledPendulum(base, kappa)
    return MassScaledEnv(base, tuple(bodies) if bodies is not None else spec.default_bodies, kappa)


__all__ = [
    "CARTPOLE_DISCRETE",
    "MUJOCO_DISCRETE",
    "PAPER_TASKS",
    "STRESS_RANGE",
    "TASKS",
    "TEST_RANGE",
    "TRAIN_RANGE",
    "ContextualCartPole",
    "MassScaledEnv",
    "TaskSpec",
    "make_env",
]
