"""Contextual environments.  This package imports nothing else of ``bcpo_cli`` (layering rule).

``make_env(task, kappa)`` returns a gymnasium env with ``set_kappa(k)`` (applied at the next reset, or
immediately for CartPole), a ``context`` property (the physical context vector) and episodes capped at
``max_episode_steps`` (gymnasium's ``TimeLimit`` for MuJoCo, the env itself for CartPole) so that
*truncated* and *terminated* stay apart.  ``task`` is a built-in name (``TASKS``) or any ``TaskSpec``
(a task file or a ``bcpo_cli.tasks`` entry point, ``envs.tasks``); ``resolve_task`` reads ``--env``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import gymnasium as gym

from .cartpole import ContextualCartPole
from .mujoco_mass import MassScaledEnv, ScaledMujocoEnv, ScaledPendulum
from .tasks import (
    BUILTIN_NAMES,
    CARTPOLE_DISCRETE,
    ENTRY_POINT_GROUP,
    MUJOCO_DISCRETE,
    STRESS_RANGE,
    TARGET_KINDS,
    TEST_RANGE,
    TRAIN_RANGE,
    Target,
    TaskError,
    TaskSpec,
    build_env,
    entry_point_names,
    entry_point_task,
    load_task_file,
)

_TORSO = (Target("body_mass", ("torso",)),)


def _mujoco(name: str, gym_id: str, obs: int, act: int, hidden: tuple[int, ...], latent: int) -> TaskSpec:
    """A paper MuJoCo task: the torso's mass scaled by kappa (Sec. 7.1, Fig. 3), Table 5's encoder."""
    return TaskSpec(name, gym_id, obs, act, 1, hidden, _TORSO, MUJOCO_DISCRETE, latent=latent)


TASKS: dict[str, TaskSpec] = {
    "cartpole": TaskSpec("cartpole", None, 5, 1, 3, (256, 256), (), CARTPOLE_DISCRETE,
                         builtin="cartpole", encoder_hidden=(256, 256, 64), latent=2),
    "hopper": _mujoco("hopper", "Hopper-v5", 11, 3, (256, 256), 4),
    "walker2d": _mujoco("walker2d", "Walker2d-v5", 17, 6, (256, 256), 4),
    "halfcheetah": _mujoco("halfcheetah", "HalfCheetah-v5", 17, 6, (256, 256), 4),
    "ant": _mujoco("ant", "Ant-v5", 105, 8, (256, 256, 256), 15),
    "humanoid": _mujoco("humanoid", "Humanoid-v5", 348, 17, (256, 256, 256), 30),
    # Not a paper task: a fast sanity check for SAC itself (the slow learnability test uses it).
    "pendulum": TaskSpec("pendulum", None, 3, 1, 1, (256, 256), (), MUJOCO_DISCRETE, 200,
                         builtin="pendulum", encoder_hidden=(512, 512, 128), latent=2),
}
"""The built-in tasks: paper Table 3 (sizes, SAC layers), Table 5 (encoders, embeddings, discrete sets)."""
assert tuple(TASKS) == BUILTIN_NAMES

PAPER_TASKS: tuple[str, ...] = ("cartpole", "hopper", "walker2d", "halfcheetah", "ant", "humanoid")


def is_task_file(arg: str) -> bool:
    """Whether ``--env`` names a task file (a ``.toml`` path) rather than a task's name."""
    return arg.endswith(".toml") or os.sep in arg


def resolve_task(arg: str | TaskSpec) -> TaskSpec:
    """What ``--env`` names: a built-in task, a task file (``.toml``) or a ``bcpo_cli.tasks`` entry
    point.  Raises ``TaskError`` naming the valid choices."""
    if isinstance(arg, TaskSpec):
        return arg
    if arg in TASKS:
        return TASKS[arg]
    if is_task_file(arg):
        return load_task_file(arg)
    if arg in entry_point_names():
        return entry_point_task(arg)
    plugins = entry_point_names()
    raise TaskError(f"unknown environment {arg!r}; valid: {', '.join(TASKS)}"
                    + (f", entry points {', '.join(plugins)}" if plugins else "")
                    + ", or a task file (.toml, docs/tasks.md)")


def make_env(
    task: str | TaskSpec,
    kappa: float = 1.0,
    *,
    bodies: Sequence[str] | None = None,
    max_episode_steps: int | None = None,
) -> gym.Env:
    """Build ``task`` at scale ``kappa``; ``bodies`` overrides the scaled MuJoCo bodies."""
    if isinstance(task, str):
        if task not in TASKS:
            raise ValueError(f"unknown task {task!r}; valid: {', '.join(TASKS)}")
        task = TASKS[task]
    return build_env(task, kappa, bodies=bodies, max_episode_steps=max_episode_steps)


__all__ = [
    "CARTPOLE_DISCRETE",
    "ENTRY_POINT_GROUP",
    "MUJOCO_DISCRETE",
    "PAPER_TASKS",
    "STRESS_RANGE",
    "TARGET_KINDS",
    "TASKS",
    "TEST_RANGE",
    "TRAIN_RANGE",
    "ContextualCartPole",
    "MassScaledEnv",
    "ScaledMujocoEnv",
    "ScaledPendulum",
    "Target",
    "TaskError",
    "TaskSpec",
    "is_task_file",
    "make_env",
    "resolve_task",
]
