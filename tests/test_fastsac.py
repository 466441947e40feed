"""The fast paths equal their plain references (issue 11): ``FastSAC.update`` against the autograd
``SAC.update``, and BCPO's ``ib_step`` against ``ib_step_reference``, on fixed batches and noise.

float64 checks the maths (agreement to rounding); float32 checks what training runs.  A sign, a missing
factor or a swapped argument in a hand-written backward moves parameters by about the learning rate
(3e-4) after one step, far outside these tolerances.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from bcpo_cli.algos import ALGOS
from bcpo_cli.buffer import ReplayBuffer
from bcpo_cli.config import SACConfig
from bcpo_cli.encoders import WINDOW
from bcpo_cli.envs import TASKS
from bcpo_cli.experiment import make_run_config
from bcpo_cli.fastsac import FastSAC
from bcpo_cli.sac import SAC, SACBatch


@pytest.fixture
def float64():
    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    yield
    torch.set_default_dtype(old)


def _batches(obs: int, act: int, n: int, bsz: int = 64) -> list[SACBatch]:
    g = torch.Generator().manual_seed(1)
    dt = torch.get_default_dtype()
    return [SACBatch(torch.randn(bsz, obs, generator=g), torch.rand(bsz, act, generator=g) * 2 - 1,
                     torch.randn(bsz, generator=g), torch.randn(bsz, obs, generator=g),
                     (torch.rand(bsz, generator=g) < 0.2).to(dt)) for _ in range(n)]


def _pair(obs: int, act: int, hidden: tuple[int, ...], **cfg) -> tuple[SAC, FastSAC]:
    torch.manual_seed(0)
    ref = SAC(obs, act, hidden, SACConfig(**cfg), torch.device("cpu"))
    torch.manual_seed(0)
    fast = FastSAC(obs, act, hidden, SACConfig(**cfg), torch.device("cpu"))
    return ref, fast


def _run(ref: SAC, fast: FastSAC, batches: list[SACBatch]) -> list[tuple]:
    stats = []
    for i, b in enumerate(batches):
        torch.manual_seed(100 + i)  # the same noise for both (FastSAC draws it as one [2, B, act])
        s1 = ref.update(b)
        torch.manual_seed(100 + i)
        s2 = fast.update(b)
        stats.append((s1, s2))
    return stats


def _max_diff(a: torch.nn.Module, b: torch.nn.Module) -> float:
    sa, sb = a.state_dict(), b.state_dict()
    assert sa.keys() == sb.keys()
    return max(float((sa[k] - sb[k]).abs().max()) for k in sa)


@pytest.mark.parametrize("hidden", [(32, 32), (24, 16, 8), (32,)])
def test_fast_sac_equals_autograd_reference_float64(float64, hidden):
    ref, fast = _pair(7, 3, hidden)
    assert _max_diff(ref, fast) == 0.0  # same initialisation, same state-dict keys
    stats = _run(ref, fast, _batches(7, 3, 8))
    assert _max_diff(ref, fast) < 1e-12
    for s1, s2 in stats:
        for x, y in zip(s1, s2, strict=True):
            assert torch.allclose(x, y, rtol=1e-10, atol=1e-12)
    for name in ("exp_avg", "exp_avg_sq"):  # the Adam moments too
        for opt_ref, opt_fast in ((ref.actor_opt, fast.actor_opt), (ref.critic_opt, fast.critic_opt)):
            params = opt_ref.param_groups[0]["params"]
            moments = torch.cat([opt_ref.state[p][name].reshape(-1) for p in params])
            assert torch.allclose(moments, opt_fast.state_dict()[name][0], rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("settings", [
    {"target_update_interval": 2, "tau": 0.02},
    {"target_update_interval": 3, "tau": 0.1, "alpha": 0.25, "gamma": 0.9},
])
def test_fast_sac_equals_reference_float64_at_non_default_settings(float64, settings):
    """Every setting whose default hides a path: a target-update interval above 1 (an off-by-one in the
    fast path's ``n_updates % interval`` passed while the interval was always 1), τ and α and γ away from
    Table 4's values.  Equal to the autograd reference to float64 rounding, the target networks too."""
    ref, fast = _pair(7, 3, (32, 32), **settings)
    batches = _batches(7, 3, 7)
    _run(ref, fast, batches)
    assert _max_diff(ref, fast) < 1e-12
    assert _max_diff(ref.critic_target, fast.critic_target) < 1e-12


def test_the_target_networks_move_only_every_interval_updates(float64):
    """The reference's schedule by hand: with interval 2 the target is the initial critic after update 1
    and Polyak-averaged (τ) toward the critic after update 2."""
    ref, _ = _pair(7, 3, (32,), target_update_interval=2, tau=0.5)
    init = {k: v.clone() for k, v in ref.critic_target.state_dict().items()}
    b = _batches(7, 3, 2)
    ref.update(b[0])
    assert all(torch.equal(v, init[k]) for k, v in ref.critic_target.state_dict().items())
    ref.update(b[1])
    crit = ref.critic.state_dict()
    for k, v in ref.critic_target.state_dict().items():
        assert torch.allclose(v, 0.5 * init[k] + 0.5 * crit[k], rtol=0, atol=1e-15)


def test_fast_sac_equals_reference_float32_and_with_target_interval():
    ref, fast = _pair(11, 3, (64, 64), target_update_interval=2)
    _run(ref, fast, _batches(11, 3, 10, bsz=128))
    assert _max_diff(ref, fast) < 1e-5
    assert fast.n_updates == ref.n_updates == 10


def test_fast_sac_moves_parameters_like_one_adam_step():
    # Tolerances above are meaningful: one update moves parameters by about lr.
    ref, fast = _pair(7, 3, (32, 32))
    before = {k: v.clone() for k, v in fast.state_dict().items()}
    _run(ref, fast, _batches(7, 3, 1))
    moved = max(float((fast.state_dict()[k] - before[k]).abs().max()) for k in before)
    assert 1e-4 < moved < 1e-3


def test_fast_sac_checkpoint_round_trip_continues_identically():
    _, a = _pair(7, 3, (16, 16))
    batches = _batches(7, 3, 6)
    for b in batches[:3]:
        a.update(b)
    _, b_ = _pair(7, 3, (16, 16))
    b_.load_state_dict(a.state_dict())
    b_.load_optim_state(a.optim_state())
    b_.n_updates = a.n_updates
    for i, b in enumerate(batches[3:]):
        torch.manual_seed(i)
        a.update(b)
        torch.manual_seed(i)
        b_.update(b)
    assert _max_diff(a, b_) == 0.0


def test_fast_sac_is_independent_of_the_thread_count():
    # `--threads` and the automatic core budget change torch's threads between runs and mid-run;
    # a seeded run must not depend on them (tests/test_training.py checks the whole loop).
    out = []
    for t in (1, 2):
        old = torch.get_num_threads()
        torch.set_num_threads(t)
        try:
            _, fast = _pair(11, 3, (256, 256))
            for i, b in enumerate(_batches(11, 3, 5, bsz=256)):
                torch.manual_seed(i)
                fast.update(b)
            out.append(torch.cat([v.reshape(-1) for v in fast.state_dict().values()]))
        finally:
            torch.set_num_threads(old)
    assert torch.equal(out[0], out[1])


def _bcpo_pair(dtype: torch.dtype):
    task = TASKS["hopper"]
    cfg = make_run_config("bcpo", "hopper", 0, 100_000)
    agents = []
    for _ in range(2):
        torch.manual_seed(0)
        agents.append(ALGOS["bcpo"].build(cfg, task, torch.device("cpu")))
    buf = ReplayBuffer(5000, task.obs_dim, task.act_dim, task.context_dim, "cpu")
    buf.data = buf.data.to(dtype)
    rng = np.random.default_rng(0)
    for i in range(2000):
        kappa = float(rng.choice([0.5, 1.0, 1.5, 2.0]))
        buf.add(rng.normal(size=task.obs_dim), rng.uniform(-1, 1, task.act_dim), rng.normal(),
                rng.normal(size=task.obs_dim), False, np.full(task.context_dim, kappa), (i // 200) * 200)
    return agents, buf


@pytest.mark.parametrize("weighted", [False, True])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_fast_ib_step_equals_autograd_reference(dtype, weighted):
    """Five inner steps: the same terms and gradients at each step; in float64 the same parameters.  In
    float32 Adam's first steps move a parameter by ~lr whatever the size of its gradient, so the
    rounding of a near-zero gradient can flip a step: the parameters are compared only in float64."""
    old = torch.get_default_dtype()
    torch.set_default_dtype(dtype)
    try:
        (fast, ref), buf = _bcpo_pair(dtype)
        params = lambda ag: torch.cat([p.detach().reshape(-1) for p in [*ag.encoder.parameters(), ag.W]])  # noqa: E731
        grads = lambda ag: torch.cat([ag.fast_ib.flat.grad, ag.fast_ib.w_grad.reshape(-1)])  # noqa: E731
        p0 = params(fast)
        for k in range(5):
            torch.manual_seed(k)
            b = buf.sample(128, window=WINDOW)
            w = torch.rand(128, dtype=dtype) + 0.5 if weighted else None
            torch.manual_seed(50 + k)
            t1 = fast.ib_step(b, 1000, w)
            torch.manual_seed(50 + k)
            t2 = ref.ib_step_reference(b, 1000, w)
            for x, y in zip(t1, t2, strict=True):
                assert x.dtype == y.dtype and torch.allclose(x, y, rtol=1e-5, atol=1e-6)
            g1, g2 = grads(fast), grads(ref)
            scale = float(g2.abs().max())
            assert scale > 1e-3
            assert float((g1 - g2).abs().max()) < (1e-12 if dtype == torch.float64 else 1e-5) * scale
            if dtype == torch.float32:  # continue both from the same point
                fast.load_state_dict(ref.state_dict())
        if dtype == torch.float64:
            assert float((params(fast) - params(ref)).abs().max()) < 1e-12
        assert float((params(fast) - p0).abs().max()) > 1e-4  # they did move
    finally:
        torch.set_default_dtype(old)


def test_fast_ib_step_equals_the_reference_when_the_top_cell_is_absent_from_the_batch(float64):
    """The cell count BCPO passes to the pair sampler (``n_classes``) is not the batch's
    ``labels.max() + 1`` when the top cell is missing.  At Table 5's 3 negatives every Hopper batch of 128
    holds all four cells, so the two coincide; with 2 negatives and cell 3 absent the grouped sampler
    (``ib.sample_pairs``) draws its label keys over one column per cell, so a step that dropped
    ``n_classes`` (in ``FastIB.step`` or in ``ib.ib_loss``) would draw other pairs than its twin."""
    task = TASKS["hopper"]
    cfg = make_run_config("bcpo", "hopper", 0, 100_000, {"algo": {"negatives": 2}})
    agents = []
    for _ in range(2):
        torch.manual_seed(0)
        agents.append(ALGOS["bcpo"].build(cfg, task, torch.device("cpu")))
    fast, ref = agents
    assert (fast.n_neg, fast.cells.n) == (2, 4)
    buf = ReplayBuffer(3000, task.obs_dim, task.act_dim, task.context_dim, "cpu")
    buf.data = buf.data.to(torch.float64)
    rng = np.random.default_rng(0)
    for i in range(1500):  # three of Hopper's four training masses (0.5 to 2.0): cell 3 never appears
        kappa = float(rng.choice([0.5, 1.0, 1.5]))
        buf.add(rng.normal(size=task.obs_dim), rng.uniform(-1, 1, task.act_dim), rng.normal(),
                rng.normal(size=task.obs_dim), False, np.full(task.context_dim, kappa), (i // 150) * 150)
    for k in range(3):
        torch.manual_seed(k)
        b = buf.sample(128, window=WINDOW)
        assert set(fast.labels(b.context).tolist()) == {0, 1, 2}
        torch.manual_seed(50 + k)
        t1 = fast.ib_step(b, 1000)
        torch.manual_seed(50 + k)
        t2 = ref.ib_step_reference(b, 1000)
        for x, y in zip(t1, t2, strict=True):
            assert torch.allclose(x, y, rtol=1e-10, atol=1e-12)
    params = lambda ag: torch.cat([p.detach().reshape(-1) for p in [*ag.encoder.parameters(), ag.W]])  # noqa: E731
    assert float((params(fast) - params(ref)).abs().max()) < 1e-12


@pytest.mark.parametrize("case", ["plain", "weighted", "light-weights", "few-negatives", "one-context",
                                  "clamped", "on-the-bounds"])
def test_ib_head_gradients_equal_autograd_on_ib_loss(case):
    """``fastib.ib_head`` against autograd through the pure ``ib.ib_loss`` (float64): the terms, d loss /
    d backbone output and d loss / d W, including anchors without enough negatives (only some valid), a
    batch of one context (none valid: only the KL acts), log sigma outside its clamp and exactly on its
    bounds (where autograd's clamp still passes the gradient), and importance weights whose valid sum is
    below 1 (the self-normalised mean divides by that sum, floored at 1e-12, not at 1)."""
    from bcpo_cli.encoders import LOG_STD_MAX, LOG_STD_MIN, Gaussian
    from bcpo_cli.fastib import ib_head
    from bcpo_cli.ib import ib_loss

    g = torch.Generator().manual_seed(3)
    b, d, n_neg = 64, 3, 5
    out = torch.randn(b, 2 * d, generator=g, dtype=torch.float64)
    W = torch.eye(d, dtype=torch.float64) + 0.3 * torch.randn(d, d, generator=g, dtype=torch.float64)
    labels = torch.randint(0, 4, (b,), generator=g)
    weights = None
    if case == "weighted":
        weights = torch.rand(b, generator=g, dtype=torch.float64) + 0.5
    elif case == "light-weights":  # sum ~ 0.064
        weights = 1e-3 * (torch.rand(b, generator=g, dtype=torch.float64) + 0.5)
    elif case == "few-negatives":  # context 0's 60 anchors have 4 negatives (< 5); context 1's 4 are valid
        labels = torch.cat([torch.zeros(60, dtype=torch.long), torch.ones(4, dtype=torch.long)])
    elif case == "one-context":
        labels = torch.zeros(b, dtype=torch.long)
    elif case == "clamped":
        out[:, d:] *= 8.0
    elif case == "on-the-bounds":
        out[::2, d] = LOG_STD_MIN
        out[1::2, d] = LOG_STD_MAX
    torch.manual_seed(11)
    terms, d_out, d_w = ib_head(out, W, labels, 0.7, n_neg, 5, weights)
    o, w_ = out.clone().requires_grad_(True), W.clone().requires_grad_(True)
    mean, raw = o.chunk(2, -1)
    q = Gaussian(mean, raw.clamp(LOG_STD_MIN, LOG_STD_MAX))
    torch.manual_seed(11)
    ref = ib_loss(q, q.rsample(), labels, w_, 0.7, n_neg, 5, weights)
    r_out, r_w = torch.autograd.grad(ref.loss, [o, w_])
    for x, y in zip(terms, ref, strict=True):
        assert torch.allclose(x, y.detach(), rtol=1e-12, atol=1e-12)
    assert torch.allclose(d_out, r_out, rtol=1e-10, atol=1e-12)
    assert torch.allclose(d_w, r_w, rtol=1e-10, atol=1e-12)
    valid = float(ref.valid)
    assert {"plain": valid == 1.0, "weighted": valid == 1.0, "few-negatives": 0 < valid < 1,
            "one-context": valid == 0.0, "clamped": bool((out[:, d:].abs() > 10).any()),
            "light-weights": valid == 1.0 and weights is not None and float(weights.sum()) < 1.0,
            "on-the-bounds": bool((d_out[:, d].abs() > 0).all())}[case]
    assert float(d_w.abs().max()) > 0 or case == "one-context"


def test_fast_ib_step_is_independent_of_the_thread_count():
    """As for SAC: the core budget changes torch's threads between and within runs (``cores``)."""
    out = []
    for t in (1, 2):
        old = torch.get_num_threads()
        torch.set_num_threads(t)
        try:
            (ag, _), buf = _bcpo_pair(torch.float32)
            for k in range(4):
                torch.manual_seed(k)
                ag.ib_step(buf.sample(128, window=WINDOW), 1000)
            out.append(torch.cat([p.detach().reshape(-1) for p in [*ag.encoder.parameters(), ag.W]]))
        finally:
            torch.set_num_threads(old)
    assert torch.equal(out[0], out[1])


@pytest.mark.xfail(strict=True, reason="known: the output Linear's weight gradient of a small encoder "
                   "(a user's [sizes], e.g. [64, 64, 16] -> 4) is a GEMM with a tiny output whose BLAS "
                   "splits the batch dimension by thread, so it changes with the thread count; Table 5's "
                   "sizes are invariant (the test above). Pass --threads N for bitwise repeats there.")
def test_encoders_small_output_layer_is_thread_invariant():
    """The contract suite's file task trains BCPO with encoder_hidden [64, 64, 16], latent 2: its
    evaluations differed at 1 and 2 threads (measured 2026-12-18); the parameter at fault is the last
    Linear's weight."""
    from bcpo_cli.encoders import backbone

    torch.manual_seed(0)
    net, x = backbone(15, (64, 64, 16), 4), torch.randn(1280, 15)
    grads = []
    for t in (1, 2):
        old = torch.get_num_threads()
        torch.set_num_threads(t)
        try:
            net.zero_grad()
            net(x).pow(2).sum().backward()
            grads.append(torch.cat([p.grad.reshape(-1) for p in net.parameters()]))
        finally:
            torch.set_num_threads(old)
    assert torch.equal(grads[0], grads[1])


def test_bcpo_inner_step_uses_the_fast_step(monkeypatch):
    (ag, _), buf = _bcpo_pair(torch.float32)
    calls = []
    real = ag.ib_step
    monkeypatch.setattr(ag, "ib_step", lambda b, s, w=None: calls.append(b) or real(b, s, w))
    ag._inner(buf, 3, 1000, "ib")
    assert len(calls) == 3 and all(b.window is None and b.next_window is not None for b in calls)


def test_fast_sac_exploration_equals_the_actor_module():
    _, fast = _pair(7, 3, (32, 32))
    obs = torch.randn(1, 7)
    torch.manual_seed(3)
    a = fast.act(obs, False)
    torch.manual_seed(3)
    b = fast.actor.act(obs, False)
    torch.manual_seed(3)
    c = fast.actor(obs).action  # the reparameterised sample the losses use
    assert torch.equal(a, b) and torch.equal(b, c)
    assert torch.equal(fast.act(obs, True), torch.tanh(fast.actor.dist(obs)[0]))


def test_flat_adam_resumes_a_torch_adam_checkpoint():
    # Runs checkpointed before FlatAdam hold torch.optim.Adam states: they resume as if never converted.
    ref, fast = _pair(7, 3, (16, 16))
    batches = _batches(7, 3, 5)
    for i, b in enumerate(batches[:3]):
        torch.manual_seed(i)
        ref.update(b)
    fast.load_state_dict(ref.state_dict())
    fast.load_optim_state(ref.optim_state())  # torch.optim.Adam format
    fast.n_updates = ref.n_updates
    for i, b in enumerate(batches[3:]):
        torch.manual_seed(10 + i)
        ref.update(b)
        torch.manual_seed(10 + i)
        fast.update(b)
    assert _max_diff(ref, fast) < 1e-6


def test_flat_adam_resumes_a_never_stepped_torch_adam_checkpoint():
    # A run killed before its first update saved torch.optim.Adam states with no moments yet: it resumes
    # with zero moments at step 0, the same updates as a run never interrupted.
    ref, fast = _pair(7, 3, (16, 16))
    fast.load_optim_state(ref.optim_state())
    for i, b in enumerate(_batches(7, 3, 3)):
        torch.manual_seed(i)
        ref.update(b)
        torch.manual_seed(i)
        fast.update(b)
    assert _max_diff(ref, fast) < 1e-6


def test_fast_sac_target_networks_take_no_gradient():
    """The flat re-homing keeps each module's ``requires_grad``: the targets never take a gradient (as in
    ``sac.SAC``), the actor and critics do."""
    _, fast = _pair(7, 3, (16, 16))
    assert not any(p.requires_grad for p in fast.critic_target.parameters())
    assert all(p.requires_grad for p in [*fast.actor.parameters(), *fast.critic.parameters()])


def test_flat_adam_refuses_a_state_with_entries_missing():
    """A state of fewer tensors than the optimiser holds (another network's) is an error, never a state
    loaded in part with the rest left as it was."""
    from bcpo_cli.fastsac import FlatAdam

    p = [(torch.zeros(3), torch.zeros(3)), (torch.zeros(2), torch.zeros(2))]
    s = FlatAdam(p, 1e-3).state_dict()
    with pytest.raises(ValueError):
        FlatAdam(p, 1e-3).load_state_dict({**s, "step": s["step"][:1]})


def test_encoder_backbone_gradients_are_independent_of_the_thread_count():
    """MSE's and PEARL's encoders train through autograd: the backbone's layer norm must not make their
    gradients depend on torch's threads (``nn.LayerNorm``'s weight gradient did, at Table 5's sizes)."""
    from bcpo_cli.encoders import LayerNorm, backbone

    grads = []
    for t in (1, 2):
        old = torch.get_num_threads()
        torch.set_num_threads(t)
        try:
            torch.manual_seed(0)
            net = backbone(70, (256, 256, 64), 4)
            x = torch.randn(128, 70)
            net(x).pow(2).sum().backward()
            grads.append(torch.cat([p.grad.reshape(-1) for p in net.parameters()]))
        finally:
            torch.set_num_threads(old)
    assert torch.equal(grads[0], grads[1])
    # Same parameters, forward and gradients (to rounding) as torch's own layer norm.
    torch.manual_seed(1)
    ours, ref = LayerNorm(256), torch.nn.LayerNorm(256)
    with torch.no_grad():
        ours.weight.normal_(), ours.bias.normal_()
    ref.load_state_dict(ours.state_dict())
    x = torch.randn(128, 256, requires_grad=True)
    g = torch.randn(128, 256)
    y1, y2 = ours(x), ref(x)
    assert torch.equal(y1, y2)
    d1 = torch.autograd.grad(y1, [x, *ours.parameters()], g)
    d2 = torch.autograd.grad(y2, [x, *ref.parameters()], g)
    for a, b in zip(d1, d2, strict=True):
        assert torch.allclose(a, b, rtol=1e-5, atol=1e-5)
