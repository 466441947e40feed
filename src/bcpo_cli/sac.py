"""Soft Actor-Critic (Haarnoja et al. 2018; twin critics of Fujimoto et al. 2018): pure losses, thin update.

Paper Sec. 6, "Outer step": the critic regresses ``Q(s~, a)`` onto ``r + gamma * V_target(s~')`` and the
actor minimises ``E[alpha log pi(a|s~) - Q(s~, a)]`` on the augmented state ``s~`` (the observation, or
``(s, z)`` for encoder methods: callers pass the already-detached augmented inputs, which is how "gradients
are stopped through z").  Hyperparameters: Table 4 (``SACConfig``).

Gradient routing (tested): the critic loss moves only the critics; the actor loss moves only the actor
(``backward(inputs=actor params)``: no critic dW is computed, unlike SB3 which computes and discards it);
target critics are moved only by Polyak averaging.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import NamedTuple

import torch
from torch import nn

from .config import SACConfig
from .nets import TanhGaussianActor, TwinQ


class SACBatch(NamedTuple):
    obs: torch.Tensor
    act: torch.Tensor
    rew: torch.Tensor
    next_obs: torch.Tensor
    terminated: torch.Tensor


class CriticLoss(NamedTuple):
    loss: torch.Tensor
    q: torch.Tensor
    """Q(s, a) of both critics, [2, B]."""
    target: torch.Tensor


class ActorLoss(NamedTuple):
    loss: torch.Tensor
    log_prob: torch.Tensor


class SACStats(NamedTuple):
    """Detached per-update statistics (tensors; converted to floats only at log time)."""

    critic_loss: torch.Tensor
    actor_loss: torch.Tensor
    q_mean: torch.Tensor
    entropy: torch.Tensor


def td_target(
    rew: torch.Tensor,
    terminated: torch.Tensor,
    next_q: torch.Tensor,
    next_log_prob: torch.Tensor,
    gamma: float,
    alpha: float,
) -> torch.Tensor:
    """Soft TD target ``r + gamma (1 - terminated) (min_i Q'_i(s', a') - alpha log pi(a'|s'))``.

    ``next_q`` is already the min over the twin targets.  Truncated transitions have ``terminated = 0``
    and are bootstrapped; only true terminations cut the return.
    """
    return rew + gamma * (1.0 - terminated) * (next_q - alpha * next_log_prob)


def critic_loss(
    critic: TwinQ, target: TwinQ, actor: TanhGaussianActor, b: SACBatch, gamma: float, alpha: float
) -> CriticLoss:
    """Sum over both critics of the mean squared soft Bellman error."""
    with torch.no_grad():
        nxt = actor(b.next_obs)
        next_q = target(b.next_obs, nxt.action).min(0).values
        y = td_target(b.rew, b.terminated, next_q, nxt.log_prob, gamma, alpha)
    q = critic(b.obs, b.act)
    return CriticLoss((q - y).pow(2).mean(1).sum(), q, y)


def actor_loss(actor: TanhGaussianActor, critic: TwinQ, obs: torch.Tensor, alpha: float) -> ActorLoss:
    """``E[alpha log pi(a|s) - min_i Q_i(s, a)]``, ``a ~ pi`` reparameterised."""
    pi = actor(obs)
    q = critic(obs, pi.action).min(0).values
    return ActorLoss((alpha * pi.log_prob - q).mean(), pi.log_prob)


@torch.no_grad()
def polyak_(target: Sequence[torch.Tensor], source: Sequence[torch.Tensor], tau: float) -> None:
    """``target <- (1 - tau) target + tau source``, in place."""
    torch._foreach_lerp_(list(target), list(source), tau)


def make_adam(params: list[nn.Parameter], lr: float, device: torch.device) -> torch.optim.Adam:
    # Fused Adam: one kernel for all parameters (+10-13% on this CPU, shared/research/perf-anchors.md).
    return torch.optim.Adam(params, lr=lr, fused=device.type in ("cpu", "cuda"))


class SAC(nn.Module):
    """Actor, twin critics and their targets, with optimizers and the thin ``update``."""

    def __init__(
        self, obs_dim: int, act_dim: int, hidden: Sequence[int], cfg: SACConfig, device: torch.device
    ) -> None:
        super().__init__()
        self.cfg = cfg
        self.actor = TanhGaussianActor(obs_dim, act_dim, hidden, cfg.log_std_min, cfg.log_std_max)
        self.critic = TwinQ(obs_dim, act_dim, hidden)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.to(device)
        self.actor_opt = make_adam(list(self.actor.parameters()), cfg.lr, device)
        self.critic_opt = make_adam(list(self.critic.parameters()), cfg.lr, device)
        self._actor_params = list(self.actor.parameters())
        self.n_updates = 0

    def update(self, b: SACBatch) -> SACStats:
        cfg = self.cfg
        lc = critic_loss(self.critic, self.critic_target, self.actor, b, cfg.gamma, cfg.alpha)
        self.critic_opt.zero_grad(set_to_none=True)
        lc.loss.backward()
        self.critic_opt.step()

        la = actor_loss(self.actor, self.critic, b.obs, cfg.alpha)
        self.actor_opt.zero_grad(set_to_none=True)
        la.loss.backward(inputs=self._actor_params)
        self.actor_opt.step()

        self.n_updates += 1
        if self.n_updates % cfg.target_update_interval == 0:
            polyak_(
                list(self.critic_target.parameters()), list(self.critic.parameters()), cfg.tau
            )
        return SACStats(
            lc.loss.detach(), la.loss.detach(), lc.q.detach().mean(), -la.log_prob.detach().mean()
        )

    def act(self, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
        """The actor's action (``TanhGaussianActor.act``); ``FastSAC`` explores without module overhead."""
        return self.actor.act(obs, deterministic)

    def optim_state(self) -> dict:
        return {"actor": self.actor_opt.state_dict(), "critic": self.critic_opt.state_dict()}

    def load_optim_state(self, state: dict) -> None:
        self.actor_opt.load_state_dict(state["actor"])
        self.critic_opt.load_state_dict(state["critic"])
