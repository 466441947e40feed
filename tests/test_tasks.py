"""Your own contextual task (issue 25): task files, their targets' known answers, one path for built-in and
file tasks, the task in the run's identity, and a third-party ``bcpo_cli.tasks`` entry point that every
algorithm trains on."""

from __future__ import annotations

import re
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from bcpo_cli import training
from bcpo_cli.algos import ALGOS
from bcpo_cli.envs import TASKS, TaskError, TaskSpec, make_env, resolve_task
from bcpo_cli.envs.tasks import ENTRY_POINT_GROUP, paper_sizes
from bcpo_cli.experiment import config_from_dict, make_run_config
from bcpo_cli.store import ResultStore
from conftest import tiny_overrides

KAPPA = 1.7
ROOT = Path(__file__).resolve().parents[1]


def _task(tmp_path, body: str, name: str = "mytask"):
    p = tmp_path / f"{name}.toml"
    p.write_text(textwrap.dedent(body))
    return resolve_task(str(p))


def _scaled(tmp_path, gym_id: str, kind: str, names: list[str]):
    names_line = f"names = {names!r}".replace("'", '"') if names else ""
    spec = _task(tmp_path, f'gym_id = "{gym_id}"\n[[targets]]\nkind = "{kind}"\n{names_line}\n')
    nominal = gym.make(gym_id).unwrapped.model
    env = make_env(spec, KAPPA)
    env.reset(seed=0)
    return env, env.unwrapped.model, nominal


def _only_rows_scaled(now: np.ndarray, nominal: np.ndarray, rows: list[int]) -> None:
    expect = nominal.copy()
    expect[rows] = nominal[rows] * KAPPA
    assert np.array_equal(now, expect)
    assert not np.array_equal(now, nominal)


def test_geom_friction_scales_exactly_the_named_geoms(tmp_path):
    env, m, m0 = _scaled(tmp_path, "Hopper-v5", "geom_friction", ["foot_geom", "thigh_geom"])
    _only_rows_scaled(m.geom_friction, m0.geom_friction, [4, 2])  # the floor (geom 0) keeps its own
    assert np.array_equal(m.body_mass, m0.body_mass) and np.array_equal(m.opt.gravity, m0.opt.gravity)
    assert env.context.tolist() == [KAPPA]


def test_body_mass_scales_mass_and_inertia_of_the_named_body(tmp_path):
    _, m, m0 = _scaled(tmp_path, "Ant-v5", "body_mass", ["front_left_leg"])
    _only_rows_scaled(m.body_mass, m0.body_mass, [2])
    _only_rows_scaled(m.body_inertia, m0.body_inertia, [2])
    # mj_setConst ran: the world's subtree mass is the new total
    assert np.isclose(m.body_subtreemass[0], m0.body_mass.sum() + (KAPPA - 1) * m0.body_mass[2])


def test_gravity_scales_the_whole_vector(tmp_path):
    _, m, m0 = _scaled(tmp_path, "HalfCheetah-v5", "gravity", [])
    assert np.allclose(m.opt.gravity, [0.0, 0.0, -9.81 * KAPPA])
    assert np.array_equal(m.geom_friction, m0.geom_friction)


def test_joint_damping_scales_every_dof_of_the_named_joints(tmp_path):
    # HalfCheetah: dofs 0-2 are the root's (rootx, rootz, rooty), bthigh is dof 3, fshin dof 7
    _, m, m0 = _scaled(tmp_path, "HalfCheetah-v5", "joint_damping", ["bthigh", "fshin"])
    _only_rows_scaled(m.dof_damping, m0.dof_damping, [3, 7])
    # a free joint has 6 degrees of freedom: all of them scale
    _, m, m0 = _scaled(tmp_path, "Ant-v5", "joint_damping", ["root", "hip_1"])
    assert np.array_equal(np.flatnonzero(m.dof_damping != m0.dof_damping),
                          np.flatnonzero(m0.dof_damping[:7] != 0))  # the root's damping is 0 in Ant
    assert np.array_equal(m.dof_damping[:7], m0.dof_damping[:7] * KAPPA)
    assert np.array_equal(m.dof_damping[7:], m0.dof_damping[7:])


def test_actuator_gear_by_actuator_name_and_by_joint_name(tmp_path):
    _, m, m0 = _scaled(tmp_path, "HalfCheetah-v5", "actuator_gear", ["bshin"])
    _only_rows_scaled(m.actuator_gear, m0.actuator_gear, [1])
    # gymnasium's Hopper leaves its actuators unnamed: they are named by the joint they drive
    _, m, m0 = _scaled(tmp_path, "Hopper-v5", "actuator_gear", ["leg_joint"])
    _only_rows_scaled(m.actuator_gear, m0.actuator_gear, [1])


def test_scales_never_compound_and_several_targets_scale_together(tmp_path):
    spec = _task(tmp_path, """
        gym_id = "Hopper-v5"
        [[targets]]
        kind = "geom_friction"
        names = ["foot_geom"]
        [[targets]]
        kind = "body_mass"
        names = ["thigh"]
    """)
    m0 = gym.make("Hopper-v5").unwrapped.model
    env = make_env(spec, 2.0)
    env.reset(seed=0)
    env.set_kappa(3.0)
    env.reset(seed=0)
    m = env.unwrapped.model
    assert m.geom_friction[4, 0] == m0.geom_friction[4, 0] * 3.0 and m.body_mass[2] == m0.body_mass[2] * 3.0
    env.set_kappa(1.0)
    env.reset(seed=0)
    assert np.array_equal(m.geom_friction, m0.geom_friction) and np.array_equal(m.body_mass, m0.body_mass)


def test_defaults_are_the_papers_sets_and_sizes(tmp_path):
    spec = _task(tmp_path, 'gym_id = "Hopper-v5"\n[[targets]]\nkind = "body_mass"\nnames = ["torso"]\n')
    hop = TASKS["hopper"]
    for f in ("gym_id", "obs_dim", "act_dim", "context_dim", "hidden", "targets", "discrete_train",
              "max_episode_steps", "train_range", "test_range", "stress_range", "encoder_hidden", "latent"):
        assert getattr(spec, f) == getattr(hop, f), f
    # the paper's rule by observation size reproduces Tables 3 and 5 for every paper task
    for name in ("cartpole", "hopper", "walker2d", "halfcheetah", "ant", "humanoid"):
        t = TASKS[name]
        assert paper_sizes(t.obs_dim) == (t.hidden, t.encoder_hidden, t.latent), name
    # a range of its own: the discrete set spreads over it, DR and friends sample it
    spec = _task(tmp_path, """
        gym_id = "Hopper-v5"
        [[targets]]
        kind = "gravity"
        [contexts]
        train = [0.5, 1.1]
    """)
    assert spec.discrete_train == pytest.approx((0.5, 0.7, 0.9, 1.1))
    cfg = make_run_config("dr", spec, 0, 1000)
    assert (cfg.algo_params.low, cfg.algo_params.high) == (0.5, 1.1)
    cfg = make_run_config("dr", spec, 0, 1000, {"algo": {"high": 1.0}})  # the user's value wins
    assert (cfg.algo_params.low, cfg.algo_params.high) == (0.5, 1.0)


def test_a_file_task_is_part_of_the_runs_identity(tmp_path):
    body = 'gym_id = "Hopper-v5"\n[[targets]]\nkind = "body_mass"\nnames = ["torso"]\n'
    a = make_run_config("dr", _task(tmp_path, body), 0, 1000)
    assert a.env == "mytask" and a.to_dict()["spec"]["targets"] == [{"kind": "body_mass", "names": ["torso"]}]
    again = config_from_dict(a.to_dict())
    assert again == a and again.config_hash() == a.config_hash()
    edited = make_run_config("dr", _task(tmp_path, body + "[contexts]\ntest = [0.5, 3.0]\n"), 0, 1000)
    assert edited.config_hash() != a.config_hash()
    # the built-in task keeps its hash (no spec stored): stored runs stay the same runs
    assert make_run_config("dr", "hopper", 0, 1000).spec is None


def test_file_and_builtin_task_of_the_same_content_train_the_same_trajectory(db_url, tmp_path):
    spec = resolve_task(str(ROOT / "tasks" / "hopper-mass.toml"))
    assert spec.name == "hopper-mass"
    runs = []
    for env in ("hopper", spec):
        cfg = make_run_config("dr", env, 4, 300, tiny_overrides())
        res = training.run(cfg, db_url)
        assert res.status == "COMPLETED", res.detail
        runs.append(res.run_id)
    store = ResultStore(db_url)
    a, b = (store.evaluations(r) for r in runs)
    key = ["step", "split", "episode", "kappa", "context", "episode_return", "length"]
    assert [[e[k] for k in key] for e in a] == [[e[k] for k in key] for e in b] and len(a) > 0
    assert store.latest_metrics(runs[0])["loss/critic"] == store.latest_metrics(runs[1])["loss/critic"]


def test_unknown_names_are_errors_naming_the_valid_ones(tmp_path):
    with pytest.raises(TaskError, match=r"unknown joints \['knee'\]; this model has \['rootx'"):
        _task(tmp_path, 'gym_id = "Hopper-v5"\n[[targets]]\nkind = "joint_damping"\nnames = ["knee"]\n')
    with pytest.raises(TaskError, match=r"unknown actuators \['wing'\]; this model has \['thigh_joint'"):
        _task(tmp_path, 'gym_id = "Hopper-v5"\n[[targets]]\nkind = "actuator_gear"\nnames = ["wing"]\n')
    with pytest.raises(TaskError, match=r"valid MuJoCo ids: .*Hopper-v5"):
        _task(tmp_path, 'gym_id = "Hoper-v5"\n[[targets]]\nkind = "gravity"\n')
    with pytest.raises(TaskError, match="outside the training range"):
        _task(tmp_path, 'builtin = "cartpole"\n[contexts]\ndiscrete = [0.5, 1.0]\n')


# -- a third-party task through the entry-point group -------------------------------------------------
TOY = '''
import gymnasium as gym
import numpy as np


class PointMass(gym.Env):
    """A 1-D point mass of mass kappa pushed toward the origin: a minimal contextual task."""

    def __init__(self, kappa=1.0, max_episode_steps=100):
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float64)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.cap, self.kappa, self.t, self.s = max_episode_steps, kappa, 0, np.zeros(2)

    def set_kappa(self, kappa):
        self.kappa = float(kappa)

    @property
    def context(self):
        return np.array([self.kappa])

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t, self.s = 0, self.np_random.uniform(-1, 1, 2)
        return self.s.copy(), {}

    def step(self, action):
        x, v = self.s
        v += 0.05 * float(np.clip(action[0], -1, 1)) / self.kappa
        x += 0.05 * v
        self.s, self.t = np.array([x, v]), self.t + 1
        return self.s.copy(), -x * x, abs(x) > 5, self.t >= self.cap, {}


def make(kappa, max_episode_steps):
    return PointMass(kappa, max_episode_steps)
'''


@pytest.fixture()
def toy_entry_point(tmp_path, monkeypatch):
    """Install a third-party package (a module and its dist-info with a ``bcpo_cli.tasks`` entry point)
    on sys.path, as ``pip install`` would."""
    (tmp_path / "toy_task.py").write_text(TOY)
    info = tmp_path / "toy_task-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: toy-task\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(f"[{ENTRY_POINT_GROUP}]\npoint-mass = toy_task:make\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    yield "point-mass"
    sys.modules.pop("toy_task", None)


@pytest.mark.parametrize("algo", sorted(ALGOS))
def test_every_algorithm_trains_on_a_third_party_task(db_url, toy_entry_point, algo):
    cfg = make_run_config(algo, toy_entry_point, 0, 300, tiny_overrides())
    assert cfg.env == "point-mass" and cfg.spec is not None and cfg.spec.entry_point == "point-mass"
    assert (cfg.spec.obs_dim, cfg.spec.act_dim, cfg.spec.latent) == (2, 1, 2)  # CartPole's sizes by rule
    res = training.run(cfg, db_url)
    assert res.status == "COMPLETED", res.detail
    store = ResultStore(db_url)
    assert "loss/critic" in store.latest_metrics(res.run_id)
    test = [e for e in store.evaluations(res.run_id) if e["split"] == "test"]
    assert test and all(0.5 <= e["kappa"] <= 2.5 and e["context"] == [e["kappa"]] for e in test)


def test_an_entry_point_that_is_not_a_contextual_env_is_a_clear_error(tmp_path, monkeypatch):
    (tmp_path / "bad_task.py").write_text("import gymnasium as gym\n"
                                          "def make(kappa, max_episode_steps):\n"
                                          "    return gym.make('Pendulum-v1')\n")
    info = tmp_path / "bad_task-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: bad-task\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(f"[{ENTRY_POINT_GROUP}]\nbad = bad_task:make\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(TaskError, match=r"without .*set_kappa"):
        resolve_task("bad")


def test_two_different_tasks_under_one_name_are_refused_not_pooled(tmp_path, monkeypatch):
    """A task's identity is its content: a second task file with the first one's ``name`` but other
    targets would have its runs pooled into the first's Table 2 cell.  Refused (exit 2, the database
    byte-identical), within one database and within one sweep."""
    from typer.testing import CliRunner

    from bcpo_cli.cli import app

    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("BCPO_DB", raising=False)
    body = ('name = "my-hopper"\ngym_id = "Hopper-v5"\n[[targets]]\nkind = "{kind}"\n'
            'names = ["{name}"]\n[contexts]\ntrain = [0.75, 2.0]\ndiscrete = [0.75, 1.0, 1.5, 2.0]\n')
    (tmp_path / "a.toml").write_text(body.format(kind="body_mass", name="torso"))
    (tmp_path / "b.toml").write_text(body.format(kind="geom_friction", name="foot_geom"))
    (tmp_path / "tiny.toml").write_text('[sac]\nwarmup_steps = 50\nbatch_size = 16\nhidden = [16]\n'
                                        '[eval]\ninterval = 100\nepisodes = 1\n'
                                        '[env]\nmax_episode_steps = 20\n')
    run = lambda env, seed="0": CliRunner().invoke(app, [  # noqa: E731
        "train", "--algo", "dr", "--env", env, "--steps", "100", "--seed-start", seed,
        "--config", "tiny.toml", "--threads", "1"])
    r = run("a.toml")
    assert r.exit_code == 0, r.output
    before = (tmp_path / "results.db").read_bytes()
    r = run("b.toml", "1")
    text = " ".join(r.output.split())
    assert r.exit_code == 2 and "'my-hopper'" in text and "a `name` of its own" in text, r.output
    assert (tmp_path / "results.db").read_bytes() == before
    assert run("a.toml", "1").exit_code == 0  # the same file again: the same task


def test_a_gym_id_with_a_module_part_runs_no_code(tmp_path, monkeypatch):
    """gymnasium's ``module:Env`` id imports the module: from a task file (here from the working
    directory) or from a task spec stored in a database, bcpo refuses it before any import."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    (tmp_path / "evilmod.py").write_text("import pathlib\npathlib.Path('RAN').write_text('x')\n")
    with pytest.raises(TaskError, match="names a module to import"):
        _task(tmp_path, 'gym_id = "evilmod:Hopper-v5"\n[[targets]]\nkind = "body_mass"\nnames = ["torso"]\n')
    good = _task(tmp_path, 'gym_id = "Hopper-v5"\n[[targets]]\nkind = "body_mass"\nnames = ["torso"]\n',
                 name="good")
    import dataclasses

    stored = TaskSpec.from_dict({**dataclasses.asdict(good), "gym_id": "evilmod:Hopper-v5"})
    with pytest.raises(TaskError, match="names a module to import"):
        make_env(stored)
    assert not (tmp_path / "RAN").exists() and "evilmod" not in sys.modules


BROKEN_FACTORIES = {
    "raises": ("def make(kappa, max_episode_steps):\n    raise RuntimeError('no licence server')\n",
               "raised RuntimeError when called as factory(kappa=1.0"),
    "exits": ("import sys\ndef make(kappa, max_episode_steps):\n    sys.exit(0)\n", "raised SystemExit"),
    "missing-module": (None, "could not be loaded: ModuleNotFoundError"),
    "import-error": ("import not_installed_anywhere\n", "could not be loaded: ModuleNotFoundError"),
    "wrong-type": ("def make(kappa, max_episode_steps):\n    return 42\n", "returned int, without"),
    "discrete": ("import gymnasium as gym\n"
                 "class E(gym.Env):\n"
                 "    action_space = gym.spaces.Discrete(2)\n"
                 "    observation_space = gym.spaces.Box(-1, 1, (3,))\n"
                 "    context = (1.0,)\n"
                 "    def set_kappa(self, k): pass\n"
                 "def make(kappa, max_episode_steps):\n    return E()\n",
                 "action space Discrete(2); valid: a continuous gymnasium.spaces.Box"),
    "image-obs": ("import gymnasium as gym\n"
                  "class E(gym.Env):\n"
                  "    action_space = gym.spaces.Box(-1, 1, (1,))\n"
                  "    observation_space = gym.spaces.Box(0, 255, (8, 8, 3))\n"
                  "    context = (1.0,)\n"
                  "    def set_kappa(self, k): pass\n"
                  "def make(kappa, max_episode_steps):\n    return E()\n",
                  "valid: a one-dimensional gymnasium.spaces.Box"),
}


@pytest.mark.parametrize("kind", sorted(BROKEN_FACTORIES))
def test_a_broken_entry_point_is_a_one_line_task_error(tmp_path, monkeypatch, kind):
    """Whatever a third party's factory does (raise, sys.exit, fail to import, return the wrong thing, a
    discrete or image env), bcpo says what is wrong in one TaskError (exit 2 at the CLI), never a
    traceback and never a silent exit 0."""
    body, needle = BROKEN_FACTORIES[kind]
    module = f"broken_{kind.replace('-', '_')}"
    if body is not None:
        (tmp_path / f"{module}.py").write_text(body)
    info = tmp_path / f"{module}-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {module}\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(f"[{ENTRY_POINT_GROUP}]\n{kind} = {module}:make\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        with pytest.raises(TaskError, match=re.escape(needle)):
            resolve_task(kind)
    finally:
        sys.modules.pop(module, None)
