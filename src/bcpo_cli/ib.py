"""Pure information-bottleneck pieces of BCPO (paper Sec. 6 "Inner step", Appendix A, Lemma 4.3).

``L_IB = beta_t * KL(q_phi(z|o) || N(0, I)) - I_NCE(C; Z)``.

* KL: closed form per window (``encoders.kl_to_standard_normal``), averaged over the batch; its mean is
  the variational upper bound I_MIN >= I(Z; O) of Appendix A.
* I_NCE: InfoNCE (Oord et al. 2018) with the bilinear critic ``f(z, z') = exp(z^T W z')`` of Appendix A,
  contexts used as pseudo-labels ("two codes z+, z- are drawn from different mini-batch windows o+, o-
  that come from different contexts"). For anchor i (context c_i) we pick one positive j != i with
  c_j = c_i and ``n`` negatives with c_j != c_i, all from the same labelled batch, and form the logits
  ``[z_i^T W z_pos, z_i^T W z_neg_1, ..., z_i^T W z_neg_n]`` (CURL's ``compute_logits`` convention; the
  row max is subtracted for stability, which leaves the cross-entropy unchanged).  With K = 1 + n,

      L_InfoNCE = mean_i CE(logits_i, target 0),        I_NCE = log K - L_InfoNCE   (<= log K).

* Importance weights (Sec. 5 "Replay gap", Prop. "Replay gap bound under importance weights"; Sec. 6 gap
  table: "clip importance weights to w in [1 - eps, 1 + eps]"): ``clipped_importance_weights`` turns a
  window's log likelihood ratio into a clipped weight, and ``ib_loss(weights=...)`` weights each anchor's
  KL and InfoNCE term, normalised by the weights' mean (self-normalised: ``sum_i w_i l_i / sum_i w_i``
  over the anchors of the term), so the loss keeps its scale and constant weights change nothing.
* Fano (Lemma 4.3 / Cor. 4.x): a context probe with Bayes error delta on N contexts needs
  ``I(Z; C) >= (1 - delta) log N - log 2`` (H(C) = log N for a uniform alphabet; the paper's "gap
  diagnostics": if the running I_NCE falls below this threshold, the window is too narrow).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
import torch.nn.functional as F

from .encoders import Gaussian, kl_to_standard_normal


class Pairs(NamedTuple):
    """Per-anchor indices into a labelled batch."""

    pos: torch.Tensor
    """[B] one same-label index != anchor."""
    neg: torch.Tensor
    """[B, n] different-label indices (without replacement)."""
    valid: torch.Tensor
    """[B] bool: the anchor has a positive and at least n negatives in the batch."""


def sample_pairs(labels: torch.Tensor, n_neg: int, n_classes: int | None = None) -> Pairs:
    """Random positive and ``n_neg`` negatives per anchor, drawn with the global torch RNG.

    Negatives come from *distinct* other contexts whenever the batch holds at least ``n_neg`` of them
    (issue 9; Appendix A: "z+, z- ... come from different contexts"): each anchor picks one random
    representative window of every other label present, takes ``n_neg`` of those representatives in random
    order, and only when fewer than ``n_neg`` other labels are present fills up with further windows of
    the other labels (still without replacement).  ``n_classes`` bounds the label values (default
    ``labels.max() + 1``, one host sync; BCPO passes its cell count).

    Two samplers draw from this one distribution (``tests/test_ib.py`` checks both against its exact
    probabilities): ``sample_pairs_dense``, general and sync-free, with [B, B] random scores; and, on the
    CPU when every anchor has ``n_neg`` other labels (the choice is then a random subset of labels and a
    random member of each; on CartPole, with 7 negatives, only when all 8 contexts are in the batch),
    ``sample_pairs_grouped``, with O(B (C + n)) draws instead of
    2 B^2 and no [B, B] work, which made it a fifth of BCPO's inner step (issue 11).
    """
    n_cls = int(labels.max()) + 1 if n_classes is None else n_classes
    if labels.device.type == "cpu" and n_cls > n_neg:
        count = torch.bincount(labels, minlength=n_cls)
        if int((count > 0).sum()) > n_neg:  # a host read: free on the CPU
            return sample_pairs_grouped(labels, n_neg, count)
    return sample_pairs_dense(labels, n_neg, n_cls)


def sample_pairs_dense(labels: torch.Tensor, n_neg: int, n_classes: int) -> Pairs:
    """``sample_pairs`` through [B, B] random scores: any batch, no host sync (what CUDA uses)."""
    b = labels.shape[0]
    same = labels.unsqueeze(0) == labels.unsqueeze(1)
    eye = torch.eye(b, dtype=torch.bool, device=labels.device)
    pos_ok = same & ~eye
    # Random scores, pushed below zero where the index is not allowed: argmax/topk then pick uniformly
    # among the allowed ones (and something harmless where there are too few; those anchors are invalid).
    r = torch.rand(b, b, device=labels.device)
    pos = torch.where(pos_ok, r, r - 2.0).argmax(1)
    # rep[i, j]: j is anchor i's representative of label l_j (the largest r[i, .] among that label).
    lab = labels.unsqueeze(0).expand(b, b)
    best = torch.full((b, n_classes), -1.0, device=labels.device).scatter_reduce(1, lab, r, "amax")
    rep = r == best.gather(1, lab)
    r2 = torch.rand(b, b, device=labels.device)
    neg = torch.where(~same, r2 + 2.0 * rep, r2 - 4.0).topk(min(n_neg, b), 1).indices
    if neg.shape[1] < n_neg:  # a batch of <= n_neg windows (few context cells): no anchor is valid
        neg = neg[:, torch.arange(n_neg, device=labels.device) % b]
    valid = pos_ok.any(1) & ((~same).sum(1) >= n_neg)
    return Pairs(pos, neg, valid)


def sample_pairs_grouped(labels: torch.Tensor, n_neg: int, count: torch.Tensor) -> Pairs:
    """``sample_pairs`` when more than ``n_neg`` labels are present (so every anchor has ``n_neg`` other
    labels; ``count`` = ``bincount(labels)``): the windows sorted by label, a positive as a uniform slot
    among the anchor's label mates, the negatives' labels as the top ``n_neg`` of random keys over the
    other present labels, and a uniform member of each."""
    b, dev = labels.shape[0], labels.device
    order = torch.argsort(labels, stable=True)  # the windows grouped by label
    start = count.cumsum(0) - count  # label l's windows are order[start[l] : start[l] + count[l]]
    rank = torch.empty_like(labels)
    rank[order] = torch.arange(b, device=dev) - start[labels[order]]  # the anchor's own slot
    own = count[labels]
    slot = torch.minimum((torch.rand(b, device=dev) * (own - 1)).long(), (own - 2).clamp_min(0))
    slot = slot + (slot >= rank).long()  # skip the anchor itself
    pos = order[(start[labels] + slot).clamp_max(b - 1)]  # (clamped: a lone window is invalid anyway)
    keys = torch.rand(b, count.shape[0], device=dev)
    other = (count > 0).unsqueeze(0) & (torch.arange(count.shape[0], device=dev) != labels.unsqueeze(1))
    chosen = torch.where(other, keys, keys - 2.0).topk(n_neg, 1).indices  # [B, n] distinct labels
    size = count[chosen]
    member = torch.minimum((torch.rand(b, n_neg, device=dev) * size).long(), size - 1)
    return Pairs(pos, order[start[chosen] + member], own >= 2)


class NCE(NamedTuple):
    loss: torch.Tensor
    """L_InfoNCE, the cross-entropy of the positive against the negatives (mean over valid anchors)."""
    estimate: torch.Tensor
    """I_NCE = log K - L_InfoNCE, K = 1 + negatives."""
    accuracy: torch.Tensor
    """Fraction of valid anchors whose positive has the largest logit."""


def bilinear_logits(z_anchor: torch.Tensor, z_pos: torch.Tensor, z_negs: torch.Tensor,
                    W: torch.Tensor) -> torch.Tensor:
    """``[B, 1 + n]``: column 0 is ``z_a^T W z_pos``, column j the j-th negative's score."""
    cand = torch.cat([z_pos.unsqueeze(1), z_negs], 1)  # [B, K, d]
    return torch.einsum("bd,de,bke->bk", z_anchor, W, cand)


def info_nce(z_anchor: torch.Tensor, z_pos: torch.Tensor, z_negs: torch.Tensor, W: torch.Tensor,
             valid: torch.Tensor | None = None, weights: torch.Tensor | None = None) -> NCE:
    """InfoNCE with a bilinear critic; ``z_negs`` is [B, n, d]. Anchors with ``valid = False`` are ignored
    (an all-invalid batch gives loss 0 and estimate 0, i.e. no contrastive signal); ``weights`` [B] > 0
    weight the valid anchors' cross-entropies (self-normalised mean)."""
    logits = bilinear_logits(z_anchor, z_pos, z_negs, W)
    logits = logits - logits.max(1, keepdim=True).values.detach()
    ce = -F.log_softmax(logits, 1)[:, 0]
    hit = (logits.argmax(1) == 0).to(ce.dtype)
    k = logits.shape[1]
    if valid is None:
        valid = torch.ones_like(ce, dtype=torch.bool)
    w = valid.to(ce.dtype)
    n = w.sum()
    has = (n > 0).to(ce.dtype)
    if weights is None:
        loss = (ce * w).sum() / n.clamp_min(1.0)
    else:
        wv = w * weights
        loss = (ce * wv).sum() / wv.sum().clamp_min(1e-12)
    return NCE(loss, has * (math.log(k) - loss), (hit * w).sum() / n.clamp_min(1.0))


class IBTerms(NamedTuple):
    loss: torch.Tensor
    """beta * KL - I_NCE (what the encoder step minimises)."""
    kl: torch.Tensor
    """Mean closed-form KL(q(z|o) || N(0, I)): upper bound on I(Z; O)."""
    nce: torch.Tensor
    """I_NCE: lower bound on I(Z; C)."""
    nce_acc: torch.Tensor
    valid: torch.Tensor
    """Fraction of anchors that had a positive and enough negatives."""


def ib_loss(q: Gaussian, z: torch.Tensor, labels: torch.Tensor, W: torch.Tensor, beta: float,
            n_neg: int, n_classes: int | None = None, weights: torch.Tensor | None = None) -> IBTerms:
    """The IB loss of one labelled batch: ``z`` are reparameterised samples of ``q``; ``weights`` [B]
    (optional, > 0, no gradient) weight each anchor's KL and InfoNCE term, normalised by their mean."""
    kl_i = kl_to_standard_normal(q)
    kl = kl_i.mean() if weights is None else (weights * kl_i).sum() / weights.sum()
    pairs = sample_pairs(labels, n_neg, n_classes)
    nce = info_nce(z, z[pairs.pos], z[pairs.neg], W, pairs.valid, weights)
    loss = beta * kl - nce.estimate
    return IBTerms(loss, kl, nce.estimate, nce.accuracy, pairs.valid.float().mean())


def clipped_importance_weights(log_ratio: torch.Tensor, eps: float) -> torch.Tensor:
    """``w = clip(exp(log_ratio), 1 - eps, 1 + eps)`` (Prop. "Replay gap bound under importance weights":
    with w in [1 - eps, 1 + eps] the replay gap is at most (eps/2) log(N - 1) + h_2(eps/2)); clipped in
    log space, so a large ratio cannot overflow.  ``0 < eps < 1``."""
    return log_ratio.clamp(math.log1p(-eps), math.log1p(eps)).exp()


def fano_threshold(delta: float, n: int) -> float:
    """Lemma 4.3 (Fano): the information a classifier with error ``delta`` on ``n`` equiprobable contexts
    needs, ``(1 - delta) log n - log 2`` (nats)."""
    return (1.0 - delta) * math.log(n) - math.log(2.0)


def nearest_mean_hits(z: torch.Tensor, labels: torch.Tensor) -> torch.Tensor | None:
    """Per-row correctness (bool, [B - B//2]) of a nearest-class-mean context probe fit on the first half
    of ``(z, labels)`` and scored on the second half (classes absent from the fit half count as errors
    when they appear); None when either half is empty."""
    half = z.shape[0] // 2
    zf, lf, zt, lt = z[:half], labels[:half], z[half:], labels[half:]
    classes = torch.unique(lf)
    if zt.shape[0] == 0 or classes.numel() == 0:
        return None
    means = torch.stack([zf[lf == c].mean(0) for c in classes])
    return classes[torch.cdist(zt, means).argmin(1)] == lt


def nearest_mean_probe(z: torch.Tensor, labels: torch.Tensor) -> float:
    """Accuracy of the nearest-class-mean probe of ``nearest_mean_hits`` (nan if it cannot be fit)."""
    hits = nearest_mean_hits(z, labels)
    return float("nan") if hits is None else float(hits.float().mean())


def split_accuracy(hits: torch.Tensor, group: torch.Tensor, n_groups: int) -> list[float]:
    """Accuracy of ``hits`` within each group 0..n_groups-1 (nan for a group with no row): the probe's
    accuracy by data age or by context (issue 21's replay-gap measurement)."""
    out = []
    for g in range(n_groups):
        sel = hits[group == g]
        out.append(float(sel.float().mean()) if sel.numel() else float("nan"))
    return out


def binary_entropy(p: float) -> float:
    """h_2(p) in nats (0 at p in {0, 1})."""
    if p <= 0.0 or p >= 1.0:
        return 0.0
    return -p * math.log(p) - (1.0 - p) * math.log(1.0 - p)


def processing_gap_bound(delta: float, n: int) -> float:
    """Corollary 4.1 (Fano): a window whose Bayes error is ``delta`` on ``n`` contexts leaves at most
    ``h_2(delta) + delta log(n - 1)`` nats of context information outside it."""
    return binary_entropy(delta) + delta * math.log(max(n - 1, 1))


@torch.enable_grad()
def window_probe_error(x: torch.Tensor, labels: torch.Tensor, n_classes: int, hidden: int = 64,
                       steps: int = 300, lr: float = 3e-2, seed: int = 0) -> float:
    """Held-out error of a small MLP context probe on raw window features ``x`` [B, F]: an estimate of
    the window's Bayes error P_e(O) (Assumption 4.1; Remark 4.2's window check).

    The probe (one hidden layer of ``hidden`` GeLU units, full-batch Adam, lr 3e-2, for ``steps`` steps on
    standardised features; 1e-2 left a 4-class 1-D problem underfit) is fit on the first half and scored
    on the second half.  A finite probe only upper-bounds the Bayes error, so the Fano bounds built on it
    are conservative.  Uses its own generator (``seed``), not the global RNG, so calling it does not
    perturb training.
    """
    half = x.shape[0] // 2
    if half < 2:
        return float("nan")
    xf, lf, xt, lt = x[:half], labels[:half], x[half:], labels[half:]
    mu, sd = xf.mean(0), xf.std(0).clamp_min(1e-6)
    xf, xt = (xf - mu) / sd, (xt - mu) / sd
    g = torch.Generator(device="cpu").manual_seed(seed)
    w1 = (torch.randn(x.shape[1], hidden, generator=g) / math.sqrt(x.shape[1])).to(x)
    w2 = (torch.randn(hidden, n_classes, generator=g) / math.sqrt(hidden)).to(x)
    params = [w1.requires_grad_(), torch.zeros(hidden, device=x.device, requires_grad=True),
              w2.requires_grad_(), torch.zeros(n_classes, device=x.device, requires_grad=True)]
    opt = torch.optim.Adam(params, lr=lr, weight_decay=1e-4)

    def logits(v: torch.Tensor) -> torch.Tensor:
        return F.gelu(v @ params[0] + params[1]) @ params[2] + params[3]

    for _ in range(steps):
        opt.zero_grad(set_to_none=True)
        F.cross_entropy(logits(xf), lf).backward()
        opt.step()
    with torch.no_grad():
        return float((logits(xt).argmax(1) != lt).float().mean())
