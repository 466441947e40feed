"""Self-Paced Deep RL (SPDRL; Klink, Abdulsamad, Belousov, Peters 2020, "Self-Paced Deep Reinforcement
Learning", NeurIPS; reference code psclklnk/spdl, ``SelfPacedTeacher``).  Paper Sec. 7.1: "curriculum
learning on a continuous context distribution".  SAC sees the observation only.

Context distribution: a 1-D Gaussian ``p_nu = N(mu, sigma^2)`` over kappa, parameterised as
``nu = (mu, log sigma)``; each training episode draws ``kappa ~ p_nu`` clipped to the train range
[0.75, 2.0] (the original clips samples to the context bounds).

Target ``mu_T``: the paper's DR distribution, uniform on [0.75, 2.0].  KL(p_nu || uniform) is infinite for
any Gaussian (it has mass outside the range), so, like the original (whose target is Gaussian), we use the
Gaussian moment-matched to the uniform, ``N(1.375, (1.25 / sqrt 12)^2)`` = N(1.375, 0.361^2), and the
closed-form Gaussian KL everywhere.

Iterations and the budget (issue 21).  The source runs 400 iterations of 2,048 env steps (SAC point mass):
the first update at iteration 5 (1.25 % of training), alpha on from iteration 29 (7.25 %).  With 2,048-step
iterations a 30k-step CartPole run has 14 iterations and the 25th update never comes, so alpha stayed 0 in
every run of the reduced-budget reproduction: a value-greedy walk never pulled toward its target.  So by
default (``steps_per_iter = 0``) the training steps after the warm-up are divided into the source's
``iterations`` = 400 iterations, and the schedule keeps the source's *fractions* of training: update from
iteration ``offset`` on, alpha from iteration ``offset + alpha_offset - 1``.  ``steps_per_iter = 2048``
restores the source's absolute iteration length (for a paper-length run the two nearly agree: 497k / 400
= 1,242 steps).  The clock starts at the end of the warm-up and warm-up episodes never enter the context
buffer (ours): their returns are a uniform-random policy's, which says nothing of which contexts the
learner masters (the source's SAC starts learning after 500 of 819k steps, so it has no such phase).

Update rules (one teacher iteration = ``steps_per_iter`` env steps):

* Context buffer: the (kappa_i, V_i) of the episodes that ended since the last teacher update (at most
  ``buffer_size`` = 1000, newest kept), emptied when an update reads it ("reset on read", spdl
  ``Buffer(..., reset_contexts=True)``).  It is read only by an update, so before the first update
  (iterations < ``offset``) it keeps filling, as the original's callback reads it only when
  ``iteration >= n_offset``.
* An update needs data: at least ``min_steps`` (2,048) env steps of episodes and ``min_episodes`` (5)
  episodes in the buffer; an iteration end with less keeps the buffer and defers the update to a later
  iteration end (ours).  spdl updates on one 2,048-step iteration's episodes, ~20 point-mass episodes of
  at most 100 steps; with budget-scaled iterations of 67.5-142.5 steps an iteration alone holds less
  than one of our episodes, so the update waits for the source's 2,048 steps of data (and a floor of 5
  episodes for the importance-weighted mean).  Issue 9's rule, 20 episodes, let a 30k CartPole run make
  ~3 updates once episodes reached 500 steps; 2,048 steps gives ~10-13 (the first measured run: issue
  21's closing note).
* From iteration ``offset`` (5) on, at the end of an iteration i with enough episodes, a teacher update
  with ``alpha = 0`` while ``u = i - offset + 1 < alpha_offset`` (25; spdl ``PercentageAlphaFunction``:
  ``iteration < offset``), else
  ``alpha = min(zeta * max(mean_i V_i, 0) / max(KL(p_nu || mu_T), 1e-10), 1e5)`` with zeta = 1.1 (SAC).
  u is the teacher's update count had it updated at every iteration, as the source's does, so alpha
  turns on at iteration 29 as in the source.  Counting actual updates instead (spdl's
  ``SelfPacedTeacher.iteration``, identical there) would, with updates deferred for ``min_episodes``,
  push alpha past the end of a short run;
  then ``nu <- argmax_nu  mean_i[ p_nu(kappa_i) / p_old(kappa_i) * V_i ] - alpha_t KL(p_nu || mu_T)``
  ``s.t. KL(p_old || p_nu) <= eps`` (eps = 0.05) and ``sigma >= std_lower_bound``, solved with
  ``scipy.optimize.minimize(method="trust-constr")`` from ``nu_old`` (analytic gradients, BFGS Hessians,
  gtol 1e-4, xtol 1e-6 as the original).  A solve that did not report success is accepted only if the
  constraint holds and the objective improved on ``nu_old``; a point that overshoots the KL bound by
  solver tolerance is pulled back along the segment from ``nu_old`` until it holds (ours), so the bound
  is never exceeded.

Value signal V_i (``value``): the original uses the learner's V(s0, c) or the episode's discounted return;
our critic does not see kappa and s0 does not depend on it, so V(s0) is the same for every context
(``value = "critic"``, kept for comparison, gives a flat objective).  The default ``"return"`` is the
episode's discounted return with the SAC discount, bootstrapped with the critic if the episode was
truncated (see ``valuation.episode_value``): a Monte-Carlo sample of V^pi(s0; kappa).

A task with several context dimensions (``[[dims]]``): ``p_nu`` is a Gaussian over the point with a
diagonal covariance, ``nu = (mu_j, log sigma_j)`` per dim (``spdrl_update_diag``; the same update, its
densities and KLs sums over the dims), each dim starting at ``N(mu0, sigma0^2)``, samples clipped to the
training box, the target the Gaussian moment-matched to the uniform on the box (diagonal).  psclklnk/spdl
fits a full covariance; ours keeps it diagonal, as the start and the target are.

Start: ``N(mu0, sigma0^2) = N(1.0, 0.1^2)``, narrow around the nominal mass (kappa = 1, the unmodified
task, our choice: the exact BCPO setting is not published; the original starts wide with a narrow
target, here the target is the wide one).

Curriculum trace (every iteration end, including before ``offset``): ``curriculum/mu``,
``curriculum/sigma``, ``curriculum/kl_target`` (KL(p_nu || mu_T) after the update), ``curriculum/alpha``,
``curriculum/kl_step`` (KL(p_old || p_nu)), ``curriculum/mean_value``, ``curriculum/n_contexts``,
``curriculum/updated``, ``curriculum/teacher_updates``.  State: mu, sigma, buffer, iteration clock,
teacher-update count (restored on resume).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import torch
from scipy.optimize import BFGS, Bounds, NonlinearConstraint, minimize

from ..buffer import ReplayBuffer
from ..config import RunConfig, check
from ..envs import TaskSpec
from . import register
from .base import TRAIN_CONTINUOUS, EpisodeInfo, SACAgent, continuous_train_set
from .valuation import critic_value, episode_value


@dataclass(frozen=True)
class SPDRLConfig:
    """SPDRL hyperparameters (psclklnk/spdl point-mass SAC settings unless marked ours)."""

    low: float = TRAIN_CONTINUOUS.low
    """Lower end of the train range (samples are clipped to it; the target's support)."""
    high: float = TRAIN_CONTINUOUS.high
    """Upper end of the train range."""
    mu0: float = 1.0
    """Initial mean (ours: the nominal mass)."""
    sigma0: float = 0.1
    """Initial standard deviation (ours)."""
    eps: float = 0.05
    """Trust region: KL(p_old || p_new) <= eps (MAX_KL)."""
    zeta: float = 1.1
    """alpha = zeta * max(mean V, 0) / KL(p || target) after the offset (ZETA, SAC)."""
    alpha_offset: int = 25
    """alpha = 0 while the teacher-update count is below alpha_offset (ALPHA_OFFSET, SAC; spdl counts
    teacher updates, ``SelfPacedTeacher.iteration``)."""
    offset: int = 5
    """The distribution is first updated at the end of iteration ``offset`` (OFFSET)."""
    steps_per_iter: int = 0
    """Env steps per iteration; 0 (default) = the training steps after the warm-up / ``iterations``, so a
    run of any budget has the source's iteration count (module doc); 2048 = the source's STEPS_PER_ITER."""
    iterations: int = 400
    """Iterations per run when ``steps_per_iter = 0`` (the source's 400 SAC point-mass iterations)."""
    buffer_size: int = 1000
    """Most (kappa, V) pairs kept between teacher updates (spdl ``max_context_buffer_size``)."""
    min_episodes: int = 5
    """Episodes an update needs; fewer defer it (ours: a floor for the importance-weighted mean)."""
    min_steps: int = 2048
    """Env steps of episodes an update needs; fewer defer it (spdl's data per update, STEPS_PER_ITER)."""
    std_lower_bound: float = 0.01
    """Lower bound on sigma in the update (ours; the original bounds the std only far from the target)."""
    value: str = "return"
    """V_i per episode: return (discounted, critic-bootstrapped if truncated) or critic (V(s0))."""

    def __post_init__(self) -> None:
        check(self.low < self.high, "algo.low must be < algo.high")
        check(self.sigma0 > 0 and self.std_lower_bound > 0, "algo sigma0/std_lower_bound must be > 0")
        check(self.eps > 0, "algo.eps must be > 0")
        check(self.zeta >= 0, "algo.zeta must be >= 0")
        check(min(self.alpha_offset, self.offset) >= 0, "algo offsets must be >= 0")
        check(self.steps_per_iter >= 0 and self.iterations >= 1 and self.buffer_size >= 1,
              "algo.steps_per_iter >= 0 (0 = run / iterations), iterations >= 1, buffer_size >= 1")
        check(1 <= self.min_episodes <= self.buffer_size and self.min_steps >= 0,
              "algo.min_episodes in [1, buffer_size], min_steps >= 0")
        check(self.value in ("return", "critic"), "algo.value must be return or critic")

    @property
    def target(self) -> tuple[float, float]:
        """(mean, std) of the Gaussian moment-matched to U[low, high]."""
        return 0.5 * (self.low + self.high), (self.high - self.low) / math.sqrt(12.0)


def gauss_kl(m0: float, s0: float, m1: float, s1: float) -> float:
    """KL(N(m0, s0^2) || N(m1, s1^2))."""
    return math.log(s1 / s0) + (s0 * s0 + (m0 - m1) ** 2) / (2.0 * s1 * s1) - 0.5


def gauss_logpdf(x: np.ndarray, m: float, s: float) -> np.ndarray:
    return -math.log(s) - 0.5 * math.log(2.0 * math.pi) - (x - m) ** 2 / (2.0 * s * s)


def alpha_schedule(update: int, mean_value: float, kl_target: float, zeta: float, offset: int) -> float:
    """spdl ``PercentageAlphaFunction``: 0 while the teacher update count ``update`` (1 for the first
    update) is below ``offset``, then zeta * max(mean V, 0) / max(KL, 1e-10), at most 1e5."""
    if update < offset:
        return 0.0
    return float(min(zeta * max(mean_value, 0.0) / max(kl_target, 1e-10), 1e5))


class UpdateInfo(NamedTuple):
    kl_step: float
    """KL(p_old || p_new)."""
    kl_target: float
    """KL(p_new || target)."""
    objective_old: float
    objective_new: float
    success: bool
    """The solver reported success."""
    accepted: bool
    """The new parameters were taken (else the old ones are kept)."""


def spdrl_update(
    mu: float, sigma: float, contexts: np.ndarray, values: np.ndarray, target: tuple[float, float],
    alpha: float, eps: float, std_lower_bound: float = 1e-3,
) -> tuple[float, float, UpdateInfo]:
    """The KL-constrained SPDL step (module docstring); returns the new (mu, sigma) and diagnostics."""
    c = np.asarray(contexts, dtype=float)
    v = np.asarray(values, dtype=float)
    mt, st = target
    logp_old = gauss_logpdf(c, mu, sigma)
    so2 = sigma * sigma

    def objective(x: np.ndarray) -> tuple[float, np.ndarray]:
        m, ls = float(x[0]), float(x[1])
        s = math.exp(ls)
        z = c - m
        r = np.exp(gauss_logpdf(c, m, s) - logp_old)
        rv = r * v
        f = -rv.mean() + alpha * gauss_kl(m, s, mt, st)
        g = np.array([
            -(rv * z).mean() / (s * s) + alpha * (m - mt) / (st * st),
            -(rv * (z * z / (s * s) - 1.0)).mean() + alpha * (s * s / (st * st) - 1.0),
        ])
        return float(f), g

    def kl_step(x: np.ndarray) -> float:
        return gauss_kl(mu, sigma, float(x[0]), math.exp(float(x[1])))

    def kl_step_jac(x: np.ndarray) -> np.ndarray:
        m, s2 = float(x[0]), math.exp(2.0 * float(x[1]))
        return np.array([[(m - mu) / s2, 1.0 - (so2 + (mu - m) ** 2) / s2]])

    x, f0, f1, success, ok = _kl_constrained_step(
        objective, kl_step, kl_step_jac, np.array([mu, math.log(sigma)]), eps, std_lower_bound)
    m1, s1 = float(x[0]), math.exp(float(x[1]))
    info = UpdateInfo(kl_step(x), gauss_kl(m1, s1, mt, st), f0, f1, success, ok)
    return m1, s1, info


def _kl_constrained_step(
    objective: Callable[[np.ndarray], tuple[float, np.ndarray]], kl_step: Callable[[np.ndarray], float],
    kl_step_jac: Callable[[np.ndarray], np.ndarray], x0: np.ndarray, eps: float, std_lower_bound: float,
) -> tuple[np.ndarray, float, float, bool, bool]:
    """The solver both updates share, over x = (means, log stds) of d dims: spdl's trust-constr call
    (minimise ``objective`` s.t. ``kl_step(x) <= eps``, log stds >= log ``std_lower_bound``), an overshoot
    pulled back inside the trust region, and the old point kept unless the new one is feasible, finite
    and the solver succeeded or improved.  Returns (x, f(x0), f(x), solver success, accepted)."""
    d = len(x0) // 2
    f0 = objective(x0)[0]
    lb = math.log(std_lower_bound)
    res = minimize(
        objective, x0, jac=True, hess=BFGS(), method="trust-constr",
        constraints=[NonlinearConstraint(kl_step, -np.inf, eps, jac=kl_step_jac, hess=BFGS())],
        bounds=Bounds([-np.inf] * d + [lb] * d, [np.inf] * (2 * d)),
        options={"gtol": 1e-4, "xtol": 1e-6},
    )
    x = np.concatenate([res.x[:d], np.maximum(res.x[d:], lb)])
    for _ in range(60):  # pull an overshoot (solver tolerance) back inside the trust region
        if kl_step(x) <= eps:
            break
        x = x0 + 0.5 * (x - x0)
    f1 = objective(x)[0]
    ok = bool(kl_step(x) <= eps and np.isfinite(f1) and (bool(res.success) or f1 < f0))
    if not ok:
        x, f1 = x0, f0
    return x, f0, f1, bool(res.success), ok


def diag_kl(m0: np.ndarray, s0: np.ndarray, m1: np.ndarray, s1: np.ndarray) -> float:
    """KL(N(m0, diag s0^2) || N(m1, diag s1^2)): the sum of the dims' ``gauss_kl``."""
    return float((np.log(s1 / s0) + (s0 * s0 + (m0 - m1) ** 2) / (2.0 * s1 * s1) - 0.5).sum())


def diag_logpdf(x: np.ndarray, m: np.ndarray, s: np.ndarray) -> np.ndarray:
    """[n] log-densities of the rows of ``x`` [n, d] under N(m, diag s^2)."""
    return (-np.log(s) - 0.5 * math.log(2.0 * math.pi) - (x - m) ** 2 / (2.0 * s * s)).sum(axis=1)


def spdrl_update_diag(
    mu: np.ndarray, sigma: np.ndarray, contexts: np.ndarray, values: np.ndarray,
    target: tuple[np.ndarray, np.ndarray], alpha: float, eps: float, std_lower_bound: float = 1e-3,
) -> tuple[np.ndarray, np.ndarray, UpdateInfo]:
    """``spdrl_update`` for a Gaussian with diagonal covariance over points ``contexts`` [n, d]: the same
    objective, constraint, solver and fallbacks, with x = (mu_1..d, log sigma_1..d)."""
    c = np.asarray(contexts, dtype=float)
    v = np.asarray(values, dtype=float)
    mu, sigma = np.asarray(mu, dtype=float), np.asarray(sigma, dtype=float)
    mt, st = (np.asarray(t, dtype=float) for t in target)
    d = len(mu)
    logp_old = diag_logpdf(c, mu, sigma)
    so2 = sigma * sigma

    def objective(x: np.ndarray) -> tuple[float, np.ndarray]:
        m, s = x[:d], np.exp(x[d:])
        z = c - m
        rv = np.exp(diag_logpdf(c, m, s) - logp_old) * v
        f = -rv.mean() + alpha * diag_kl(m, s, mt, st)
        g_m = -(rv[:, None] * z).mean(0) / (s * s) + alpha * (m - mt) / (st * st)
        g_s = -(rv[:, None] * (z * z / (s * s) - 1.0)).mean(0) + alpha * (s * s / (st * st) - 1.0)
        return float(f), np.concatenate([g_m, g_s])

    def kl_step(x: np.ndarray) -> float:
        return diag_kl(mu, sigma, x[:d], np.exp(x[d:]))

    def kl_step_jac(x: np.ndarray) -> np.ndarray:
        m, s2 = x[:d], np.exp(2.0 * x[d:])
        return np.concatenate([(m - mu) / s2, 1.0 - (so2 + (mu - m) ** 2) / s2])[None, :]

    x, f0, f1, success, ok = _kl_constrained_step(
        objective, kl_step, kl_step_jac, np.concatenate([mu, np.log(sigma)]), eps, std_lower_bound)
    m1, s1 = x[:d].copy(), np.exp(x[d:])
    info = UpdateInfo(kl_step(x), diag_kl(m1, s1, mt, st), f0, f1, success, ok)
    return m1, s1, info


class SPDRLAgent(SACAgent):
    def __init__(self, cfg: RunConfig, task: TaskSpec, device: torch.device, p: SPDRLConfig) -> None:
        super().__init__(cfg, task, device, continuous_train_set(task, p.low, p.high))
        self.p = p
        self.mu: Any = p.mu0
        self.sigma: Any = p.sigma0
        self.target: tuple[Any, Any] = p.target
        if task.dims:  # one (mu, sigma) per dim: a diagonal Gaussian over the point (module doc)
            lows, highs = (np.asarray(b, dtype=float) for b in task.box("train"))
            self.mu, self.sigma = np.full(len(lows), p.mu0), np.full(len(lows), p.sigma0)
            self.target = 0.5 * (lows + highs), (highs - lows) / math.sqrt(12.0)
        self.contexts: list[Any] = []
        self.values: list[float] = []
        self.start = cfg.sac.warmup_steps
        """The teacher's clock starts when the warm-up ends (module doc)."""
        self.iter_len = float(p.steps_per_iter or max(cfg.steps - self.start, 1) / p.iterations)
        """Env steps per iteration: fixed, or the training budget over ``iterations``."""
        self.iteration = 0
        """Completed iterations since the warm-up (the clock of the offsets)."""
        self.updates = 0
        """Teacher updates done (fewer than iterations when ``min_steps``/``min_episodes`` defer some)."""
        self.data_steps = 0
        """Env steps of the episodes in the context buffer (reset with it)."""

    def next_context(self, rng: np.random.Generator) -> float | tuple[float, ...]:
        if self.task.dims:
            return self.train_set.clip(rng.normal(self.mu, self.sigma))  # type: ignore[union-attr]
        return float(np.clip(rng.normal(self.mu, self.sigma), self.p.low, self.p.high))

    def _kl_target(self) -> float:
        if self.task.dims:
            return diag_kl(self.mu, self.sigma, *self.target)
        return gauss_kl(self.mu, self.sigma, *self.target)

    def episode_value(self, ep: EpisodeInfo, buffer: ReplayBuffer) -> float:
        if self.p.value == "critic":
            o = torch.as_tensor(ep.first_obs, dtype=torch.float32, device=self.device).unsqueeze(0)
            return float(critic_value(self.sac, o)[0])
        return episode_value(self.sac, buffer, ep.length, self.cfg.sac.gamma)

    def iteration_at(self, step: int) -> int:
        """Iterations completed by env step ``step`` (0 until the warm-up has ended)."""
        return max(math.floor((step - self.start) / self.iter_len), 0)

    def on_episode_end(self, ep: EpisodeInfo, buffer: ReplayBuffer) -> Mapping[str, Any]:
        if ep.step <= self.start:  # a warm-up episode: a random policy's return, no teacher data
            return {}
        self.contexts.append(ep.kappa)
        self.values.append(self.episode_value(ep, buffer))
        self.data_steps += ep.length
        del self.contexts[: -self.p.buffer_size], self.values[: -self.p.buffer_size]
        out: dict[str, float] = {"curriculum/value": self.values[-1]}
        it = self.iteration_at(ep.step)
        if it > self.iteration:  # one long episode may span several iterations: one update at its end
            self.iteration = it
            out.update(self._iterate())
        return out

    def _iterate(self) -> dict[str, float]:
        c, v = np.asarray(self.contexts), np.asarray(self.values)
        p, target = self.p, self.target
        mean_v = float(v.mean()) if len(v) else 0.0
        alpha, kl_step, updated = 0.0, 0.0, 0.0
        if self.iteration >= p.offset and len(c) >= p.min_episodes and self.data_steps >= p.min_steps:
            self.contexts, self.values, self.data_steps = [], [], 0  # reset on read
            self.updates += 1
            kl_t = self._kl_target()
            alpha = alpha_schedule(self.iteration - p.offset + 1, mean_v, kl_t, p.zeta, p.alpha_offset)
            update = spdrl_update_diag if self.task.dims else spdrl_update
            self.mu, self.sigma, info = update(self.mu, self.sigma, c, v, target, alpha, p.eps,  # type: ignore[operator]
                                               p.std_lower_bound)
            kl_step, updated = info.kl_step, float(info.accepted)
        if self.task.dims:
            dims = self.task.dims
            dist = {**{f"curriculum/mu/{d.name}": float(m) for d, m in zip(dims, self.mu, strict=True)},
                    **{f"curriculum/sigma/{d.name}": float(s) for d, s in zip(dims, self.sigma, strict=True)}}
        else:
            dist = {"curriculum/mu": self.mu, "curriculum/sigma": self.sigma}
        return {
            **dist,
            "curriculum/kl_target": self._kl_target(), "curriculum/alpha": alpha,
            "curriculum/kl_step": kl_step, "curriculum/mean_value": mean_v,
            "curriculum/n_contexts": float(len(c)), "curriculum/updated": updated,
            "curriculum/iteration": float(self.iteration), "curriculum/teacher_updates": float(self.updates),
        }

    def state_dict(self) -> dict[str, Any]:
        vec = self.task.dims  # a diagonal Gaussian's parameters as lists
        return {**super().state_dict(), "spdrl": {
            "mu": list(map(float, self.mu)) if vec else self.mu,
            "sigma": list(map(float, self.sigma)) if vec else self.sigma,
            "iteration": self.iteration, "updates": self.updates,
            "contexts": list(self.contexts), "values": list(self.values), "data_steps": self.data_steps,
        }}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        s = state["spdrl"]
        self.mu, self.sigma, self.iteration, self.updates = s["mu"], s["sigma"], s["iteration"], s["updates"]
        if self.task.dims:
            self.mu, self.sigma = np.asarray(self.mu, dtype=float), np.asarray(self.sigma, dtype=float)
        self.contexts = [tuple(c) if isinstance(c, list) else c for c in s["contexts"]]
        self.values = list(s["values"])
        self.data_steps = s.get("data_steps", 0)  # checkpoints before issue 21 have none


@register("spdrl", SPDRLConfig, "Self-paced deep RL: KL-constrained Gaussian curriculum (Klink 2020)")
def build(cfg: RunConfig, task: TaskSpec, device: torch.device) -> SPDRLAgent:
    return SPDRLAgent(cfg, task, device, cfg.algo_params)
