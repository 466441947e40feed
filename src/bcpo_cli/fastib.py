"""BCPO's inner (IB) step with its backward written out (issue 11).

The reference is the autograd step in ``algos/bcpo.py`` (``BCPOAgent.ib_step_reference``): encoder
forward, the pure ``ib.ib_loss``, ``backward``, Adam.  At Alg. 1's inner-first ratio (``enc_ratio`` = 20
encoder steps per SAC step) this step is most of BCPO's wall time, and on the 2-core CPU it is bound by
per-op overhead as much as by its matmuls, so ``FastIB`` computes the same gradients with far fewer ops:

* the backbone (``encoders.backbone``: Linear -> LayerNorm -> GELU per hidden layer, then a Linear) runs
  forward with the same aten kernels the modules use (``addmm``, ``native_layer_norm``, ``gelu``),
  keeping what the backward needs, and backward with one kernel per piece (``mm``, ``gelu_backward``,
  ``native_layer_norm_backward`` for the input's gradient and ``encoders.layer_norm_param_grads``, which
  does not depend on the thread count, for the layer norm's parameters), writing into one flat gradient;
* the head, ``ib_head``: the reparameterised sample, the KL and the bilinear InfoNCE of ``ib.ib_loss``
  (Sec. 6 "Inner step", Appendix A) with their gradients with respect to the backbone's output and W in
  closed form, instead of ~150 autograd ops on [B, 2 d] tensors;
* one fused Adam over the encoder's flat parameters and W (``fastsac.FlatAdam``).

The random draws (the reparameterisation noise, then ``ib.sample_pairs``) happen in the same order as in
the reference, so both steps are the same step up to float rounding (``tests/test_fastsac.py``).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from .buffer import Window
from .encoders import LOG_STD_MAX, LOG_STD_MIN, WindowEncoder, flatten_window, layer_norm_param_grads
from .fastsac import FlatAdam, FlatParams
from .ib import IBTerms, sample_pairs

_ln = torch.ops.aten.native_layer_norm.default
_ln_back = torch.ops.aten.native_layer_norm_backward.default
_gelu_back = torch.ops.aten.gelu_backward.default


def ib_head(out: torch.Tensor, W: torch.Tensor, labels: torch.Tensor, beta: float, n_neg: int,
            n_classes: int | None = None, weights: torch.Tensor | None = None,
            ) -> tuple[IBTerms, torch.Tensor, torch.Tensor]:
    """``ib.ib_loss`` on the backbone output ``out`` = [mu, raw log sigma] ([B, 2 d]), differentiated by
    hand: returns the IB terms, d loss / d out and d loss / d W.

    Forward, as the reference: log sigma = clamp(raw), z = mu + sigma * eps (eps ~ N(0, I), drawn first),
    KL_i = 0.5 sum(mu^2 + sigma^2 - 1 - 2 log sigma), then ``sample_pairs`` and the logits
    l_ik = z_i^T W z_{c(i, k)} over the candidates c(i, .) = [positive, negatives], gathered from the
    [B, B] score matrix S = z W z^T.  With a_i the KL's anchor weights (1/B, or w_i / sum w) and c_i the
    InfoNCE's (v_i / max(sum v, 1), v = valid, or v_i w_i / sum v w),

        loss = beta sum_i a_i KL_i + h (sum_i c_i CE_i - log K),      h = 1 if any anchor is valid,

    so d loss / d l_ik = h c_i (softmax(l_i)_k - [k = 0]); scattered back to S (dS), the bilinear form
    gives dz = dS z W^T + dS^T z W and dW = z^T dS z; the sample adds d mu = dz, d log sigma = dz eps
    sigma, the KL adds beta a_i mu_i and beta a_i (sigma_i^2 - 1), and the clamp passes d log sigma only
    where LOG_STD_MIN <= raw <= LOG_STD_MAX (as autograd's clamp does).
    """
    d = out.shape[1] // 2
    mean, raw = out[:, :d], out[:, d:]
    log_std = raw.clamp(LOG_STD_MIN, LOG_STD_MAX)
    std = log_std.exp()
    eps = torch.randn_like(mean)
    z = torch.addcmul(mean, std, eps)
    var = std * std
    kl_i = 0.5 * (mean * mean + var - 1.0 - 2.0 * log_std).sum(1)
    a = weights / weights.sum() if weights is not None else None
    kl = kl_i.mean() if a is None else (a * kl_i).sum()

    pairs = sample_pairs(labels, n_neg, n_classes)
    cand = torch.cat([pairs.pos.unsqueeze(1), pairs.neg], 1)  # [B, K]
    k = cand.shape[1]
    zw = z @ W
    logits = (zw @ z.t()).gather(1, cand)
    logits = logits - logits.max(1, keepdim=True).values
    logp = torch.log_softmax(logits, 1)
    ce = -logp[:, 0]
    v = pairs.valid.to(out.dtype)
    n = v.sum()
    c = v / n.clamp_min(1.0) if weights is None else v * weights / (v * weights).sum().clamp_min(1e-12)
    has = (n > 0).to(out.dtype)
    l_nce = (c * ce).sum()
    estimate = has * (math.log(k) - l_nce)
    acc = ((logits.argmax(1) == 0).to(out.dtype) * v).sum() / n.clamp_min(1.0)
    terms = IBTerms(beta * kl - estimate, kl, estimate, acc, pairs.valid.float().mean())

    # Backward.
    d_logits = logp.exp()
    d_logits[:, 0] -= 1.0
    d_logits *= (has * c).unsqueeze(1)
    d_s = torch.zeros(out.shape[0], out.shape[0], dtype=out.dtype, device=out.device)
    d_s.scatter_add_(1, cand, d_logits)
    d_z = torch.addmm(d_s @ (z @ W.t()), d_s.t(), zw)
    d_w = z.t() @ (d_s @ z)
    ka = beta / out.shape[0] if a is None else beta * a.unsqueeze(1)
    d_mean = d_z + ka * mean
    d_log_std = d_z * eps * std + ka * (var - 1.0)
    d_log_std *= (raw >= LOG_STD_MIN) & (raw <= LOG_STD_MAX)
    return terms, torch.cat([d_mean, d_log_std], 1), d_w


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
            d_pre = _ln_back(d_y, pre, ln.normalized_shape, mean, rstd, ln.weight, ln.bias,
                             [True, False, False])[0]
            d_lw, d_lb = layer_norm_param_grads(d_y, pre, mean, rstd)  # thread-independent sums
            self._g(ln.weight).copy_(d_lw)
            self._g(ln.bias).copy_(d_lb)
            torch.mm(d_pre.t(), h, out=self._g(lin.weight))
            torch.sum(d_pre, 0, out=self._g(lin.bias))
            if i > 0:
                d = torch.mm(d_pre, lin.weight)

    def step(self, w: Window, labels: torch.Tensor, beta: float, n_neg: int, n_classes: int | None = None,
             weights: torch.Tensor | None = None) -> IBTerms:
        """One encoder step on the windows ``w`` with context labels ``labels``: the same update as the
        reference autograd step (``ib.ib_loss``, ``backward``, Adam)."""
        with torch.no_grad():
            out, saved = self.forward(w)
            terms, d_out, d_w = ib_head(out, self.W, labels, beta, n_neg, n_classes, weights)
            self.backward(saved, d_out)
            self.w_grad.copy_(d_w)
            self.opt.step()
        return terms
