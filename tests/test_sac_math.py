"""Known-answer tests of the SAC math: TD target, tanh log-prob, Polyak, critic loss on a tiny batch."""

from __future__ import annotations

import math

import pytest
import torch
from torch.distributions import Normal, TransformedDistribution
from torch.distributions.transforms import TanhTransform

from bcpo_cli.config import SACConfig
from bcpo_cli.nets import EnsembleLinear, TwinQ, tanh_gaussian_log_prob
from bcpo_cli.sac import SAC, SACBatch, critic_loss, polyak_, td_target


def test_td_target_terminated_cuts_truncated_bootstraps():
    rew = torch.tensor([1.0, 1.0, 1.0])
    terminated = torch.tensor([0.0, 1.0, 0.0])  # row 2 is a time-limit truncation: terminated = 0
    next_q = torch.tensor([10.0, 10.0, 10.0])
    next_logp = torch.tensor([-2.0, -2.0, -2.0])
    y = td_target(rew, terminated, next_q, next_logp, gamma=0.99, alpha=0.1)
    soft_v = 10.0 - 0.1 * -2.0  # 10.2
    assert torch.allclose(y, torch.tensor([1 + 0.99 * soft_v, 1.0, 1 + 0.99 * soft_v]))


def test_tanh_log_prob_matches_torch_distributions():
    # float64 and |u| < 3 so that torch's atanh-based reference is itself accurate.
    torch.manual_seed(0)
    mean = torch.randn(64, 3, dtype=torch.float64)
    log_std = torch.randn(64, 3, dtype=torch.float64).clamp(-2, 0)
    u = (mean + log_std.exp() * torch.randn(64, 3, dtype=torch.float64)).clamp(-3, 3)
    ref = TransformedDistribution(Normal(mean, log_std.exp()), [TanhTransform()])
    expected = ref.log_prob(torch.tanh(u)).sum(-1)
    got = tanh_gaussian_log_prob(u, mean, log_std)
    assert torch.allclose(got, expected, atol=1e-8)
    naive = (Normal(mean, log_std.exp()).log_prob(u) - torch.log(1 - torch.tanh(u) ** 2)).sum(-1)
    assert torch.allclose(got, naive, atol=1e-8)


def test_tanh_log_prob_1d_known_value():
    # u = 0, mean 0, std 1: log N(0) = -0.5 log(2 pi); tanh'(0) = 1 so no correction.
    got = tanh_gaussian_log_prob(torch.zeros(1, 1), torch.zeros(1, 1), torch.zeros(1, 1))
    assert math.isclose(got.item(), -0.5 * math.log(2 * math.pi), rel_tol=1e-6)


def test_polyak_update_known_answer():
    t, s = [torch.tensor([0.0, 10.0])], [torch.tensor([1.0, 0.0])]
    polyak_(t, s, 0.25)
    assert torch.allclose(t[0], torch.tensor([0.25, 7.5]))


def test_ensemble_linear_matches_two_linears():
    layer = EnsembleLinear(2, 4, 3)
    x = torch.randn(5, 4)
    out = layer(x)
    for i in range(2):
        assert torch.allclose(out[i], x @ layer.weight[i] + layer.bias[i], atol=1e-6)
    assert torch.allclose(layer(torch.stack([x, 2 * x])), torch.stack([out[0], layer(2 * x)[1]]),
                          atol=1e-5)


def test_critic_loss_uses_min_of_targets_and_masks_termination():
    torch.manual_seed(0)
    sac = SAC(3, 1, (8,), SACConfig(), torch.device("cpu"))
    b = SACBatch(torch.randn(3, 3), torch.rand(3, 1) * 2 - 1, torch.tensor([1.0, 2.0, 3.0]),
                 torch.randn(3, 3), torch.tensor([0.0, 1.0, 0.0]))
    torch.manual_seed(1)
    out = critic_loss(sac.critic, sac.critic_target, sac.actor, b, 0.99, 0.1)
    torch.manual_seed(1)
    nxt = sac.actor(b.next_obs)
    q_next = sac.critic_target(b.next_obs, nxt.action).min(0).values
    y = b.rew + 0.99 * (1 - b.terminated) * (q_next - 0.1 * nxt.log_prob)
    assert torch.allclose(out.target, y.detach())
    assert out.target[1] == b.rew[1]  # terminated: no bootstrap
    q = sac.critic(b.obs, b.act)
    assert torch.allclose(out.loss, ((q - y) ** 2).mean(1).sum())


def test_twin_q_shapes():
    q = TwinQ(5, 2, (16, 16))
    assert q(torch.randn(7, 5), torch.randn(7, 2)).shape == (2, 7)


def test_kl_to_standard_normal_known_answers():
    from bcpo_cli.encoders import Gaussian, kl_to_standard_normal

    zero = kl_to_standard_normal(Gaussian(torch.zeros(2, 3), torch.zeros(2, 3)))
    assert torch.allclose(zero, torch.zeros(2))
    # 1-D: mu = 1, sigma = 2 -> 0.5 * (1 + 4 - 1 - 2 ln 2) = 2 - ln 2
    q = Gaussian(torch.tensor([[1.0]]), torch.tensor([[math.log(2.0)]]))
    assert math.isclose(kl_to_standard_normal(q).item(), 2 - math.log(2), rel_tol=1e-6)
    ref = torch.distributions.kl_divergence(
        torch.distributions.Normal(torch.tensor([0.3, -1.2]), torch.tensor([0.5, 1.7])),
        torch.distributions.Normal(0.0, 1.0)).sum()
    q = Gaussian(torch.tensor([[0.3, -1.2]]), torch.tensor([[0.5, 1.7]]).log())
    assert math.isclose(kl_to_standard_normal(q).item(), ref.item(), rel_tol=1e-5)


def test_window_encoder_shapes_follow_table5():
    from bcpo_cli.buffer import Window
    from bcpo_cli.encoders import WindowEncoder, encoder_shape

    shape = encoder_shape("humanoid")
    assert shape.hidden == (512, 512, 128) and shape.latent == 30
    assert encoder_shape("cartpole") == type(shape)((256, 256, 64), 2)
    enc = WindowEncoder(10, 7, (16,), 2)
    q = enc(Window(torch.randn(5, 10, 7), torch.ones(5, 10, dtype=torch.bool)))
    assert q.mean.shape == (5, 2) and q.rsample().shape == (5, 2)


def test_window_encoder_clamps_log_sigma_to_its_bounds():
    """log sigma is clamped to [LOG_STD_MIN, LOG_STD_MAX] = [-10, 2]; the mean is not (known answer: the
    output layer's bias alone sets the raw outputs past both bounds and inside them)."""
    from bcpo_cli.buffer import Window
    from bcpo_cli.encoders import LOG_STD_MAX, LOG_STD_MIN, WindowEncoder

    enc = WindowEncoder(4, 3, (8,), 3)
    out = enc.net[-1]
    with torch.no_grad():
        out.weight.zero_()
        out.bias.copy_(torch.tensor([-30.0, 0.5, 9.0, -20.0, -1.5, 5.0]))  # [mu | raw log sigma]
    q = enc(Window(torch.randn(2, 4, 3), torch.ones(2, 4, dtype=torch.bool)))
    assert (LOG_STD_MIN, LOG_STD_MAX) == (-10.0, 2.0)
    assert torch.equal(q.mean, torch.tensor([[-30.0, 0.5, 9.0]] * 2))
    assert torch.equal(q.log_std, torch.tensor([[-10.0, -1.5, 2.0]] * 2))


def test_actor_loss_known_value():
    """``E[alpha log pi(a|s) - min_i Q_i(s, a)]`` on scripted actor and critics (default run: a flipped
    sign or a max instead of the min changes the number)."""
    from bcpo_cli.nets import PolicySample
    from bcpo_cli.sac import actor_loss

    class Actor(torch.nn.Module):
        def forward(self, obs):
            return PolicySample(torch.zeros(2, 1), torch.tensor([-1.0, -2.0]))

    class Critic(torch.nn.Module):
        def forward(self, obs, act):
            return torch.tensor([[1.0, 2.0], [3.0, 0.0]])  # [2 critics, B]: min = [1, 0]

    out = actor_loss(Actor(), Critic(), torch.zeros(2, 3), alpha=0.5)
    assert out.loss.item() == pytest.approx(((0.5 * -1 - 1) + (0.5 * -2 - 0)) / 2)  # -1.25
    assert torch.equal(out.log_prob, torch.tensor([-1.0, -2.0]))


def test_actor_step_raises_q_on_a_known_critic():
    """One Adam step on the actor loss with Q(s, a) = -(a - 0.5)^2 moves the mean action toward 0.5."""
    from bcpo_cli.nets import TanhGaussianActor
    from bcpo_cli.sac import actor_loss

    class Critic(torch.nn.Module):
        def forward(self, obs, act):
            q = -(act - 0.5).pow(2).sum(-1)
            return torch.stack([q, q + 1.0])

    torch.manual_seed(0)
    actor = TanhGaussianActor(3, 1, (16,), -5.0, 2.0)
    obs = torch.randn(256, 3)
    opt = torch.optim.Adam(actor.parameters(), lr=1e-2)
    before = actor.act(obs, True).mean().item()
    for _ in range(50):
        loss = actor_loss(actor, Critic(), obs, alpha=0.01).loss
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = actor.act(obs, True).mean().item()
    assert abs(after - 0.5) < abs(before - 0.5) - 0.1, (before, after)


def test_act_deterministic_is_tanh_of_the_mean_and_exploring_is_a_sample():
    torch.manual_seed(0)
    sac = SAC(4, 2, (16, 16), SACConfig(), torch.device("cpu"))
    obs = torch.randn(32, 4)
    mean, _ = sac.actor.dist(obs)
    assert torch.equal(sac.act(obs, True), torch.tanh(mean).detach())
    assert not torch.allclose(sac.act(obs, False), torch.tanh(mean), atol=1e-3)


def test_adam_is_the_fused_kernel_on_the_cpu():
    """``make_adam`` picks the fused kernel on CPU and CUDA (+10-13 % here); elsewhere torch's default."""
    from bcpo_cli.sac import make_adam

    p = [torch.nn.Parameter(torch.zeros(3))]
    assert make_adam(p, 1e-3, torch.device("cpu")).defaults["fused"] is True
    assert make_adam(p, 1e-3, torch.device("cuda")).defaults["fused"] is True  # CPU params: no GPU needed
    assert make_adam(p, 1e-3, torch.device("meta")).defaults["fused"] is False
