"""Contexts with several independent dimensions (a task file's ``[[dims]]``): the file, the env, every
algorithm's use of a point, evaluation and stress sets, and the reports that read them.  The contract
suite (``test_contract.py``) also trains, round-trips and resumes every algorithm on a 2-D task."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from bcpo_cli.algos.base import BOX_SEED, ContextBox, discrete_train_set, split_set
from bcpo_cli.algos.bcpo import PointCells
from bcpo_cli.algos.spdrl import (
    diag_kl,
    diag_logpdf,
    gauss_kl,
    gauss_logpdf,
    spdrl_update,
    spdrl_update_diag,
)
from bcpo_cli.cli import app
from bcpo_cli.envs import TASKS, make_env, resolve_task
from bcpo_cli.evaluation import half_shift_donors
from bcpo_cli.experiment import make_run_config
from bcpo_cli.posthoc import EvalPlan, KappaGrid
from conftest import assert_spdl_gradients

ROOT = Path(__file__).resolve().parents[1]
HMF = str(ROOT / "tasks" / "hopper-mass-friction.toml")
CONTRACT = str(ROOT / "tests" / "data" / "contract-dims.toml")


def test_the_file_gives_each_dim_its_own_sets_and_the_discrete_set_is_their_product():
    s = resolve_task(HMF)
    assert s.ndim == 2 and s.context_dim == 2 and s.dim_names == ("mass", "friction")
    assert s.box("train") == ((0.75, 0.5), (2.0, 1.5))
    assert s.box("stress") == ((0.1, 0.1), (5.0, 3.0))
    assert len(s.discrete_points) == 9 and s.discrete_points[1] == (0.75, 1.0)
    assert s.stress_pair == ("mass", "friction") and s.pair_points == 10
    one = resolve_task("hopper")
    assert one.ndim == 1 and one.box("test") == ((0.5,), (2.5,))


def test_a_task_without_dims_keeps_its_hash_and_stored_spec():
    """The new fields are hash-neutral at their defaults: a one-kappa file hashes as before (no dims keys
    in the canonical form) and a stored spec with dims reads back equal."""
    cfg = make_run_config("dr", str(ROOT / "tasks" / "hopper-friction.toml"), 0, 1000)
    assert not any(k in cfg.canonical_json() for k in ('"dims"', '"points"', '"stress_pair"',
                                                        '"pair_points"'))
    assert make_run_config("dr", "hopper", 0, 1000).canonical_json() == \
        make_run_config("dr", "hopper", 0, 1000).canonical_json()
    two = make_run_config("dr", HMF, 0, 1000)
    from bcpo_cli.experiment import config_from_dict

    again = config_from_dict(two.to_dict())
    assert again.taskspec == two.taskspec and again.config_hash() == two.config_hash()


def test_each_dim_scales_its_own_fields_from_the_nominal_copy():
    env = make_env(resolve_task(HMF))
    m = env.unwrapped.model
    mass0, fric0 = m.body_mass.copy(), m.geom_friction.copy()
    torso, foot, floor = 1, 4, 0
    for point in [(2.0, 0.5), (0.5, 3.0), (2.0, 0.5)]:  # twice the same point: no compounding
        env.set_kappa(point)
        env.reset(seed=0)
        assert np.array_equal(env.context, point)
        assert m.body_mass[torso] == mass0[torso] * point[0]
        assert np.array_equal(m.geom_friction[[floor, foot]], fric0[[floor, foot]] * point[1])
        others = [i for i in range(m.ngeom) if i not in (floor, foot)]
        assert np.array_equal(m.geom_friction[others], fric0[others])
        assert np.array_equal(np.delete(m.body_mass, torso), np.delete(mass0, torso))
    env.set_kappa(1.5)  # one number scales every dim
    env.reset(seed=0)
    assert np.array_equal(env.context, [1.5, 1.5])
    with pytest.raises(ValueError, match="every scale must be > 0"):
        env.set_kappa((1.0, 0.0))


def test_cartpole_dims_scale_each_parameter_alone():
    env = make_env(resolve_task(str(ROOT / "tasks" / "cartpole-3d.toml")))
    nominal = make_env(TASKS["cartpole"])
    env.set_kappa((2.0, 1.0, 0.5))
    assert env.mass_pole == nominal.mass_pole * 2.0 and env.length == nominal.length
    assert env.mass_cart == nominal.mass_cart * 0.5
    assert np.array_equal(env.context, [2.0, 1.0, 0.5])


def test_a_box_spreads_its_evaluation_points_as_a_fixed_latin_hypercube():
    box = ContextBox((0.5, 0.3), (2.5, 2.0))
    pts = box.stratified(50)
    assert pts.shape == (50, 2)
    for j, (lo, hi) in enumerate(zip(box.low, box.high, strict=True)):  # each column: the strata midpoints
        edges = np.linspace(lo, hi, 51)
        assert np.allclose(np.sort(pts[:, j]), 0.5 * (edges[:-1] + edges[1:]))
    assert np.array_equal(pts, box.stratified(50))  # the same at every evaluation
    rng = np.random.default_rng(BOX_SEED)
    assert np.array_equal(pts[:, 0], rng.permutation(np.sort(pts[:, 0])))
    assert abs(np.corrcoef(pts.T)[0, 1]) < 0.5  # not the diagonal
    d = discrete_train_set(resolve_task(HMF))
    assert np.array_equal(d.stratified(11), np.asarray(d.values)[np.arange(11) % 9])


def test_split_sets_of_a_task_with_dims_are_boxes():
    s = resolve_task(HMF)
    assert split_set(s, "test") == ContextBox((0.5, 0.3), (2.5, 2.0))
    d = discrete_train_set(s)
    assert d.low == (0.75, 0.5) and d.high == (2.0, 1.5) and len(d.values) == 9


def test_the_diagonal_gaussian_is_the_sum_of_its_dims():
    rng = np.random.default_rng(0)
    x = rng.normal(1.0, 0.3, (20, 2))
    m, s = np.array([1.1, 0.9]), np.array([0.2, 0.4])
    want = gauss_logpdf(x[:, 0], 1.1, 0.2) + gauss_logpdf(x[:, 1], 0.9, 0.4)
    assert np.allclose(diag_logpdf(x, m, s), want)
    assert math.isclose(diag_kl(m, s, np.array([1.4, 1.0]), np.array([0.36, 0.29])),
                        gauss_kl(1.1, 0.2, 1.4, 0.36) + gauss_kl(0.9, 0.4, 1.0, 0.29))


def test_the_diagonal_update_on_one_dim_is_the_one_dim_update():
    rng = np.random.default_rng(1)
    c = np.clip(rng.normal(1.1, 0.2, 60), 0.75, 2.0)
    v = 5.0 - (c - 1.6) ** 2
    target = (1.375, 1.25 / math.sqrt(12))
    for alpha in (0.0, 3.0):
        m1, s1, i1 = spdrl_update(1.1, 0.2, c, v, target, alpha, 0.05)
        md, sd, idd = spdrl_update_diag(np.array([1.1]), np.array([0.2]), c[:, None], v,
                                        (np.array([target[0]]), np.array([target[1]])), alpha, 0.05)
        assert math.isclose(md[0], m1, rel_tol=1e-6) and math.isclose(sd[0], s1, rel_tol=1e-6)
        assert math.isclose(idd.kl_step, i1.kl_step, rel_tol=1e-5, abs_tol=1e-9)


def test_the_diagonal_update_moves_the_dim_the_values_depend_on_within_the_trust_region():
    rng = np.random.default_rng(2)
    mu, sigma = np.array([1.0, 1.0]), np.array([0.1, 0.1])
    c = rng.normal(mu, sigma, (4000, 2))
    v = 10.0 * c[:, 0]  # better with more mass; the friction says nothing
    target = (np.array([1.375, 1.0]), np.array([0.36, 0.29]))
    m, _, info = spdrl_update_diag(mu, sigma, c, v, target, 0.0, 0.05)
    assert info.accepted and info.kl_step <= 0.05 + 1e-9
    assert m[0] - mu[0] > 0.02 and abs(m[1] - mu[1]) < 0.5 * (m[0] - mu[0])


def test_the_diagonal_update_gradients_pass_scipy_check_grad():
    rng = np.random.default_rng(3)
    c = rng.normal([1.1, 0.9], [0.2, 0.3], (50, 2))
    v = 5.0 - (c[:, 0] - 1.4) ** 2 - 2 * (c[:, 1] - 0.7) ** 2
    target = (np.array([1.375, 1.0]), np.array([0.36, 0.29]))
    args = (np.array([1.1, 0.9]), np.array([0.2, 0.3]), c, v, target, 3.0, 0.05)
    assert_spdl_gradients(spdrl_update_diag, args, [[1.1, 0.9, math.log(0.2), math.log(0.3)],
                                                    [1.3, 0.7, math.log(0.35), math.log(0.1)]])


def test_point_cells_cluster_label_and_draw_within_their_resolution():
    box = ContextBox((0.75, 0.5), (2.0, 1.5))
    cells, eps = PointCells(box, 0.25), 0.25
    rng = np.random.default_rng(0)
    seen = [box.sample(rng) for _ in range(300)]
    for p in seen:
        cells.observe(p)
    c = cells.centers
    gaps = np.linalg.norm(c[:, None] - c[None], axis=-1)[np.triu_indices(len(c), 1)]
    assert gaps.min() > 0.5 * eps  # centres more than eps/2 apart
    lab = cells.label(torch.tensor(seen, dtype=torch.float64)).numpy()
    assert (np.linalg.norm(np.asarray(seen) - c[lab], axis=1) <= 0.5 * eps + 1e-12).all()
    for cell in range(cells.n):
        x = cells.draw(cell, rng)
        assert int(cells.label(torch.tensor([x], dtype=torch.float64))[0]) == cell
        assert np.linalg.norm(np.asarray(x) - c[cell]) <= 0.5 * eps + 1e-12
        assert all(lo <= v <= hi for v, lo, hi in zip(x, box.low, box.high, strict=True))
    n = cells.n
    assert not cells.observe(tuple(c[0]))  # a seen centre opens nothing
    assert cells.n == n
    d = PointCells(discrete_train_set(resolve_task(HMF)), 0.25)
    lab = d.label(torch.tensor([[1.9, 0.55], [0.8, 1.4]], dtype=torch.float64)).tolist()
    assert [d.centers[i].tolist() for i in lab] == [[2.0, 0.5], [0.75, 1.5]]
    assert not d.observe((1.0, 1.0)) and d.n == 9


def test_bcpo_labels_a_point_with_its_nearest_discrete_point():
    from bcpo_cli.algos import ALGOS

    cfg = make_run_config("bcpo", HMF, 0, 1000)
    agent = ALGOS["bcpo"].build(cfg, cfg.taskspec, torch.device("cpu"))
    pts = torch.tensor([[1.42, 1.0], [0.8, 0.6], [2.0, 1.5]])
    assert agent.labels(pts).tolist() == [4, 0, 8]
    rng = np.random.default_rng(0)
    drawn = {agent.next_context(rng) for _ in range(60)}
    assert drawn <= set(cfg.taskspec.discrete_points) and len(drawn) > 3


def test_stress_points_are_each_dims_line_and_the_pairs_grid():
    s = resolve_task(HMF)
    plan = EvalPlan("stress", grid=KappaGrid(0.1, 5.0, 4), episodes=2, stress=True, own_ranges=True)
    pts = plan.kappas(None, s)
    assert pts.shape == (2 * 4 * 2, 2) and plan.n_rollouts(s) == 16
    mass, fric = pts[:8], pts[8:]
    assert np.allclose(np.unique(mass[:, 0]), np.linspace(0.1, 5.0, 4)) and (mass[:, 1] == 1).all()
    assert np.allclose(np.unique(fric[:, 1]), np.linspace(0.1, 3.0, 4)) and (fric[:, 0] == 1).all()
    given = EvalPlan("stress", grid=KappaGrid(0.5, 2.0, 3), episodes=1, stress=True).kappas(None, s)
    assert np.allclose(given[3:, 1], [0.5, 1.25, 2.0])  # a --kappa range applies to every dim
    pair = EvalPlan("stress2d", grid=KappaGrid(0.1, 5.0, 4), episodes=1, stress=True, own_ranges=True,
                    pair=True).kappas(None, s)
    assert pair.shape == (100, 2)
    assert {tuple(p) for p in pair.round(6)} == {(round(a, 6), round(b, 6)) for a in np.linspace(0.1, 5.0, 10)
                                                for b in np.linspace(0.1, 3.0, 10)}


def test_shuffle_donors_of_points_are_half_the_order_away():
    pts = np.array([[1.0, 0.5], [2.0, 0.5], [1.0, 1.5], [2.0, 1.5]])
    donors = half_shift_donors(pts)  # lexicographic order 0, 2, 1, 3: each donor two places on
    assert donors.tolist() == [1, 0, 3, 2]
    assert (pts[donors, 0] != pts[:, 0]).all()  # the first scale always differs


@pytest.mark.trains
def test_the_stress_figure_draws_a_panel_per_dim_and_a_heat_map(tmp_path, monkeypatch):
    """Through the CLI: DR on the contract's 2-D task, stressed (lines and the 3 x 3 grid), then the
    figure, the robustness table and the bands' lines as data."""
    from bcpo_cli.reports import figures as F
    from bcpo_cli.store import ResultStore

    monkeypatch.chdir(tmp_path)
    (tmp_path / "tiny.toml").write_text('[sac]\nwarmup_steps = 100\nbatch_size = 32\nhidden = [32, 32]\n'
                                        '[eval]\n'
                                        'interval = 150\nepisodes = 2\n[env]\nmax_episode_steps = 60\n')
    db = f"sqlite:///{tmp_path / 'r.db'}"
    r = CliRunner().invoke(app, ["train", "--algo", "dr", "--env", CONTRACT, "--steps", "300", "--config",
                                 "tiny.toml", "--db", db])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(app, ["runs", "show", "1", "--db", db])
    text = " ".join(r.output.replace("│", " ").split())
    assert r.exit_code == 0 and "mass: body_mass of torso; train [0.8, 1.6]" in text, r.output
    assert "train_range" not in text  # the one-kappa fields a task with dims does not use
    r = CliRunner().invoke(app, ["stress", "--episodes", "1", "--db", db])
    assert r.exit_code == 0, r.output
    assert "stress2d" in r.output
    store = ResultStore(db)
    splits = [e["split"] for e in store.evaluations(1)]
    assert splits.count("stress") == 2 * 50 and splits.count("stress2d") == 9
    b = F.stress_bands(store)
    assert set(b.dim) == {"mass", "friction"} and len(b) == 100
    assert np.allclose(sorted(b[b.dim == "friction"].kappa), np.linspace(0.2, 2.5, 50))
    g = F.stress_grid(store)
    assert len(g) == 9 and set(g.x_dim) == {"mass"} and (g.n == 1).all()
    out = tmp_path / "stress.png"
    r = CliRunner().invoke(app, ["report", "--figure", "stress", "--out", str(out), "--db", db])
    assert r.exit_code == 0 and out.stat().st_size > 10_000, r.output
    r = CliRunner().invoke(app, ["report", "--table", "robustness", "--db", db])
    assert r.exit_code == 0 and "K = 109 stress contexts" in " ".join(r.output.split()), r.output
    r = CliRunner().invoke(app, ["stress", "--episodes", "1", "--db", db])
    assert r.exit_code == 0 and r.output.count("already hold this evaluation") == 2, r.output


def test_every_stored_run_of_the_example_keeps_its_hash():
    """The dims fields are hash-neutral: each run of results.db.example, rebuilt from its stored config
    by this code, has the hash it was stored under."""
    import json
    import sqlite3

    from bcpo_cli.experiment import config_from_dict

    c = sqlite3.connect(f"file:{ROOT / 'results.db.example'}?mode=ro", uri=True)
    rows = c.execute("SELECT config_hash, config_json FROM runs").fetchall()
    c.close()
    assert len(rows) > 100
    assert [h for h, js in rows if config_from_dict(json.loads(js)).config_hash() != h] == []


def _agent(algo: str, task: str = HMF):
    from bcpo_cli.algos import ALGOS

    cfg = make_run_config(algo, task, 0, 1000)
    return ALGOS[algo].build(cfg, cfg.taskspec, torch.device("cpu")), cfg.taskspec


def test_dr_draws_each_dim_uniformly_and_independently_on_the_box():
    agent, task = _agent("dr")
    rng = np.random.default_rng(0)
    pts = np.array([agent.next_context(rng) for _ in range(2000)])
    (l0, l1), (h0, h1) = task.box("train")
    assert pts[:, 0].min() >= l0 and pts[:, 0].max() <= h0 and pts[:, 1].min() >= l1 and pts[:, 1].max() <= h1
    assert abs(pts[:, 0].mean() - (l0 + h0) / 2) < 0.03 and abs(pts[:, 1].mean() - (l1 + h1) / 2) < 0.03
    assert abs(np.corrcoef(pts.T)[0, 1]) < 0.06


def test_rr_cycles_the_points_and_spdrl_samples_inside_the_box():
    rr, task = _agent("rr")
    rng = np.random.default_rng(0)
    assert [rr.next_context(rng) for _ in range(10)] == [task.discrete_points[i % 9] for i in range(10)]
    sp, _ = _agent("spdrl")
    assert sp.mu.tolist() == [1.0, 1.0] and sp.sigma.tolist() == [0.1, 0.1]
    pts = np.array([sp.next_context(rng) for _ in range(500)])
    assert (pts >= np.array(task.box("train")[0])).all() and (pts <= np.array(task.box("train")[1])).all()
    assert abs(pts[:, 0].std() - 0.1) < 0.02 and abs(pts[:, 1].std() - 0.1) < 0.02  # one sigma per dim
    assert np.allclose(sp.target[0], [1.375, 1.0]) and np.allclose(sp.target[1], [1.25, 1.0] / np.sqrt(12))


def test_mse_normalises_each_dim_over_its_own_training_range():
    mse, task = _agent("mse")
    lows, highs = (torch.tensor(b, dtype=torch.float32) for b in task.box("train"))
    assert torch.allclose(mse.normalise(torch.stack([lows, highs])), torch.tensor([[-1.0, -1.0], [1.0, 1.0]]))
