"""What a context scales in a MuJoCo model: the target kinds and ``Target`` (one kind of the named
elements).  Owned here, apart from both their users: ``tasks`` (task files name targets) and
``mujoco_mass`` (the wrapper applies them), so neither imports the other to know them.

This module imports nothing else of ``bcpo_cli`` (the environment layer's rule).
"""

from __future__ import annotations

from dataclasses import dataclass

TARGET_KINDS: dict[str, str] = {
    "body_mass": "body_mass and body_inertia of the named bodies (uniform density), then mj_setConst",
    "geom_friction": "geom_friction (sliding, torsional, rolling) of the named geoms",
    "gravity": "opt.gravity, the whole gravity vector (takes no names)",
    "joint_damping": "dof_damping of every degree of freedom of the named joints",
    "actuator_gear": "actuator_gear of the named actuators (an actuator may be named by its joint)",
}
"""What kappa can scale in a MuJoCo model, and the ``mjModel`` field each kind multiplies."""


@dataclass(frozen=True)
class Target:
    """One thing kappa multiplies: ``kind`` (a key of ``TARGET_KINDS``) of the MuJoCo elements ``names``."""

    kind: str
    names: tuple[str, ...] = ()


@dataclass(frozen=True)
class Dim:
    """One independent dimension of a task's context (a task file's ``[[dims]]`` table): its own scale of
    its own targets, with its own context sets.  A MuJoCo task's dims name ``targets``; a built-in model's
    dims name one of its own parameters (``name``, e.g. CartPole's ``pole_mass``) and have none.

    The context of a task with dims is the vector of the dims' scales, in file order; the training
    distribution is the product of the ``train`` ranges, the discrete set the product of the ``discrete``
    values (or the file's own points), and so on for ``test`` and ``stress`` (``docs/tasks.md``)."""

    name: str
    targets: tuple[Target, ...]
    train: tuple[float, float]
    discrete: tuple[float, ...]
    test: tuple[float, float]
    stress: tuple[float, float]
