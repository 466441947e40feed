"""Final policies, ``bcpo eval`` / ``bcpo stress`` / ``bcpo ablate``, and plain SAC."""

from __future__ import annotations

import hashlib
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from bcpo_cli import training
from bcpo_cli.ablation import BETA_VARIANTS, DEFAULT_BETA_VARIANT, is_main_run
from bcpo_cli.algos import ALGOS
from bcpo_cli.cli import app
from bcpo_cli.config import ConfigError
from bcpo_cli.envs import TASKS
from bcpo_cli.experiment import make_run_config
from bcpo_cli.policy import PolicyError, load_policy, save_policy
from bcpo_cli.posthoc import EvalPlan, KappaGrid
from bcpo_cli.store import ResultStore
from conftest import tiny_overrides

runner = CliRunner()


def _invoke(*args: str):
    r = runner.invoke(app, list(args), catch_exceptions=False)
    r.text = " ".join(r.output.split())  # rich wraps long messages at the terminal width
    return r


def _tiny_toml(tmp_path: Path) -> Path:
    p = tmp_path / "tiny.toml"
    p.write_text('[sac]\nwarmup_steps = 100\nbatch_size = 32\nhidden = [32, 32]\n'
                 '[eval]\ninterval = 150\nepisodes = 2\n[env]\nmax_episode_steps = 100\n')
    return p


@pytest.fixture()
def trained(db_url):
    """One COMPLETED DR CartPole run (300 steps) and its config."""
    cfg = make_run_config("dr", "cartpole", 0, 300, tiny_overrides())
    res = training.run(cfg, db_url)
    assert res.status == "COMPLETED"
    return cfg, res.run_id


# -- kappa grids and plans -------------------------------------------------------------------------------
def test_kappa_grid_parses_and_spaces_evenly():
    g = KappaGrid.parse("0.1:5.0")
    assert (g.low, g.high, g.n) == (0.1, 5.0, 50)
    assert np.allclose(KappaGrid.parse("1:3:5").values(), [1.0, 1.5, 2.0, 2.5, 3.0])


@pytest.mark.parametrize("text", ["5.0:0.1", "a:b", "0.1:5.0:0", "0.1:5.0:1", "1", "1:2:3:4", "-1:2",
                                  "1:1", "0.1:nan", "0.1:5:x"])
def test_malformed_kappa_ranges_say_what_is_valid(text):
    with pytest.raises(ConfigError, match="A:B"):
        KappaGrid.parse(text)


def test_plan_kappas_grid_repeats_each_value_per_rollout():
    plan = EvalPlan("stress", grid=KappaGrid(1.0, 2.0, 3), episodes=2)
    assert plan.kappas(None, None).tolist() == [1.0, 1.0, 1.5, 1.5, 2.0, 2.0]  # type: ignore[arg-type]
    assert plan.n_rollouts() == 6


@pytest.mark.parametrize("kw", [{"contexts": "moon"}, {"contexts": "test", "episodes": 0},
                                {}, {"contexts": "test", "grid": KappaGrid(1, 2, 2)}])
def test_bad_plans_are_refused(kw):
    with pytest.raises(ConfigError):
        EvalPlan("test", **kw)


# -- the final policy ------------------------------------------------------------------------------------
def test_completed_run_keeps_only_its_policy(db_url, trained):
    cfg, rid = trained
    store = ResultStore(db_url)
    kinds = [k for k, _, _ in store.artifacts(rid)]
    assert kinds == ["policy"]
    directory = training.artifacts_root(store) / cfg.config_hash()
    assert sorted(p.name for p in directory.iterdir()) == ["policy.pt"]


# the evil file is a plain pickle, whose protocol torch's weights-only loader remarks on before refusing it
@pytest.mark.filterwarnings("ignore:Detected pickle protocol:UserWarning")
def test_policy_refuses_pickled_code_and_wrong_shapes(tmp_path):
    cfg = make_run_config("bcpo", "cartpole", 0, 300, tiny_overrides())
    dev = torch.device("cpu")
    agent = ALGOS["bcpo"].build(cfg, TASKS["cartpole"], dev)
    path = save_policy(agent, tmp_path)
    again = load_policy(cfg, path, dev)
    obs, w = torch.randn(3, TASKS["cartpole"].obs_dim), None
    from bcpo_cli.buffer import Window

    sar = TASKS["cartpole"].obs_dim + TASKS["cartpole"].act_dim + 1
    w = Window(torch.randn(3, 10, sar), torch.ones(3, 10, dtype=torch.bool))
    assert torch.equal(agent.act(obs, w, True), again.act(obs, w, True))

    evil = tmp_path / "evil.pt"
    evil.write_bytes(pickle.dumps(Path("/")))  # an arbitrary object, not tensors
    with pytest.raises(PolicyError, match="cannot read"):
        load_policy(cfg, evil, dev)
    other = make_run_config("bcpo", "hopper", 0, 300, tiny_overrides())
    with pytest.raises(PolicyError, match="does not fit"):
        load_policy(other, path, dev)
    with pytest.raises(PolicyError, match="does not exist"):
        load_policy(cfg, tmp_path / "none.pt", dev)


# -- eval / stress through the CLI ---------------------------------------------------------------------
def _digest(url: str) -> str:
    return hashlib.sha256(Path(url.removeprefix("sqlite:///")).read_bytes()).hexdigest()


def test_eval_rerun_skips_what_is_stored_and_force_replaces_it(db_url, trained, monkeypatch):
    cfg, rid = trained
    from bcpo_cli import posthoc

    r = _invoke("eval", "--db", db_url, "--contexts", "test", "--episodes", "3")
    assert r.exit_code == 0, r.output
    rolled = []
    real = posthoc.evaluate
    monkeypatch.setattr(posthoc, "evaluate", lambda *a, **k: rolled.append(1) or real(*a, **k))
    before = _digest(db_url)
    r = _invoke("eval", "--db", db_url, "--contexts", "test", "--episodes", "3")
    assert r.exit_code == 0 and "skipping 1 run(s)" in r.output and not rolled
    assert _digest(db_url) == before
    r = _invoke("eval", "--db", db_url, "--contexts", "test", "--episodes", "4")  # another plan: runs
    assert r.exit_code == 0 and "skipping" not in r.output and rolled
    r = _invoke("eval", "--db", db_url, "--contexts", "test", "--episodes", "3", "--force")
    assert r.exit_code == 0 and "skipping" not in r.output and len(rolled) == 2
    store = ResultStore(db_url)
    rows = [e for e in store.evaluations(rid) if e["split"] == "test@posthoc" and e["step"] == cfg.steps]
    assert [e["episode"] for e in rows] == [0, 1, 2]
    series = store.metric_series(rid, "eval/test@posthoc_return")
    assert [s for s, _ in series] == [cfg.steps]
    assert series[-1][1] == pytest.approx(np.mean([e["episode_return"] for e in rows]))


@pytest.mark.parametrize("args", [["--contexts", "stress", "--label", "test", "--force"],
                                  ["--contexts", "test", "--episodes", "5", "--force"],
                                  ["--kappa", "1:2:3", "--label", "train"]])
def test_posthoc_eval_never_replaces_the_training_time_rows(db_url, trained, args):
    """The rows the reports read (the run's own train/test evaluations, eval.episodes = 2 here) survive
    any post-hoc label, --force included; the post-hoc rows go to <label>@posthoc."""
    _, rid = trained
    store = ResultStore(db_url)
    own = lambda: ([e for e in store.evaluations(rid) if "@" not in e["split"]],  # noqa: E731
                   store.metric_series(rid, "eval/test_return"),
                   store.metric_series(rid, "eval/train_return"))
    before = own()
    r = _invoke("eval", "--db", db_url, *args)
    assert r.exit_code == 0, r.output
    assert own() == before
    label = args[args.index("--label") + 1] if "--label" in args else "test"
    assert any(e["split"] == f"{label}@posthoc" for e in store.evaluations(rid)) and "@posthoc" in r.text


def test_a_posthoc_label_training_did_not_use_is_stored_as_given(db_url, trained):
    _, rid = trained
    r = _invoke("eval", "--db", db_url, "--kappa", "1:2:3", "--episodes", "1", "--label", "fine")
    assert r.exit_code == 0, r.output
    assert {e["split"] for e in ResultStore(db_url).evaluations(rid)} == {"train", "test", "fine"}


def test_stress_stores_the_grid_as_split_stress(db_url, trained):
    cfg, rid = trained
    r = _invoke("stress", "--db", db_url, "--kappa", "0.1:5.0:4", "--episodes", "2")
    assert r.exit_code == 0, r.output
    rows = [e for e in ResultStore(db_url).evaluations(rid) if e["split"] == "stress"]
    assert len(rows) == 8 and {e["step"] for e in rows} == {cfg.steps}
    assert sorted({round(e["kappa"], 6) for e in rows}) == [0.1, 1.733333, 3.366667, 5.0]
    # CartPole scales pole mass, pole length and cart mass together (Sec. 7.1): the stored context shows it.
    assert rows[-1]["context"][1] == pytest.approx(5.0 * rows[0]["context"][1] / 0.1, rel=1e-4)


@pytest.mark.parametrize(
    "args, needle",
    [
        (["stress", "--kappa", "5.0:0.1"], "0 < A < B"),
        (["stress", "--kappa", "a:b"], "A:B"),
        (["stress", "--kappa", "0.1:5.0:0"], "N = 0"),
        (["stress", "--episodes", "0"], "--episodes"),
        (["eval", "--contexts", "moon"], "valid: train, test, stress"),
        (["eval", "--contexts", "test", "--kappa", "1:2"], "not both"),
        (["eval", "--label", "Has Space"], "--label"),
        (["eval", "--run", "999"], "no run '999'"),
        (["eval", "--algo", "nope"], "valid: dr"),
        (["eval", "--env", "mars"], "valid: cartpole"),
        (["eval", "--device", "tpu"], "valid: cpu"),
    ],
)
def test_eval_bad_input_exits_2_and_writes_nothing(db_url, trained, args, needle):
    before = _digest(db_url)
    r = _invoke(*args, "--db", db_url)
    assert r.exit_code == 2 and needle in r.text, r.output
    assert _digest(db_url) == before


def test_eval_without_final_policy_exits_2(db_url, trained):
    _, rid = trained
    store = ResultStore(db_url)
    store.delete_artifact(rid, "policy")
    before = _digest(db_url)
    r = _invoke("eval", "--db", db_url, "--run", str(rid))
    assert r.exit_code == 2 and "no final policy" in r.text
    assert _digest(db_url) == before


def test_stress_skips_a_stressed_run_without_policy_and_goes_on(db_url, trained):
    """A run that already holds the grid needs no policy: an old run that kept none is skipped, not an
    error that stops the stress test of every other run (as it did over the reproduction's database)."""
    _, rid = trained
    grid = ("--kappa", "0.1:5.0:4", "--episodes", "2")
    assert _invoke("stress", "--db", db_url, *grid).exit_code == 0
    second = training.run(make_run_config("dr", "cartpole", 1, 300, tiny_overrides()), db_url)
    store = ResultStore(db_url)
    store.delete_artifact(rid, "policy")
    store.close()
    r = _invoke("stress", "--db", db_url, *grid)
    assert r.exit_code == 0 and "skipping 1 run(s)" in r.text, r.output
    assert len([e for e in ResultStore(db_url).evaluations(second.run_id) if e["split"] == "stress"]) == 8
    forced = _invoke("stress", "--db", db_url, *grid, "--force")  # --force needs the policy: an error
    assert forced.exit_code == 2 and "no final policy" in forced.text, forced.output


def test_eval_finds_the_policy_of_a_database_moved_elsewhere(db_url, trained, tmp_path):
    moved = tmp_path / "moved"
    moved.mkdir()
    src = Path(db_url.removeprefix("sqlite:///"))
    (moved / "results.db").write_bytes(src.read_bytes())
    src.with_suffix(".artifacts").rename(moved / "results.artifacts")
    r = _invoke("eval", "--db", str(moved / "results.db"), "--contexts", "train", "--episodes", "2")
    assert r.exit_code == 0, r.output


def test_eval_of_a_missing_database_creates_nothing(tmp_path):
    r = _invoke("eval", "--db", str(tmp_path / "none.db"))
    assert r.exit_code == 2 and "does not exist" in r.text
    assert not (tmp_path / "none.db").exists()


# -- ablate -------------------------------------------------------------------------------------------
def test_ablate_beta_tags_variants_and_skips_done(db_url, tmp_path):
    cfg = _tiny_toml(tmp_path)
    args = ["ablate", "--beta", "--steps", "200", "--seeds", "1", "--config", str(cfg), "--db", db_url,
            "--variant", "static-0.5", "--variant", DEFAULT_BETA_VARIANT, "--workers", "1"]
    r = _invoke(*args)
    assert r.exit_code == 0, r.output
    store = ResultStore(db_url)
    runs = store.list_runs(tag="ablation=beta:*")
    assert len(runs) == 2 and all(x.status == "COMPLETED" for x in runs)
    static = store.list_runs(tag="ablation=beta:static-0.5")[0]
    assert store.params(static.id)["algo_params.beta_schedule"] == "constant"
    assert store.params(static.id)["algo_params.beta_start"] == 0.5
    assert not is_main_run(store.tags(static.id))
    default = store.list_runs(tag=f"ablation=beta:{DEFAULT_BETA_VARIANT}")[0]
    assert is_main_run(store.tags(default.id))
    # The default variant is the plain BCPO run with the same settings.
    plain = make_run_config("bcpo", "cartpole", 0, 200, __import__("tomllib").loads(cfg.read_text()))
    assert default.config_hash == plain.config_hash()
    r = _invoke(*args)
    assert r.exit_code == 0 and "nothing to do" in r.text


@pytest.mark.parametrize(
    "args, needle",
    [([], "--beta"), (["--beta", "--variant", "huge"], "valid: static-0.1"),
     (["--beta", "--seeds", "0"], "--seeds"), (["--beta", "--env", "mars"], "valid: cartpole")],
)
def test_ablate_bad_input(db_url, args, needle):
    r = _invoke("ablate", *args, "--db", db_url)
    assert r.exit_code == 2 and needle in r.text, r.output
    assert not Path(db_url.removeprefix("sqlite:///")).exists()


def test_beta_variants_match_the_paper():
    static = [v.start for v in BETA_VARIANTS if v.static]
    assert static == [0.1, 0.5, 1.0]  # Fig. 6(a): fixed settings {0.1, 0.5, 1.0}
    linear = [v for v in BETA_VARIANTS if not v.static]
    assert len(linear) == 3 and all(v.start < v.end for v in linear)
    d = next(v for v in linear if v.name == DEFAULT_BETA_VARIANT)
    assert (d.start, d.end) == (1e-4, 0.1)  # Table 5
    assert d.beta(0.5) == pytest.approx((1e-4 + 0.1) / 2)


# -- plain SAC ------------------------------------------------------------------------------------------
def test_plain_sac_trains_on_the_default_task_only(db_url):
    cfg = make_run_config("sac", "hopper", 0, 300, tiny_overrides())
    agent = ALGOS["sac"].build(cfg, TASKS["hopper"], torch.device("cpu"))
    rng = np.random.default_rng(0)
    assert {agent.next_context(rng) for _ in range(20)} == {1.0}
    res = training.run(cfg, db_url)
    kappas = [v for _, v in ResultStore(db_url).metric_series(res.run_id, "train/kappa")]
    assert kappas and set(kappas) == {1.0}
    train_rows = [e for e in ResultStore(db_url).evaluations(res.run_id) if e["split"] == "train"]
    assert {e["kappa"] for e in train_rows} == {1.0}


@pytest.mark.parametrize("args", [["--kappa", "1:2:2", "--label", "stress"], ["--contexts", "stress"],
                                  ["--contexts", "stress", "--force"]])
def test_eval_never_replaces_the_stress_tests_rows(db_url, trained, args):
    """Only `bcpo stress` writes split stress (Fig. 5's rows): `eval --label stress` or `--contexts
    stress` (whose label defaults to stress) store theirs as stress@posthoc, --force included."""
    _, rid = trained
    assert _invoke("stress", "--db", db_url, "--kappa", "0.1:5.0:4", "--episodes", "2").exit_code == 0
    store = ResultStore(db_url)
    stress = lambda: [e for e in store.evaluations(rid) if e["split"] == "stress"]  # noqa: E731
    before = stress()
    assert len(before) == 8
    r = _invoke("eval", "--db", db_url, *args)
    assert r.exit_code == 0, r.output
    assert stress() == before and "stress@posthoc" in r.text
    assert any(e["split"] == "stress@posthoc" for e in store.evaluations(rid))
