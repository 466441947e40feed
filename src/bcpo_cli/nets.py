"""Networks shared by every algorithm: MLP, twin critics as one batched ensemble, tanh-Gaussian actor."""

from __future__ import annotations

import math
from collections.abc import Sequence
from itertools import pairwise
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn


def mlp(inp: int, hidden: Sequence[int], out: int, act: type[nn.Module] = nn.ReLU) -> nn.Sequential:
    layers: list[nn.Module] = []
    d = inp
    for h in hidden:
        layers += [nn.Linear(d, h), act()]
        d = h
    layers.append(nn.Linear(d, out))
    return nn.Sequential(*layers)


class EnsembleLinear(nn.Module):
    """``n`` independent linear layers run as one batched matmul (weights [n, in, out]).

    Initialised like ``nn.Linear`` (uniform in +-1/sqrt(in) for weight and bias).
    """

    def __init__(self, n: int, inp: int, out: int) -> None:
        super().__init__()
        bound = 1.0 / math.sqrt(inp)
        self.weight = nn.Parameter(torch.empty(n, inp, out).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(n, 1, out).uniform_(-bound, bound))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() == 2:  # shared input [B, in] -> [n, B, out]
            return torch.matmul(x, self.weight) + self.bias
        return torch.baddbmm(self.bias, x, self.weight)


class TwinQ(nn.Module):
    """Clipped double-Q critics (Fujimoto et al. 2018) as one ensemble: ``forward`` returns [2, B]."""

    def __init__(self, inp: int, act_dim: int, hidden: Sequence[int], n: int = 2) -> None:
        super().__init__()
        dims = [inp + act_dim, *hidden]
        layers: list[nn.Module] = []
        for a, b in pairwise(dims):
            layers += [EnsembleLinear(n, a, b), nn.ReLU()]
        layers.append(EnsembleLinear(n, dims[-1], 1))
        self.net = nn.Sequential(*layers)

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([obs, act], -1)).squeeze(-1)


class PolicySample(NamedTuple):
    action: torch.Tensor
    """tanh-squashed action in [-1, 1]."""
    log_prob: torch.Tensor
    """log pi(a|s) with the tanh change-of-variables correction, [B]."""


def tanh_gaussian_log_prob(u: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """log-density of ``a = tanh(u)``, ``u ~ N(mean, exp(log_std))``, summed over action dims.

    Uses the stable identity ``log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))`` (SAC paper
    Appendix C, eq. 21; the form used by SpinningUp).
    """
    var_term = ((u - mean) / log_std.exp()).pow(2)
    normal = -0.5 * (var_term + 2 * log_std + math.log(2 * math.pi))
    correction = 2 * (math.log(2) - u - F.softplus(-2 * u))
    return (normal - correction).sum(-1)


class TanhGaussianActor(nn.Module):
    """Gaussian policy squashed by tanh; log-std mapped into [min, max] by a tanh (as CleanRL)."""

    def __init__(
        self, inp: int, act_dim: int, hidden: Sequence[int], log_std_min: float, log_std_max: float
    ) -> None:
        super().__init__()
        self.trunk = mlp(inp, hidden[:-1], hidden[-1]) if len(hidden) > 1 else nn.Linear(inp, hidden[0])
        self.head = nn.Linear(hidden[-1], 2 * act_dim)
        self.log_std_min, self.log_std_max = log_std_min, log_std_max

    def dist(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, raw = self.head(F.relu(self.trunk(obs))).chunk(2, -1)
        lo, hi = self.log_std_min, self.log_std_max
        log_std = lo + 0.5 * (hi - lo) * (torch.tanh(raw) + 1)
        return mean, log_std

    def forward(self, obs: torch.Tensor) -> PolicySample:
        """Reparameterised sample (gradients flow through the action)."""
        mean, log_std = self.dist(obs)
        u = mean + log_std.exp() * torch.randn_like(mean)
        return PolicySample(torch.tanh(u), tanh_gaussian_log_prob(u, mean, log_std))

    @torch.no_grad()
    def act(self, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
        """tanh(mean), or a sample drawn as ``forward`` draws it (without its unused log-probability)."""
        mean, log_std = self.dist(obs)
        if deterministic:
            return torch.tanh(mean)
        return torch.tanh(mean + log_std.exp() * torch.randn_like(mean))
