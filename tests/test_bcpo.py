"""BCPO-specific checks: schedules, cells and curriculum, gradient routing, the encoder separating CartPole's
8 contexts from random-policy windows, and a CLI smoke run on every paper task."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from bcpo_cli.algos import ALGOS
from bcpo_cli.algos.base import ContextSet
from bcpo_cli.algos.bcpo import BetaSchedule, ContextCells, EasyFirst
from bcpo_cli.buffer import ReplayBuffer
from bcpo_cli.cli import app
from bcpo_cli.config import ConfigError
from bcpo_cli.encoders import WINDOW
from bcpo_cli.envs import CARTPOLE_DISCRETE, PAPER_TASKS, TASKS, make_env
from bcpo_cli.experiment import make_run_config
from bcpo_cli.ib import split_accuracy
from conftest import tiny_overrides


def _agent(env: str = "cartpole", **algo):
    cfg = make_run_config("bcpo", env, 0, 1000, {**tiny_overrides(), "algo": algo})
    torch.manual_seed(0)
    return cfg, ALGOS["bcpo"].build(cfg, TASKS[env], torch.device("cpu"))


def _random_buffer(env: str, episodes_per_context: int, horizon: int, seed: int = 0) -> ReplayBuffer:
    """Random-policy episodes of every discrete training context, as the warm-up collects them."""
    task = TASKS[env]
    buf = ReplayBuffer(100_000, task.obs_dim, task.act_dim, task.context_dim, "cpu")
    rng = np.random.default_rng(seed)
    e = make_env(env, max_episode_steps=horizon)
    n = 0
    for _ in range(episodes_per_context):
        for kappa in task.discrete_train:
            e.set_kappa(kappa)
            obs, _ = e.reset(seed=n)
            n += 1
            start, done = buf.t, False
            while not done:
                a = rng.uniform(-1, 1, task.act_dim)
                nxt, r, term, trunc, _ = e.step(a)
                buf.add(obs, a, r, nxt, term, e.context, start)
                obs, done = nxt, term or trunc
    return buf


def test_beta_schedules():
    lin = BetaSchedule(1e-4, 0.1)
    assert lin(0.0) == 1e-4 and math.isclose(lin(1.0), 0.1) and math.isclose(lin(0.5), (1e-4 + 0.1) / 2)
    assert lin(2.0) == lin(1.0)
    assert BetaSchedule(0.01, 0.1, "constant")(0.7) == 0.01
    geo = BetaSchedule(1e-4, 0.1, "geometric")
    assert math.isclose(geo(0.5), math.sqrt(1e-4 * 0.1))
    cos = BetaSchedule(0.0, 1.0, "cosine")
    vals = [cos(u) for u in np.linspace(0, 1, 11)]
    assert vals == sorted(vals) and math.isclose(vals[-1], 1.0)


def test_agent_beta_is_table5_linear_over_training():
    cfg, ag = _agent()
    assert ag.beta_at(0) == 1e-4 and math.isclose(ag.beta_at(cfg.steps), 0.1)
    assert ag.n_neg == 7 and ag.cells.n == 8 and ag.latent == 2
    _, hop = _agent("hopper")
    assert hop.n_neg == 3 and hop.cells.n == 4 and hop.latent == 4


def test_beta_horizon_runs_the_schedule_over_its_own_length_then_holds():
    """beta_horizon = 500k on a 1,000-step run: the run is the first 0.2 % of the paper's schedule."""
    cfg, ag = _agent(beta_horizon=500_000)
    assert ag.beta_at(0) == 1e-4
    assert math.isclose(ag.beta_at(cfg.steps), 1e-4 + (0.1 - 1e-4) * 1000 / 500_000)
    assert math.isclose(ag.beta_at(250_000), (1e-4 + 0.1) / 2)
    assert math.isclose(ag.beta_at(700_000), 0.1)  # holds beta_end past the horizon
    _, short = _agent(beta_horizon=400)  # shorter than the run: reaches beta_end at 400, then holds
    assert math.isclose(short.beta_at(200), (1e-4 + 0.1) / 2) and short.beta_at(900) == short.beta_at(400)
    with pytest.raises(ConfigError, match="beta_horizon"):
        _agent(beta_horizon=-1)


def test_probe_split_by_age_and_context_known_answer():
    """split_accuracy groups per-row hits; _probe_split bins test rows by age fifth (0 newest)."""
    hits = torch.tensor([True, False, True, True, False, False])
    group = torch.tensor([0, 0, 1, 1, 1, 3])
    acc = split_accuracy(hits, group, 4)
    assert acc[0] == 0.5 and math.isclose(acc[1], 2 / 3, rel_tol=1e-6)
    assert math.isnan(acc[2]) and acc[3] == 0.0
    _, ag = _agent()
    buf = _random_buffer("cartpole", 2, 50)
    n = len(buf)
    idx = torch.tensor([0, 1, n - 1, 0, n // 2, n - 1])  # test half: [0 oldest, n/2 middle, n-1 newest]
    b = buf.get(idx, window=WINDOW)
    lab = ag.labels(b.context)
    out = ag._probe_split(buf, b, lab, torch.tensor([True, False, True]))
    assert out["ib/probe_acc_age4"] == 1.0 and out["ib/probe_acc_age2"] == 0.0
    assert out["ib/probe_acc_age0"] == 1.0 and math.isnan(out["ib/probe_acc_age1"])
    shares = [out[f"ib/recent_share_c{c}"] for c in range(8)]
    assert math.isclose(sum(shares), 1.0)


def test_context_cells_discrete_and_continuous():
    d = ContextCells(ContextSet(0.75, 2.0, CARTPOLE_DISCRETE), 0.25)
    assert d.label(torch.tensor(CARTPOLE_DISCRETE)).tolist() == list(range(8))
    assert not d.observe(1.3) and d.n == 8  # a discrete set never grows
    c = ContextCells(ContextSet(0.75, 2.0), 0.25)
    assert c.n == 0  # nothing observed yet
    # Scripted kappas: a new cell only farther than eps/2 = 0.125 from every centre; centres stay put.
    opened = [c.observe(k) for k in (1.0, 1.1, 1.2, 0.8, 1.08, 1.9, 2.0)]
    assert opened == [True, False, True, True, False, True, False]
    assert c.centers.tolist() == [1.0, 1.2, 0.8, 1.9] and c.n == 4
    # Nearest centre; indices are creation order (old labels never renumbered).
    assert c.label(torch.tensor([0.75, 0.85, 0.95, 1.09, 1.11, 1.5, 2.0])).tolist() == [2, 2, 0, 0, 1, 1, 3]
    # A draw stays in its cell: within eps/2 of the centre and inside its nearest-centre region.
    assert c.bounds(1) == pytest.approx((1.1, 1.325)) and c.bounds(2) == pytest.approx((0.75, 0.9))
    rng = np.random.default_rng(0)
    for cell in range(4):
        ks = [c.draw(cell, rng) for _ in range(50)]
        assert c.label(torch.tensor(ks, dtype=torch.float64)).tolist() == [cell] * 50
        assert not any(c.observe(k) for k in ks)
    back = ContextCells(ContextSet(0.75, 2.0), 0.25)
    back.load_state_dict(c.state_dict())
    assert back.centers.tolist() == c.centers.tolist()


def _continuous_agent(**algo):
    return _agent(discrete=False, **algo)[1]


def test_continuous_cells_grow_from_observed_contexts_and_cover_the_range():
    """N_bin(t) starts at 0, grows only through contexts the sampler actually draws, and ends as a cover
    of the training range at resolution eps_ctx (centres > eps/2 apart, every kappa within eps/2)."""
    ag = _continuous_agent(ctx_explore=0.3)
    rng = np.random.default_rng(1)
    assert ag.cells.n == 0 and len(ag.sampler.mean) == 0
    drawn, n_bin = [], []
    for _ in range(400):
        drawn.append(ag.next_context(rng))
        n_bin.append(ag.cells.n)
    assert n_bin[0] == 1 and n_bin == sorted(n_bin) and n_bin[-1] > 5
    assert len(ag.sampler.mean) == ag.cells.n == len(ag.sampler.visits)
    cen = np.sort(ag.cells.centers)
    assert np.diff(cen).min() > 0.125 and ag.cells.n <= 1.25 / 0.125 + 1
    grid = np.linspace(0.75, 2.0, 501)
    assert np.abs(grid[:, None] - cen[None]).min(1).max() <= 0.125 + 1e-9  # the range is covered
    # Every drawn context is within eps/2 of its cell's centre, and each centre is a drawn context.
    lab = ag.cells.label(torch.tensor(drawn, dtype=torch.float64)).numpy()
    assert np.abs(np.array(drawn) - ag.cells.centers[lab]).max() <= 0.125
    assert set(ag.cells.centers.tolist()) <= set(drawn)
    assert all(0.75 <= k <= 2.0 for k in drawn)


def test_continuous_sampler_draws_cells_in_proportion_to_their_running_mean_return():
    ag = _continuous_agent(ctx_explore=1e-9, curriculum_floor=0.0, curriculum_ema=1.0)
    for k in (1.0, 1.5):
        assert ag.cells.observe(k)
        ag.sampler.grow()
    from bcpo_cli.algos.base import EpisodeInfo
    for k, ret in ((1.0, 100.0), (1.5, 300.0)):  # the episode's return is recorded on its kappa's cell
        out = ag.on_episode_end(EpisodeInfo(k, ret, 10, 1, np.zeros(4)), ReplayBuffer(10, 4, 1, 2, "cpu"))
        assert out["curriculum/n_bin"] == 2.0
    assert np.allclose(ag.sampler.probs(), [0.25, 0.75])
    rng = np.random.default_rng(0)
    ks = np.array([ag.next_context(rng) for _ in range(4000)])
    lab = ag.cells.label(torch.tensor(ks)).numpy()
    assert abs((lab == 1).mean() - 0.75) < 0.03 and ag.cells.n == 2
    assert ks[lab == 0].min() >= 0.875 and ks[lab == 0].max() <= 1.125


def test_continuous_cells_and_sampler_resume_exactly():
    a = _continuous_agent(ctx_explore=0.5)
    rng = np.random.default_rng(3)
    for i in range(30):
        k = a.next_context(rng)
        a.sampler.record(int(a.cells.label(torch.tensor([k]))[0]), float(i))
    b = _continuous_agent(ctx_explore=0.5)
    b.load_state_dict(a.state_dict())
    assert b.cells.centers.tolist() == a.cells.centers.tolist() and np.allclose(b.sampler.probs(),
                                                                               a.sampler.probs())
    state = rng.bit_generator.state
    seq_a = [a.next_context(rng) for _ in range(50)]
    rng.bit_generator.state = state
    assert [b.next_context(rng) for _ in range(50)] == seq_a and b.cells.n == a.cells.n


def test_easy_first_sampler():
    s = EasyFirst(4, ema=1.0, floor=0.0, enabled=True)
    assert np.allclose(s.probs(), 0.25)
    for cell, ret in enumerate([100.0, 300.0, 0.0]):
        s.record(cell, ret)
    # The unvisited cell counts as the best visited one; proportional to the return.
    assert np.allclose(s.probs(), np.array([100, 300, 0, 300]) / 700)
    neg = EasyFirst(2, ema=1.0, floor=0.5, enabled=True)
    neg.record(0, -300.0)
    neg.record(1, -100.0)  # shifted by the minimum: [0, 200] -> w = [0, 1], then mixed with uniform
    assert np.allclose(neg.probs(), [0.25, 0.75])
    back = EasyFirst(2, 1.0, 0.5, True)
    back.load_state_dict(neg.state_dict())
    assert np.allclose(back.probs(), neg.probs())


def _has_grad(params) -> bool:
    return any(p.grad is not None and p.grad.abs().sum() > 0 for p in params)


def test_gradient_routing():
    _, ag = _agent()
    buf = _random_buffer("cartpole", 1, 60)
    b = buf.sample(32, window=WINDOW)
    ag.ib_terms(b, 0).loss.backward(inputs=ag._ib_params)
    assert _has_grad(ag.encoder.parameters()) and ag.W.grad is not None and ag.W.grad.abs().sum() > 0
    assert not _has_grad(ag.sac.parameters())
    # A SAC update moves actor and critics but never the encoder or W; targets only by Polyak.
    ag.pretrained = True
    enc0 = [p.detach().clone() for p in [*ag.encoder.parameters(), ag.W]]
    critic0 = [p.detach().clone() for p in ag.sac.critic.parameters()]
    target0 = [p.detach().clone() for p in ag.sac.critic_target.parameters()]
    ag.encoder.zero_grad(set_to_none=True)
    ag.W.grad = None
    stats = ag.update(buf, 500)
    assert all(not v.requires_grad for v in stats.values())
    assert all(torch.equal(a, p) for a, p in zip(enc0, [*ag.encoder.parameters(), ag.W], strict=True))
    assert not _has_grad(ag.encoder.parameters()) and ag.W.grad is None
    tau = ag.cfg.sac.tau
    for t_new, t_old, s_new in zip(ag.sac.critic_target.parameters(), target0,
                                   ag.sac.critic.parameters(), strict=True):
        assert torch.allclose(t_new, (1 - tau) * t_old + tau * s_new, atol=1e-7)
    assert any(not torch.equal(a, p) for a, p in zip(critic0, ag.sac.critic.parameters(), strict=True))


@pytest.mark.trains
def test_encoder_separates_cartpole_contexts_from_random_windows():
    """Encoder-only: random-policy windows of the 8 CartPole contexts, 1,500 IB steps (Table 5 encoder,
    batch 128): a nearest-mean probe on z must be far above chance (1/8)."""
    torch.manual_seed(0)
    _, ag = _agent(n_pretrain=0, enc_batch=128)
    buf = _random_buffer("cartpole", 6, 100)
    before = ag.diagnose(buf, 0)["ib/probe_acc"]
    ag._inner(buf, 1500, 0, "ib")
    d = ag.diagnose(buf, 0)
    print("probe accuracy before/after", before, d["ib/probe_acc"], "I_NCE", d["ib/nce_eval"])
    assert d["ib/probe_acc"] > 0.6, (before, d)
    assert d["ib/nce_eval"] > 0.5 and d["ib/log_n"] == math.log(8)
    assert math.isclose(d["ib/fano_threshold"], d["ib/probe_acc"] * math.log(8) - math.log(2))
    # Window-level processing-gap diagnostics: the probe on raw random-policy windows of 8 contexts.
    err = d["ib/window_probe_err"]
    print("window probe error", err, "fano_window", d["ib/fano_window"], "encoder gap", d["ib/encoder_gap"])
    assert 0.0 <= err < 0.75  # well below chance (7/8)
    assert math.isclose(d["ib/fano_window"], (1 - err) * math.log(8) - math.log(2))
    assert math.isclose(d["ib/window_margin"], d["ib/nce_running"] - d["ib/fano_window"])
    assert math.isclose(d["ib/encoder_gap"], d["ib/loss_eval"] - d["ib/il_min"])


def test_snapshot_keys():
    _, ag = _agent()
    snap = ag.snapshot(_random_buffer("cartpole", 1, 40))
    for c in range(8):
        assert {f"latent/c{c}/kappa", f"latent/c{c}/mean0", f"latent/c{c}/mean1", f"latent/c{c}/cov0_0",
                f"latent/c{c}/cov0_1", f"latent/c{c}/cov1_1", f"latent/c{c}/sigma0",
                f"latent/c{c}/sigma1"} <= set(snap)
    assert math.isclose(snap["latent/c7/kappa"], 2.0)
    # sigma is the posterior's own std: a synthetic encoder with sigma = 0.5 everywhere reads back 0.5.
    ag.encoder = LastStepEncoder(log_std=math.log(0.5))
    snap = ag.snapshot(_random_buffer("cartpole", 1, 40))
    sig = [snap[f"latent/c{c}/sigma{d}"] for c in range(8) for d in (0, 1)]
    assert np.allclose(sig, 0.5, rtol=1e-6)


def test_config_rejects_bad_values():
    from bcpo_cli.config import ConfigError
    with pytest.raises(ConfigError, match="beta_schedule"):
        make_run_config("bcpo", "cartpole", 0, 100, {"algo": {"beta_schedule": "zigzag"}})
    with pytest.raises(ConfigError, match="sac_latent"):
        make_run_config("bcpo", "cartpole", 0, 100, {"algo": {"sac_latent": "mode"}})
    p = make_run_config("bcpo", "cartpole", 0, 100).algo_params
    assert dataclasses.asdict(p)["snapshots"] == (0.01, 0.02, 0.15, 0.25, 0.85)


SMOKE = """[sac]
warmup_steps = 100
batch_size = 32
hidden = [32, 32]
[eval]
interval = 150
episodes = 1
[env]
max_episode_steps = 100
[algo]
n_pretrain = 10
enc_ratio = 0.1
enc_batch = 32
min_recent = 100
probe_per_context = 8
"""


@pytest.mark.trains
@pytest.mark.parametrize("env", PAPER_TASKS)
def test_cli_smoke_reaches_encoder_and_sac_updates(tmp_path, monkeypatch, env):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "tiny.toml").write_text(SMOKE)
    runner = CliRunner()
    r = runner.invoke(app, ["train", "--algo", "bcpo", "--env", env, "--steps", "300", "--config",
                            "tiny.toml", "--workers", "1"], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    runs = json.loads(runner.invoke(app, ["runs", "list", "--json"]).output)
    assert runs[0]["status"] == "COMPLETED"
    shown = json.loads(runner.invoke(app, ["runs", "show", str(runs[0]["id"]), "--json"]).output)
    m = shown["latest_metrics"]
    for key in ("ib/loss", "ib/kl", "ib/nce", "ib/beta", "ib_pretrain/loss", "loss/critic", "loss/actor",
                "ib/probe_acc", "ib/fano_threshold", "ib/log_n", "time/encoder_share", "curriculum/p0"):
        assert key in m, key
    assert any(k.startswith("latent/c") and k.endswith("/mean0") for k in m)


# -- Alg. 1 fidelity (issue 9): each test fails on a known wrong implementation -------------------------
class LastStepEncoder(torch.nn.Module):
    """Synthetic q(z|o): the mean is the first two features (obs[0:2]) of the window's newest valid step,
    sigma = exp(log_std) fixed; the network the tests can read answers from."""

    def __init__(self, log_std: float = -12.0) -> None:
        super().__init__()
        self.log_std = log_std
        self.seen: list = []

    def forward(self, w):
        from bcpo_cli.encoders import Gaussian
        self.seen.append(w)
        mean = w.sar[:, -1, :2] * w.mask[:, -1:].to(w.sar.dtype)
        return Gaussian(mean, torch.full_like(mean, self.log_std))


def _capture_sac_batch(ag):
    got = {}
    real = ag.sac.update

    def spy(batch):
        got["b"] = batch
        return real(batch)

    ag.sac.update = spy
    return got


def test_sac_update_pairs_z_with_o_t_and_z_next_with_o_next():
    """z is encoded from o_t (ends with step t-1) and z' from o'_t (ends with step t): with an encoder
    keyed on the window's last step, z' must equal obs_t[0:2] and z must equal obs_{t-1}[0:2] (0 at an
    episode's first step).  Swapping z and z' fails this."""
    _, ag = _agent(sac_latent="mean")
    ag.encoder = LastStepEncoder()
    ag.pretrained = True
    buf = _random_buffer("cartpole", 1, 60)
    got = _capture_sac_batch(ag)
    sampled = []
    real = buf.sample
    buf.sample = lambda *a, **k: sampled.append(real(*a, **k)) or sampled[-1]
    ag.update(buf, 500)
    b, d, src = got["b"], TASKS["cartpole"].obs_dim, sampled[-1]
    assert b.obs.shape[1] == d + 2
    assert torch.allclose(b.next_obs[:, d:], b.obs[:, :2])
    first = src.index == buf.ep_start[src.index]
    prev = buf.get((src.index - 1).clamp_min(0)).obs[:, :2]
    want = torch.where(first.unsqueeze(1), torch.zeros_like(prev), prev)
    assert torch.allclose(b.obs[:, d:], want)


def test_sac_trains_on_sampled_z_by_default():
    """Alg. 1 re-encodes z ~ q_phi for SAC: with sigma = 1 the SAC batch's z spreads like N(mu, 1)."""
    cfg, ag = _agent()
    assert cfg.algo_params.sac_latent == "sample" == cfg.algo_params.act_latent
    ag.encoder = LastStepEncoder(log_std=0.0)
    ag.pretrained = True
    buf = _random_buffer("cartpole", 4, 100)
    got = _capture_sac_batch(ag)
    ag.cfg = dataclasses.replace(ag.cfg, sac=dataclasses.replace(ag.cfg.sac, batch_size=4096))
    ag.update(buf, 500)
    b, d = got["b"], TASKS["cartpole"].obs_dim
    resid = b.next_obs[:, d:] - b.obs[:, :2]  # z' - mu(o'_t): the sampling noise
    assert abs(float(resid.std()) - 1.0) < 0.05 and abs(float(resid.mean())) < 0.05


def test_empty_window_gets_the_prior():
    """The all-masked window of an episode's first step is encoded as N(0, I), in acting and in SAC."""
    from bcpo_cli.buffer import Window
    _, ag = _agent()
    sar = torch.randn(3, WINDOW, TASKS["cartpole"].obs_dim + TASKS["cartpole"].act_dim + 1)
    mask = torch.zeros(3, WINDOW, dtype=torch.bool)
    mask[1, -1] = True
    q = ag.posterior(Window(sar * mask.unsqueeze(-1), mask))
    assert torch.equal(q.mean[[0, 2]], torch.zeros(2, 2))
    assert torch.equal(q.log_std[[0, 2]], torch.zeros(2, 2))
    assert not torch.equal(q.mean[1], torch.zeros(2))


def test_ib_loss_trains_on_the_window_ending_with_the_transition():
    """L_IB is computed on o'_t = steps [t-k+1, t+1): its newest step is the sampled transition itself
    (o_t would end one step earlier and is empty at an episode's first step)."""
    _, ag = _agent()
    spy = LastStepEncoder(log_std=0.0)
    ag.encoder = spy
    buf = _random_buffer("cartpole", 1, 60)
    b = buf.sample(64, window=WINDOW)
    ag.ib_terms(b, 0)
    w = spy.seen[-1]
    assert bool(w.mask[:, -1].all())
    assert torch.equal(w.sar[:, -1], torch.cat([b.obs, b.act, b.rew.unsqueeze(1)], 1))


def test_inner_step_runs_ratio_times_n_rl_on_the_newest_data():
    """Alg. 1's inner step: ceil(enc_ratio * N_rl) encoder steps, every batch from D_rec = the newest
    max(recency * |D|, min_recent) transitions."""
    from bcpo_cli.algos.base import EpisodeInfo
    _, ag = _agent(enc_ratio=5.0, recency=0.2, min_recent=100, enc_batch=32, diag_interval=10**8)
    buf = _random_buffer("cartpole", 12, 100)
    assert len(buf) > 2000
    ag.pretrained, ag.next_snap = True, len(ag.snap_steps)
    ag.sac.n_updates, ag.last_sac_updates = 37, 0
    drawn: list[torch.Tensor] = []
    real = buf.get

    def spy(index, window=0, prev=True):
        drawn.append(index)
        return real(index, window, prev)

    buf.get = spy
    out = ag.on_episode_end(EpisodeInfo(kappa=1.0, episode_return=10.0, length=10, step=900,
                                        first_obs=np.zeros(4)), buf)
    assert out["ib/steps"] == math.ceil(5.0 * 37) == len(drawn) and out["ib/n_rl"] == 37
    newest = int(0.2 * len(buf))
    idx = torch.cat(drawn)
    assert int(idx.min()) >= buf.t - newest and int(idx.max()) < buf.t
    assert int(idx.min()) < buf.t - newest // 2  # the whole of D_rec, not a sliver


# -- importance-weight clipping in the inner step (replay gap, issue 9) -----------------------------------
def _acted_buffer(ag, episodes: int = 6, horizon: int = 40, warm: int = 60) -> ReplayBuffer:
    """CartPole episodes as the training loop collects them: uniform actions (log-density -log 2) for
    the first ``warm`` steps, then the agent's stochastic actions with its behaviour log-density."""
    from bcpo_cli.buffer import WindowTracker
    task = TASKS["cartpole"]
    buf = ReplayBuffer(10_000, task.obs_dim, task.act_dim, task.context_dim, "cpu")
    tracker = WindowTracker(1, WINDOW, buf.sar_dim, "cpu")
    rng, e = np.random.default_rng(0), make_env("cartpole", max_episode_steps=horizon)
    for ep in range(episodes):
        e.set_kappa(task.discrete_train[ep % 8])
        obs, _ = e.reset(seed=ep)
        tracker.reset()
        start, done = buf.t, False
        while not done:
            if buf.t < warm:
                a, lp = rng.uniform(-1, 1, 1), -math.log(2.0)
            else:
                o = torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0)
                a, lp = ag.act(o, tracker.get(), False)[0].numpy().astype(np.float64), ag.behaviour_log_prob
            nxt, r, term, trunc, _ = e.step(a)
            buf.add(obs, a, r, nxt, term, e.context, start, lp)
            tracker.push(torch.as_tensor(np.concatenate([obs, a, [r]]), dtype=torch.float32).unsqueeze(0))
            obs, done = nxt, term or trunc
    return buf


@torch.no_grad()
def _reference_log_ratio(ag, buf: ReplayBuffer, t: int) -> float:
    """sum_j log pi(a_j | s_j, mu(o_j)) - log pi_b_j over the steps j of o'_t, one step at a time."""
    from bcpo_cli.algos.bcpo import action_log_prob
    total = 0.0
    for j in range(max(t - WINDOW + 1, int(buf.ep_start[t])), t + 1):
        g = buf.get(torch.tensor([j]), window=WINDOW)
        lp = action_log_prob(ag.sac.actor, torch.cat([g.obs, ag.posterior(g.window).mean], 1), g.act)
        total += float(lp[0] - g.log_prob[0])
    return total


def test_importance_weight_known_answer_and_clip_bounds():
    _, ag = _agent(iw_clip=0.2)
    buf = _acted_buffer(ag)
    idx = torch.arange(buf.t)
    w = ag.iw_weights(buf, idx)
    # The behaviour policy is the current one: w = 1 on every window made only of policy steps.
    own = torch.tensor([int(t) - WINDOW + 1 >= 60 or int(buf.ep_start[t]) >= 60 for t in idx])
    assert own.sum() > 50 and torch.allclose(w[own], torch.ones(int(own.sum())), atol=1e-4)
    # A drifted actor: each weight is clip(exp(the per-step reference ratio)); both bounds are hit.
    torch.manual_seed(5)
    with torch.no_grad():
        for p in ag.sac.actor.parameters():
            p.add_(0.01 * torch.randn_like(p))
    w = ag.iw_weights(buf, idx)
    some = idx[::4]
    ref = torch.tensor([_reference_log_ratio(ag, buf, int(t)) for t in some])
    assert torch.allclose(w[some], ref.clamp(math.log(0.8), math.log(1.2)).exp(), atol=1e-5)
    assert math.isclose(float(w.min()), 0.8, rel_tol=1e-6) and math.isclose(float(w.max()), 1.2, rel_tol=1e-6)
    assert ((w > 0.8 + 1e-4) & (w < 1.2 - 1e-4)).sum() > 20  # and weights inside the clip


def test_inner_step_weights_only_with_iw_clip_and_weights_move_the_encoder():
    """iw_clip = 0 never computes weights (the old inner step exactly); > 0 weights the D_rec steps (not
    the pre-training), and the weighted step moves the encoder differently."""
    def run(iw_clip, recent=True):
        _, ag = _agent(iw_clip=iw_clip, enc_batch=32, min_recent=50)
        buf = _acted_buffer(ag)
        with torch.no_grad():  # a drifted actor: weights far from 1
            torch.manual_seed(5)
            for p in ag.sac.actor.parameters():
                p.add_(0.01 * torch.randn_like(p))
        calls = []
        real = ag.iw_weights
        ag.iw_weights = lambda b, i: calls.append(i) or real(b, i)
        torch.manual_seed(0)
        out = ag._inner(buf, 3, 0, "ib", recent=recent)
        return out, calls, [p.detach().clone() for p in ag.encoder.parameters()]
    off, calls_off, enc_off = run(0.0)
    assert not calls_off and "ib/iw_at_bound" not in off
    _, calls_pre, enc_pre = run(0.2, recent=False)
    assert not calls_pre
    on, calls_on, enc_on = run(0.2)
    assert len(calls_on) == 3 and 0 < on["ib/iw_at_bound"] <= 1
    assert any(not torch.equal(a, b) for a, b in zip(enc_on, enc_off, strict=True))
    # iw_clip = 0 is the same computation as the pre-training path (no weights): same encoder.
    *_, enc_off_pre = run(0.0, recent=False)
    assert all(torch.equal(a, b) for a, b in zip(enc_pre, enc_off_pre, strict=True))


def test_iw_clip_config():
    from bcpo_cli.config import ConfigError
    assert make_run_config("bcpo", "cartpole", 0, 100).algo_params.iw_clip == 0.0  # off by default
    with pytest.raises(ConfigError, match="iw_clip"):
        make_run_config("bcpo", "cartpole", 0, 100, {"algo": {"iw_clip": 1.0}})


def test_beta_horizon_is_hash_neutral_at_its_default():
    """A run stored before beta_horizon existed keeps its identity (the default is left out of the hash);
    a non-default horizon is a new run; config_json stores the field either way."""
    # enc_ratio 20: the default when the reproduction's runs were made (issue 21's study made it 5)
    plain = make_run_config("bcpo", "cartpole", 0, 30000, {"algo": {"enc_ratio": 20.0}})
    paper = make_run_config("bcpo", "cartpole", 0, 30000,
                            {"algo": {"enc_ratio": 20.0, "beta_horizon": 500_000}})
    assert "beta_horizon" not in plain.canonical_json() and "beta_horizon" in paper.canonical_json()
    assert plain.config_hash() != paper.config_hash()
    assert plain.to_dict()["algo_params"]["beta_horizon"] == 0
    # the identity of the reproduction's BCPO CartPole seed 0 (trained before the key existed)
    assert plain.config_hash() == "990d31488f5fedc6"
