"""MSE, ObsAug and PEARL (issue 4): product-of-Gaussians known answer, gradient routing, ObsAug's input
size, PEARL's recent same-task context windows, and a smoke run of each on every paper task."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from bcpo_cli import training
from bcpo_cli.algos import ALGOS
from bcpo_cli.algos.base import EpisodeInfo
from bcpo_cli.algos.pearl import oyster_kl_weight, product_of_gaussians, task_kl
from bcpo_cli.buffer import ReplayBuffer, Window
from bcpo_cli.encoders import WINDOW, Gaussian, flatten_window
from bcpo_cli.envs import PAPER_TASKS, TASKS
from bcpo_cli.experiment import make_run_config
from bcpo_cli.sac import SACBatch, actor_loss, critic_loss
from bcpo_cli.store import ResultStore

EXPLICIT = ("mse", "obsaug", "pearl")


def _agent(algo: str, env: str = "cartpole", **algo_params):
    cfg = make_run_config(algo, env, 0, 1000, {"sac": {"batch_size": 16, "hidden": [32, 32]},
                                                "algo": algo_params})
    torch.manual_seed(0)
    return ALGOS[algo].build(cfg, TASKS[env], torch.device("cpu"))


def _buffer(task: str = "cartpole", episodes: int = 3, length: int = 30) -> ReplayBuffer:
    """Random transitions, ``episodes`` episodes of ``length`` steps at contexts 1.0, 1.5, 2.0, ..."""
    t = TASKS[task]
    buf = ReplayBuffer(1000, t.obs_dim, t.act_dim, t.context_dim, "cpu")
    rng = np.random.default_rng(0)
    for e in range(episodes):
        start = buf.t
        for _ in range(length):
            buf.add(rng.normal(size=t.obs_dim), rng.uniform(-1, 1, t.act_dim), float(rng.normal()),
                    rng.normal(size=t.obs_dim), False, np.full(t.context_dim, 1.0 + 0.5 * e), start)
    return buf


def _grads(module: torch.nn.Module) -> bool:
    return any(p.grad is not None and p.grad.abs().sum() > 0 for p in module.parameters())


def _zero(*modules: torch.nn.Module) -> None:
    for m in modules:
        for p in m.parameters():
            p.grad = None


# -- product of Gaussians ------------------------------------------------------------------------------
def test_product_of_gaussians_known_answer():
    mu = torch.tensor([[[0.0], [2.0], [100.0]]])
    var = torch.ones(1, 3, 1)
    q = product_of_gaussians(mu, var, torch.tensor([[True, True, False]]))  # third entry is padding
    assert torch.allclose(q.mean, torch.tensor([[1.0]]))
    assert torch.allclose((2 * q.log_std).exp(), torch.tensor([[0.5]]))
    # Unequal precisions: sigma^2 = 1 / (1 + 1/4) = 0.8, mu = 0.8 * (0 + 2 / 4) = 0.4.
    q = product_of_gaussians(mu[:, :2], torch.tensor([[[1.0], [4.0]]]), torch.ones(1, 2, dtype=torch.bool))
    assert math.isclose(q.mean.item(), 0.4, rel_tol=1e-6)
    assert math.isclose((2 * q.log_std).exp().item(), 0.8, rel_tol=1e-6)


def test_product_of_gaussians_with_nothing_valid_is_the_prior():
    mu, var = torch.randn(2, 4, 3), torch.rand(2, 4, 3) + 0.1
    mask = torch.tensor([[False] * 4, [True, False, False, False]])
    q = product_of_gaussians(mu, var, mask)
    assert torch.equal(q.mean[0], torch.zeros(3)) and torch.equal(q.log_std[0], torch.zeros(3))
    assert torch.allclose(q.mean[1], mu[1, 0]) and torch.allclose((2 * q.log_std[1]).exp(), var[1, 0])
    mu.requires_grad_(True)
    product_of_gaussians(mu, var, mask).mean.sum().backward()
    assert torch.isfinite(mu.grad).all() and mu.grad[0].abs().sum() == 0


def test_pearl_posterior_is_permutation_invariant():
    agent = _agent("pearl")
    b = _buffer().sample(8, window=WINDOW)
    w = agent.factors(b.window, b.obs)
    perm = torch.randperm(WINDOW)
    a, b = agent.encoder(w), agent.encoder(Window(w.sar[:, perm], w.mask[:, perm]))
    assert torch.allclose(a.mean, b.mean, atol=1e-5) and torch.allclose(a.log_std, b.log_std, atol=1e-5)


# -- ObsAug ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("env", ["cartpole", "hopper"])
def test_obsaug_input_size(env):
    agent, t = _agent("obsaug", env), TASKS[env]
    expected = t.obs_dim + WINDOW * (t.obs_dim + t.act_dim + 1) + WINDOW
    assert agent.sac.actor.trunk[0].in_features == expected
    assert agent.sac.critic.net[0].weight.shape[1] == expected + t.act_dim
    assert [m.out_features for m in agent.sac.actor.trunk if isinstance(m, torch.nn.Linear)] == [32, 32]


def test_obsaug_routing_is_sacs_and_features_are_the_window():
    agent = _agent("obsaug")
    b = _buffer().sample(16, window=WINDOW)
    x = agent.augment(b.obs, b.window)
    assert torch.equal(x, torch.cat([b.obs, flatten_window(b.window)], 1)) and not x.requires_grad
    sac = agent.sac
    critic_loss(sac.critic, sac.critic_target, sac.actor, _sacbatch(agent, b), 0.99, 0.1).loss.backward()
    assert _grads(sac.critic) and not _grads(sac.actor)
    _zero(sac.critic)
    actor_loss(sac.actor, sac.critic, x, 0.1).loss.backward(inputs=list(sac.actor.parameters()))
    assert _grads(sac.actor) and not _grads(sac.critic)


def _sacbatch(agent, b):
    return SACBatch(agent.augment(b.obs, b.window), b.act, b.rew, agent.augment(b.next_obs, b.next_window),
                    b.terminated)


# -- MSE -------------------------------------------------------------------------------------------------
def test_mse_sac_losses_never_move_the_regressor():
    agent = _agent("mse")
    b = _buffer().sample(16, window=WINDOW)
    sac = agent.sac
    critic_loss(sac.critic, sac.critic_target, sac.actor, _sacbatch(agent, b), 0.99, 0.1).loss.backward()
    actor_loss(sac.actor, sac.critic, agent.augment(b.obs, b.window), 0.1).loss.backward()
    assert _grads(sac.critic) and _grads(sac.actor) and not _grads(agent.regressor)


def test_mse_loss_moves_only_the_regressor_and_targets_the_normalised_context():
    agent = _agent("mse")
    b = _buffer().sample(16, window=WINDOW)
    nominal = torch.tensor([0.23, 0.64, 0.94])
    assert torch.allclose(agent.normalise(nominal * 0.75), -torch.ones(3), atol=1e-6)
    assert torch.allclose(agent.normalise(nominal * 2.0), torch.ones(3), atol=1e-6)
    sac0 = [p.clone() for p in agent.sac.parameters()]
    reg0 = [p.clone() for p in agent.regressor.parameters()]
    stats = agent.extra_update(b)
    assert set(stats) == {"loss/sysid", "train/sysid_kappa_mae"}
    assert all(not v.requires_grad for v in stats.values())
    assert all(torch.equal(a, p) for a, p in zip(sac0, agent.sac.parameters(), strict=True))
    assert any(not torch.equal(a, p) for a, p in zip(reg0, agent.regressor.parameters(), strict=True))


def test_mse_regressor_learns_the_context():
    """On windows whose rewards reveal the context, the joint update drives the sysid loss down."""
    agent = _agent("mse", encoder_hidden=[32])
    buf = _buffer(episodes=3, length=60)
    buf.data[:, 6] = buf.data[:, -3] * 3  # cartpole row: obs 0-4, act 5, rew 6; reward = 3 x pole mass
    first = [agent.update(buf, 0)["loss/sysid"].item() for _ in range(5)]
    for _ in range(300):
        last = agent.update(buf, 0)["loss/sysid"].item()
    assert last < 0.2 * np.mean(first)


# -- PEARL -----------------------------------------------------------------------------------------------
def _pearl_with_history():
    """A PEARL agent whose tasks 0 and 1 each have a finished episode in the buffer."""
    agent = _agent("pearl")
    t = TASKS["cartpole"]
    buf = ReplayBuffer(1000, t.obs_dim, t.act_dim, t.context_dim, "cpu")
    rng = np.random.default_rng(0)
    for tid in (0, 1):
        start, kappa = buf.t, agent.train_set.values[tid]
        for _ in range(30):
            buf.add(rng.normal(size=5), rng.uniform(-1, 1, 1), float(rng.normal()), rng.normal(size=5),
                    False, np.array([0.23, 0.64, 0.94]) * kappa, start)
        agent.on_episode_end(EpisodeInfo(kappa, 0.0, 30, buf.t, np.zeros(5)), buf)
    return agent, buf


def test_pearl_gradient_routing():
    agent, buf = _pearl_with_history()
    b = buf.sample(16)
    sac, enc = agent.sac, agent.encoder
    q, kl = agent.posterior(buf, b.context)
    z = q.rsample()
    agent.critic_loss(b, z).loss.backward(retain_graph=True)
    assert _grads(sac.critic) and _grads(enc) and not _grads(sac.actor)
    _zero(sac, enc)
    kl.backward(retain_graph=True)
    assert kl > 0 and _grads(enc) and not _grads(sac)
    _zero(sac, enc)
    agent.policy_loss(b, z).loss.backward(inputs=list(sac.actor.parameters()) + list(enc.parameters()))
    assert _grads(sac.actor) and not _grads(enc) and not _grads(sac.critic)
    assert all(not p.requires_grad for p in sac.critic_target.parameters())


def test_pearl_update_moves_everything_but_the_targets_only_by_polyak():
    agent, buf = _pearl_with_history()
    sac = agent.sac
    before = {n: [p.clone() for p in m.parameters()]
              for n, m in [("actor", sac.actor), ("critic", sac.critic), ("enc", agent.encoder)]}
    tgt0 = [p.clone() for p in sac.critic_target.parameters()]
    stats = agent.update(buf, 0)
    assert {"loss/critic", "loss/actor", "loss/kl"} <= set(stats)
    assert all(not v.requires_grad for v in stats.values())
    for n, m in [("actor", sac.actor), ("critic", sac.critic), ("enc", agent.encoder)]:
        assert any(not torch.equal(a, p) for a, p in zip(before[n], m.parameters(), strict=True)), n
    tau = agent.cfg.sac.tau
    for t, t0, s in zip(sac.critic_target.parameters(), tgt0, sac.critic.parameters(), strict=True):
        assert torch.allclose(t, (1 - tau) * t0 + tau * s, atol=1e-7)


def test_pearl_context_windows_come_from_the_same_tasks_recent_data():
    agent = _agent("pearl", recent_steps=30)
    t = TASKS["cartpole"]
    buf = ReplayBuffer(1000, t.obs_dim, t.act_dim, t.context_dim, "cpu")
    values = agent.train_set.values
    plan = [0, 1, 0, 0]  # task ids of four 20-step episodes: task 0 keeps its newest two (>= 30 steps)
    for tid in plan:
        start = buf.t
        ctx = np.array([0.23, 0.64, 0.94]) * values[tid]
        for _ in range(20):
            obs = np.full(t.obs_dim, float(buf.t))
            buf.add(obs, np.zeros(1), 0.0, np.zeros(t.obs_dim), False, ctx, start)
        agent.on_episode_end(EpisodeInfo(values[tid], 0.0, 20, buf.t, np.zeros(5)), buf)
    assert agent.recent[0] == [(40, 60), (60, 80)] and agent.recent[1] == [(20, 40)]
    m = agent.p.contexts_per_task
    w, ok = agent.context_windows(buf)
    assert w.sar.shape == (len(values) * m, WINDOW, 7 + 5)  # (s, a, r, s') factors
    assert ok.tolist() == [True] * 2 * m + [False] * (len(values) - 2) * m
    last = w.sar[:, -1, 0]  # the window's newest step index (obs[0] = step index)
    assert ((last >= 40) & (last < 80))[:m].all() and ((last >= 20) & (last < 40))[m:2 * m].all()
    assert w.mask[: 2 * m, -1].all() and not w.mask[2 * m:].any()
    # Each RL transition reads a context row of its own task; unknown tasks get the prior.
    b = buf.sample(64)
    rows, known = agent.assign(b.context)
    task1 = b.context[:, 0] > 0.23 * values[0] + 1e-4
    assert known.all() and (rows // m == task1.long()).all()
    q, _ = agent.posterior(buf, torch.full_like(b.context, 9.0))
    assert torch.equal(q.mean, torch.zeros_like(q.mean)) and torch.equal(q.log_std, torch.zeros_like(q.mean))


def test_pearl_trains_on_the_discrete_set_and_acts_from_the_prior_at_an_episode_start():
    agent = _agent("pearl", "hopper")
    assert agent.train_set.values == TASKS["hopper"].discrete_train
    rng = np.random.default_rng(0)
    assert {agent.next_context(rng) for _ in range(200)} == set(TASKS["hopper"].discrete_train)
    empty = Window(torch.zeros(2, WINDOW, 15 + 11), torch.zeros(2, WINDOW, dtype=torch.bool))
    q = agent.encoder(empty)
    assert torch.equal(q.mean, torch.zeros(2, 4)) and torch.equal(q.log_std, torch.zeros(2, 4))


def test_pearl_factors_are_s_a_r_next_s():
    """oyster use_next_obs_in_context: each factor is (s, a, r, s').  Inside a window s' is the next
    step's s; the newest step's s' is the row's next_obs (context windows) or the live obs (acting)."""
    agent = _agent("pearl")
    assert agent.encoder.net[0].in_features == 5 + 1 + 1 + 5
    buf = _buffer(episodes=2, length=30)
    b = buf.get(torch.tensor([3, 20, 45]), window=WINDOW)
    f = agent.factors(b.next_window, b.next_obs)
    sar = b.next_window.sar
    assert torch.equal(f.sar[:, :, :7], sar)
    assert torch.equal(f.sar[:, :-1, 7:] * f.mask[:, :-1, None], sar[:, 1:, :5] * f.mask[:, :-1, None])
    assert torch.equal(f.sar[:, -1, 7:], b.next_obs)
    assert torch.equal(f.mask, b.next_window.mask) and float(f.sar[0, :-4].abs().sum()) == 0.0
    w, _ = agent.context_windows(buf)
    assert w.sar.shape[-1] == 12
    seen = []
    real = agent.encoder.forward
    agent.encoder.forward = lambda x: seen.append(x) or real(x)
    obs = torch.randn(3, 5)
    agent.act(obs, b.window, False)
    assert torch.equal(seen[-1].sar[:, -1, 7:] * b.window.mask[:, -1:], obs * b.window.mask[:, -1:])
    plain = _agent("pearl", next_obs_in_context=False)
    assert plain.encoder.net[0].in_features == 7 and plain.factors(b.window, obs) is b.window


def test_pearl_kl_weight_changes_the_encoder_gradient():
    """The encoder's gradient is d(L_Q)/d(phi) + kl_weight * d(KL)/d(phi): two weights differ by exactly
    the KL gradient times their difference (a kl_weight the update ignored would give equal gradients)."""
    grads = {}
    for kw in (0.0, 0.1, 1.0):
        agent, buf = _pearl_with_history()
        agent.kl_weight = kw  # the resolved weight the update uses
        torch.manual_seed(7)
        agent.update(buf, 0)
        grads[kw] = torch.cat([p.grad.flatten() for p in agent.encoder.parameters()])
    assert not torch.allclose(grads[0.1], grads[0.0])
    assert torch.allclose(grads[1.0] - grads[0.0], 10 * (grads[0.1] - grads[0.0]), atol=1e-5, rtol=1e-3)


def test_pearl_kl_term_is_summed_over_tasks_known_answer():
    """KL = sum over tasks of the task's mean over its m contexts (oyster sums over its meta-batch).
    CartPole: 8 tasks x m = 4 rows; tasks 0-2 have data; task t's rows are N(t + 1, I) in 2-D, so each
    row's KL(q || N(0, I)) = (t + 1)^2 and the term is 1 + 4 + 9 = 14 (a mean over tasks gives 14 / 8
    or 14 / 3; a sum over rows, 56)."""
    agent = _agent("pearl")
    m, n_tasks = agent.p.contexts_per_task, 8
    assert agent.latent == 2 and len(agent.train_set.values) == n_tasks
    rows = torch.arange(n_tasks * m) // m
    ok = rows < 3
    mean = (rows + 1).float().unsqueeze(1).expand(-1, 2)
    agent.context_windows = lambda buffer: (None, ok)
    agent.encoder = lambda w: Gaussian(mean, torch.zeros_like(mean))
    _, kl = agent.posterior(None, torch.zeros(1, agent.task_ctx.shape[1]))
    assert kl.item() == pytest.approx(14.0)
    assert task_kl(Gaussian(mean, torch.zeros_like(mean)), ok, m).item() == pytest.approx(14.0)


def test_pearl_kl_weight_defaults_to_oysters_balance():
    """kl_lambda * meta_batch / (n_tasks * reward_scale^2): 0.1 * 16 / (8 * 25) on CartPole, 0.1 * 10 /
    (4 * 25) on Hopper, 0.1 * 16 / (4 * 25) on Ant; an explicit kl_weight is used as given."""
    assert oyster_kl_weight("cartpole", 8) == pytest.approx(0.008)
    assert oyster_kl_weight("hopper", 4) == pytest.approx(0.01)
    assert oyster_kl_weight("ant", 4) == pytest.approx(0.016)
    assert _agent("pearl").kl_weight == pytest.approx(0.008)
    assert _agent("pearl", "hopper").kl_weight == pytest.approx(0.01)
    assert _agent("pearl", kl_weight=0.1).kl_weight == 0.1


# -- smoke on every task ---------------------------------------------------------------------------------
@pytest.mark.trains
@pytest.mark.parametrize("env", PAPER_TASKS)
def test_smoke_every_task_reaches_updates(db_url, env):
    torch.set_num_threads(1)
    for algo in EXPLICIT:
        algo_params = {} if algo == "obsaug" else {"encoder_hidden": [16]}
        ov = {"sac": {"warmup_steps": 100, "batch_size": 16, "hidden": [16, 16]},
              "eval": {"interval": 1000, "episodes": 1, "splits": ["test"]},
              "env": {"max_episode_steps": 60}, "algo": algo_params}
        res = training.run(make_run_config(algo, env, 0, 200, ov), db_url)
        assert res.status == "COMPLETED", (algo, res.detail)
        last = ResultStore(db_url).latest_metrics(res.run_id)
        assert "loss/critic" in last and "eval/test_return" in last, algo
        assert {"mse": "loss/sysid", "pearl": "loss/kl"}.get(algo, "loss/actor") in last, algo
