"""The curricula of RR, SPaCE and SPDRL: known answers on scripted values, the KL bound, state round
trips, and short trainings (cartpole and hopper) that reach SAC updates and curriculum updates."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch

from bcpo_cli import training
from bcpo_cli.algos import ALGOS
from bcpo_cli.algos.base import EpisodeInfo
from bcpo_cli.algos.space import order_instances, space_step
from bcpo_cli.algos.spdrl import alpha_schedule, gauss_kl, spdrl_update
from bcpo_cli.envs import CARTPOLE_DISCRETE, MUJOCO_DISCRETE, TASKS
from bcpo_cli.experiment import make_run_config
from bcpo_cli.store import ResultStore
from conftest import assert_spdl_gradients, interrupted_and_resumed, tiny_overrides

TARGET = (1.375, 1.25 / math.sqrt(12.0))
SHORT = {"space": {}, "spdrl": {"steps_per_iter": 100, "offset": 1, "min_episodes": 1, "min_steps": 0},
         "rr": {}}


def _agent(algo: str, env: str = "cartpole", **algo_params):
    cfg = make_run_config(algo, env, 0, 1000, {**tiny_overrides(), "algo": algo_params})
    return ALGOS[algo].build(cfg, TASKS[env], torch.device("cpu"))


def _ep(kappa: float, step: int) -> EpisodeInfo:
    return EpisodeInfo(kappa, 0.0, 10, step, np.zeros(5, dtype=np.float32))


# -- RR -----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("env", "values"), [("cartpole", CARTPOLE_DISCRETE), ("hopper", MUJOCO_DISCRETE)])
def test_rr_cycles_the_discrete_set_in_fixed_order(env, values):
    a = _agent("rr", env)
    rng = np.random.default_rng(0)
    got = [a.next_context(rng) for _ in range(2 * len(values) + 1)]
    assert got == [*values, *values, values[0]]
    b = _agent("rr", env)
    b.load_state_dict(a.state_dict())
    assert b.next_context(rng) == a.next_context(rng) == values[1]


@pytest.mark.parametrize(("env", "values"), [("cartpole", CARTPOLE_DISCRETE), ("hopper", MUJOCO_DISCRETE)])
def test_rr_starts_where_told_and_traces_each_episodes_index_and_kappa(env, values):
    """``algo.start`` = 2 (the default 0 hides the offset); the trace names the episode that just ended."""
    a = _agent("rr", env, start=2)
    rng = np.random.default_rng(0)
    for i in [2, 3, 0 if len(values) == 4 else 4]:
        k = a.next_context(rng)
        assert k == values[i]
        assert a.on_episode_end(_ep(k, 10), None) == {"curriculum/index": float(i), "curriculum/kappa": k}
    b = _agent("rr", env)
    b.load_state_dict(a.state_dict())
    assert b.current == a.current and b.next_context(rng) == a.next_context(rng)


# -- SPaCE --------------------------------------------------------------------------------------------------
def test_space_step_known_answer_on_a_scripted_value_sequence():
    """N = 4, eta = 0.1, kappa = 1, ascending (absolute) order; the answers are worked by hand."""
    seq = [
        [1.0, 2.0, 3.0, 4.0],    # first evaluation: no previous mean, no growth; mean over {0} = 1
        [1.05, 2.0, 3.0, 4.0],   # |1.05 - 1| = .05 <= .105: grow to 2 -> set {0, 1}
        [2.0, 1.0, 3.0, 4.0],    # mean over {0,1} = 1.5, |1.5 - 1.05| = .45 > .15: stay, reorder -> {1, 0}
        [1.6, 1.5, 3.0, 4.0],    # mean over {1,0} = 1.55, .05 <= .155: grow -> {1, 0, 2}
        [5.0, 5.0, 5.0, 0.0],    # mean over {1,0,2} = 5, 3.45 > .5: stay; order [3, 0, 1, 2] -> {3, 0, 1}
    ]
    sizes, sets, means = [], [], []
    current, last = [0], None
    for values in seq:
        s = space_step(np.array(values), current, last, 0.1, 1)
        current, last = s.order[: s.size].tolist(), s.mean
        sizes.append(s.size)
        sets.append(current)
        means.append(s.mean)
    assert sizes == [1, 2, 2, 3, 3]
    assert sets == [[0], [0, 1], [1, 0], [1, 0, 2], [3, 0, 1]]
    assert means == pytest.approx([1.0, 1.05, 1.5, 1.55, 5.0])


def test_space_threshold_uses_the_new_mean_like_the_original():
    # delta = .105: <= .1 * 1.105 (new mean, the original's overwritten last_q) but > .1 * 1.0 (old mean).
    assert space_step(np.array([1.105, 0.0]), [0], 1.0, 0.1, 1).grew
    assert not space_step(np.array([1.12, 0.0]), [0], 1.0, 0.1, 1).grew
    full = space_step(np.array([1.0, 1.0]), [0, 1], 1.0, 0.1, 1)
    assert not full.grew and full.size == 2
    assert space_step(np.array([1.0, 1.0, 1.0]), [0], 1.0, 0.1, 5).size == 3  # capped at N


def test_space_orderings():
    v, prev = np.array([3.0, 1.0, 2.0]), np.array([1.0, 0.5, 2.0])
    assert order_instances(v, None, "absolute").tolist() == [1, 2, 0]
    assert order_instances(v, prev, "improvement").tolist() == [0, 1, 2]      # gains 2, .5, 0
    assert order_instances(v, prev, "rel-improvement").tolist() == [0, 1, 2]  # 2, 1, 0


def test_space_default_order_is_the_papers_largest_improvement_first(monkeypatch):
    """Issue 21 (studies/space-order: the orderings were not told apart, so the paper's rule): the default
    ranks by improvement V_t - V_{t-1} (V_0 = 0), largest first, at every update; absolute (argsort V
    ascending, automl/SPaCE's --spl_mode default) would give other orders at both updates."""
    a = _agent("space", "cartpole")
    v1 = np.array([3.0, 1.0, 2.0, 8.0, 7.0, 6.0, 5.0, 4.0])
    v2 = v1 + np.array([0.0, 5.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5])  # gains: 5 at 1, 0.5 at 7, ties keep order
    script = iter([v1, v2])
    monkeypatch.setattr(a, "instance_values", lambda: next(script))
    a.iter_start = 0
    out = a._iterate(_ep(1.0, 10))
    assert a.order.tolist() == [3, 4, 5, 6, 7, 0, 2, 1]  # absolute: [1, 2, 0, 7, 6, 5, 4, 3]
    assert out["curriculum/instance0"] == CARTPOLE_DISCRETE[3]
    a._iterate(_ep(1.0, 20))
    assert a.order.tolist() == [1, 7, 0, 2, 3, 4, 5, 6]  # absolute: [2, 0, 7, 6, 1, 5, 4, 3]


def test_space_agent_grows_on_scripted_values_and_round_trips(monkeypatch):
    a = _agent("space", "hopper", order="absolute")
    script = iter([np.array([4.0, 3.0, 2.0, 1.0]), np.array([4.0, 3.0, 2.0, 1.5]),
                   np.array([4.0, 3.0, 2.0, 1.45]), np.array([4.0, 3.0, 2.0, 1.0])])
    monkeypatch.setattr(a, "instance_values", lambda: next(script))
    rng = np.random.default_rng(0)
    assert a.next_context(rng) == MUJOCO_DISCRETE[0]  # starts from instance 0
    step = 100  # tiny warm-up: the iteration clock starts at the first episode end after it
    out = a.on_episode_end(_ep(0.75, step + 1), None)
    assert out["curriculum/n_instances"] == 1 and "curriculum/mean_value" not in out
    out = a.on_episode_end(_ep(0.75, step + 11), None)  # iteration 1 (one pass of a 1-instance set)
    assert out["curriculum/n_instances"] == 1 and out["curriculum/instance0"] == MUJOCO_DISCRETE[3]
    assert a.next_context(rng) == MUJOCO_DISCRETE[3]
    out = a.on_episode_end(_ep(1.75, step + 21), None)  # mean 4 -> 1.5: no growth
    assert out["curriculum/grew"] == 0.0 and out["curriculum/mean_value"] == 1.5
    out = a.on_episode_end(_ep(1.75, step + 31), None)  # mean 1.5 -> 1.45: grow -> {3, 2}
    assert out["curriculum/grew"] == 1.0 and out["curriculum/n_instances"] == 2
    assert [out["curriculum/instance0"], out["curriculum/instance1"]] == [1.75, 1.42]
    assert [a.next_context(rng) for _ in range(3)] == [1.75, 1.42, 1.75]
    b = _agent("space", "hopper", order="absolute")
    b.load_state_dict(a.state_dict())
    assert [b.next_context(rng) for _ in range(2)] == [a.next_context(rng) for _ in range(2)]
    assert (b.size, b.last_mean, b.iter_start, b.iter_episodes) == (a.size, a.last_mean, a.iter_start,
                                                                   a.iter_episodes)
    out = a.on_episode_end(_ep(1.75, step + 41), None)  # one episode of a 2-instance pass: not yet
    assert "curriculum/mean_value" not in out
    out = a.on_episode_end(_ep(1.42, step + 51), None)
    assert "curriculum/mean_value" in out


def _space_episodes(a, n: int, length: int = 500) -> list[tuple[float, set, dict]]:
    """Play ``n`` scripted episodes of ``length`` steps after the warm-up: (kappa, the active set when
    the episode began, the episode-end output)."""
    rng = np.random.default_rng(0)
    a.on_episode_end(_ep(a.next_context(rng), 200), None)  # warm-up over: the iteration clock starts
    step, got = 200, []
    for _ in range(n):
        active = {float(a.kappas[i]) for i in a.order[: a.size]}
        k = a.next_context(rng)
        assert k in active
        step += length
        got.append((k, active, a.on_episode_end(_ep(k, step), None)))
    return got


def test_space_trains_every_active_instance_with_episodes_longer_than_an_iteration(monkeypatch):
    """Issue 9: 500-step episodes with the default config.  Between two curriculum updates every instance
    of the active set must get an episode (the old step-counted iteration trained only order[0])."""
    a = _agent("space", "cartpole")
    assert a.p.iteration == "adaptive" and a.p.order == "improvement"
    monkeypatch.setattr(a, "instance_values", lambda: np.full(8, 5.0))  # flat: grows at every update
    trained, checked = [], 0
    for k, active, out in _space_episodes(a, 60):
        trained.append(k)
        if "curriculum/mean_value" in out:  # an update: the iteration that ended trained all of `active`
            assert sorted(trained) == sorted(active), (trained, active)
            checked += 1
            trained = []
    assert a.size == 8 and checked >= 8


def test_space_round_robin_counter_keeps_counting_across_iterations(monkeypatch):
    """As the original's ``inst_id``: a fixed 2,048-step iteration holds ~4 episodes of 500 steps; with
    a counter reset at every update only the first 4-5 of 8 instances would ever be trained."""
    a = _agent("space", "cartpole", iteration="fixed")
    a.size = 8
    monkeypatch.setattr(a, "instance_values", lambda: np.full(8, 5.0))
    got = _space_episodes(a, 16)
    assert sum("curriculum/mean_value" in out for _, _, out in got) >= 3
    cycle = [float(v) for v in CARTPOLE_DISCRETE] * 3
    assert [k for k, _, _ in got] == cycle[1:17]  # the warm-up episode took instance 0


def test_space_probe_counts_its_env_steps_outside_the_budget(monkeypatch):
    a = _agent("space", "cartpole", probe_steps=30)
    a.iter_start = 0
    vals = a.instance_values()
    assert vals.shape == (8,) and 8 <= a.probe_env_steps <= 8 * 30
    out = a._iterate(_ep(1.0, 10))
    assert out["time/probe_env_steps"] == a.probe_env_steps >= 16


def test_space_probe_tells_instances_apart_where_the_critic_at_s0_cannot():
    torch.manual_seed(0)
    probe = _agent("space", "cartpole", probe_steps=60).instance_values()
    torch.manual_seed(0)
    at_s0 = _agent("space", "cartpole", probe_steps=0).instance_values()
    assert probe.shape == at_s0.shape == (8,)
    assert np.ptp(at_s0) < 1e-6  # the same reset state for every kappa: the critic cannot tell them apart
    assert np.ptp(probe) > 1e-3 * np.abs(probe).max()


# -- SPDRL --------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("alpha", [0.0, 1.0, 50.0])
@pytest.mark.parametrize("shape", ["rising", "falling", "peak", "flat"])
def test_spdrl_update_keeps_the_kl_bound(alpha, shape):
    rng = np.random.default_rng(1)
    mu, sigma = 1.0, 0.1
    c = np.clip(rng.normal(mu, sigma, 40), 0.75, 2.0)
    v = {"rising": 10 * c, "falling": -10 * c, "peak": -50 * (c - 1.1) ** 2, "flat": np.ones_like(c)}[shape]
    m1, s1, info = spdrl_update(mu, sigma, c, v, TARGET, alpha, 0.05)
    assert info.accepted
    assert gauss_kl(mu, sigma, m1, s1) <= 0.05 + 1e-12
    assert info.objective_new <= info.objective_old


def test_spdrl_moves_toward_the_target_on_a_scripted_value_function():
    """V(kappa) = 10 - (kappa - 1.4)^2 rewards spreading toward the middle; alpha > 0 pulls to the target."""
    rng = np.random.default_rng(2)
    mu, sigma = 1.0, 0.1
    kls = [gauss_kl(mu, sigma, *TARGET)]
    for it in range(1, 41):
        c = np.clip(rng.normal(mu, sigma, 60), 0.75, 2.0)
        v = 10.0 - (c - 1.4) ** 2
        alpha = alpha_schedule(it, float(v.mean()), kls[-1], 1.1, 5)
        new_mu, new_sigma, info = spdrl_update(mu, sigma, c, v, TARGET, alpha, 0.05)
        assert gauss_kl(mu, sigma, new_mu, new_sigma) <= 0.05 + 1e-12
        mu, sigma = new_mu, new_sigma
        kls.append(info.kl_target)
    assert kls[-1] < 0.1 * kls[0]
    assert abs(mu - TARGET[0]) < 0.1 and abs(sigma - TARGET[1]) < 0.1
    assert all(b <= a + 1e-9 for a, b in itertools.pairwise(kls[6:]))  # monotone once alpha > 0


def test_spdrl_alpha_schedule():
    """spdl PercentageAlphaFunction: alpha = 0 while the update count is below the offset."""
    assert alpha_schedule(24, 100.0, 2.0, 1.1, 25) == 0.0
    assert alpha_schedule(25, 100.0, 2.0, 1.1, 25) == pytest.approx(55.0)
    assert alpha_schedule(26, -3.0, 2.0, 1.1, 25) == 0.0
    assert alpha_schedule(26, 1.0, 0.0, 1.1, 25) == 1e5


@pytest.mark.trains
def test_spdrl_alpha_turns_on_at_the_sources_iteration_and_the_buffer_waits_for_the_first_update():
    """Updates from iteration 5 on, one per iteration: alpha is first > 0 at iteration 29 (the 25th
    teacher update), and the first update reads every episode since the start."""
    a = _agent("spdrl", "cartpole", steps_per_iter=100, min_episodes=2, min_steps=0)
    a.episode_value = lambda ep, buf: 10.0 * ep.kappa
    rng = np.random.default_rng(0)
    outs = {}
    for i in range(1, 41):  # tiny_overrides: the warm-up (the teacher's clock start) ends at step 100
        a.on_episode_end(_ep(a.next_context(rng), 100 + 100 * i - 50), None)
        outs[i] = a.on_episode_end(_ep(a.next_context(rng), 100 + 100 * i), None)
    assert min(i for i in outs if outs[i]["curriculum/teacher_updates"] > 0) == 5
    assert outs[5]["curriculum/n_contexts"] == 10 and outs[6]["curriculum/n_contexts"] == 2
    first_alpha = min(i for i in outs if outs[i]["curriculum/alpha"] > 0)
    assert first_alpha == 29 and outs[29]["curriculum/teacher_updates"] == 25


def test_spdrl_iterations_scale_to_the_budget_and_alpha_acts_within_a_short_run():
    """Defaults on a 30k-step CartPole run (warm-up 3,000): 400 iterations of 27,000 / 400 = 67.5 steps;
    50-step episodes, and an update waits for 2,048 steps of episodes (41 episodes, 2,050 steps).  The
    first update comes at the first iteration end after step 5,050 (5,050 itself: iteration 30), with
    alpha > 0 (30 >= offset + alpha_offset - 1 = 29), although it is the 1st actual update (the
    update-count clock would wait for the 25th); the second at 7,150 (iteration 61: 7,100 had no new
    iteration).  Warm-up episodes never enter the context buffer."""
    cfg = make_run_config("spdrl", "cartpole", 0, 30_000, {})
    a = ALGOS["spdrl"].build(cfg, TASKS["cartpole"], torch.device("cpu"))
    assert a.iter_len == 67.5 and a.iteration_at(3000) == 0 and a.iteration_at(3000 + 1957) == 28
    a.episode_value = lambda ep, buf: 10.0 * ep.kappa
    assert a.on_episode_end(EpisodeInfo(1.0, 0.0, 50, 2990, np.zeros(5, dtype=np.float32)), None) == {}
    assert a.contexts == [] and a.data_steps == 0
    rng = np.random.default_rng(0)
    updates = []
    for step in range(3050, 7201, 50):
        out = a.on_episode_end(EpisodeInfo(a.next_context(rng), 0.0, 50, step,
                                           np.zeros(5, dtype=np.float32)), None)
        if out.get("curriculum/updated") is not None and out["curriculum/teacher_updates"] > len(updates):
            updates.append((step, out["curriculum/iteration"], out["curriculum/alpha"],
                            out["curriculum/n_contexts"]))
    assert [(s, i, n) for s, i, _, n in updates] == [(5050, 30, 41), (7150, 61, 42)]
    assert all(alpha > 0 for _, _, alpha, _ in updates)
    lit_cfg = make_run_config("spdrl", "cartpole", 0, 30_000, {"algo": {"steps_per_iter": 2048}})
    lit = ALGOS["spdrl"].build(lit_cfg, TASKS["cartpole"], torch.device("cpu"))
    assert lit.iter_len == 2048.0 and lit.iteration_at(3000 + 2048 * 3) == 3


def test_spdrl_defers_an_update_until_it_has_min_episodes():
    a = _agent("spdrl", "cartpole", steps_per_iter=100, offset=1, min_episodes=3, min_steps=0)
    a.episode_value = lambda ep, buf: 1.0
    out1 = a.on_episode_end(_ep(1.0, 200), None)  # 1 episode: no update, buffer kept
    out2 = a.on_episode_end(_ep(1.0, 300), None)  # 2
    assert out1["curriculum/teacher_updates"] == out2["curriculum/teacher_updates"] == 0
    assert len(a.contexts) == 2
    out3 = a.on_episode_end(_ep(1.0, 400), None)
    assert out3["curriculum/teacher_updates"] == 1 and out3["curriculum/n_contexts"] == 3 and not a.contexts


def test_spdrl_gradients_pass_scipy_check_grad():
    """The analytic gradients of the SPDL objective and of the KL trust-region constraint that
    ``spdrl_update`` hands to trust-constr, against finite differences (scipy.optimize.check_grad)."""
    rng = np.random.default_rng(3)
    c = np.clip(rng.normal(1.1, 0.2, 50), 0.75, 2.0)
    v = 5.0 - (c - 1.4) ** 2
    assert_spdl_gradients(spdrl_update, (1.1, 0.2, c, v, TARGET, 3.0, 0.05),
                          [[1.1, math.log(0.2)], [1.3, math.log(0.35)], [0.9, math.log(0.05)]])


def test_spdrl_agent_samples_clipped_and_updates_each_iteration():
    a = _agent("spdrl", "cartpole", steps_per_iter=100, offset=1, mu0=0.8, sigma0=0.5, min_episodes=1,
               min_steps=0)
    rng = np.random.default_rng(0)
    ks = np.array([a.next_context(rng) for _ in range(200)])
    assert ks.min() == 0.75 and ks.max() <= 2.0
    a.episode_value = lambda ep, buf: 10.0 * ep.kappa  # scripted: larger kappa is better
    for k, step in [(0.9, 140), (1.0, 180)]:
        assert "curriculum/mu" not in a.on_episode_end(_ep(k, step), None)
    out = a.on_episode_end(_ep(1.2, 220), None)
    assert out["curriculum/updated"] == 1.0 and out["curriculum/mu"] > 0.8
    assert out["curriculum/kl_step"] <= 0.05 + 1e-12 and a.contexts == []
    b = _agent("spdrl", "cartpole", steps_per_iter=100, offset=1)
    b.load_state_dict(a.state_dict())
    assert (b.mu, b.sigma, b.iteration, b.updates) == (a.mu, a.sigma, a.iteration, a.updates)


# -- training through the real loop -------------------------------------------------------------------------
CURRICULUM_KEY = {"rr": "curriculum/index", "space": "curriculum/mean_value", "spdrl": "curriculum/mu"}


@pytest.mark.trains
@pytest.mark.parametrize("env", ["cartpole", "hopper"])
@pytest.mark.parametrize("algo", ["rr", "space", "spdrl"])
def test_short_training_reaches_updates_and_records_the_curriculum(db_url, algo, env):
    torch.set_num_threads(1)
    ov = {**tiny_overrides(), "algo": SHORT[algo]}
    ov["eval"] = {"interval": 300, "episodes": 2}
    res = training.run(make_run_config(algo, env, 0, 300, ov), db_url)
    assert res.status == "COMPLETED", res.detail
    store = ResultStore(db_url)
    last = store.latest_metrics(res.run_id)
    assert "loss/critic" in last and CURRICULUM_KEY[algo] in last
    trace = store.metric_series(res.run_id, CURRICULUM_KEY[algo])
    if algo == "rr":
        n = len(TASKS[env].discrete_train)
        assert [v for _, v in trace] == [float(i % n) for i in range(len(trace))]


@pytest.mark.parametrize("algo", ["space", "spdrl"])
def test_resume_restores_the_curriculum_exactly(db_url, algo, monkeypatch):
    monkeypatch.setattr(training, "LOG_INTERVAL", 50)
    torch.set_num_threads(1)
    cfg = make_run_config(algo, "cartpole", 3, 600, {**tiny_overrides(), "algo": SHORT[algo]})
    ref_url, ref_id, run_id = interrupted_and_resumed(cfg, db_url)
    key = CURRICULUM_KEY[algo]
    want = ResultStore(ref_url).metric_series(ref_id, key)
    assert len(want) >= 2
    assert ResultStore(db_url).metric_series(run_id, key) == want
    assert ResultStore(db_url).evaluations(run_id) == ResultStore(ref_url).evaluations(ref_id)


# -- value signals: known answers ---------------------------------------------------------------------------
class _ConstSAC:
    """critic_value(s) = v for every state; the actor's mean action is 0."""

    def __init__(self, v: float) -> None:
        self.v = v
        self.actor = self
        self.critic = self

    def act(self, obs, deterministic):
        return torch.zeros(obs.shape[0], 1)

    def __call__(self, obs, act):
        return torch.full((2, obs.shape[0]), self.v)


class _ScriptedEnv:
    """Reward kappa every step; terminates (or truncates) after ``length`` steps."""

    def __init__(self, length: int, truncate: bool) -> None:
        import gymnasium as gym
        self.length, self.truncate = length, truncate
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,))

    def set_kappa(self, k):
        self.k = k

    def reset(self, seed=None):
        self.t = 0
        return np.zeros(3, dtype=np.float32), {}

    def step(self, a):
        self.t += 1
        end = self.t >= self.length
        return (np.full(3, self.t, dtype=np.float32), self.k, end and not self.truncate,
                end and self.truncate, {})


def test_probe_values_known_answer():
    """sum_{t<H} g^t r + g^H V if still running after H steps; no bootstrap after a termination; the
    bootstrap at the truncation step after a time-limit end."""
    from bcpo_cli.algos.valuation import probe_rollouts
    g, H, V = 0.9, 5, 7.0
    envs = [_ScriptedEnv(100, False), _ScriptedEnv(3, False), _ScriptedEnv(2, True)]
    vals, steps = probe_rollouts(_ConstSAC(V), envs, [1.0, 2.0, 3.0], [0, 0, 0], H, g, torch.device("cpu"))
    want = [sum(g**t for t in range(5)) + g**5 * V,
            2.0 * sum(g**t for t in range(3)),
            3.0 * (1 + g) + g**2 * V]
    assert np.allclose(vals, want) and steps == 5 + 3 + 2


def test_episode_value_known_answer():
    """The discounted return of the newest episode, plus g^L V(s_L) only when it was truncated."""
    from bcpo_cli.algos.valuation import episode_value
    from bcpo_cli.buffer import ReplayBuffer
    g, V = 0.5, 10.0
    for terminated in (True, False):
        buf = ReplayBuffer(50, 3, 1, 1, "cpu")
        for _ in range(4):  # an older episode that must not count
            buf.add(np.zeros(3), np.zeros(1), 100.0, np.zeros(3), False, np.ones(1), 0)
        for t, r in enumerate([1.0, 2.0, 4.0]):
            buf.add(np.zeros(3), np.zeros(1), r, np.zeros(3), terminated and t == 2, np.ones(1), 4)
        got = episode_value(_ConstSAC(V), buf, 3, g)
        want = 1.0 + 0.5 * 2.0 + 0.25 * 4.0 + (0.0 if terminated else 0.125 * V)
        assert got == pytest.approx(want)
