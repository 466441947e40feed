"""The probabilistic encoder backbone shared by BCPO, PEARL and MSE (paper Sec. 7.1 and Table 5).

"PEARL and BCPO employ the same probabilistic encoder architecture and isotropic Gaussian prior";
"MSE and encoders of PEARL and BCPO are sharing the same backbone".  Table 5: an MLP with GeLU and
LayerNorm, hidden [256, 256, 64] for CartPole and [512, 512, 128] otherwise, embedding size
2 / 4 / 4 / 4 / 15 / 30 (CartPole / Hopper / Walker2d / HalfCheetah / Ant / Humanoid), prior N(0, I).

``WindowEncoder`` reads a whole k-step (s, a, r) window (flattened, with its padding mask as extra
inputs, so zero padding is distinguishable from zero data); PEARL applies the same ``backbone`` to each
transition separately and combines the Gaussians (its own module).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import nn

from .buffer import Window
from .envs import TASKS, TaskSpec

WINDOW = 10
"""k: "MSE, ObsAug, PEARL and our BCPO share the same k = 10 step context window" (Sec. 7.1)."""



@dataclass(frozen=True)
class EncoderShape:
    hidden: tuple[int, ...]
    latent: int


def encoder_shape(task: str | TaskSpec) -> EncoderShape:
    """The encoder hidden layers and embedding size of ``task`` (a built-in name or a ``TaskSpec``):
    Table 5's for the paper's tasks (``envs.TASKS``), the paper's rule by observation size otherwise."""
    spec = TASKS[task] if isinstance(task, str) else task
    return EncoderShape(spec.encoder_hidden, spec.latent)


class _LayerNormFn(torch.autograd.Function):
    """``native_layer_norm`` forward; backward with d weight, d bias as plain sums over the batch."""

    @staticmethod
    def forward(ctx, x, weight, bias, eps):  # type: ignore[override]
        y, mean, rstd = torch.ops.aten.native_layer_norm.default(x, [x.shape[-1]], weight, bias, eps)
        ctx.save_for_backward(x, weight, bias, mean, rstd)
        return y

    @staticmethod
    def backward(ctx, g):  # type: ignore[override]
        x, weight, bias, mean, rstd = ctx.saved_tensors
        dx = torch.ops.aten.native_layer_norm_backward.default(
            g, x, [x.shape[-1]], mean, rstd, weight, bias, [True, False, False])[0]
        return dx, *layer_norm_param_grads(g, x, mean, rstd), None


def layer_norm_param_grads(g: torch.Tensor, x: torch.Tensor, mean: torch.Tensor, rstd: torch.Tensor,
                           ) -> tuple[torch.Tensor, torch.Tensor]:
    """d loss / d (weight, bias) of a layer norm over the last dim: sums over every other dim of
    ``g * x_hat`` and ``g``.  ``native_layer_norm_backward`` computes the same sums with a reduction
    whose result depends on the number of threads, and the core budget (``cores``) changes the threads
    between and within runs, so these are reduced here, where the result does not (issue 11)."""
    g2 = g.reshape(-1, g.shape[-1])
    x_hat = ((x - mean) * rstd).reshape(g2.shape)
    return (g2 * x_hat).sum(0), g2.sum(0)


class LayerNorm(nn.LayerNorm):
    """``nn.LayerNorm`` (same parameters, same forward kernel) whose gradients do not depend on the
    number of torch threads (``layer_norm_param_grads``)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return _LayerNormFn.apply(x, self.weight, self.bias, self.eps)


def backbone(inp: int, hidden: Sequence[int], out: int) -> nn.Sequential:
    """Linear -> LayerNorm -> GeLU per hidden layer, then a linear output (Table 5)."""
    layers: list[nn.Module] = []
    d = inp
    for h in hidden:
        layers += [nn.Linear(d, h), LayerNorm(h), nn.GELU()]
        d = h
    layers.append(nn.Linear(d, out))
    return nn.Sequential(*layers)


class Gaussian(NamedTuple):
    """A diagonal Gaussian posterior q(z|o)."""

    mean: torch.Tensor
    log_std: torch.Tensor

    def rsample(self) -> torch.Tensor:
        """Reparameterised sample ``z = mu + sigma * eps`` (Kingma & Welling 2013)."""
        return self.mean + self.log_std.exp() * torch.randn_like(self.mean)


LOG_STD_MIN, LOG_STD_MAX = -10.0, 2.0


def flatten_window(w: Window) -> torch.Tensor:
    """[B, k, d] window + [B, k] mask -> [B, k * d + k] features."""
    return torch.cat([w.sar.flatten(1), w.mask.to(w.sar.dtype)], 1)


def window_features(k: int, sar_dim: int) -> int:
    return k * sar_dim + k


class WindowEncoder(nn.Module):
    """q_phi(z | o): the backbone over a flattened window, outputting (mu, log sigma)."""

    def __init__(self, k: int, sar_dim: int, hidden: Sequence[int], latent: int) -> None:
        super().__init__()
        self.k, self.latent = k, latent
        self.net = backbone(window_features(k, sar_dim), hidden, 2 * latent)

    def forward(self, w: Window) -> Gaussian:
        mean, raw = self.net(flatten_window(w)).chunk(2, -1)
        return Gaussian(mean, raw.clamp(LOG_STD_MIN, LOG_STD_MAX))


def kl_to_standard_normal(q: Gaussian) -> torch.Tensor:
    """Closed-form KL(N(mu, sigma^2) || N(0, I)) per sample, summed over latent dims:
    ``0.5 * sum(mu^2 + sigma^2 - 1 - 2 log sigma)`` (Kingma & Welling 2013, App. B)."""
    var = (2 * q.log_std).exp()
    return 0.5 * (q.mean.pow(2) + var - 1.0 - 2 * q.log_std).sum(-1)
