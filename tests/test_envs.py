"""The contextual environments: kappa really changes the simulation, nominal masses restore exactly."""

from __future__ import annotations

import re

import numpy as np
import pytest

from bcpo_cli.envs import PAPER_TASKS, TASKS, make_env
from bcpo_cli.envs.cartpole import ContextualCartPole


def _rollout(env, kappa: float, n: int = 40, seed: int = 3) -> np.ndarray:
    env.set_kappa(kappa)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(0)
    traj = [obs]
    for _ in range(n):
        obs, _, term, trunc, _ = env.step(rng.uniform(env.action_space.low, env.action_space.high))
        traj.append(obs)
        if term or trunc:
            break
    return np.array(traj)


@pytest.mark.parametrize("task", PAPER_TASKS)
def test_kappa_changes_dynamics_and_nominal_restores(task):
    env = make_env(task)
    nominal = _rollout(env, 1.0)
    heavy = _rollout(env, 1.8)
    n = min(len(nominal), len(heavy))
    assert not np.allclose(nominal[:n], heavy[:n]), "same actions, different kappa: must differ"
    again = _rollout(env, 1.0)
    assert np.array_equal(nominal, again), "back to kappa=1 must reproduce the nominal trajectory"
    fresh = _rollout(make_env(task), 1.0)
    assert np.array_equal(nominal, fresh)


@pytest.mark.parametrize("task", [t for t in PAPER_TASKS if t != "cartpole"])
def test_mass_scaling_sets_model_and_restores(task):
    env = make_env(task)
    model = env.unwrapped.model
    m0, i0 = model.body_mass.copy(), model.body_inertia.copy()
    ids = dict(env._groups[0])["body_mass"]
    env.set_kappa(2.0)
    env.reset(seed=0)
    assert np.allclose(model.body_mass[ids], 2.0 * m0[ids])
    assert np.allclose(model.body_inertia[ids], 2.0 * i0[ids])
    others = np.setdiff1d(np.arange(model.nbody), ids)
    assert np.array_equal(model.body_mass[others], m0[others])
    # mj_setConst ran: the subtree mass of the world body reflects the new total.
    assert np.isclose(env.unwrapped.data.model.body_subtreemass[0], m0.sum() + m0[ids].sum())
    env.set_kappa(1.0)
    env.reset(seed=0)
    assert np.array_equal(model.body_mass, m0) and np.array_equal(model.body_inertia, i0)


@pytest.mark.parametrize("task", PAPER_TASKS)
def test_observation_and_action_sizes_match_table3(task):
    env = make_env(task)
    obs, _ = env.reset(seed=0)
    spec = TASKS[task]
    assert obs.shape == (spec.obs_dim,) and env.action_space.shape == (spec.act_dim,)
    assert env.context.shape == (spec.context_dim,)


def test_halfcheetah_leaves_no_mujoco_log_and_keeps_its_total_mass(tmp_path, monkeypatch, capfd):
    """gymnasium's half_cheetah.xml uses <compiler settotalmass="14">, deprecated in MuJoCo 4: its default
    handler printed that on stdout and wrote MUJOCO_LOG.TXT into the user's working directory."""
    monkeypatch.chdir(tmp_path)
    env = make_env("halfcheetah")
    out, err = capfd.readouterr()
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
    assert "settotalmass" not in out + err
    # the deprecated attribute still applies: the nominal cheetah weighs 14 (if MuJoCo ever drops it,
    # the task changes, and this says so)
    assert np.isclose(env.unwrapped.model.body_mass.sum(), 14.0)


def test_other_mujoco_model_warnings_become_python_warnings():
    import warnings

    import mujoco

    from bcpo_cli.envs.mujoco_mass import MujocoWarning, model_warnings

    with pytest.warns(MujocoWarning, match="MuJoCo: something else"):
        with model_warnings():
            mujoco.get_mju_user_warning()("something else")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with model_warnings():
            mujoco.get_mju_user_warning()("compiler attribute 'settotalmass' is deprecated and will go")
    assert mujoco.get_mju_user_warning() is None  # the handler before it is back


def test_unknown_body_is_an_error():
    with pytest.raises(ValueError, match="unknown bodies"):
        make_env("hopper", bodies=("wing",))


def test_cartpole_context_reward_and_episode_cap():
    env = ContextualCartPole(kappa=2.0, max_episode_steps=50)
    assert np.allclose(env.context, [0.46, 1.28, 1.88])
    env.reset(seed=0)
    rewards, trunc, term = [], False, False
    for _ in range(50):
        _, r, term, trunc, _ = env.step(np.zeros(1))
        rewards.append(r)
        if term or trunc:
            break
    assert all(0.0 <= r <= 1.0 for r in rewards)
    assert trunc and not term and len(rewards) == 50


def test_cartpole_leaving_track_terminates():
    env = ContextualCartPole()
    env.reset(seed=0)
    for _ in range(500):
        _, _, term, trunc, _ = env.step(np.ones(1))
        if term or trunc:
            break
    assert term and not trunc and abs(env._state[0]) > env.x_threshold


def test_cartpole_upright_at_rest_is_an_equilibrium_with_reward_one():
    env = ContextualCartPole()
    env.reset(seed=0)
    env._state = np.zeros(4)
    obs, r, *_ = env.step(np.zeros(1))
    assert np.allclose(obs, [0, 0, 0, 1, 0]) and r == pytest.approx(1.0)


def test_the_environment_layer_imports_nothing_of_ours_and_has_no_import_cycle():
    """Environments import nothing of bcpo_cli outside ``envs`` (the layers' rule), and no two of its
    modules import each other, directly or round a longer circle (function-level imports count)."""
    import ast
    from pathlib import Path

    import bcpo_cli.envs as envs

    root = Path(envs.__file__).parent
    graph: dict[str, set[str]] = {}
    for f in root.glob("*.py"):
        deps: set[str] = set()
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level >= 1:
                assert node.level == 1, f"{f.name} imports from outside envs: {ast.unparse(node)}"
                if node.module:
                    deps.add(node.module.split(".")[0])
                else:
                    deps |= {a.name for a in node.names}
            elif isinstance(node, (ast.Import, ast.ImportFrom)):
                names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
                assert not any(n.startswith("bcpo_cli") for n in names), f"{f.name}: {ast.unparse(node)}"
        graph[f.stem] = deps - {f.stem}

    def reach(start: str, seen: set[str]) -> set[str]:
        for d in graph.get(start, ()):
            if d not in seen:
                seen.add(d)
                reach(d, seen)
        return seen

    cycles = sorted(m for m in graph if m != "__init__" and m in reach(m, set()))
    assert not cycles, f"import cycle through {cycles}"


def test_mass_scaled_env_scales_exactly_the_named_bodies():
    """The public ``MassScaledEnv`` (the paper's torso scaling as a wrapper of any MuJoCo env)."""
    import gymnasium as gym

    from bcpo_cli.envs import MassScaledEnv

    env = MassScaledEnv(gym.make("Hopper-v5", disable_env_checker=True), ["torso", "foot"], kappa=2.5)
    model = env.unwrapped.model
    nominal = env._nominal["body_mass"].copy()
    env.reset(seed=0)
    assert env.bodies == ("torso", "foot") and env.kappa == 2.5
    assert np.array_equal(env.context, [2.5])
    scaled = [model.body(b).id for b in ("torso", "foot")]
    expect = nominal.copy()
    expect[scaled] *= 2.5
    assert np.array_equal(model.body_mass, expect)  # the named bodies, and no other
    env.reset(seed=0, options={"kappa": 1.0})
    assert np.array_equal(model.body_mass, nominal)


def test_scaled_pendulum_scales_the_mass_and_rejects_a_non_positive_kappa():
    import gymnasium as gym

    from bcpo_cli.envs import ScaledPendulum

    env = make_env("pendulum", 0.5)
    assert isinstance(env, ScaledPendulum)
    m0 = gym.make("Pendulum-v1").unwrapped.m
    assert env.unwrapped.m == pytest.approx(0.5 * m0) and np.array_equal(env.context, [0.5])
    env.reset(seed=0, options={"kappa": 3.0})
    assert env.kappa == 3.0 and env.unwrapped.m == pytest.approx(3.0 * m0)
    env.reset(seed=0)  # no options: the scale stays
    assert env.unwrapped.m == pytest.approx(3.0 * m0)
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="kappa must be > 0"):
            env.set_kappa(bad)
    assert env.kappa == 3.0


def test_the_wrappers_default_to_the_nominal_model_and_pendulum_reset_passes_its_seed():
    """Built without a kappa, each wrapper is the nominal task; ``ScaledPendulum.reset`` seeds the env."""
    import gymnasium as gym

    from bcpo_cli.envs import MassScaledEnv, ScaledPendulum
    from bcpo_cli.envs.mujoco_mass import ScaledMujocoEnv, Target

    env = MassScaledEnv(gym.make("Hopper-v5", disable_env_checker=True), ["torso"])
    nominal = env._nominal["body_mass"].copy()
    env.reset(seed=0)
    assert env.kappa == 1.0 and np.array_equal(env.unwrapped.model.body_mass, nominal)
    damped = ScaledMujocoEnv(gym.make("Hopper-v5", disable_env_checker=True),
                             (Target("joint_damping", ("rootz",)),))
    damped.reset(seed=0)
    assert damped.kappa == 1.0
    assert np.array_equal(damped.unwrapped.model.dof_damping, damped._nominal["dof_damping"])
    pend = ScaledPendulum(gym.make("Pendulum-v1"))
    assert pend.kappa == 1.0 and pend.unwrapped.m == gym.make("Pendulum-v1").unwrapped.m
    first, _ = pend.reset(seed=7)
    again, _ = pend.reset(seed=7)
    assert np.array_equal(first, again)


def test_a_dims_env_keeps_float_scales_and_recomputes_the_model_once_per_new_kappa(monkeypatch):
    """Integer scales are stored as floats (the context the agent sees is float64, as with one scale),
    and ``mj_setConst`` (the model's derived quantities) runs at the first reset after a new kappa only."""
    import gymnasium as gym

    from bcpo_cli.envs import mujoco_mass
    from bcpo_cli.envs.mujoco_mass import ScaledMujocoEnv, Target

    dims = ((Target("body_mass", ("torso",)),), (Target("gravity", ()),))
    env = ScaledMujocoEnv(gym.make("Hopper-v5", disable_env_checker=True), (), (1, 1), dims=dims)
    env.set_kappa((2, 3))
    assert env.context.dtype == np.float64 and all(type(k) is float for k in env.kappa)
    calls = []
    real = mujoco_mass.mujoco.mj_setConst
    monkeypatch.setattr(mujoco_mass.mujoco, "mj_setConst", lambda m, d: (calls.append(1), real(m, d)))
    env.reset(seed=0)
    env.reset(seed=0)
    assert len(calls) == 1 and env.unwrapped.model.opt.gravity[2] == pytest.approx(3 * -9.81)
    env.reset(seed=0, options={"kappa": (1, 1)})
    assert len(calls) == 2 and env.unwrapped.model.opt.gravity[2] == pytest.approx(-9.81)


def test_targets_by_name_reach_unnamed_actuators_and_undriven_joints():
    """Hopper's actuators have no names (gymnasium's XML): they are found by the joint they drive, and the
    error for an unknown one lists exactly those joints; joint damping reaches any joint, one that no
    actuator drives too (Hopper's ``rootz``, InvertedPendulum's ``hinge``), and every degree of freedom
    of a joint; an actuator named unlike its joint is found by its own name; a single-scale env refuses
    kappa <= 0 with its message."""
    import gymnasium as gym

    from bcpo_cli.envs.mujoco_mass import ScaledMujocoEnv, Target, _rows

    model = gym.make("Hopper-v5", disable_env_checker=True).unwrapped.model
    with pytest.raises(ValueError) as e:
        _rows(model, "actuator_gear", ["nope"])
    assert str(e.value) == ("unknown actuators ['nope']; this model has "
                            "['thigh_joint', 'leg_joint', 'foot_joint']")
    assert _rows(model, "actuator_gear", ["leg_joint"]).tolist() == [1]
    assert _rows(model, "body_mass", []).dtype.kind == "i"  # rows index a field even when none is named
    rootz = model.jnt_dofadr[model.joint("rootz").id]
    assert _rows(model, "joint_damping", ["rootz"]).tolist() == [rootz]
    # InvertedPendulum's one actuator drives its slider: the hinge is a joint, not an actuator's
    pendulum = gym.make("InvertedPendulum-v5", disable_env_checker=True).unwrapped.model
    assert _rows(pendulum, "joint_damping", ["hinge"]).tolist() == [1]
    assert _rows(pendulum, "actuator_gear", ["slide"]).tolist() == [0]  # named, and not as its joint
    # HalfCheetah's actuators are named as the joints they drive: each name is listed once
    cheetah = make_env("halfcheetah", 1.0).unwrapped.model
    with pytest.raises(ValueError, match=re.escape("has ['bthigh', 'bshin', 'bfoot', 'fthigh', 'fshin', "
                                                   "'ffoot']")):
        _rows(cheetah, "actuator_gear", ["nope"])
    # Ant's root is a free joint: damping scales its 6 degrees of freedom, then hip_1's one
    ant = make_env("ant", 1.0).unwrapped.model
    assert _rows(ant, "joint_damping", ["root", "hip_1"]).tolist() == [0, 1, 2, 3, 4, 5, 6]
    env = ScaledMujocoEnv(gym.make("Hopper-v5", disable_env_checker=True),
                          (Target("joint_damping", ("rootz",)),), 2.0)
    env.reset(seed=0)
    assert env.unwrapped.model.dof_damping[rootz] == 2.0 * env._nominal["dof_damping"][rootz]
    for bad in (0.0, -1.0):
        with pytest.raises(ValueError, match=r"^kappa must be > 0, got "):
            env.set_kappa(bad)


def test_one_scale_reaches_every_target_after_gravity():
    """A scale's targets are applied in turn: gravity first does not end the list (the torso after it is
    scaled too)."""
    import gymnasium as gym

    from bcpo_cli.envs.mujoco_mass import ScaledMujocoEnv, Target

    env = ScaledMujocoEnv(gym.make("Hopper-v5", disable_env_checker=True),
                          (Target("gravity", ()), Target("body_mass", ("torso",))), 2.0)
    env.reset(seed=0)
    model = env.unwrapped.model
    torso = model.body("torso").id
    assert model.opt.gravity[2] == pytest.approx(2.0 * -9.81)
    assert model.body_mass[torso] == 2.0 * env._nominal["body_mass"][torso]
