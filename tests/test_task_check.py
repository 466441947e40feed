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
        if "geom_friction" in self._rows:
            rows = self._rows["geom_friction"]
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
        for t in self.targets:
            for f in _KINDS[t.kind][0].split():
                getattr(model, f)[self._rows[t.kind]] *= self.kappa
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
    assert _diff(_snapshot(env), reference_fields(TASKS["hopper"], env, 1.0)) == 0.0
    env.set_kappa(2.0)
    env.reset(seed=0)
    assert _diff(_snapshot(env), reference_fields(TASKS["hopper"], env, 2.0)) <= FIELD_TOL
    assert _diff(_snapshot(env), reference_fields(TASKS["hopper"], env, 1.0)) > 1.0  # torso 3.5 -> 7 kg
    env.close()


def test_bad_task_and_steps_exit_2():
    res = _invoke("no-such-task")
    assert res.exit_code == 2 and "valid" in res.output
    res = _invoke("hopper", "--steps", "0")
    assert res.exit_code == 2 and "--steps" in res.output
