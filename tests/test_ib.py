"""Known answers for the pure IB pieces: closed-form KL, bilinear InfoNCE, pair sampling, Fano, the probe."""

from __future__ import annotations

import math

import pytest
import torch

from bcpo_cli.encoders import Gaussian, kl_to_standard_normal
from bcpo_cli.ib import (
    bilinear_logits,
    binary_entropy,
    clipped_importance_weights,
    fano_threshold,
    ib_loss,
    info_nce,
    nearest_mean_hits,
    nearest_mean_probe,
    processing_gap_bound,
    sample_pairs,
    sample_pairs_dense,
    sample_pairs_grouped,
    split_accuracy,
    window_probe_error,
)


def test_kl_known_values():
    q = Gaussian(torch.tensor([[0.0, 0.0], [1.0, 2.0], [0.0, 0.0]]),
                 torch.tensor([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0]]))
    kl = kl_to_standard_normal(q)
    want = torch.tensor([0.0, 2.5, 0.5 * (math.e ** 2 - 1 - 2)])
    assert torch.allclose(kl, want, atol=1e-6)


def test_bilinear_logits_are_zT_W_z():
    za = torch.tensor([[1.0, 2.0]])
    zp = torch.tensor([[3.0, -1.0]])
    zn = torch.tensor([[[0.5, 0.5], [1.0, 0.0]]])
    W = torch.tensor([[1.0, 2.0], [0.0, 1.0]])
    got = bilinear_logits(za, zp, zn, W)
    want = torch.stack([za[0] @ W @ zp[0], za[0] @ W @ zn[0, 0], za[0] @ W @ zn[0, 1]]).unsqueeze(0)
    assert torch.allclose(got, want)


def test_info_nce_hand_made_logits():
    # Positive logit 1, seven negatives at logit 0: CE = log(e + 7) - 1, I_NCE = log 8 - CE.
    n = 7
    za, zp = torch.tensor([[1.0, 0.0]]), torch.tensor([[1.0, 0.0]])
    zn = torch.zeros(1, n, 2)
    out = info_nce(za, zp, zn, torch.eye(2))
    ce = math.log(math.e + n) - 1.0
    assert math.isclose(float(out.loss), ce, rel_tol=1e-6)
    assert math.isclose(float(out.estimate), math.log(n + 1) - ce, rel_tol=1e-6)
    assert float(out.accuracy) == 1.0


def test_info_nce_bounds():
    # Indistinguishable candidates: I_NCE = 0; a dominant positive: I_NCE -> log K.
    za = torch.ones(3, 2)
    same = info_nce(za, torch.ones(3, 2), torch.ones(3, 3, 2), torch.eye(2))
    assert abs(float(same.estimate)) < 1e-6
    big = info_nce(za * 10, torch.ones(3, 2) * 10, -torch.ones(3, 3, 2) * 10, torch.eye(2))
    assert math.isclose(float(big.estimate), math.log(4), rel_tol=1e-6)


def test_info_nce_ignores_invalid_anchors_and_all_invalid_is_zero():
    za = torch.tensor([[1.0, 0.0], [5.0, 0.0]])
    zp = torch.tensor([[1.0, 0.0], [-5.0, 0.0]])  # the second anchor would be a terrible one
    zn = torch.zeros(2, 1, 2)
    out = info_nce(za, zp, zn, torch.eye(2), torch.tensor([True, False]))
    assert math.isclose(float(out.loss), math.log(math.e + 1) - 1.0, rel_tol=1e-6)
    none = info_nce(za, zp, zn, torch.eye(2), torch.tensor([False, False]))
    assert float(none.loss) == 0.0 and float(none.estimate) == 0.0


def test_info_nce_weights_are_a_self_normalised_mean_even_when_they_sum_below_one():
    """Weights 0.1 and 0.3 (sum 0.4, below the 1 a count would reach): the loss is the weighted mean
    (0.1 CE_0 + 0.3 CE_1) / 0.4, an invalid anchor's weight counts for nothing."""
    za = torch.tensor([[1.0, 0.0], [2.0, 0.0], [3.0, 0.0]])
    zp = torch.tensor([[1.0, 0.0], [1.0, 0.0], [1.0, 0.0]])
    zn = torch.zeros(3, 1, 2)
    ce = [math.log(math.exp(x) + 1) - x for x in (1.0, 2.0, 3.0)]  # positive logit x, one negative at 0
    out = info_nce(za, zp, zn, torch.eye(2), torch.tensor([True, True, False]), torch.tensor([0.1, 0.3, 5.0]))
    assert math.isclose(float(out.loss), (0.1 * ce[0] + 0.3 * ce[1]) / 0.4, rel_tol=1e-6)
    assert math.isclose(float(out.estimate), math.log(2) - float(out.loss), rel_tol=1e-6)
    assert float(out.accuracy) == 1.0  # over the valid anchors, unweighted


def test_sample_pairs_respects_labels():
    torch.manual_seed(0)
    labels = torch.tensor([0, 0, 1, 1, 2, 2, 3, 4])
    p = sample_pairs(labels, 3)
    for i in range(len(labels)):
        if p.valid[i]:
            assert p.pos[i] != i and labels[p.pos[i]] == labels[i]
            assert len(set(p.neg[i].tolist())) == 3
            assert all(labels[j] != labels[i] for j in p.neg[i])
    # Contexts 3 and 4 have a single window: no positive, so those anchors are invalid.
    assert p.valid.tolist() == [True] * 6 + [False, False]


def test_ib_loss_combines_beta_kl_and_nce():
    torch.manual_seed(0)
    mean = torch.randn(16, 2, requires_grad=True)
    q = Gaussian(mean, torch.zeros(16, 2))
    labels = torch.arange(16) % 4
    W = torch.eye(2, requires_grad=True)
    t = ib_loss(q, q.mean, labels, W, 0.3, 3)
    assert torch.allclose(t.loss, 0.3 * t.kl - t.nce)
    assert torch.allclose(t.kl, kl_to_standard_normal(q).mean())
    t.loss.backward()
    assert W.grad is not None and W.grad.abs().sum() > 0 and mean.grad.abs().sum() > 0


def test_fano_threshold():
    assert math.isclose(fano_threshold(0.0, 8), math.log(4))
    assert math.isclose(fano_threshold(0.5, 4), 0.5 * math.log(4) - math.log(2))
    assert fano_threshold(1.0, 8) == -math.log(2)


def test_nearest_mean_probe_separable_and_chance():
    torch.manual_seed(0)
    labels = torch.arange(400) % 4
    centres = torch.tensor([[5.0, 0], [-5, 0], [0, 5], [0, -5]])
    z = centres[labels] + 0.1 * torch.randn(400, 2)
    assert nearest_mean_probe(z, labels) == 1.0
    noise = torch.randn(4000, 2)
    acc = nearest_mean_probe(noise, torch.randint(0, 4, (4000,)))
    assert abs(acc - 0.25) < 0.05


def test_negatives_cover_distinct_contexts_when_enough_exist():
    """Issue 9: 7 CartPole negatives must be 7 different contexts when the batch holds 7 others."""
    torch.manual_seed(0)
    labels = torch.arange(128) % 8
    p = sample_pairs(labels, 7, 8)
    distinct = torch.tensor([len(set(labels[row].tolist())) for row in p.neg])
    assert bool((distinct == 7).all()), distinct.float().mean()
    assert all(labels[j] != labels[i] for i in range(0, 128, 17) for j in p.neg[i])
    # Fewer other contexts than negatives: every other context appears, then repeats fill up.
    few = torch.arange(40) % 3
    q = sample_pairs(few, 5)
    for i in range(40):
        got = few[q.neg[i]].tolist()
        assert set(got) == {0, 1, 2} - {int(few[i])} and len(set(q.neg[i].tolist())) == 5, got


def test_rsample_has_the_posterior_variance():
    """z = mu + exp(log_std) * eps: the sample mean and standard deviation match (mu, sigma)."""
    torch.manual_seed(0)
    mu = torch.tensor([[1.0, -2.0]]).expand(200_000, 2)
    log_std = torch.tensor([[math.log(0.5), math.log(2.0)]]).expand(200_000, 2)
    z = Gaussian(mu, log_std).rsample()
    assert torch.allclose(z.mean(0), torch.tensor([1.0, -2.0]), atol=0.02)
    assert torch.allclose(z.std(0), torch.tensor([0.5, 2.0]), rtol=0.02)


def test_processing_gap_bound_known_values():
    """Cor. 4.1: h_2(delta) + delta log(N - 1)."""
    assert processing_gap_bound(0.0, 8) == 0.0
    d = 0.1
    want = -d * math.log(d) - (1 - d) * math.log(1 - d) + d * math.log(7)
    assert math.isclose(processing_gap_bound(d, 8), want)


def test_window_probe_error_sees_a_separable_window_and_not_noise():
    torch.manual_seed(0)
    labels = torch.arange(800) % 4
    x = torch.randn(800, 20)
    x[:, 3] += 6.0 * labels  # one informative feature (Bayes error ~0.002)
    assert window_probe_error(x, labels, 4) < 0.15
    noise = window_probe_error(torch.randn(800, 20), labels, 4)
    assert 0.6 < noise < 0.9  # chance is 0.75


# -- importance weights (replay gap, issue 9) -------------------------------------------------------------
def test_clipped_importance_weights_known_values():
    lr = torch.tensor([-5.0, math.log(0.9), 0.0, 0.05, math.log(1.3), 800.0])
    w = clipped_importance_weights(lr, 0.2)
    assert torch.allclose(w, torch.tensor([0.8, 0.9, 1.0, math.exp(0.05), 1.2, 1.2]))
    assert torch.isfinite(w).all()  # a huge ratio is clipped in log space, never inf


def _weighted_ib(weights, seed=0):
    torch.manual_seed(seed)
    mean = torch.randn(16, 2, requires_grad=True)
    q = Gaussian(mean, torch.full((16, 2), -0.5))
    W = torch.eye(2, requires_grad=True)
    torch.manual_seed(1)  # the same pairs for every call
    t = ib_loss(q, q.mean, torch.arange(16) % 4, W, 0.3, 3, weights=weights)
    t.loss.backward()
    return t, mean.grad, W.grad


def test_ib_loss_weights_each_anchor_normalised_by_their_mean():
    none, g0, w0 = _weighted_ib(None)
    const, g1, w1 = _weighted_ib(torch.full((16,), 1.3))  # constant weights: the unweighted loss
    assert torch.allclose(const.loss, none.loss) and torch.allclose(g1, g0) and torch.allclose(w1, w0)
    w = torch.linspace(0.8, 1.2, 16)
    t, g2, _ = _weighted_ib(w)
    assert not torch.allclose(g2, g0)  # non-uniform weights change the gradient
    torch.manual_seed(0)
    mean = torch.randn(16, 2)
    q = Gaussian(mean, torch.full((16, 2), -0.5))
    assert torch.allclose(t.kl, (w * kl_to_standard_normal(q)).sum() / w.sum())
    # The weight of anchor i is the weight of its term: doubling one anchor's weight moves only it.
    one = torch.ones(16)
    one[3] = 2.0
    t3, *_ = _weighted_ib(one)
    assert torch.allclose(t3.kl, (one * kl_to_standard_normal(q)).sum() / one.sum())


def test_sample_pairs_on_a_batch_smaller_than_the_negatives():
    """A diagnostic batch of 4 windows with 7 negatives (one continuous cell so far): no valid anchor."""
    p = sample_pairs(torch.tensor([0, 0, 1, 1]), 7, 2)
    assert p.neg.shape == (4, 7) and not p.valid.any()


@pytest.mark.parametrize("sampler", ["dense", "grouped"])
def test_both_pair_samplers_draw_the_exact_pair_distribution(sampler):
    """Anchor i's positive is uniform over its label mates; each negative label is a uniform n-subset of
    the other labels and its window uniform within the label: P(j in neg_i) = n / (L - 1) / count(l_j).
    (A sampler uniform over other-label *windows* would give every j the same 2/7 here.)"""
    labels = torch.tensor([0, 0, 0, 1, 1, 2, 2, 2, 2, 3])
    count = torch.bincount(labels, minlength=6)  # cells 4 and 5 exist but are absent from the batch
    draw = {"dense": lambda: sample_pairs_dense(labels, 2, 6),
            "grouped": lambda: sample_pairs_grouped(labels, 2, count)}[sampler]
    torch.manual_seed(0)
    reps, b = 4000, labels.numel()
    pos_freq, neg_freq = torch.zeros(b, b), torch.zeros(b, b)
    for _ in range(reps):
        p = draw()
        assert bool(p.valid[:9].all()) and not bool(p.valid[9])  # label 3 has one window: no positive
        pos_freq[torch.arange(b), p.pos] += 1
        neg_freq.scatter_add_(1, p.neg, torch.ones(b, 2))
        assert all(len(set(labels[row].tolist())) == 2 for row in p.neg)
    want_pos, want_neg = torch.zeros(b, b), torch.zeros(b, b)
    for i in range(b):
        for j in range(b):
            if labels[j] == labels[i] and j != i:
                want_pos[i, j] = 1 / (int(count[labels[i]]) - 1)
            if labels[j] != labels[i]:
                want_neg[i, j] = 2 / 3 / int(count[labels[j]])
    assert float((pos_freq[:9] / reps - want_pos[:9]).abs().max()) < 0.03
    assert float((neg_freq / reps - want_neg).abs().max()) < 0.03


def test_sample_pairs_uses_the_grouped_sampler_only_when_every_anchor_has_enough_labels(monkeypatch):
    import bcpo_cli.ib as ibm

    used = []
    real_g, real_d = ibm.sample_pairs_grouped, ibm.sample_pairs_dense
    # each sampler with the number of label values it works over (its random draws depend on it): the
    # caller's cell count where given (BCPO's; the top cells may be absent), else labels.max() + 1
    monkeypatch.setattr(ibm, "sample_pairs_grouped",
                        lambda *a: used.append(("grouped", a[2].shape[0])) or real_g(*a))
    monkeypatch.setattr(ibm, "sample_pairs_dense", lambda *a: used.append(("dense", a[2])) or real_d(*a))
    ibm.sample_pairs(torch.arange(64) % 8, 7, 8)  # 8 labels present: 7 others each
    ibm.sample_pairs(torch.arange(64) % 7, 7, 8)  # 7 present: 6 others, fill-up needed
    ibm.sample_pairs(torch.arange(64) % 4, 3, 8)
    ibm.sample_pairs(torch.arange(64) % 4, 3)
    ibm.sample_pairs(torch.tensor([0, 0, 1, 1, 2, 2, 3]), 3, 4)  # a label with one window is present too
    assert used == [("grouped", 8), ("dense", 8), ("grouped", 8), ("grouped", 4), ("grouped", 4)]


@pytest.mark.parametrize("sampler", ["dense", "grouped"])
def test_every_anchor_gets_another_window_of_its_label_the_last_one_too(sampler):
    """The positive is a mate, never the anchor, for every anchor of every label: the window sorted last
    included (its mate's slot is the batch's last index)."""
    labels = torch.tensor([0, 0, 1, 1, 2, 2, 3, 3])
    for seed in range(10):
        torch.manual_seed(seed)
        p = (sample_pairs_dense(labels, 3, 4) if sampler == "dense"
             else sample_pairs_grouped(labels, 3, torch.bincount(labels)))
        assert p.valid.all()
        assert (p.pos != torch.arange(8)).all() and (labels[p.pos] == labels).all()


def test_nearest_mean_hits_known_answer():
    """Fit on the first half (rows 0-2: class 0 at x = 0, class 1 at x = 10), scored on the second half
    (rows 3-5); a class absent from the fit half (2) is an error wherever it appears."""
    z = torch.tensor([[0.0], [1.0], [10.0], [0.4], [9.0], [0.6]])
    labels = torch.tensor([0, 0, 1, 0, 1, 2])
    assert nearest_mean_hits(z, labels).tolist() == [True, True, False]
    # one class in the fit half: every row is predicted as it
    assert nearest_mean_hits(z[:2], torch.tensor([0, 0])).tolist() == [True]
    assert nearest_mean_hits(z[:2], torch.tensor([0, 1])).tolist() == [False]
    assert nearest_mean_hits(z[:1], labels[:1]) is None  # nothing to fit on
    assert math.isnan(nearest_mean_probe(z[:1], labels[:1]))
    assert nearest_mean_probe(z, labels) == pytest.approx(2 / 3)


def test_split_accuracy_known_answer():
    hits = torch.tensor([True, False, True, True, False])
    group = torch.tensor([0, 0, 1, 2, 2])
    got = split_accuracy(hits, group, 4)
    assert got[:3] == [0.5, 1.0, 0.5] and math.isnan(got[3])  # group 3 has no row


def test_binary_entropy_and_the_gap_bound_at_the_ends():
    assert binary_entropy(0.0) == 0.0 and binary_entropy(1.0) == 0.0
    assert binary_entropy(0.5) == pytest.approx(math.log(2))
    # one context: nothing lies outside the window but the error's own entropy
    assert processing_gap_bound(0.2, 1) == pytest.approx(binary_entropy(0.2))


def test_an_anchor_with_exactly_n_neg_other_windows_is_valid():
    p = sample_pairs_dense(torch.tensor([0, 0, 1, 2]), 2, 3)
    assert p.valid.tolist() == [True, True, False, False]  # labels 1 and 2 have no positive
    assert all(set(p.neg[i].tolist()) == {2, 3} for i in (0, 1))


@pytest.mark.parametrize("sampler", ["dense", "grouped"])
def test_anchors_draw_their_negatives_independently(sampler):
    """Two anchors of one label, with the same candidates, pick the same negative set only as often as
    two independent draws do: sum over label pairs of P(pair)^2 / (count product) = 0.0972 here."""
    from bcpo_cli.ib import sample_pairs_grouped

    labels = torch.tensor([0, 0, 0, 1, 1, 2, 2, 2, 2, 3])
    count = torch.bincount(labels, minlength=6)
    draw = {"dense": lambda: sample_pairs_dense(labels, 2, 6),
            "grouped": lambda: sample_pairs_grouped(labels, 2, count)}[sampler]
    torch.manual_seed(0)
    reps = 4000
    same = sum(set(p.neg[0].tolist()) == set(p.neg[1].tolist()) for p in (draw() for _ in range(reps)))
    want = (1 / 3) ** 2 * (1 / 2 * 1 / 4 + 1 / 2 * 1 + 1 / 4 * 1)
    assert abs(same / reps - want) < 0.02, same / reps
