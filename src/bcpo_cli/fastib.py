"""BCPO's inner (IB) step with the encoder backbone's backward written out (issue 11).

The reference is the autograd step in ``algos/bcpo.py`` (``BCPOAgent.ib_step_reference``): encoder
forward, ``ib.ib_loss``, ``backward``, Adam.  At Alg. 1's inner-first ratio (``enc_ratio`` = 20 encoder
steps per SAC step) this step is most of BCPO's time.  ``FastIB`` computes the same gradients with far
fewer ops, but measured on the 2-core CPU it is no faster than autograd (255 vs 250 steps/s): the step is
bound by its matmuls (~1.1 of ~3.3 ms, at the machine's rate) and by elementwise work (GELU, LayerNorm,
Adam, InfoNCE pair sampling), not by op count (issue 11).  What it does:

* the backbone (``encoders.backbone``: Linear -> LayerNorm -> GELU per hidden layer, then a Linear) runs
  forward with the same aten kernels the modules use (``addmm``, ``native_layer_norm``, ``gelu``),
  keeping what the backward needs, and backward with one kernel per piece (``mm``,
  ``native_layer_norm_backward``, ``gelu_backward``), writing into one flat gradient;
* the loss itself stays the pure ``ib.ib_loss`` under autograd, on the backbone's output taken as a
  leaf: autograd then differentiates only the small [B, 2 d] head (KL, InfoNCE, the bilinear critic W)
  and hands back d loss / d output and d loss / d W;
* one fused Adam over the encoder's flat parameters and W (``fastsac.FlatAdam``).

The random draws (the reparameterisation noise, ``ib.sample_pairs``) happen in the same order as in the
reference, so both steps are the same step (``tests/test_fastsac.py``).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn

from .buffer import Window
from .encoders import LOG_STD_MAX, LOG_STD_MIN, Gaussian, WindowEncoder, flatten_window
from .fastsac import FlatAdam, FlatParams
from .ib import IBTerms

_ln = torch.ops.aten.native_layer_norm.default
_ln_back = torch.ops.aten.native_layer_norm_backward.default
_gelu_back = torch.ops.aten.gelu_backward.default

LossFn = Callable[[Gaussian, torch.Tensor], IBTerms]
"""(posterior, reparameterised sample) -> IB terms; the caller binds labels, W, beta and negatives."""


class FastIB:
    """The encoder's flat parameters, its Adam (shared with W), and the hand-written step."""

    def __init__(self, encoder: WindowEncoder, W: nn.Parameter, lr: float) -> None:
        self.encoder, self.W = encoder, W
        mods = list(encoder.net)
        # (linear, layer-norm or None) per layer; GELU follows every layer-norm (encoders.backbone).
        self.layers: list[tuple[nn.Linear, nn.LayerNorm | None]] = []
        i = 0
        while i < len(mods):
            lin = mods[i]
            assert isinstance(lin, nn.Linear)
            ln = mods[i + 1] if i + 1 < len(mods) and isinstance(mods[i + 1], nn.LayerNorm) else None
            assert ln is None or isinstance(mods[i + 2], nn.GELU)
            self.layers.append((lin, ln))
            i += 3 if ln is not None else 1
        self.flat = FlatParams(encoder)
        self.w_grad = torch.zeros_like(W)
        self.opt = FlatAdam([(self.flat.flat, self.flat.grad), (W, self.w_grad)], lr)
        self._grad_of = {id(p): g for p, g in zip(encoder.parameters(), self.flat.grads, strict=True)}

    def _g(self, p: torch.Tensor) -> torch.Tensor:
        return self._grad_of[id(p)]

    def forward(self, w: Window) -> tuple[torch.Tensor, list[tuple[torch.Tensor, ...]]]:
        """Backbone output [B, 2 d] and, per hidden layer, (input, pre-activation, LN mean, LN rstd,
        LN output) for the backward."""
        h = flatten_window(w)
        saved = []
        for lin, ln in self.layers[:-1]:
            assert ln is not None
            pre = torch.addmm(lin.bias, h, lin.weight.t())
            y, mean, rstd = _ln(pre, ln.normalized_shape, ln.weight, ln.bias, ln.eps)
            saved.append((h, pre, mean, rstd, y))
            h = torch.nn.functional.gelu(y)
        lin = self.layers[-1][0]
        saved.append((h,))
        return torch.addmm(lin.bias, h, lin.weight.t()), saved

    def backward(self, saved: list[tuple[torch.Tensor, ...]], d_out: torch.Tensor) -> None:
        """Write d loss / d encoder params into the flat gradient, given d loss / d backbone output."""
        lin = self.layers[-1][0]
        (h,) = saved[-1]
        torch.mm(d_out.t(), h, out=self._g(lin.weight))
        torch.sum(d_out, 0, out=self._g(lin.bias))
        d = torch.mm(d_out, lin.weight)
        for i in range(len(self.layers) - 2, -1, -1):
            lin, ln = self.layers[i]
            assert ln is not None
            h, pre, mean, rstd, y = saved[i]
            d_y = _gelu_back(d, y)
            d_pre, d_lw, d_lb = _ln_back(d_y, pre, ln.normalized_shape, mean, rstd, ln.weight, ln.bias,
                                         [True, True, True])
            self._g(ln.weight).copy_(d_lw)
            self._g(ln.bias).copy_(d_lb)
            torch.mm(d_pre.t(), h, out=self._g(lin.weight))
            torch.sum(d_pre, 0, out=self._g(lin.bias))
            if i > 0:
                d = torch.mm(d_pre, lin.weight)

    def step(self, w: Window, loss_fn: LossFn) -> IBTerms:
        """One encoder step on the windows ``w``: the same update as the reference autograd step."""
        with torch.no_grad():
            out, saved = self.forward(w)
        out.requires_grad_(True)
        mean, raw = out.chunk(2, -1)
        q = Gaussian(mean, raw.clamp(LOG_STD_MIN, LOG_STD_MAX))
        terms = loss_fn(q, q.rsample())
        d_out, d_w = torch.autograd.grad(terms.loss, [out, self.W])
        with torch.no_grad():
            self.backward(saved, d_out)
            self.w_grad.copy_(d_w)
            self.opt.step()
        return IBTerms(*(t.detach() for t in terms))
