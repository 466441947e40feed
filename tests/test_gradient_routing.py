"""Gradient routing is spec: which loss may move which parameters (targets never)."""

from __future__ import annotations

import copy

import torch

from bcpo_cli.config import SACConfig
from bcpo_cli.sac import SAC, SACBatch, actor_loss, critic_loss


def _sac() -> tuple[SAC, SACBatch]:
    torch.manual_seed(0)
    sac = SAC(4, 2, (16, 16), SACConfig(), torch.device("cpu"))
    b = SACBatch(torch.randn(8, 4), torch.rand(8, 2) * 2 - 1, torch.randn(8), torch.randn(8, 4),
                 torch.zeros(8))
    return sac, b


def _has_grad(module: torch.nn.Module) -> bool:
    return any(p.grad is not None and p.grad.abs().sum() > 0 for p in module.parameters())


def test_critic_loss_moves_only_critics():
    sac, b = _sac()
    critic_loss(sac.critic, sac.critic_target, sac.actor, b, 0.99, 0.1).loss.backward()
    assert _has_grad(sac.critic)
    assert not _has_grad(sac.actor)
    assert all(not p.requires_grad for p in sac.critic_target.parameters())


def test_actor_update_moves_only_actor():
    sac, b = _sac()
    la = actor_loss(sac.actor, sac.critic, b.obs, 0.1)
    la.loss.backward(inputs=list(sac.actor.parameters()))
    assert _has_grad(sac.actor)
    assert not _has_grad(sac.critic)


def test_update_changes_targets_only_by_polyak():
    sac, b = _sac()
    tgt0 = [p.clone() for p in sac.critic_target.parameters()]
    src0 = [p.clone() for p in sac.critic.parameters()]
    sac.update(b)
    tau = sac.cfg.tau
    for t_new, t_old, s_new in zip(sac.critic_target.parameters(), tgt0,
                                   sac.critic.parameters(), strict=True):
        assert torch.allclose(t_new, (1 - tau) * t_old + tau * s_new, atol=1e-7)
        assert t_new.grad is None
    assert any(not torch.equal(a, b) for a, b in zip(src0, sac.critic.parameters(), strict=True))


def test_update_returns_detached_tensors():
    sac, b = _sac()
    stats = sac.update(b)
    assert all(isinstance(v, torch.Tensor) and not v.requires_grad for v in stats)


def test_update_leaves_the_critics_gradient_from_the_critic_loss_alone():
    """The actor's loss reaches the actor only (``backward(inputs=actor params)``): after ``update`` the
    critics hold exactly the critic loss's gradient at the pre-step weights, nothing of the actor's loss."""
    sac, b = _sac()
    ref = copy.deepcopy(sac)
    torch.manual_seed(1)
    sac.update(b)
    torch.manual_seed(1)
    critic_loss(ref.critic, ref.critic_target, ref.actor, b, ref.cfg.gamma, ref.cfg.alpha).loss.backward()
    for got, want in zip(sac.critic.parameters(), ref.critic.parameters(), strict=True):
        assert torch.equal(got.grad, want.grad)
