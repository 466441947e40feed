"""PEARL: probabilistic embeddings for actor-critic RL (Rakelly et al. 2019, ``rakelly2019efficient``),
on this project's SAC and the k = 10 window shared with BCPO (paper Sec. 7.1; reference code
katerakelly/oyster, summarised in shared/research/seed-code-and-baselines.md Sec. 4).

Posterior (permutation invariant, a product of per-transition Gaussian factors):
each valid transition ``x_i = (s_i, a_i, r_i, s'_i)`` of a window gives ``(mu_i, sigma_i^2)`` from the
shared backbone ``encoders.backbone(2 obs + act + 1, Table 5 hidden, 2 latent)``, ``sigma_i^2 =
softplus(raw)`` clamped >= 1e-7 (as oyster), and

    sigma^2 = 1 / sum_i sigma_i^-2,      mu = sigma^2 * sum_i mu_i / sigma_i^2.

The factor carries the next state s' (``next_obs_in_context``, default true) as oyster does for its
mass and dynamics tasks (``use_next_obs_in_context: true`` in ``configs/hopper_rand_params.json`` and the
other ``*_rand_params`` configs; a mass change shows in how s moves to s', not in (s, a, r) alone).  The
window stores (s, a, r) rows; s' of a window step is the s of the step after it, and s' of the newest
step is the state that followed it: the live observation when acting, the row's ``next_obs`` for context
windows from the buffer (``with_next_obs``).  ``next_obs_in_context = false`` gives (s, a, r) factors.

Padding (masked) transitions contribute nothing (precision 0); a window with no valid transition gives
the prior N(0, I) (as oyster's ``clear_z`` at the start of collection).  Prior N(0, I), latent size per
Table 5 ("PEARL and BCPO employ the same probabilistic encoder architecture and isotropic Gaussian prior").

Update, once per environment step (batch B from the whole replay buffer):

* context: for each task (a discrete training context), ``contexts_per_task`` = m windows ``c`` of k
  consecutive transitions, each ending at a step drawn uniformly from the *task's recent data* (its
  newest finished episodes, at least ``recent_steps`` steps): oyster's per-task ``enc_replay_buffer``,
  cleared and refilled with the newest 400 steps every iteration, the "recent buffer" heuristic of the
  paper's App.  Each RL transition j takes a random one of its own task's m posteriors, ``q_j``, and
  ``z_j ~ q_j`` (reparameterised, one draw per transition).  A task without a finished episode yet has
  the prior as its posterior.
* critic + encoder: ``L = L_Q((s, z), a, r, (s', z.detach())) + kl_weight * KL`` with
  ``KL = sum over tasks of KL(q(z|c) || N(0, I))`` (each task's averaged over its m contexts,
  ``task_kl``), one Adam step of the critics and one of the encoder: the encoder is trained by the critic
  loss and the KL only (oyster: ``kl_lambda`` = 0.1 in its default config, the KL summed over the
  meta-batch's tasks).
* The KL's balance against the critic loss (issue 21) is oyster's: oyster sums the KL over a meta-batch
  of 16 tasks (10 for Hopper/Walker2d) and scales rewards by ``reward_scale`` = 5 before the Bellman
  target, so its critic loss and its gradient into z are 25x ours for the same Bellman error.  Our
  twin-Q backbone keeps unscaled rewards (the shared SAC of Table 4, whose fixed alpha = 0.1 a reward
  scale would change), so the default ``kl_weight = 0`` resolves to the weight that gives the same
  ratio: ``kl_lambda * meta_batch / (n_tasks * reward_scale^2)`` (``oyster_kl_weight``): 0.1 * 16 / (8 *
  25) = 0.008 on CartPole's 8 tasks, 0.1 * 10 / (4 * 25) = 0.01 on Hopper's 4.  With ``kl_weight =
  kl_lambda = 0.1`` (the runs before issue 21) the KL pulled 12.5x (CartPole) and 10x (Hopper) harder.
* actor: the SAC actor loss on ``(s, z.detach())`` (moves only the actor); Polyak on the target critics.

Acting (how z is sampled, issue 9): at *every step* ``z`` is re-drawn from the posterior of the live
sliding window (the k steps before t of the current episode, so the prior at its first step): a fresh
sample ``z ~ q(z | o_t)`` per step while training, the posterior mean in deterministic evaluation.  PEARL
itself holds one z per trajectory (oyster samples z once from the context accumulated so far and keeps
it for the whole rollout, updating the posterior between trajectories; ``num_exp_traj_eval``); the
per-step sliding window is the paper's shared k = 10 window (Sec. 7.1) applied to PEARL, so it adapts
within an episode instead of across episodes, and its z is drawn per transition rather than per task.

Where this differs from oyster's SAC (on purpose: "all baselines inherit the same SAC backbone",
Sec. 7.1): oyster uses SAC v1 with a state-value network V and its target, ``reward_scale`` 5, policy
mean/log-std regularisers (1e-3), 3 x 300 nets and a 200-unit ReLU encoder; here the twin-Q SAC of Table 4
(no V: the target is ``min Q'(s', a', z) - alpha log pi``), no reward scale or policy regulariser, Table 3
nets and Table 5's encoder.  Oyster's meta-batch of 16 (10 for Hopper) tasks with one 64-100 transition
context per task becomes every training task with m k = 10 windows each (the paper's shared window); its
target V uses the same task z for s', as here.  Training contexts: the discrete set, a task drawn
uniformly each episode.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .. import limits
from ..buffer import Batch, ReplayBuffer, Window
from ..config import ConfigError, RunConfig
from ..encoders import WINDOW, Gaussian, backbone, encoder_shape, kl_to_standard_normal
from ..envs import TaskSpec
from ..sac import SAC, ActorLoss, CriticLoss, SACBatch, actor_loss, critic_loss, make_adam, polyak_
from . import register
from .base import EpisodeInfo, SACAgent, discrete_train_set

VAR_MIN = 1e-7
"""Lower clamp of each factor's variance (oyster ``product_of_gaussians``)."""
OYSTER_KL_LAMBDA = 0.1
"""oyster configs/default.py ``kl_lambda``."""
OYSTER_REWARD_SCALE = 5.0
"""oyster configs/default.py ``reward_scale`` (rewards times 5 before the Bellman target)."""
OYSTER_META_BATCH = {"hopper": 10, "walker2d": 10}
"""oyster ``meta_batch`` (tasks per gradient step): 10 in its Hopper/Walker2d rand-params configs, 16 in
its default config (``OYSTER_META_BATCH_DEFAULT``), used for every other task."""
OYSTER_META_BATCH_DEFAULT = 16


def oyster_kl_weight(task: str, n_tasks: int) -> float:
    """The KL weight that balances our task-summed KL against our (unscaled-reward) critic loss as oyster
    balances its own: ``kl_lambda * meta_batch / (n_tasks * reward_scale^2)`` (module doc)."""
    meta = OYSTER_META_BATCH.get(task, OYSTER_META_BATCH_DEFAULT)
    return OYSTER_KL_LAMBDA * meta / (n_tasks * OYSTER_REWARD_SCALE ** 2)


def task_kl(q: Gaussian, ok: torch.Tensor, contexts_per_task: int) -> torch.Tensor:
    """The KL term: ``sum over tasks of KL(q(z | c) || N(0, I))``, each task's averaged over its
    ``contexts_per_task`` context rows (rows ``[task * m, (task + 1) * m)``; rows of tasks without
    data, ``ok`` false, count zero).  Summed over tasks as oyster sums over its meta-batch."""
    return (kl_to_standard_normal(q) * ok).sum() / contexts_per_task


def product_of_gaussians(mu: torch.Tensor, var: torch.Tensor, mask: torch.Tensor) -> Gaussian:
    """Combine per-transition factors ``mu, var`` [B, k, d] over the valid (``mask`` [B, k]) entries.

    ``sigma^2 = 1 / sum sigma_i^-2``, ``mu = sigma^2 sum mu_i / sigma_i^2``; rows with no valid entry
    give the prior N(0, I).
    """
    m = mask.to(mu.dtype).unsqueeze(-1)
    prec = m / var.clamp_min(VAR_MIN)
    prec_sum = prec.sum(1)
    any_valid = mask.any(1, keepdim=True)
    safe = torch.where(any_valid, prec_sum, torch.ones_like(prec_sum))
    post_var = 1.0 / safe
    post_mu = torch.where(any_valid, post_var * (prec * mu).sum(1), torch.zeros_like(prec_sum))
    return Gaussian(post_mu, 0.5 * torch.log(post_var))


def with_next_obs(w: Window, last_next: torch.Tensor, obs_dim: int) -> Window:
    """(s, a, r) windows [B, k, sar] and the state after each window's newest step [B, obs] -> (s, a, r,
    s') factors [B, k, sar + obs]: s'_j = s_{j+1} inside the window (valid steps are contiguous and end at
    the newest slot), s' of the newest step = ``last_next``; padding stays zero."""
    nxt = torch.cat([w.sar[:, 1:, :obs_dim], last_next.unsqueeze(1)], 1)
    return Window(torch.cat([w.sar, nxt * w.mask.unsqueeze(-1).to(nxt.dtype)], -1), w.mask)


class TransitionEncoder(nn.Module):
    """q(z | window): the shared backbone on each factor, combined by ``product_of_gaussians``."""

    def __init__(self, sar_dim: int, hidden: tuple[int, ...], latent: int) -> None:
        super().__init__()
        self.latent = latent
        self.net = backbone(sar_dim, hidden, 2 * latent)

    def forward(self, w: Window) -> Gaussian:
        mu, raw = self.net(w.sar).chunk(2, -1)
        return product_of_gaussians(mu, F.softplus(raw), w.mask)


@dataclass(frozen=True)
class PEARLConfig:
    latent: int = 0
    """Embedding size; 0 = Table 5 (2 CartPole, 4 Hopper/Walker2d/HalfCheetah, 15 Ant, 30 Humanoid)."""
    encoder_hidden: tuple[int, ...] = ()
    """Per-transition encoder hidden layers; empty = Table 5 ([256, 256, 64] CartPole, else
    [512, 512, 128])."""
    kl_weight: float = 0.0
    """Weight of the task-summed KL(q || N(0, I)) in the critic + encoder loss; 0 = oyster's balance of
    KL against critic loss (``oyster_kl_weight``: 0.008 CartPole, 0.01 Hopper/Walker2d, 0.1 * 16 /
    (4 * 25) = 0.016 on the other MuJoCo tasks); 0.1 = oyster's ``kl_lambda`` on our unscaled rewards,
    the setting of the runs before issue 21."""
    lr: float = 3e-4
    """Adam learning rate of the encoder (oyster ``context_lr``; equal to Table 4's SAC rate)."""
    recent_steps: int = 1000
    """Per task, context windows come from its newest finished episodes totalling at least this many
    steps (oyster refills each task's encoder buffer with its newest 400 steps every iteration, at a
    path length of 200; our episodes are up to 500 steps, so two full episodes)."""
    next_obs_in_context: bool = True
    """Context factors (s, a, r, s') as oyster's ``use_next_obs_in_context`` for mass/dynamics tasks;
    false = (s, a, r)."""
    contexts_per_task: int = 4
    """Context windows drawn per task and update; each RL transition uses a random one of its task's
    (oyster draws one context per task of the meta-batch; 4 gives the encoder more windows per step at
    a fraction of the cost of one window per RL transition: 16-32 windows instead of 256)."""

    def __post_init__(self) -> None:
        if self.latent < 0 or self.kl_weight < 0 or not self.lr > 0 or self.recent_steps <= 0:
            raise ConfigError("algo.latent, kl_weight >= 0; lr, recent_steps > 0")
        if self.contexts_per_task < 1:
            raise ConfigError("algo.contexts_per_task must be >= 1")
        if any(not 0 < h <= limits.MAX_WIDTH for h in self.encoder_hidden):
            raise ConfigError(f"algo.encoder_hidden sizes must be > 0 and <= {limits.MAX_WIDTH:,}")
        if self.latent > limits.MAX_WIDTH or self.contexts_per_task > limits.MAX_WIDTH:
            raise ConfigError(f"algo.latent and contexts_per_task must be <= {limits.MAX_WIDTH:,}")


class PEARLAgent(SACAgent):
    sac_class = SAC  # autograd: the critic loss also trains the encoder (fastsac has no encoder path)
    window = WINDOW

    def __init__(self, cfg: RunConfig, task: TaskSpec, device: torch.device, p: PEARLConfig) -> None:
        shape = encoder_shape(task)
        self.latent = p.latent or shape.latent
        aug = dataclasses.replace(task, obs_dim=task.obs_dim + self.latent)
        super().__init__(cfg, aug, device, discrete_train_set(task))
        self.task, self.p = task, p
        self.sar_dim = task.obs_dim + task.act_dim + 1
        factor = self.sar_dim + (task.obs_dim if p.next_obs_in_context else 0)
        self.encoder = TransitionEncoder(factor, p.encoder_hidden or shape.hidden, self.latent)
        self.encoder.to(device)
        self.enc_opt = make_adam(list(self.encoder.parameters()), p.lr, device)
        self._critic_params = list(self.sac.critic.parameters())
        self._enc_params = list(self.encoder.parameters())
        self._actor_params = list(self.sac.actor.parameters())
        # Recent data, per task: [start, end) step ranges of its newest finished episodes.
        n_tasks = len(self.train_set.values)
        self.kl_weight = p.kl_weight or oyster_kl_weight(task.name, n_tasks)
        self.recent: list[list[tuple[int, int]]] = [[] for _ in range(n_tasks)]
        self.task_ctx = torch.full((n_tasks, task.context_dim), float("nan"), device=device)
        self._table = torch.zeros(n_tasks, 1, dtype=torch.long, device=device)
        self._lengths = torch.zeros(n_tasks, dtype=torch.long, device=device)

    # -- contexts ----------------------------------------------------------------------------------------
    def next_context(self, rng: np.random.Generator) -> float | tuple[float, ...]:
        values = self.train_set.values
        v = values[int(rng.integers(len(values)))]
        return v if isinstance(v, tuple) else float(v)  # a point on a task with dims

    def on_episode_end(self, ep: EpisodeInfo, buffer: ReplayBuffer) -> Mapping[str, Any]:
        tid = self.train_set.values.index(ep.kappa)
        start = ep.step - ep.length
        if not self.recent[tid]:
            self.task_ctx[tid] = buffer.get(torch.tensor([start], device=buffer.device)).context[0]
        eps = [*self.recent[tid], (start, ep.step)]
        while len(eps) > 1 and sum(e - s for s, e in eps[1:]) >= self.p.recent_steps:
            eps.pop(0)
        self.recent[tid] = eps
        self._rebuild(buffer.t - len(buffer))
        return {}

    def _rebuild(self, oldest: int) -> None:
        """Flat per-task index table [tasks, longest] + lengths, for vectorised sampling."""
        rows = [torch.cat([torch.arange(max(s, oldest), e) for s, e in eps]) if eps else
                torch.zeros(0, dtype=torch.long) for eps in self.recent]
        width = max(1, max(len(r) for r in rows))
        table = torch.zeros(len(rows), width, dtype=torch.long)
        for i, r in enumerate(rows):
            table[i, : len(r)] = r
        self._table = table.to(self.task_ctx.device)
        self._lengths = torch.tensor([len(r) for r in rows], device=self.task_ctx.device)

    def context_windows(self, buffer: ReplayBuffer) -> tuple[Window, torch.Tensor]:
        """``contexts_per_task`` windows per task [tasks * m, k, sar], each ending at a uniformly drawn
        step of the task's recent data, and whether each is real (tasks without data: all masked)."""
        m = self.p.contexts_per_task
        n = self._lengths.repeat_interleave(m)  # [T * m]
        u = (torch.rand(n.shape, device=n.device) * n).long().clamp_max((n - 1).clamp_min(0))
        idx = self._table.repeat_interleave(m, 0).gather(1, u.unsqueeze(1)).squeeze(1)
        ok = (n > 0) & (idx >= buffer.t - len(buffer))
        b = buffer.get(idx.clamp_min(0), window=self.window)
        w = b.next_window  # ends with step idx
        assert w is not None
        mask = w.mask & ok.unsqueeze(1)
        w = Window(w.sar * mask.unsqueeze(-1), mask)
        return self.factors(w, b.next_obs), ok

    def factors(self, w: Window, last_next: torch.Tensor) -> Window:
        """The encoder's per-transition input: (s, a, r, s') or (s, a, r) (``next_obs_in_context``)."""
        return with_next_obs(w, last_next, self.task.obs_dim) if self.p.next_obs_in_context else w

    def assign(self, context: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """For each RL transition, a random context row of its task, and whether its task is known."""
        match = (context.unsqueeze(1) == self.task_ctx.unsqueeze(0)).all(-1)  # [B, tasks]
        tid = match.to(torch.long).argmax(1)
        m = self.p.contexts_per_task
        slot = torch.randint(0, m, tid.shape, device=tid.device)
        return tid * m + slot, match.any(1)

    def posterior(self, buffer: ReplayBuffer, context: torch.Tensor) -> tuple[Gaussian, torch.Tensor]:
        """q(z | c_j) for each RL transition (prior where its task has no recent data) and the KL term:
        ``sum over tasks of KL(q(z | c) || N(0, I))``, averaged over each task's m contexts."""
        w, ok = self.context_windows(buffer)
        q = self.encoder(w)
        kl = task_kl(q, ok, self.p.contexts_per_task)
        rows, known = self.assign(context)
        known = known.unsqueeze(1)
        mean = torch.where(known, q.mean[rows], torch.zeros_like(q.mean[rows]))
        log_std = torch.where(known, q.log_std[rows], torch.zeros_like(q.log_std[rows]))
        return Gaussian(mean, log_std), kl

    # -- acting and learning -----------------------------------------------------------------------------
    @property
    def code_dim(self) -> int:
        return self.latent

    @torch.no_grad()
    def code(self, obs: torch.Tensor, window: Window) -> torch.Tensor:
        """The evaluation code: the posterior mean of the window (its newest step followed by obs)."""
        return self.encoder(self.factors(window, obs)).mean

    @torch.no_grad()
    def act_on_code(self, obs: torch.Tensor, code: torch.Tensor, deterministic: bool) -> torch.Tensor:
        return self.sac.act(torch.cat([obs, code], -1), deterministic)

    @torch.no_grad()
    def act(self, obs: torch.Tensor, window: Window | None, deterministic: bool) -> torch.Tensor:
        assert window is not None, "PEARL needs its window to act"
        q = self.encoder(self.factors(window, obs))  # o_t's newest step was followed by obs
        z = q.mean if deterministic else q.rsample()
        return self.sac.act(torch.cat([obs, z], -1), deterministic)

    def critic_loss(self, b: Batch, z: torch.Tensor) -> CriticLoss:
        """The Bellman error on ((s, z), a) with z carrying gradient; the target uses (s', z.detach())."""
        cfg = self.cfg.sac
        batch = SACBatch(torch.cat([b.obs, z], -1), b.act, b.rew,
                         torch.cat([b.next_obs, z.detach()], -1), b.terminated)
        return critic_loss(self.sac.critic, self.sac.critic_target, self.sac.actor, batch, cfg.gamma,
                           cfg.alpha)

    def policy_loss(self, b: Batch, z: torch.Tensor) -> ActorLoss:
        """The SAC actor loss on (s, z.detach()): it cannot reach the encoder."""
        return actor_loss(self.sac.actor, self.sac.critic, torch.cat([b.obs, z.detach()], -1),
                          self.cfg.sac.alpha)

    def update(self, buffer: ReplayBuffer, step: int) -> Mapping[str, torch.Tensor]:
        sac, cfg = self.sac, self.cfg.sac
        b = buffer.sample(cfg.batch_size)
        q, kl = self.posterior(buffer, b.context)
        z = q.rsample()

        lc = self.critic_loss(b, z)
        sac.critic_opt.zero_grad(set_to_none=True)
        self.enc_opt.zero_grad(set_to_none=True)
        (lc.loss + self.kl_weight * kl).backward(inputs=self._critic_params + self._enc_params)
        sac.critic_opt.step()
        self.enc_opt.step()

        la = self.policy_loss(b, z)
        sac.actor_opt.zero_grad(set_to_none=True)
        la.loss.backward(inputs=self._actor_params)
        sac.actor_opt.step()

        sac.n_updates += 1
        if sac.n_updates % cfg.target_update_interval == 0:
            polyak_(list(sac.critic_target.parameters()), self._critic_params, cfg.tau)
        return {
            "loss/critic": lc.loss.detach(),
            "loss/actor": la.loss.detach(),
            "loss/kl": kl.detach(),
            "train/q_mean": lc.q.detach().mean(),
            "train/entropy": -la.log_prob.detach().mean(),
            "train/z_std": q.log_std.detach().exp().mean(),
        }

    # -- state -------------------------------------------------------------------------------------------
    def policy_modules(self) -> dict[str, nn.Module]:
        return {**super().policy_modules(), "encoder": self.encoder}

    def state_dict(self) -> dict[str, Any]:
        return {**super().state_dict(), "encoder": self.encoder.state_dict(),
                "enc_optim": self.enc_opt.state_dict(), "recent": [list(r) for r in self.recent],
                "task_ctx": self.task_ctx.clone(), "table": self._table.clone(),
                "lengths": self._lengths.clone()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.encoder.load_state_dict(state["encoder"])
        self.enc_opt.load_state_dict(state["enc_optim"])
        self.recent = [[tuple(e) for e in r] for r in state["recent"]]
        self.task_ctx = state["task_ctx"].to(self.task_ctx.device)
        self._table = state["table"].to(self.task_ctx.device)
        self._lengths = state["lengths"].to(self.task_ctx.device)


@register("pearl", PEARLConfig,
          "PEARL: SAC on (s, z), z from a product-of-Gaussians window posterior (Rakelly 2019)")
def build(cfg: RunConfig, task: TaskSpec, device: torch.device) -> PEARLAgent:
    return PEARLAgent(cfg, task, device, cfg.algo_params)
