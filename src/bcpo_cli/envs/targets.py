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
