"""The contract every algorithm in the registry must meet (adding an algorithm adds it here for free):
it trains on CartPole (and, for training, round trip and resume, on a file-defined task:
``tests/data/contract-task.toml``) through the real loop and reaches its updates, is deterministic under a
seed, round-trips its state (same actions after load), and resumes exactly after an interruption.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from bcpo_cli import training
from bcpo_cli.algos import ALGOS
from bcpo_cli.buffer import Window
from bcpo_cli.experiment import make_run_config
from bcpo_cli.posthoc import EvalPlan, evaluate_run
from bcpo_cli.store import ResultStore
from conftest import interrupted_and_resumed, tiny_overrides

ALGO_NAMES = sorted(ALGOS)
FILE_TASK = str(Path(__file__).parent / "data" / "contract-task.toml")
"""A file-defined task (issue 25): Hopper with friction and gravity scaled together, ranges of its own."""
DIMS_TASK = str(Path(__file__).parent / "data" / "contract-dims.toml")
"""A task with two context dimensions (mass x friction, each its own ranges): every algorithm on points."""
TASK_IDS = {"cartpole": "cartpole", FILE_TASK: "file-task", DIMS_TASK: "dims-task"}


FILE_TASK_BCPO = {"algo": {"enc_ratio": 2.0, "n_pretrain": 200}}
"""On the file task BCPO runs a cheaper inner loop than its defaults (CartPole keeps them)."""


def _cfg(algo: str, seed: int = 0, steps: int = 400, env: str = "cartpole"):
    extra = FILE_TASK_BCPO if env in (FILE_TASK, DIMS_TASK) and algo == "bcpo" else {}
    return make_run_config(algo, env, seed, steps, {**tiny_overrides(), **extra})


@pytest.mark.parametrize("algo", ALGO_NAMES)
@pytest.mark.parametrize("env", list(TASK_IDS), ids=list(TASK_IDS.values()))
def test_trains_and_its_final_policy_reproduces_the_final_evaluation(db_url, algo, env):
    cfg = _cfg(algo, env=env)
    res = training.run(cfg, db_url)
    assert res.status == "COMPLETED", res.detail
    store = ResultStore(db_url)
    last = store.latest_metrics(res.run_id)
    assert "loss/critic" in last and "loss/actor" in last
    assert "eval/test_return" in last and "eval/train_return" in last
    # The stored final policy, rebuilt from the stored config in a fresh agent, gives the same rollouts
    # as the run's own final evaluation (same seeds, same contexts).
    rec = store.get_run(str(res.run_id))
    final = [e for e in store.evaluations(res.run_id) if e["step"] == cfg.steps]
    for split in ("train", "test"):
        plan = EvalPlan(split, contexts=split, episodes=cfg.eval.episodes)
        evaluate_run(store, rec, plan, training.artifacts_root(store), torch.device("cpu"))
    again = [e for e in store.evaluations(res.run_id) if e["step"] == cfg.steps]
    key = lambda e: (e["split"], e["episode"])  # noqa: E731
    # stored beside the training-time rows (which stay as they were), as <split>@posthoc
    assert sorted([e for e in again if "@" not in e["split"]], key=key) == sorted(final, key=key)
    posthoc = [{**e, "split": e["split"].removesuffix("@posthoc")} for e in again if "@" in e["split"]]
    assert sorted(posthoc, key=key) == sorted(final, key=key) and len(final) == 2 * cfg.eval.episodes
    # the contexts are the task's own: its test range, its training set
    lo, hi = cfg.taskspec.test_range
    assert all(lo <= e["kappa"] <= hi for e in final if e["split"] == "test")
    train = cfg.taskspec.train_range
    assert all(train[0] <= e["kappa"] <= train[1] for e in final if e["split"] == "train" and algo != "sac")
    for split in ("test", "train"):  # every dim of every point inside its own box (a task with dims)
        low, high = cfg.taskspec.box(split)
        inside = [all(lo <= x <= hi for x, lo, hi in zip(e["context"], low, high, strict=True))
                  for e in final if e["split"] == split]
        assert all(inside) or not cfg.taskspec.dims or (split == "train" and algo == "sac")


@pytest.mark.parametrize("algo", ALGO_NAMES)
def test_deterministic_under_a_seed(db_url, algo):
    torch.set_num_threads(1)
    a = training.run(_cfg(algo, seed=5), db_url)
    other = db_url.replace("results.db", "other.db")
    b = training.run(_cfg(algo, seed=5), other)
    ea = [e["episode_return"] for e in ResultStore(db_url).evaluations(a.run_id)]
    eb = [e["episode_return"] for e in ResultStore(other).evaluations(b.run_id)]
    assert ea == eb and len(ea) > 0


@pytest.mark.parametrize("algo", ALGO_NAMES)
def test_results_do_not_depend_on_the_thread_count(db_url, algo):
    """The core budget (``cores``) picks 1 or 2 threads by the host's load, so a seeded run must not
    depend on it: the encoders keep Table 5's sizes here, where a layer norm's parameter gradient did."""
    a = training.run(_cfg(algo, seed=3, steps=300), db_url, threads=1)
    other = db_url.replace("results.db", "two.db")
    b = training.run(_cfg(algo, seed=3, steps=300), other, threads=2)
    ea = [e["episode_return"] for e in ResultStore(db_url).evaluations(a.run_id)]
    eb = [e["episode_return"] for e in ResultStore(other).evaluations(b.run_id)]
    la, lb = (ResultStore(u).latest_metrics(r.run_id) for u, r in ((db_url, a), (other, b)))
    assert ea == eb and len(ea) > 0
    assert {k: v for k, v in la.items() if not k.startswith("time/")} == \
        {k: v for k, v in lb.items() if not k.startswith("time/")}


@pytest.mark.parametrize("algo", ALGO_NAMES)
@pytest.mark.parametrize("env", list(TASK_IDS), ids=list(TASK_IDS.values()))
def test_state_round_trip_gives_same_actions(algo, env):
    cfg = _cfg(algo, env=env)
    task, dev = cfg.taskspec, torch.device("cpu")
    torch.manual_seed(0)
    a = ALGOS[algo].build(cfg, task, dev)
    torch.manual_seed(1)
    b = ALGOS[algo].build(cfg, task, dev)
    b.load_state_dict(a.state_dict())
    obs = torch.randn(4, task.obs_dim)
    k = max(a.window, 1)
    w = Window(torch.randn(4, k, task.obs_dim + task.act_dim + 1), torch.ones(4, k, dtype=torch.bool))
    assert torch.equal(a.act(obs, w, True), b.act(obs, w, True))


@pytest.mark.parametrize("algo", ALGO_NAMES)
@pytest.mark.parametrize("env", list(TASK_IDS), ids=list(TASK_IDS.values()))
def test_resume_after_interrupt_is_exact(db_url, algo, env, monkeypatch):
    monkeypatch.setattr(training, "LOG_INTERVAL", 50)
    ref_url, ref_id, run_id = interrupted_and_resumed(_cfg(algo, seed=2, steps=600, env=env), db_url)
    assert ResultStore(db_url).evaluations(run_id) == ResultStore(ref_url).evaluations(ref_id)


@pytest.mark.parametrize("algo", ALGO_NAMES)
@pytest.mark.parametrize("env", ["cartpole", "hopper"])
def test_batched_evaluation_equals_one_rollout_at_a_time(algo, env):
    """evaluation.RowInvariant: a rollout's return does not depend on how many rollouts share its batch
    (without it, BLAS rounds F.linear differently for 1-10 rows, and the returns drift apart)."""
    from bcpo_cli.bench import eval_speed

    torch.manual_seed(0)
    assert eval_speed(algo, env, "cpu", episodes=12, horizon=60).identical


@pytest.mark.parametrize("algo", ALGO_NAMES)
def test_a_coded_agent_acts_on_its_code_and_only_those_listed_have_one(algo):
    """``bcpo eval --latent`` replaces the code between ``code`` and ``act_on_code``: for every agent with
    a code, acting on its own code is acting (so a replaced code is the only change), and the CLI's list
    of coded algorithms is exactly the registry's agents with a code."""
    from bcpo_cli.algos.base import has_code
    from bcpo_cli.cli.evaluate import CODED

    cfg = _cfg(algo)
    task = cfg.taskspec
    torch.manual_seed(0)
    agent = ALGOS[algo].build(cfg, task, torch.device("cpu"))
    assert has_code(agent) == (algo in CODED)
    if not has_code(agent):
        return
    obs = torch.randn(5, task.obs_dim)
    k = max(agent.window, 1)
    mask = torch.ones(5, k, dtype=torch.bool)
    mask[0] = False  # an episode's first step: an empty window
    w = Window(torch.randn(5, k, task.obs_dim + task.act_dim + 1), mask)
    z = agent.code(obs, w)
    assert z.shape == (5, agent.code_dim)
    assert torch.equal(agent.act_on_code(obs, z, True), agent.act(obs, w, True))
    assert not torch.equal(agent.act_on_code(obs, z + 1.0, True), agent.act(obs, w, True))
