"""The same SAC update as ``sac.SAC``, with a hand-written backward over flat parameters (issue 11).

``sac.SAC.update`` is the readable reference: autograd over ``critic_loss`` and ``actor_loss``.  Most of
its time on a 2-core CPU is not arithmetic but the ~500 small torch ops an autograd step launches
(``shared/research/perf-stacking-and-overhead.md``: matmuls are about half of an update).  ``FastSAC``
computes exactly the same gradients with about a third of the ops:

* every parameter of the actor and of the twin critics is a view into one flat tensor per network, so
  Adam is one fused kernel per network (``torch._fused_adam_``, the kernel ``Adam(fused=True)`` runs) and
  Polyak averaging is one ``lerp_``;
* the backward passes are written out (linear layers, ReLU masks, the tanh-Gaussian head), with the
  gradients written in place into the flat gradient tensor;
* the actor runs forward once on ``[s'; s]``: the TD target needs ``pi(.|s')``, the actor loss
  ``pi(.|s)``, and the actor does not change between the two (the critic steps first, as in the
  reference).  The noise is drawn as one ``[2, B, act]`` tensor, which is the same random stream as the
  reference's two ``[B, act]`` draws, so both updates see the same samples;
* the actor loss is backpropagated through the critic only to its action inputs (no critic dW).

The maths, for ``u = mean + sigma * eps``, ``a = tanh(u)``, ``log pi = sum(-eps^2/2 - log sigma -
log(2 pi)/2 - 2 (log 2 - u - softplus(-2u)))`` (``nets.tanh_gaussian_log_prob``): with ``eps`` held fixed,
``d log pi / d mean = 2a`` and ``d log pi / d log sigma = 2 a sigma eps - 1``; ``d a / d u = 1 - a^2``.
Critic loss ``sum_i mean_b (Q_i - y)^2`` gives ``dQ = 2 (Q - y) / B``; the actor loss ``mean_b(alpha
log pi - min_i Q_i)`` sends ``-1/B`` to the critic that attains the min.

``tests/test_fastsac.py`` checks parameters, optimizer moments and statistics against the reference
after several updates, in float64 (exact maths) and float32 (tolerance).  PEARL keeps the reference: its
critic loss also trains its encoder through autograd.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from .config import SACConfig
from .sac import SAC, SACBatch, SACStats

_HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)
_relu_back = torch.ops.aten.threshold_backward.default
"""ReLU backward: ``grad * (out > 0)`` in one kernel."""


class FlatParams:
    """A module's parameters re-homed as views into one flat tensor, with a flat gradient beside it.

    The module keeps working as before (its ``Parameter`` objects alias the flat storage), so acting,
    ``state_dict`` / ``load_state_dict`` (which copy in place) and autograd on the module are unchanged.
    """

    def __init__(self, module: nn.Module, requires_grad: bool = True) -> None:
        named = list(module.named_parameters())
        ref = named[0][1]
        self.flat = torch.cat([p.detach().reshape(-1) for _, p in named])
        self.grad = torch.zeros_like(self.flat)
        self.views: list[torch.Tensor] = []
        self.grads: list[torch.Tensor] = []
        off = 0
        for name, p in named:
            n = p.numel()
            view = self.flat[off:off + n].view(p.shape)
            owner = module.get_submodule(name.rpartition(".")[0]) if "." in name else module
            owner._parameters[name.rpartition(".")[2]] = nn.Parameter(view, requires_grad=requires_grad)
            self.views.append(view)
            self.grads.append(self.grad[off:off + n].view(p.shape))
            off += n
        assert ref.device == self.flat.device


class FlatAdam:
    """Adam (Kingma & Ba 2015) over a few flat (parameter, gradient) pairs: the fused kernel of
    ``torch.optim.Adam(fused=True)`` with torch's defaults (betas 0.9 / 0.999, eps 1e-8) and the step
    count kept as a tensor (no host sync)."""

    def __init__(self, params: Sequence[tuple[torch.Tensor, torch.Tensor]], lr: float) -> None:
        self.params = [p.detach() for p, _ in params]
        self.grads = [g for _, g in params]
        self.lr = lr
        self.exp_avg = [torch.zeros_like(p) for p in self.params]
        self.exp_avg_sq = [torch.zeros_like(p) for p in self.params]
        self.steps = [torch.zeros((), dtype=torch.float32, device=p.device) for p in self.params]

    def step(self) -> None:
        torch._foreach_add_(self.steps, 1)
        torch._fused_adam_(self.params, self.grads, self.exp_avg, self.exp_avg_sq, [], self.steps,
                           lr=self.lr, beta1=0.9, beta2=0.999, weight_decay=0.0, eps=1e-8,
                           amsgrad=False, maximize=False)

    def state_dict(self) -> dict[str, list[torch.Tensor]]:
        return {"exp_avg": self.exp_avg, "exp_avg_sq": self.exp_avg_sq, "step": self.steps}

    def load_state_dict(self, s: dict[str, Any]) -> None:
        if "param_groups" in s:  # a torch.optim.Adam state from a checkpoint written before FlatAdam
            s = _from_torch_adam(s, [p.numel() for p in self.params])
        for mine, theirs in zip([*self.exp_avg, *self.exp_avg_sq, *self.steps],
                                [*s["exp_avg"], *s["exp_avg_sq"], *s["step"]], strict=True):
            mine.copy_(theirs.reshape(mine.shape))


def _from_torch_adam(s: dict[str, Any], sizes: list[int]) -> dict[str, list[torch.Tensor]]:
    """``torch.optim.Adam.state_dict()`` (one state per parameter, in module order: the order
    ``FlatParams`` lays them out) as FlatAdam's moments, so runs checkpointed by older versions resume."""
    per = [s["state"][i] for i in sorted(s["state"])]
    if not per:  # never stepped
        zeros = [torch.zeros(n) for n in sizes]
        return {"exp_avg": zeros, "exp_avg_sq": zeros, "step": [torch.zeros(()) for _ in sizes]}
    out: dict[str, list[torch.Tensor]] = {}
    for key in ("exp_avg", "exp_avg_sq"):
        flat = torch.cat([st[key].reshape(-1) for st in per])
        out[key] = list(flat.split(sizes))
    out["step"] = [torch.as_tensor(per[0]["step"], dtype=torch.float32).reshape(()) for _ in sizes]
    return out


class FastSAC(SAC):
    """``SAC`` (same networks, same initialisation, same state-dict keys) with the hand-written update."""

    def __init__(
        self, obs_dim: int, act_dim: int, hidden: Sequence[int], cfg: SACConfig, device: torch.device
    ) -> None:
        super().__init__(obs_dim, act_dim, hidden, cfg, device)
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self._a = FlatParams(self.actor)
        self._c = FlatParams(self.critic)
        self._t = FlatParams(self.critic_target, requires_grad=False)
        self.actor_opt = FlatAdam([(self._a.flat, self._a.grad)], cfg.lr)  # type: ignore[assignment]
        self.critic_opt = FlatAdam([(self._c.flat, self._c.grad)], cfg.lr)  # type: ignore[assignment]
        self._actor_params = list(self.actor.parameters())
        # Actor layers as (weight [out, in], bias [out]) views and their gradients; the last is the head.
        self._aw, self._ag = _pairs(self._a.views), _pairs(self._a.grads)
        # Critic ensemble layers as (weight [2, in, out], bias [2, 1, out]).
        self._cw, self._cg = _pairs(self._c.views), _pairs(self._c.grads)
        self._tw = _pairs(self._t.views)
        self._std_scale = 0.5 * (cfg.log_std_max - cfg.log_std_min)

    # -- forward / backward pieces ----------------------------------------------------------------------
    def _actor_forward(self, x: torch.Tensor) -> tuple[list[torch.Tensor], torch.Tensor]:
        """Hidden activations (post-ReLU; the first entry is the input) and the head output [M, 2 act]."""
        hs = [x]
        for w, b in self._aw[:-1]:
            hs.append(torch.addmm(b, hs[-1], w.t()).relu_())
        w, b = self._aw[-1]
        return hs, torch.addmm(b, hs[-1], w.t())

    def _actor_backward(self, hs: list[torch.Tensor], d_out: torch.Tensor) -> None:
        """Write d loss / d actor params (given d loss / d head output) into the flat gradient."""
        d = d_out
        for i in range(len(self._aw) - 1, -1, -1):
            w, _ = self._aw[i]
            gw, gb = self._ag[i]
            torch.mm(d.t(), hs[i], out=gw)
            torch.sum(d, 0, out=gb)
            if i > 0:
                d = _relu_back(torch.mm(d, w), hs[i], 0.0)

    @staticmethod
    def _critic_forward(layers: list[tuple[torch.Tensor, torch.Tensor]], x: torch.Tensor,
                        ) -> tuple[list[torch.Tensor], torch.Tensor]:
        """Twin-critic ensemble on a shared input x [B, in]: activations ([2, B, h]) and Q [2, B]."""
        h = x.unsqueeze(0).expand(layers[0][0].shape[0], -1, -1)
        hs = [h]
        for w, b in layers[:-1]:
            hs.append(torch.baddbmm(b, hs[-1], w).relu_())
        w, b = layers[-1]
        return hs, torch.baddbmm(b, hs[-1], w).squeeze(-1)

    def _critic_backward(self, hs: list[torch.Tensor], dq: torch.Tensor) -> None:
        d = dq.unsqueeze(-1)
        for i in range(len(self._cw) - 1, -1, -1):
            w, _ = self._cw[i]
            gw, gb = self._cg[i]
            torch.bmm(hs[i].transpose(1, 2), d, out=gw)
            torch.sum(d, 1, keepdim=True, out=gb)
            if i > 0:
                d = _relu_back(torch.bmm(d, w.transpose(1, 2)), hs[i], 0.0)

    def _critic_action_grad(self, hs: list[torch.Tensor], dq: torch.Tensor) -> torch.Tensor:
        """d (sum dq * Q) / d action, through the critic ensemble without any dW: [B, act]."""
        d = dq.unsqueeze(-1)
        for i in range(len(self._cw) - 1, 0, -1):
            d = _relu_back(torch.bmm(d, self._cw[i][0].transpose(1, 2)), hs[i], 0.0)
        w_act = self._cw[0][0][:, self.obs_dim:, :]
        return torch.bmm(d, w_act.transpose(1, 2)).sum(0)

    def _policy(self, head: torch.Tensor, eps: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """tanh-Gaussian sample from the head output: (action, log pi, tanh(raw), sigma)."""
        cfg = self.cfg
        mean, raw = head.chunk(2, -1)
        t = torch.tanh(raw)
        log_std = cfg.log_std_min + self._std_scale * (t + 1)
        std = log_std.exp()
        u = torch.addcmul(mean, std, eps)
        a = torch.tanh(u)
        # nets.tanh_gaussian_log_prob with (u - mean) / sigma = eps.
        log_prob = (-0.5 * eps.square() - log_std - _HALF_LOG_2PI
                    - 2 * (math.log(2) - u - F.softplus(-2 * u))).sum(-1)
        return a, log_prob, t, std

    @torch.no_grad()
    def act(self, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
        """Exploration samples straight from the flat views: the same kernels and the same random draw
        as ``TanhGaussianActor.act`` (bitwise equal, tested) without six module calls per env step.
        Deterministic acting keeps the module path (evaluation's ``RowInvariant`` hooks ``F.linear``)."""
        if deterministic:
            return self.actor.act(obs, True)
        _, head = self._actor_forward(obs)
        mean, raw = head.chunk(2, -1)
        log_std = self.cfg.log_std_min + self._std_scale * (torch.tanh(raw) + 1)
        return torch.tanh(mean + log_std.exp() * torch.randn_like(mean))

    # -- the update --------------------------------------------------------------------------------------
    def update(self, b: SACBatch) -> SACStats:
        cfg = self.cfg
        bsz = b.obs.shape[0]
        with torch.no_grad():
            eps = torch.randn(2, bsz, self.act_dim, dtype=b.obs.dtype, device=b.obs.device)
            hs_a, head = self._actor_forward(torch.cat([b.next_obs, b.obs]))
            a_both, logp_both, t_both, std_both = self._policy(head, eps.view(2 * bsz, -1))
            a_next, a_pi = a_both.chunk(2)
            logp_next, logp_pi = logp_both.chunk(2)

            # Critic step: TD target from the target critics (sac.critic_loss).
            _, q_next = self._critic_forward(self._tw, torch.cat([b.next_obs, a_next], 1))
            y = b.rew + cfg.gamma * (1.0 - b.terminated) * (q_next.min(0).values - cfg.alpha * logp_next)
            hs_c, q = self._critic_forward(self._cw, torch.cat([b.obs, b.act], 1))
            err = q - y
            critic_loss = err.square().mean(1).sum()
            self._critic_backward(hs_c, err.mul_(2.0 / bsz))
            self.critic_opt.step()

            # Actor step through the updated critics (sac.actor_loss), into the actor only.
            hs_q, q_pi = self._critic_forward(self._cw, torch.cat([b.obs, a_pi], 1))
            q_min, idx = q_pi.min(0)
            actor_loss = (cfg.alpha * logp_pi - q_min).mean()
            dq = torch.zeros_like(q_pi).scatter_(0, idx.unsqueeze(0), -1.0 / bsz)
            g_a = self._critic_action_grad(hs_q, dq)
            t_pi, std_pi = t_both[bsz:], std_both[bsz:]
            g_mean = g_a * (1 - a_pi.square()) + (2 * cfg.alpha / bsz) * a_pi
            g_log_std = g_mean * std_pi * eps[1] - cfg.alpha / bsz
            g_raw = g_log_std * self._std_scale * (1 - t_pi.square())
            d_head = torch.cat([g_mean, g_raw], 1)
            self._actor_backward([h[bsz:] for h in hs_a], d_head)
            self.actor_opt.step()

            self.n_updates += 1
            if self.n_updates % cfg.target_update_interval == 0:
                self._t.flat.lerp_(self._c.flat, cfg.tau)
        return SACStats(critic_loss, actor_loss, q.mean(), -logp_pi.mean())

    def optim_state(self) -> dict:
        return {"actor": self.actor_opt.state_dict(), "critic": self.critic_opt.state_dict()}


def _pairs(views: list[torch.Tensor]) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """[w0, b0, w1, b1, ...] -> [(w0, b0), (w1, b1), ...] (modules register weight before bias)."""
    return list(zip(views[0::2], views[1::2], strict=True))
