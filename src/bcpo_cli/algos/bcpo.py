"""BCPO, the bottlenecked contextual policy optimizer (paper Sec. 6, Algorithm 1, Appendix A, Table 5).

Read top to bottom: the config, the beta schedules, the context cells and the easy-first sampler, then
the agent.  How Algorithm 1 maps onto the shared training loop:

* **Warm-up** ("for e = 1 to W: random policy"): the loop's Table 4 warm-up of ``sac.warmup_steps``
  uniform random actions plays the W random episodes.  "Optimize phi on D for N_enc steps" happens once,
  in the first ``update`` call, i.e. before the first SAC step, on the whole warm-up buffer.
* **Main loop, per episode**: act with ``a ~ pi(.|s, z)``, ``z ~ q_phi(.|o)`` from the live window; the
  loop stores (s, a, r, s', c) and windows are rebuilt at sample time (z is never stored).
* **Inner step** (``on_episode_end``): ``N_enc = ceil(enc_ratio * N_rl)`` encoder steps on batches from
  D_rec = the newest ``max(recency * |D|, min_recent)`` transitions, where N_rl is the number of SAC steps
  of the episode that just ended (see ``enc_ratio`` for why it is a ratio).
* **Outer step** (``update``, once per env step: the paper's one-update-per-step SAC budget, Table 4):
  one SAC step on the whole buffer with ``s~ = (s, z)``, ``z ~ q_phi(.|o_t)`` and ``z' ~ q_phi(.|o'_t)``
  re-encoded and *sampled* by the *current* encoder for every tuple (Sec. 6 "On-the-fly encoding"; the
  same mode as acting, ``sac_latent = "sample"``; ``"mean"`` is kept as an ablation) and detached
  ("Gradients are stopped through z").
* **Empty window**: at an episode's first step o_0 holds no transition; its code is the prior N(0, I)
  (``posterior``), as PEARL's, both when acting and in SAC's batches.  The alternative, training the IB
  loss on o_0 too, would ask InfoNCE to separate contexts from a window that carries no information.
* **InfoNCE negatives** are drawn from distinct other contexts whenever the batch holds enough of them
  (``ib.sample_pairs``).  Alg. 1 orders the N_rl SAC steps after the inner step;
  here they are spread over the next episode's env steps, which is the same sequence of updates.
* ``beta_{t+1} = beta_t + Delta_beta``: ``beta_schedule`` as a function of training progress.
* **Context sampler** (Sec. 6): ``discrete = true`` (Table 5's sets) samples the discrete values; on the
  continuous range the cells are clustered online from the observed contexts (``ContextCells``: N_bin(t)
  grows, resolution ``eps_ctx``), a cell is drawn easy-first (``EasyFirst``) and a context uniformly from
  it, and with probability ``ctx_explore`` a context is drawn from the whole range instead, which is how
  new cells open.  ``curriculum/n_bin`` logs N_bin(t) at every episode end.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from .. import limits
from ..buffer import Batch, ReplayBuffer, Window
from ..config import NEUTRAL, RunConfig, check
from ..encoders import WINDOW, Gaussian, WindowEncoder, encoder_shape, flatten_window
from ..envs import TaskSpec, make_env
from ..fastib import FastIB
from ..fastsac import FastSAC
from ..ib import (
    IBTerms,
    clipped_importance_weights,
    fano_threshold,
    ib_loss,
    nearest_mean_hits,
    processing_gap_bound,
    split_accuracy,
    window_probe_error,
)
from ..nets import TanhGaussianActor, tanh_gaussian_log_prob
from ..sac import SACBatch
from . import register
from .base import (
    ContextBox,
    ContextSet,
    EpisodeInfo,
    as_context,
    context_metrics,
    discrete_train_set,
    split_set,
)


@dataclass(frozen=True)
class BCPOConfig:
    """BCPO's own hyperparameters.  Table 5 fixes batch, embedding, encoder, beta range and negatives;
    everything else the paper leaves open and is documented as ours."""

    enc_batch: int = 128
    """Encoder (IB) mini-batch |B| (Table 5: "Batch size 128")."""
    enc_lr: float = 3e-4
    """eta_phi, Adam step of encoder and bilinear critic W (ours: Table 4's SAC lr; not given)."""
    enc_ratio: float = 5.0
    """N_enc / N_rl per episode (Alg. 1 "N_enc >> N_rl", the inner-first rule): N_enc = ceil(enc_ratio *
    N_rl), N_rl = the SAC steps of the episode that just ended (one per env step, Table 4), so a failing
    20-step CartPole episode does not buy hundreds of encoder steps.  The paper gives no number.  The
    default is decided by test return (issue 21's study, ``studies/enc-ratio/README.md``; `bcpo report
    --table enc-ratio`): CartPole, 8 discrete contexts, seeds 0-2, the full 30k steps with
    ``beta_horizon = 500000``, Table 4's SAC and evaluation; final test = the 50-rollout test evaluation at
    30k, mean ± SE over seeds:

    ratio | final test   | mean test (all evals) | whole-buffer probe | I_NCE (eval) | encoder share
        5 | 296 ± 33.6   | 215                   | 0.635              | -2.70        | 0.57
       10 | 304 ± 29.3   | 234                   | 0.599              | -5.97        | 0.72
       20 | 324 ± 10.7   | 241                   | 0.603              | -4.35        | 0.84

    Rule, written before the runs: among ratios >= 5, the smallest whose R >= R(best) - 2 sqrt(SE^2 +
    SE(best)^2).  Best is 20 (323.7 ± 10.7); 5 passes (296 >= 253.2), so 5.  At the same non-encoder time a
    run costs 1 / (1 - share): ratio 20 costs (1 - 0.57) / (1 - 0.84) = 2.7x ratio 5.  More encoder steps
    do not code the old data better (the whole-buffer probe is 0.60-0.64 at every ratio).  The earlier
    default, 20, came from issue 9's study, which read the encoder's own objective (Î_NCE, rising with the
    ratio by construction) after 2,000 SAC steps; its test returns (36.9 / 48.1 / 52.7 / 44.5 for 2 / 5 /
    10 / 20) were noise."""
    n_pretrain: int = 2000
    """Encoder pre-training steps after warm-up (Alg. 1 "optimize phi on D for N_enc steps"; ours), capped
    at enc_ratio steps per warm-up transition (2000 of at most 15,000 with Table 4's 3000-step warm-up)."""
    recency: float = 0.2
    """gamma: D_rec is the newest gamma*|D| transitions (Alg. 1; value ours)."""
    min_recent: int = 5000
    """Floor of |D_rec| in transitions (ours) so the InfoNCE batch spans several episodes, i.e. several
    contexts, early in training; capped by |D|."""
    beta_start: float = 1e-4
    """beta at the start of training (Table 5: "1.0e-04 -> 0.1")."""
    beta_end: float = 0.1
    """beta at the end of training (Table 5)."""
    beta_schedule: str = "linear"
    """How beta moves from beta_start to beta_end over training progress: linear (Table 5 / Alg. 1
    "beta_{t+1} = beta_t + Delta_beta"), constant (= beta_start; the static ablation), geometric, cosine."""
    beta_horizon: int = field(default=0, metadata={NEUTRAL: True})
    """Env steps over which the schedule runs from beta_start to beta_end, then holds beta_end; 0 = the
    run's own length (the literal Alg. 1 reading: beta_T is reached at the last epoch T, whatever the
    budget).  A reduced-budget run that is meant to be the *start* of the paper's run sets the paper's
    length, 500,000 (Table 4 "Total steps 5e5"): then a 30k-step run ends at beta = 1e-4 + 0.0999 * 0.06 =
    0.006, as the paper's run does at 30k, instead of at Table 5's final 0.1 (issue 21).  Hash-neutral
    (``config.NEUTRAL``): at 0 a run keeps the identity it had before the key existed."""
    iw_clip: float = 0.0
    """epsilon of the importance-weight clip in the inner (IB) step; 0 = off, the default (ours).  Sec. 5
    "Replay gap" (Prop. "Replay gap bound under importance weights") and the Sec. 6 gap table: "Clip
    importance weights to w in [1-eps, 1+eps] and restrict gradients to the newest data".  When on, each
    anchor's L_IB term is weighted by w(o'_t) = clip(prod_j pi_theta(a_j|s_j, mu_phi(o_j)) / pi_b(a_j|s_j,
    mu_b(o_j)), 1-eps, 1+eps) over the steps j of its window (``iw_weights``), normalised by the weights'
    mean.  Off by default because Alg. 1 itself only restricts to D_rec, the paper gives no epsilon, nothing
    here has measured it yet, and it costs k = 10 extra no-grad encoder and actor passes per anchor (the
    encoder is already most of BCPO's wall time, see ``enc_ratio``); a tight clip on a 10-step product of
    ratios also makes most weights sit at a bound (``ib/iw_at_bound``).  0.2 (PPO's clip) is a natural first
    value to study; it must be < 1."""
    negatives: int = 0
    """InfoNCE negatives per anchor; 0 = Table 5's task value (7 CartPole, 3 otherwise = N_contexts - 1)."""
    sac_latent: str = "sample"
    """z given to SAC when re-encoding a sampled batch: "sample" (z ~ q_phi, Alg. 1 / Sec. 6 "re-encode
    z ~ q_phi(.|o)" for every sampled tuple; the default, the same mode as acting) or "mean" (posterior
    mean: lower-variance TD targets, but SAC then never sees the codes it acts with; an ablation)."""
    act_latent: str = "sample"
    """z while acting in training (Alg. 1 "encode z ~ q_phi(.|o)"): "sample" or "mean"; evaluation
    (deterministic acting) always uses the mean.  Keep it equal to ``sac_latent``."""
    discrete: bool = True
    """Train on the discrete context set (Table 5 "Number of context": 8 CartPole, 4 MuJoCo)."""
    eps_ctx: float = 0.25
    """epsilon_ctx, the resolution of the context cells on the continuous range (Sec. 6 "Context sampler";
    value ours): a cell spans at most eps_ctx, and an observed kappa farther than eps_ctx/2 from every cell
    centre opens a new cell (``ContextCells``)."""
    ctx_explore: float = 0.1
    """Continuous range only (ours; the paper does not say how new contexts come to be observed): the
    probability that an episode's kappa is drawn uniformly from the whole training range instead of from a
    cell chosen by p_ctx; the first episode always explores.  Exploration is how N_bin(t) grows (a draw in
    an uncovered part of the range opens a cell, so cells open at a rate proportional to the uncovered
    length), and once a hard region's cell exists, easy-first exposes it more as its return improves.
    0.1 = the share ``curriculum_floor`` gives to uniform-over-cells; 1 is uniform over the range (DR's
    sampling, with cells only as labels)."""
    curriculum: bool = True
    """Easy-first sampler (Sec. 6 "Context sampler"); false = uniform over cells."""
    curriculum_ema: float = 0.1
    """Rate of the per-cell running mean return (ours: EMA, first visit sets it)."""
    curriculum_floor: float = 0.1
    """Share of uniform sampling mixed into p_ctx so no cell starves (ours)."""
    diag_interval: int = 0
    """Env steps between gap diagnostics (probe, Fano, I_NCE); 0 = every evaluation (eval.interval)."""
    probe_per_context: int = 128
    """Windows per context for the probe and the latent snapshots (ours)."""
    snapshots: tuple[float, ...] = (0.01, 0.02, 0.15, 0.25, 0.85)
    """Training fractions of the per-context latent snapshots (the paper's Fig. 7)."""

    def __post_init__(self) -> None:
        check(self.enc_batch >= 2 and self.enc_lr > 0, "algo.enc_batch must be >= 2, enc_lr > 0")
        check(0 <= self.enc_ratio <= limits.MAX_UPDATES_PER_STEP and self.n_pretrain >= 0,
              f"algo.enc_ratio must be in [0, {limits.MAX_UPDATES_PER_STEP:,}], n_pretrain >= 0")
        check(self.enc_batch <= limits.MAX_WIDTH and self.negatives <= limits.MAX_WIDTH,
              f"algo.enc_batch and negatives must be <= {limits.MAX_WIDTH:,}")
        check(0 < self.recency <= 1 and self.min_recent >= 1, "algo.recency in (0, 1], min_recent >= 1")
        check(self.beta_start >= 0 and self.beta_end >= 0, "algo.beta_start/end must be >= 0")
        check(self.beta_schedule in BETA_SCHEDULES,
              f"algo.beta_schedule must be one of {', '.join(BETA_SCHEDULES)}")
        check(self.beta_horizon >= 0, "algo.beta_horizon must be >= 0 (0 = the run's own length)")
        check(self.negatives >= 0, "algo.negatives must be >= 0")
        check(0 <= self.iw_clip < 1, "algo.iw_clip must be in [0, 1) (0 = off)")
        check(self.sac_latent in ("mean", "sample") and self.act_latent in ("mean", "sample"),
              "algo.sac_latent / act_latent must be 'mean' or 'sample'")
        check(self.eps_ctx > 0 and 0 < self.curriculum_ema <= 1 and 0 <= self.curriculum_floor <= 1,
              "algo.eps_ctx > 0, curriculum_ema in (0, 1], curriculum_floor in [0, 1]")
        check(0 < self.ctx_explore <= 1, "algo.ctx_explore must be in (0, 1]")
        check(self.diag_interval >= 0 and self.probe_per_context >= 2, "algo.diag_interval >= 0, "
              "probe_per_context >= 2")
        check(all(0 <= f <= 1 for f in self.snapshots), "algo.snapshots are fractions in [0, 1]")


# -- beta schedules: functions of training progress in [0, 1] ------------------------------------------
@dataclass(frozen=True)
class BetaSchedule:
    start: float
    end: float
    kind: str = "linear"

    def __call__(self, progress: float) -> float:
        u = min(max(progress, 0.0), 1.0)
        if self.kind == "constant":
            return self.start
        if self.kind == "linear":
            return self.start + (self.end - self.start) * u
        if self.kind == "cosine":
            return self.start + (self.end - self.start) * 0.5 * (1 - math.cos(math.pi * u))
        if self.kind == "geometric":  # log-linear, for start, end > 0
            return self.start * (self.end / self.start) ** u if self.start > 0 else self.end * u
        raise ValueError(self.kind)


BETA_SCHEDULES = ("linear", "constant", "cosine", "geometric")
KEEPALIVE_EVERY = 50
AGE_BINS = 5
"""The whole-buffer probe is also reported per fifth of the buffer by data age (``_probe_split``)."""
"""Encoder steps between calls of the training loop's keepalive (heartbeat, thread share) in an inner
phase: ~0.2-0.4 s of work on a CPU, so the call's cost (a clock read) is nothing."""


# -- contexts: cells (pseudo-labels) and the easy-first sampler -----------------------------------------
class ContextCells:
    """The sampler's alphabet and InfoNCE's pseudo-labels: the discrete training values, or, on a continuous
    range, cells built from the contexts observed so far (Sec. 6 "Context sampler": "all observed contexts
    are clustered into N_bin(t) cells with a user-defined resolution eps_ctx").

    Clustering rule on a continuous range (ours; leader clustering, Hartigan 1975): cell i has a fixed
    centre c_i, the kappa that opened it; an observed kappa farther than eps/2 from every centre opens cell
    N_bin (appended, so the index of an existing cell never changes); a kappa belongs to its nearest centre
    (ties: the older cell).  Every observed kappa is then within eps/2 of its cell's centre (a cell spans at
    most eps_ctx, the resolution), centres are more than eps/2 apart (N_bin <= (high - low) / (eps/2) + 1),
    and the cells are a deterministic function of the sequence of observed kappas: the centres are the whole
    state (``state_dict``).  Labels are recomputed from each transition's stored context at sample time, so
    a batch's labels always refer to the current cells (a new centre may take over old transitions nearer
    to it than to their old centre; that is the clustering, not a relabelling bug)."""

    def __init__(self, train: ContextSet, eps: float) -> None:
        self.train, self.eps = train, eps
        self.centers = np.asarray(train.values, dtype=float)  # empty on a continuous range: nothing observed

    @property
    def n(self) -> int:
        """N_bin(t)."""
        return len(self.centers)

    def observe(self, kappa: float) -> bool:
        """Cluster one observed context; True if it opened a new cell (never on a discrete set)."""
        if self.train.discrete or (self.n and np.abs(self.centers - kappa).min() <= 0.5 * self.eps):
            return False
        self.centers = np.append(self.centers, float(kappa))
        return True

    def label(self, kappa: torch.Tensor) -> torch.Tensor:
        """Cell index of each kappa: the nearest centre (the discrete value, or the cell)."""
        if not self.n:
            raise RuntimeError("no context observed yet: no cells to label with")
        c = torch.as_tensor(self.centers, dtype=kappa.dtype, device=kappa.device)
        return (kappa.unsqueeze(-1) - c).abs().argmin(-1)

    def bounds(self, cell: int) -> tuple[float, float]:
        """The interval ``draw`` samples: the cell's part of the training range (nearest-centre region)
        within eps/2 of its centre, so a drawn context lands in this cell and opens none."""
        c, others = self.centers[cell], np.delete(self.centers, cell)
        lo, hi = max(self.train.low, c - 0.5 * self.eps), min(self.train.high, c + 0.5 * self.eps)
        left, right = others[others < c], others[others > c]
        if left.size:
            lo = max(lo, 0.5 * (c + left.max()))
        if right.size:
            hi = min(hi, 0.5 * (c + right.min()))
        return lo, hi

    def draw(self, cell: int, rng: np.random.Generator) -> float:
        if self.train.discrete:
            return float(self.centers[cell])
        return float(rng.uniform(*self.bounds(cell)))

    def state_dict(self) -> dict[str, Any]:
        return {"centers": self.centers.copy()}

    def load_state_dict(self, s: dict[str, Any]) -> None:
        self.centers = np.array(s["centers"], dtype=float)


class PointCells:
    """``ContextCells`` on a task with several context dimensions (``[[dims]]``): the contexts are points
    (one scale per dim), the discrete training set's points are the cells, and on the continuous box the
    same leader clustering runs in the space of points with the Euclidean distance (a point farther than
    eps/2 from every centre opens a cell; a point belongs to its nearest centre, ties to the older cell).
    ``draw`` samples the cell's region of the box within eps/2 of its centre by rejection (uniform on the
    box's part of the cube around the centre, kept if the nearest centre is this one and it is within
    eps/2); after ``DRAW_TRIES`` rejections it returns the centre, which always qualifies."""

    DRAW_TRIES = 64

    def __init__(self, train: ContextBox, eps: float) -> None:
        self.train, self.eps = train, eps
        self.centers = np.asarray(train.values, dtype=float).reshape(-1, train.ndim)

    @property
    def n(self) -> int:
        return len(self.centers)

    def observe(self, point: tuple[float, ...]) -> bool:
        x = np.asarray(point, dtype=float)
        near = self.n and np.linalg.norm(self.centers - x, axis=1).min() <= 0.5 * self.eps
        if self.train.discrete or near:
            return False
        self.centers = np.vstack([self.centers, x])
        return True

    def label(self, points: torch.Tensor) -> torch.Tensor:
        """Cell index of each row of ``points`` [B, d]: the nearest centre."""
        if not self.n:
            raise RuntimeError("no context observed yet: no cells to label with")
        c = torch.as_tensor(self.centers, dtype=points.dtype, device=points.device)
        return (points.unsqueeze(1) - c).pow(2).sum(-1).argmin(-1)

    def draw(self, cell: int, rng: np.random.Generator) -> tuple[float, ...]:
        c = self.centers[cell]
        if self.train.discrete:
            return tuple(float(x) for x in c)
        lo = np.maximum(self.train.low, c - 0.5 * self.eps)
        hi = np.minimum(self.train.high, c + 0.5 * self.eps)
        for _ in range(self.DRAW_TRIES):
            x = rng.uniform(lo, hi)
            dist = np.linalg.norm(self.centers - x, axis=1)
            if dist[cell] <= 0.5 * self.eps and int(dist.argmin()) == cell:
                return tuple(float(v) for v in x)
        return tuple(float(v) for v in c)

    def state_dict(self) -> dict[str, Any]:
        return {"centers": self.centers.copy()}

    def load_state_dict(self, s: dict[str, Any]) -> None:
        self.centers = np.array(s["centers"], dtype=float).reshape(-1, self.train.ndim)


class EasyFirst:
    """p(cell) = floor / N + (1 - floor) * w(cell), w proportional to the cell's running mean return
    (Sec. 6: "samples a cell in proportion to its running mean return").  Returns are shifted by
    min(0, min_cell mean) so negative MuJoCo returns keep the order; unvisited cells count as the best
    visited one (they get tried); with no visits (or all weights zero) w is uniform."""

    def __init__(self, n: int, ema: float, floor: float, enabled: bool) -> None:
        self.ema, self.floor, self.enabled = ema, floor, enabled
        self.mean = np.zeros(n)
        self.visits = np.zeros(n, dtype=np.int64)

    def probs(self) -> np.ndarray:
        n = len(self.mean)
        if n == 0:
            return np.zeros(0)
        uniform = np.full(n, 1.0 / n)
        seen = self.visits > 0
        if not self.enabled or not seen.any():
            return uniform
        m = np.where(seen, self.mean, self.mean[seen].max())
        w = m - min(0.0, m.min())
        w = uniform if w.sum() <= 0 else w / w.sum()
        return self.floor * uniform + (1.0 - self.floor) * w

    def grow(self) -> None:
        """A new (unvisited) cell, appended (ContextCells.observe)."""
        self.mean, self.visits = np.append(self.mean, 0.0), np.append(self.visits, 0)

    def record(self, cell: int, ret: float) -> None:
        self.mean[cell] = ret if self.visits[cell] == 0 else (1 - self.ema) * self.mean[cell] + self.ema * ret
        self.visits[cell] += 1

    def state_dict(self) -> dict[str, Any]:
        return {"mean": self.mean.copy(), "visits": self.visits.copy()}

    def load_state_dict(self, s: dict[str, Any]) -> None:
        self.mean, self.visits = np.array(s["mean"], dtype=float), np.array(s["visits"], dtype=np.int64)


# -- behaviour likelihoods (the replay gap's importance weights) --------------------------------------------
def action_log_prob(actor: TanhGaussianActor, x: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """log pi(a | x) of given squashed actions ``a`` in [-1, 1] (u = atanh(a), with |a| clamped to 1 - 1e-6
    where float32 tanh saturates).  Used for both sides of the ratio, on the stored float32 action, so an
    unchanged policy gives ratio 1."""
    mean, log_std = actor.dist(x)
    return tanh_gaussian_log_prob(torch.atanh(a.clamp(-1 + 1e-6, 1 - 1e-6)), mean, log_std)


# -- the agent --------------------------------------------------------------------------------------------
class BCPOAgent:
    window = WINDOW

    def __init__(self, cfg: RunConfig, task: TaskSpec, device: torch.device) -> None:
        p: BCPOConfig = cfg.algo_params
        self.cfg, self.p, self.task, self.device = cfg, p, task, device
        self.train_set = discrete_train_set(task) if p.discrete else split_set(task, "train")
        self.cells: ContextCells | PointCells = (
            PointCells(self.train_set, p.eps_ctx) if isinstance(self.train_set, ContextBox)
            else ContextCells(self.train_set, p.eps_ctx))
        self.sampler = EasyFirst(self.cells.n, p.curriculum_ema, p.curriculum_floor, p.curriculum)
        shape = encoder_shape(task)
        self.latent = shape.latent
        self.n_neg = p.negatives or (7 if task.builtin == "cartpole" else 3)
        # kappa from the stored physical context: CartPole's first entry is kappa x nominal pole mass.
        self.ctx_scale = float(make_env(task).context[0])
        self.beta = BetaSchedule(p.beta_start, p.beta_end, p.beta_schedule)
        sar_dim = task.obs_dim + task.act_dim + 1
        self.encoder = WindowEncoder(WINDOW, sar_dim, shape.hidden, shape.latent).to(device)
        self.W = torch.nn.Parameter(torch.eye(shape.latent, device=device))
        # The inner step's hand-written backward and its Adam over the encoder and W (``fastib``);
        # ``ib_step_reference`` is the same step through autograd.
        self.fast_ib = FastIB(self.encoder, self.W, p.enc_lr)
        self.enc_opt = self.fast_ib.opt
        self._ib_params = [*self.encoder.parameters(), self.W]  # after FastIB re-homed them
        self.sac = FastSAC(task.obs_dim + shape.latent, task.act_dim, cfg.sac.hidden or task.hidden,
                       cfg.sac, device)
        self.diag_every = p.diag_interval or cfg.eval.interval
        self.horizon = cfg.task.max_episode_steps or task.max_episode_steps
        self.snap_steps = sorted(round(f * cfg.steps) for f in p.snapshots)
        # Progress counters (all in state_dict).
        self.pretrained = False
        self.keepalive: Callable[[], None] = lambda: None
        """Set by the training loop; called every KEEPALIVE_EVERY encoder steps of a long inner phase."""
        self.enc_steps = 0
        self.last_sac_updates = 0
        self.next_diag = self.diag_every
        self.next_snap = 0
        self.enc_seconds = 0.0
        self.nce_running: float | None = None  # running mean of the inner steps' I_NCE (EMA 0.1)
        self.wall_before = 0.0
        self._t0 = time.perf_counter()
        self._pending: dict[str, float] = {}
        self.behaviour_log_prob = 0.0
        """log pi_b(a | s, mu_phi(o)) of the last stochastic action (iw_clip > 0 only); the loop stores it."""

    # -- contexts -------------------------------------------------------------------------------------
    def next_context(self, rng: np.random.Generator) -> float | tuple[float, ...]:
        """Sec. 6 "Context sampler": a cell ~ p_ctx (easy-first), then a context from that cell.  On a
        continuous range, with probability ``ctx_explore`` (always, before any context was observed) the
        context is uniform on the whole range instead; every drawn context is observed (clustered) at once,
        so each context in the buffer has its cell before any batch is labelled.  On a task with dims the
        contexts are points and the cells ``PointCells``."""
        train = self.train_set
        if not train.discrete and (self.cells.n == 0 or rng.random() < self.p.ctx_explore):
            kappa = train.sample(rng)
        else:
            kappa = self.cells.draw(int(rng.choice(self.cells.n, p=self.sampler.probs())), rng)
        if self.cells.observe(kappa):  # type: ignore[arg-type]
            self.sampler.grow()
        return kappa

    def labels(self, context: torch.Tensor) -> torch.Tensor:
        if self.task.dims:  # the stored context is the point itself (the dims' scales)
            return self.cells.label(context)
        return self.cells.label(context[:, 0] / self.ctx_scale)

    # -- acting and the outer (SAC) step --------------------------------------------------------------
    def posterior(self, w: Window) -> Gaussian:
        """q_phi(z | o), and the prior N(0, I) for an empty window (an episode's first step, where o_0
        holds no transition; as PEARL, and as the KL term pulls an uninformative window's code).  The IB
        loss never sees an empty window (it trains on o'_t, which always holds step t), so without this
        the encoder's output there is whatever the network extrapolates to: in the review's run a
        confident code on one context's cluster, conditioning every first action on a wrong context."""
        q = self.encoder(w)
        empty = ~w.mask.any(1, keepdim=True)
        zero = torch.zeros_like(q.mean)
        return Gaussian(torch.where(empty, zero, q.mean), torch.where(empty, zero, q.log_std))

    def _code(self, w: Window, how: str) -> torch.Tensor:
        q = self.posterior(w)
        return q.mean if how == "mean" else q.rsample()

    @property
    def code_dim(self) -> int:
        return self.latent

    @torch.no_grad()
    def code(self, obs: torch.Tensor, window: Window) -> torch.Tensor:
        """The evaluation code: the posterior mean (the prior's, 0, for an empty window)."""
        return self.posterior(window).mean

    @torch.no_grad()
    def act_on_code(self, obs: torch.Tensor, code: torch.Tensor, deterministic: bool) -> torch.Tensor:
        return self.sac.act(torch.cat([obs, code], 1), deterministic)

    @torch.no_grad()
    def act(self, obs: torch.Tensor, window: Window | None, deterministic: bool) -> torch.Tensor:
        assert window is not None
        q = self.posterior(window)
        z = q.mean if deterministic or self.p.act_latent == "mean" else q.rsample()
        a = self.sac.act(torch.cat([obs, z], 1), deterministic)
        if self.p.iw_clip and not deterministic:  # training acts on one env: its behaviour log-density
            lp = action_log_prob(self.sac.actor, torch.cat([obs, q.mean], 1), a)
            self.behaviour_log_prob = float(lp[0])
        return a

    def update(self, buffer: ReplayBuffer, step: int) -> dict[str, torch.Tensor]:
        if not self.pretrained:  # Alg. 1: pre-train phi on the warm-up buffer before any RL step
            n = min(self.p.n_pretrain, math.ceil(self.p.enc_ratio * len(buffer)))
            self._pending.update(self._inner(buffer, n, step, "ib_pretrain", recent=False))
            self.pretrained = True
            self.last_sac_updates = self.sac.n_updates
        b = buffer.sample(self.cfg.sac.batch_size, window=WINDOW)
        assert b.window is not None and b.next_window is not None
        with torch.no_grad():  # z re-encoded by the current encoder, never a gradient into phi
            both = Window(torch.cat([b.window.sar, b.next_window.sar]),
                          torch.cat([b.window.mask, b.next_window.mask]))
            z, z_next = self._code(both, self.p.sac_latent).chunk(2)
        s = self.sac.update(SACBatch(torch.cat([b.obs, z], 1), b.act, b.rew,
                                     torch.cat([b.next_obs, z_next], 1), b.terminated))
        return {"loss/critic": s.critic_loss, "loss/actor": s.actor_loss, "train/q_mean": s.q_mean,
                "train/entropy": s.entropy}

    # -- the inner (IB) step --------------------------------------------------------------------------
    def ib_terms(self, b: Batch, step: int, weights: torch.Tensor | None = None) -> IBTerms:
        """L_IB on one labelled batch, on the windows o'_t that end with each sampled transition (ours:
        o_t is empty at an episode's first step and carries no context information); ``weights``: the
        anchors' importance weights (``iw_weights``), or None."""
        assert b.next_window is not None
        q = self.encoder(b.next_window)
        return self._ib_loss(b, step, weights)(q, q.rsample())

    def _ib_loss(self, b: Batch, step: int, weights: torch.Tensor | None = None,
                 ) -> Callable[[Gaussian, torch.Tensor], IBTerms]:
        labels, beta = self.labels(b.context), self.beta_at(step)
        return lambda q, z: ib_loss(q, z, labels, self.W, beta, self.n_neg, self.cells.n, weights)

    def ib_step(self, b: Batch, step: int, weights: torch.Tensor | None = None) -> IBTerms:
        """One inner step: ``FastIB`` (the backward written out), equal to ``ib_step_reference``."""
        assert b.next_window is not None
        return self.fast_ib.step(b.next_window, self.labels(b.context), self.beta_at(step), self.n_neg,
                                 self.cells.n, weights)

    def ib_step_reference(self, b: Batch, step: int, weights: torch.Tensor | None = None) -> IBTerms:
        """The same inner step through autograd (Alg. 1 "phi <- phi - eta_phi grad L_IB"), kept as the
        readable reference that ``tests/test_fastsac.py`` compares ``ib_step`` against."""
        terms = self.ib_terms(b, step, weights)
        grads = torch.autograd.grad(terms.loss, self._ib_params)
        with torch.no_grad():
            torch.cat([g.reshape(-1) for g in grads[:-1]], out=self.fast_ib.flat.grad)
            self.fast_ib.w_grad.copy_(grads[-1])
            self.enc_opt.step()
        return IBTerms(*(t.detach() for t in terms))

    @torch.no_grad()
    def iw_weights(self, buffer: ReplayBuffer, index: torch.Tensor) -> torch.Tensor:
        """Clipped importance weight of each sampled window o'_t (Sec. 5 "Replay gap"; ``iw_clip``).

        The window's likelihood ratio is the product over its valid steps j (t-k+1..t) of
        pi_theta(a_j | s_j, mu_phi(o_j)) / pi_b(a_j | s_j, mu_b(o_j)): the current actor and encoder
        against the behaviour log-density stored with the transition (warm-up steps: the uniform density
        2^-d on [-1, 1]^d).  The code is the posterior mean on both sides (ours: a deterministic plug-in for
        the marginal E_z pi(a | s, z); the behaviour acted with a sampled z), so an unchanged actor and
        encoder give w = 1.  o_j is the window before step j, the k rows preceding it."""
        k, d = WINDOW, buffer.sar_dim
        rows, mask = buffer.history(index, 2 * k)  # steps t-2k+1 .. t; o_j = rows [j-k, j)
        n = index.shape[0]
        sar = rows[:, :-1, :d].unfold(1, k, 1).transpose(2, 3).reshape(n * k, k, d)
        wmask = mask[:, :-1].unfold(1, k, 1).reshape(n * k, k)
        z = self.posterior(Window(sar, wmask)).mean.reshape(n, k, -1)
        own = rows[:, k:]  # the k steps of o'_t
        lp = action_log_prob(self.sac.actor, torch.cat([own[..., buffer.column("obs")], z], -1),
                             own[..., buffer.column("act")])
        log_ratio = ((lp - own[..., buffer.column("log_prob")].squeeze(-1)) * mask[:, k:]).sum(1)
        return clipped_importance_weights(log_ratio, self.p.iw_clip)

    def beta_at(self, step: int) -> float:
        """beta_t at env step ``step``: the schedule over ``beta_horizon`` steps (0: the run's length)."""
        return self.beta(step / (self.p.beta_horizon or self.cfg.steps))

    def _inner(self, buffer: ReplayBuffer, n: int, step: int, prefix: str,
               recent: bool = True) -> dict[str, float]:
        """n encoder steps on D_rec (or on all of D, for the pre-training); returns their mean stats.  With
        ``iw_clip`` the D_rec steps (not the pre-training, which has neither replay-gap measure) weight each
        anchor by its clipped importance weight."""
        if n <= 0:
            return {}
        t = time.perf_counter()
        newest = max(int(self.p.recency * len(buffer)), self.p.min_recent) if recent else None
        use_iw = recent and self.p.iw_clip > 0
        acc: list[torch.Tensor] = []
        for i in range(n):
            if i % KEEPALIVE_EVERY == KEEPALIVE_EVERY - 1:
                self.keepalive()
            b = buffer.sample(self.p.enc_batch, window=WINDOW, newest=newest, prev=False)
            w = self.iw_weights(buffer, b.index) if use_iw else None
            terms = self.ib_step(b, step, w)
            stats = [terms.loss, terms.kl, terms.nce, terms.nce_acc, terms.valid]
            if w is not None:  # share of windows whose ratio left [1 - eps, 1 + eps]
                stats.append(((w - 1).abs() >= self.p.iw_clip * (1 - 1e-4)).float().mean())
            acc.append(torch.stack(stats))
        m = torch.stack(acc).mean(0).tolist()  # one host sync per inner phase
        if recent:
            self.nce_running = m[2] if self.nce_running is None else 0.9 * self.nce_running + 0.1 * m[2]
        self.enc_steps += n
        self.enc_seconds += time.perf_counter() - t
        names = ("loss", "kl", "nce", "nce_acc", "valid") + (("iw_at_bound",) if use_iw else ())
        out = dict(zip(names, m, strict=True))
        return {f"{prefix}/{k}": v for k, v in out.items()} | {
            f"{prefix}/beta": self.beta_at(step), f"{prefix}/steps": float(n)}

    def on_episode_end(self, ep: EpisodeInfo, buffer: ReplayBuffer) -> dict[str, float]:
        stored = [list(ep.kappa)] if self.task.dims else [[ep.kappa * self.ctx_scale]]  # type: ignore[arg-type, operator]
        self.sampler.record(int(self.labels(torch.tensor(stored))[0]), ep.episode_return)
        out, self._pending = self._pending, {}
        out["curriculum/n_bin"] = float(self.cells.n)  # N_bin(t), = N_eff (Sec. 6)
        out["ib/beta"] = self.beta_at(ep.step)  # from the first episode on, warm-up included (Fig. 6a)
        if self.pretrained:
            n_rl = self.sac.n_updates - self.last_sac_updates
            self.last_sac_updates = self.sac.n_updates
            out |= self._inner(buffer, math.ceil(self.p.enc_ratio * n_rl), ep.step, "ib")
            out["ib/n_rl"] = float(n_rl)
        final = ep.step + self.horizon > self.cfg.steps  # the last episodes: a diagnostic near the end
        if self.pretrained and (ep.step >= self.next_diag or final):
            out |= self.diagnose(buffer, ep.step)
            self.next_diag = (ep.step // self.diag_every + 1) * self.diag_every
        while self.next_snap < len(self.snap_steps) and ep.step >= self.snap_steps[self.next_snap]:
            out |= self.snapshot(buffer)
            self.next_snap += 1
        return out

    # -- diagnostics ----------------------------------------------------------------------------------
    def _balanced(self, buffer: ReplayBuffer) -> Batch:
        """Up to ``probe_per_context`` transitions per context cell from the whole buffer, shuffled."""
        m = self.p.probe_per_context
        idx = buffer.sample_index(8 * m * self.cells.n)
        lab = self.labels(buffer.get(idx).context)
        keep = torch.cat([idx[lab == c][:m] for c in range(self.cells.n)])
        return buffer.get(keep[torch.randperm(keep.numel(), device=keep.device)], window=WINDOW)

    @torch.no_grad()
    def diagnose(self, buffer: ReplayBuffer, step: int) -> dict[str, float]:
        """The paper's gap diagnostics (Sec. 6 "Gap diagnostics", Sec. 5) on a context-balanced batch of
        windows o'_t from the whole buffer.

        * Z-level: I_NCE, KL, a nearest-class-mean probe on the posterior means (``ib/probe_acc``) and
          its Fano threshold ``ib/fano_threshold`` = (1 - delta_Z) log N - log 2; ``ib/z_probe_nce_gap`` =
          that threshold - I_NCE, how loose InfoNCE is against the probe on Z (called
          ``ib/processing_gap`` before issue 21; it is no processing gap: it never looks at O, so it
          cannot see a too-narrow window).  ``_probe_split`` adds the probe by data age and by context.
        * Processing gap (window level, Assumption 4.1 / Cor. 4.1): ``ib/window_probe_err`` = held-out
          error of an MLP probe on the raw flattened window O (``ib.window_probe_error``, an upper bound
          on P_e(O)); ``ib/fano_window`` = (1 - P_e(O)) log N - log 2, the Fano lower bound on I(C; O)
          (Lemma 4.3); ``ib/processing_gap_bound`` = h_2(P_e) + P_e log(N - 1) (Cor. 4.1);
          ``ib/nce_running`` = running mean (EMA 0.1 over inner phases) of the inner steps' I_NCE;
          ``ib/window_margin`` = ``nce_running - fano_window``: negative when the running I(Z; C)
          estimate is below the Bayes-optimal bound (Sec. 6: the window is too narrow if
          ``fano_window`` itself is low, else the encoder loses information the window holds).
        * Encoder gap (Prop. 5.1): L_IB's beta-dependent minimum is -(1 - beta) I(C; O); we estimate
          I(C; O) by ``fano_window`` clipped to [0, log K] (InfoNCE with K candidates cannot exceed
          log K), ``ib/il_min``; ``ib/encoder_gap`` = ``ib/loss_eval - ib/il_min`` (>= 0 up to
          estimation error; near 0 signals observation sufficiency at the current beta).
        """
        b = self._balanced(buffer)
        terms = self.ib_terms(b, step)
        assert b.next_window is not None
        lab = self.labels(b.context)
        n = self.cells.n
        hits = nearest_mean_hits(self.encoder(b.next_window).mean, lab)
        acc = float("nan") if hits is None else float(hits.float().mean())
        split = self._probe_split(buffer, b, lab, hits)
        fano = fano_threshold(1.0 - acc, n)
        err_o = window_probe_error(flatten_window(b.next_window), lab, n)
        fano_o = fano_threshold(err_o, n)
        beta, log_k = self.beta_at(step), math.log(1 + self.n_neg)
        il_min = -(1.0 - beta) * min(max(fano_o, 0.0), log_k)
        nce_run = float(terms.nce) if self.nce_running is None else self.nce_running
        wall = self.wall_before + time.perf_counter() - self._t0
        # time/encoder_share: encoder seconds (pre-training + inner steps) over the agent's wall time so far.
        out = {"ib/probe_acc": acc, "ib/fano_threshold": fano, "ib/log_n": math.log(n),
               "ib/log_k": math.log(1 + self.n_neg), "ib/nce_eval": float(terms.nce),
               "ib/kl_eval": float(terms.kl), "ib/loss_eval": float(terms.loss),
               "ib/z_probe_nce_gap": fano - float(terms.nce), "ib/beta": beta,
               "ib/window_probe_err": err_o, "ib/fano_window": fano_o,
               "ib/processing_gap_bound": processing_gap_bound(err_o, n), "ib/nce_running": nce_run,
               "ib/window_margin": nce_run - fano_o, "ib/il_min": il_min,
               "ib/encoder_gap": float(terms.loss) - il_min,
               "ib/encoder_steps": float(self.enc_steps), "time/encoder_s": self.enc_seconds,
               "time/encoder_share": self.enc_seconds / max(wall, 1e-9)}
        for i, pr in enumerate(self.sampler.probs()):
            out[f"curriculum/p{i}"] = float(pr)
            out[f"curriculum/mean{i}"] = float(self.sampler.mean[i])
        return out | split

    def _probe_split(self, buffer: ReplayBuffer, b: Batch, lab: torch.Tensor,
                     hits: torch.Tensor | None) -> dict[str, float]:
        """The whole-buffer probe split two ways, to tell the replay gap's candidate causes apart (issue 21):
        ``ib/probe_acc_age{q}`` = accuracy on the windows whose transition is in the q-th fifth of the
        buffer by age (q = 0 newest ... 4 oldest; D_rec is the newest ``recency`` share, 0.2 = fifth 0),
        ``ib/probe_acc_c{i}`` = accuracy on context cell i, and ``ib/recent_share_c{i}`` = cell i's share of
        D_rec's transitions (the easy-first sampler's footprint on the encoder's training data).  Old data
        coded badly shows as accuracy falling with age; hard contexts kept out of D_rec show as low
        accuracy on cells with a small recent share, at every age."""
        n, out = self.cells.n, {}
        if hits is not None:
            test = b.index[b.index.shape[0] // 2:]
            age = ((buffer.t - 1 - test).float() / len(buffer) * AGE_BINS).long().clamp(0, AGE_BINS - 1)
            for q, a in enumerate(split_accuracy(hits, age, AGE_BINS)):
                out[f"ib/probe_acc_age{q}"] = a
            for c, a in enumerate(split_accuracy(hits, lab[lab.shape[0] // 2:], n)):
                out[f"ib/probe_acc_c{c}"] = a
        newest = min(max(int(self.p.recency * len(buffer)), self.p.min_recent), len(buffer))
        recent = torch.arange(buffer.t - newest, buffer.t, device=buffer.device)
        counts = torch.bincount(self.labels(buffer.get(recent).context), minlength=n).float()
        for c, share in enumerate((counts / counts.sum()).tolist()):
            out[f"ib/recent_share_c{c}"] = share
        return out

    @torch.no_grad()
    def snapshot(self, buffer: ReplayBuffer) -> dict[str, float]:
        """Per-context mean and covariance of the posterior means (Fig. 7): ``latent/c{i}/mean{d}``,
        ``latent/c{i}/cov{d}_{e}`` (d <= e), ``latent/c{i}/kappa`` (cell centre), ``latent/c{i}/n``, and
        the posterior's own spread Sigma_phi(o): ``latent/c{i}/sigma{d}`` = the context's mean of
        sigma_d(o) = exp(log_std_d)."""
        b = self._balanced(buffer)
        assert b.next_window is not None
        q = self.encoder(b.next_window)
        mu, sig, lab = q.mean, q.log_std.exp(), self.labels(b.context)
        out: dict[str, float] = {}
        for c in range(self.cells.n):
            zc = mu[lab == c]
            if zc.shape[0] < 2:
                continue
            mean, cov = zc.mean(0).tolist(), torch.cov(zc.T).reshape(self.latent, self.latent).tolist()
            sigma = sig[lab == c].mean(0).tolist()
            if self.task.dims:
                out.update(context_metrics(f"latent/c{c}/kappa", as_context(self.cells.centers[c]),
                                           self.task))
            else:
                out[f"latent/c{c}/kappa"] = float(self.cells.centers[c])
            out[f"latent/c{c}/n"] = float(zc.shape[0])
            for d in range(self.latent):
                out[f"latent/c{c}/mean{d}"] = mean[d]
                out[f"latent/c{c}/sigma{d}"] = sigma[d]
                for e in range(d, self.latent):
                    out[f"latent/c{c}/cov{d}_{e}"] = cov[d][e]
        return out

    # -- state ----------------------------------------------------------------------------------------
    def policy_modules(self) -> dict[str, torch.nn.Module]:
        return {"actor": self.sac.actor, "encoder": self.encoder}

    def state_dict(self) -> dict[str, Any]:
        return {
            "sac": self.sac.state_dict(), "optim": self.sac.optim_state(), "n_updates": self.sac.n_updates,
            "encoder": self.encoder.state_dict(), "W": self.W.detach().clone(),
            "enc_opt": self.enc_opt.state_dict(), "sampler": self.sampler.state_dict(),
            "cells": self.cells.state_dict(),
            "pretrained": self.pretrained, "enc_steps": self.enc_steps,
            "last_sac_updates": self.last_sac_updates, "next_diag": self.next_diag,
            "next_snap": self.next_snap, "enc_seconds": self.enc_seconds, "nce_running": self.nce_running,
            "wall": self.wall_before + time.perf_counter() - self._t0, "pending": dict(self._pending),
        }

    def load_state_dict(self, s: dict[str, Any]) -> None:
        self.sac.load_state_dict(s["sac"])
        self.sac.load_optim_state(s["optim"])
        self.sac.n_updates = s["n_updates"]
        self.encoder.load_state_dict(s["encoder"])
        with torch.no_grad():
            self.W.copy_(s["W"])
        self.enc_opt.load_state_dict(s["enc_opt"])
        self.sampler.load_state_dict(s["sampler"])
        self.cells.load_state_dict(s["cells"])
        self.pretrained, self.enc_steps = s["pretrained"], s["enc_steps"]
        self.last_sac_updates, self.next_diag = s["last_sac_updates"], s["next_diag"]
        self.next_snap, self.enc_seconds = s["next_snap"], s["enc_seconds"]
        self.nce_running = s.get("nce_running")
        self.wall_before, self._t0, self._pending = s["wall"], time.perf_counter(), dict(s["pending"])


@register("bcpo", BCPOConfig, "BCPO: VIB window encoder (KL + InfoNCE), SAC on (s, z), easy-first curriculum")
def build(cfg: RunConfig, task: TaskSpec, device: torch.device) -> BCPOAgent:
    return BCPOAgent(cfg, task, device)
