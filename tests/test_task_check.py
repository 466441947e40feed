"""``bcpo task check`` (envs/check.py): a context that scales the fields it names, resets cleanly and
moves the dynamics passes; one that does nothing, scales one column of a field (CARL's Brax friction)
or compounds across resets fails, and ``bcpo train`` refuses such a file task before writing anything."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from bcpo_cli.cli import app
from bcpo_cli.envs import TASKS, ScaledMujocoEnv
from bcpo_cli.envs.check import DIVERGENCE_MIN, FIELD_TOL, check_task
from bcpo_cli.envs.mujoco_mass import _KINDS
from bcpo_cli.experiment import check_env

ROOT = Path(__file__).resolve().parents[1]
TORSO_FRICTION = """name = "hopper-torso-friction"
gym_id = "Hopper-v5"
[[targets]]
kind = "geom_friction"
names = ["torso_geom"]
"""


def _invoke(*args: str):
    return CliRunner().invoke(app, ["task", "check", *args])


@pytest.mark.parametrize("task", ["hopper", "cartpole", str(ROOT / "tasks" / "hopper-friction.toml"),
                                  str(ROOT / "tasks" / "halfcheetah-gravity.toml")])
def test_the_shipped_tasks_pass_with_their_measured_numbers(task):
    [r] = check_task(check_env(task))
    assert r.ok, r
    assert np.isnan(r.field_error) == (task == "cartpole")  # CartPole has no MuJoCo model to compare
    if task != "cartpole":
        assert r.field_error <= FIELD_TOL
    assert r.reset_error <= FIELD_TOL and min(r.divergence) > DIVERGENCE_MIN
    res = _invoke(task, "--json")
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)[0]["ok"] is True


def test_a_context_that_changes_nothing_exits_1_naming_it(tmp_path):
    """The torso's friction: an episode ends (unhealthy) before the torso ever touches the floor."""
    f = tmp_path / "t.toml"
    f.write_text(TORSO_FRICTION)
    [r] = check_task(check_env(str(f)))
    assert r.fields_ok and r.divergence == (0.0, 0.0) and not r.takes_effect
    res = _invoke(str(f))
    assert res.exit_code == 1 and "failed: kappa" in res.output
    assert "does nothing" in " ".join(res.output.replace("│", " ").split())
    res = _invoke(str(f), "--json")
    assert res.exit_code == 1 and json.loads(res.stdout)[0]["takes_effect"] is False


def test_a_field_scaled_in_one_column_only_is_caught(monkeypatch):
    """CARL's Brax friction bug: only the first column (sliding) scaled, torsional and rolling kept."""
    real = ScaledMujocoEnv._apply

    def first_column(self):
        real(self)
        model = self.env.unwrapped.model
        for group in self._groups:
            for kind, rows in group:
                if kind == "geom_friction":
                    model.geom_friction[rows, 1:] = self._nominal["geom_friction"][rows, 1:]

    monkeypatch.setattr(ScaledMujocoEnv, "_apply", first_column)
    [r] = check_task(check_env(str(ROOT / "tasks" / "hopper-friction.toml")))
    assert not r.fields_ok and r.field_error > FIELD_TOL
    res = _invoke(str(ROOT / "tasks" / "hopper-friction.toml"))
    assert res.exit_code == 1 and "failed: kappa" in res.output
    assert "wrong fields" in " ".join(res.output.replace("│", " ").split())


def test_a_context_that_compounds_across_resets_is_caught_and_train_refuses_it(monkeypatch, tmp_path):
    """A scale multiplied into the current field instead of the nominal copy: the second reset at the
    same kappa scales again (randomisation compounding, the bug class of brax #446)."""
    def compounding(self):
        model = self.env.unwrapped.model
        for group, scale in zip(self._groups, self.scales, strict=True):
            for kind, rows in group:
                for f in _KINDS[kind][0].split():
                    getattr(model, f)[rows] *= scale
        self._pending = False

    monkeypatch.setattr(ScaledMujocoEnv, "_apply", compounding)
    task = str(ROOT / "tasks" / "hopper-friction.toml")
    [r] = check_task(check_env(task))
    assert not r.resets_ok
    db = tmp_path / "r.db"
    res = CliRunner().invoke(app, ["train", "--algo", "dr", "--env", task, "--steps", "100", "--db", str(db)])
    assert res.exit_code == 2 and f"task {Path(task).stem}" in res.output, res.output
    assert "`bcpo task check` shows the measurement" in res.output
    assert not db.exists()


def test_the_reference_model_is_the_task_xml_edited_by_hand():
    """At kappa = 1 nothing is edited: the env's fields equal the compiled XML's exactly."""
    from bcpo_cli.envs import make_env
    from bcpo_cli.envs.check import _diff, _snapshot, reference_fields

    env = make_env(TASKS["hopper"])
    env.reset(seed=0)
    assert _diff(_snapshot(env), reference_fields(TASKS["hopper"].targets, env, 1.0)) == 0.0
    env.set_kappa(2.0)
    env.reset(seed=0)
    assert _diff(_snapshot(env), reference_fields(TASKS["hopper"].targets, env, 2.0)) <= FIELD_TOL
    torso = TASKS["hopper"].targets
    assert _diff(_snapshot(env), reference_fields(torso, env, 1.0)) > 1.0  # torso 3.5 -> 7 kg
    env.close()


def test_bad_task_and_steps_exit_2():
    res = _invoke("no-such-task")
    assert res.exit_code == 2 and "valid" in res.output
    res = _invoke("hopper", "--steps", "0")
    assert res.exit_code == 2 and "--steps" in res.output


GRIP_NOTHING = """name = "hopper-mass-torso-grip"
gym_id = "Hopper-v5"
[[dims]]
name = "mass"
targets = [{ kind = "body_mass", names = ["torso"] }]
[[dims]]
name = "grip"
targets = [{ kind = "geom_friction", names = ["torso_geom"] }]
"""


def test_each_dim_of_a_two_dim_task_is_checked_on_its_own():
    """tasks/hopper-mass-friction.toml: one row per dim at its own stress ends (the other nominal), each
    field equal to the hand-edited model's, each dim moving the trajectory."""
    task = str(ROOT / "tasks" / "hopper-mass-friction.toml")
    rows = check_task(check_env(task))
    assert [r.name for r in rows] == ["mass", "friction"]
    assert [r.ends for r in rows] == [(0.1, 5.0), (0.1, 3.0)]
    assert all(r.ok and r.field_error <= FIELD_TOL for r in rows), rows
    assert all(r.reset_error <= FIELD_TOL for r in rows), rows
    res = _invoke(task, "--json")
    assert res.exit_code == 0, res.output
    assert [r["name"] for r in json.loads(res.stdout)] == ["mass", "friction"]


def test_a_dim_that_changes_nothing_exits_1_naming_that_dim(tmp_path):
    f = tmp_path / "t.toml"
    f.write_text(GRIP_NOTHING)
    mass, grip = check_task(check_env(str(f)))
    assert mass.ok and grip.fields_ok and not grip.takes_effect
    res = _invoke(str(f))
    assert res.exit_code == 1 and "failed: grip" in res.output, res.output


def test_a_dim_scaling_another_dims_field_is_caught(monkeypatch):
    """Each dim's fields move with its own scale only: a wrapper that applied dim 0's scale to every dim
    scales the friction at the mass's ends."""
    real = ScaledMujocoEnv.set_kappa

    def first_scale_everywhere(self, kappa):
        real(self, kappa)
        if self.dims:
            self.scales = np.full_like(self.scales, self.scales[0])

    monkeypatch.setattr(ScaledMujocoEnv, "set_kappa", first_scale_everywhere)
    mass, friction = check_task(check_env(str(ROOT / "tasks" / "hopper-mass-friction.toml")))
    assert not mass.fields_ok and not friction.fields_ok


def test_the_three_cartpole_dims_each_take_effect():
    rows = check_task(check_env(str(ROOT / "tasks" / "cartpole-3d.toml")))
    assert [r.name for r in rows] == ["pole_mass", "pole_length", "cart_mass"]
    assert all(r.ok for r in rows), rows
