"""Self-Paced Context Evaluation (SPaCE; Eimer, Biedenkapp, Hutter, Lindauer 2021, "Self-Paced Context
Evaluation for Contextual Reinforcement Learning", ICML; reference code automl/SPaCE).  Paper Sec. 7.1:
"value-guided curriculum over a discrete context grid".  SAC sees the observation only.

Instances are the paper's discrete training set (N = 4 MuJoCo / 8 CartPole kappas, ascending).  Update
rules, as in the original (``--mode spl --eta 0.1 --kappa 1 --setfactor 1 --warmup 0``, ``steps
adaptive``; the ordering is discussed below):

1. The active set starts with one instance, instance 0 (the first of the set).
2. Within the set, episodes cycle round robin: ``pos = (pos + 1) mod size`` at every reset, and the counter
   is *never reset* at an iteration end (the original's ``PointMassWrapper.inst_id`` only ever advances;
   ``set_instance_set`` swaps the set under it).
3. An iteration (``iteration = "adaptive"``, the original default) is one pass through the active set:
   ``size`` episodes.  The original trains ``n_instances * 100`` env steps per iteration on point-mass
   episodes capped at 100 steps (``CPMWrapper.step``), which is exactly one episode per active instance;
   our episodes last up to 500 steps, so a step count would end an iteration inside the first episode and
   train only ``order[0]`` (issue 9: with 500-step CartPole episodes only kappa = 2.0 was ever trained for
   set sizes 2-5).  ``"fixed"`` keeps the original's fixed 2,048 env steps (``fixed_steps``), ending at the
   first episode end past it.
4. At its end, every one of the N instances gets a value estimate V_i (``probe_values``, below), and
   ``mean = mean_{i in active} V_i``; ``delta = | |mean| - |last_mean| |``; ``last_mean = mean``; if
   ``delta <= eta * |last_mean|`` and the set is not full, the set grows by ``kappa`` instances.  We follow
   the original's quirk: ``last_mean`` is overwritten *before* the test, so the threshold is relative to the
   new mean.  At the first iteration there is no previous mean and the set does not grow.
5. All N instances are re-ordered by value and the active set is the first ``size`` of that order:
   ``order = "improvement"`` (default, the paper's rule as reported; see below): largest
   ``V_t - V_{t-1}`` first (``V_0 = 0``, as the original's ``last_evals = np.zeros``); ``"absolute"``
   (the original's ``--spl_mode`` default): ``argsort(V)`` ascending (lowest value first);
   ``"rel-improvement"``: that over ``|V_{t-1}|`` (the original divides by the signed ``V_{t-1}``:
   inf/NaN at ``V_0 = 0``).

   Which ordering is SPaCE's (issue 21; what each source says):

   * automl/SPaCE @ 396555d0 (the paper's code), ``src/baselines_spl.py``: ``--spl_mode`` has choices
     absolute / improvement / rel-improvement and ``default="absolute"``, i.e. ``order_instances_qvals``
     = ``np.argsort(evals)`` of V(s0) per instance, ascending.  ``order_instances_improvement`` ranks
     ``np.argsort(evals - last_evals)[::-1]`` with ``last_evals = np.zeros(...)`` at the start and the
     per-instance evals of the previous update after it.  Neither run script
     (``runscripts/run_cpm_ppo2.sh``, ``run_antgoal.sh``) passes ``--spl_mode``, and the released
     ``results/cpm_trpo100_spl*`` and ``results/antgoal_oj_spl*`` carry those scripts' output names, so
     the published runs are consistent with ``absolute``.
   * automl/Mighty ``mighty/mighty_meta/space.py`` (every version, a9d1f2b 2023-04-18 to a3ec555
     2024-10-02): ``last_evals = np.nanmean(rollout_values)`` is a *scalar* mean, reassigned just before
     ``improvement = evals - self.last_evals``, so ``np.argsort(improvement)[::-1]`` ranks by the current
     V(s0), highest first; the default ``relative_improvement`` divides by that scalar (highest V first
     when it is positive, lowest when negative); until 43d13d4 (2023-06-12) both criteria were the
     relative formula.  Mighty never ranks by a per-instance change, so it is no evidence for
     ``improvement`` (the earlier reading of it, issue 9, was wrong).
   * The SPaCE paper (Eimer et al., ICML 2021, arXiv 2106.05110): its Algorithm 1 could not be read here
     (searches of the stored ar5iv and hf.ioquan.com copies returned only the abstract and introduction).  At
     second hand, mlaux1/rl-blox ``rl_blox/algorithm/space.py`` @ f838fa2c says "SPaCE follows Algorithm 1"
     with the instances of highest "performance improvement capacity" ``d_t(i) = V_t(s_0, c_i) -
     V_{t-1}(s_0, c_i)`` (our ``improvement``) and that the authors' code ranks by value instead
     (``--spl_mode absolute``).

   So the paper (as reported) and its code disagree.  studies/space-order compared the two on CartPole
   (3 seeds, 30k steps, Table 4's evaluation; `bcpo report --table space-order`): final test return
   251.4 ± 38.5 (absolute) against 247.1 ± 18.5 (improvement), a gap of 4.3 within the noise of 85.4
   (2 pooled standard errors).  By the rule written before the runs, orderings not told apart take the
   paper's rule as reported: the default is ``improvement`` (it was ``absolute``, the code's default,
   while the study ran).

The value signal (an honest departure, see ``valuation``): the original's V(s0) after resetting to each
instance differs across instances because its observation does; here s0 and the critic's input do not
depend on kappa, so ``probe_steps = 0`` (exactly the original: ``min_i Q_i(s0, pi(s0))``) gives N equal
numbers (ties: the ordering degenerates to the list order; the values say nothing about kappa).  The
default ``probe_steps = 100`` rolls the deterministic policy 100 steps in each instance from the same
seeded reset (one seed for all instances and iterations, so probes differ only through kappa and the
policy) and bootstraps with the critic, ``sum_{t<100} gamma^t r_t + gamma^100 min_i Q_i(s_100,
pi(s_100))``: still the critic's V^pi(s0) of that instance, now instance-dependent, at the cost of
N x 100 inference-only env steps per iteration.  These probe steps are *outside the training budget*
(``steps`` counts training env steps only, like the original, whose V(s0) evaluation resets the env
without counting timesteps): they are reported as ``time/probe_env_steps`` (cumulative) at every
iteration end, so a comparison can charge them if it wants to.

Also ours: the iteration clock starts when SAC learning starts (after ``sac.warmup_steps``).  During
warm-up the policy and critic do not change, so every probe would return the same numbers, delta would
be 0 and the set would fill before any learning; the original (``--warmup 0``) has no such phase.

Curriculum trace (metrics at each iteration end): ``curriculum/n_instances``, ``curriculum/mean_value``,
``curriculum/iteration``, ``time/probe_env_steps``,
``curriculum/delta``, ``curriculum/grew``, ``curriculum/instance{j}`` (kappa of the j-th active instance,
j < size) and ``curriculum/value{i}`` (V of instance i of the ascending set); ``curriculum/n_instances``
and ``curriculum/index`` (set index of the episode's instance) at every episode end.  State: order, size,
last mean, previous values, round-robin position, iteration clock (restored on resume).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
import torch

from ..buffer import ReplayBuffer
from ..config import RunConfig, check
from ..envs import TaskSpec, make_env
from ..seeding import derive_seed
from . import register
from .base import Contexts, EpisodeInfo, SACAgent, as_context, context_metrics, discrete_train_set
from .valuation import critic_value, probe_rollouts

PROBE_SPLIT = 11
"""Seed-derivation code of the value probes (0 = training, 1-3 = evaluation splits)."""
ORDERS = ("absolute", "improvement", "rel-improvement")


@dataclass(frozen=True)
class SPaCEConfig:
    """SPaCE hyperparameters (defaults: automl/SPaCE run scripts, except ``probe_steps``, ours)."""

    eta: float = 0.1
    """Growth threshold: grow when the change of the mean value is <= eta * |mean value|."""
    kappa: int = 1
    """Instances added per growth."""
    order: str = "improvement"
    """Instance ordering: improvement (largest V_t - V_{t-1} first: the paper's Algorithm 1 as reported at
    second hand; the default by studies/space-order's rule), absolute (ascending value, lowest first:
    automl/SPaCE's ``--spl_mode`` default), rel-improvement (that over |V_{t-1}|).  Evidence: the module
    docstring."""
    iteration: str = "adaptive"
    """Iteration length: adaptive (one pass through the active set = ``size`` episodes, what the original's
    ``n_instances * 100`` steps are on its 100-step episodes) or fixed (``fixed_steps`` env steps)."""
    fixed_steps: int = 2048
    """Env steps of a fixed iteration (original: 2048)."""
    probe_steps: int = 100
    """Value estimate: steps of the deterministic probe rollout per instance; 0 = critic V(s0) only."""

    def __post_init__(self) -> None:
        check(self.eta >= 0, "algo.eta must be >= 0")
        check(self.kappa >= 1, "algo.kappa must be >= 1")
        check(self.order in ORDERS, f"algo.order {self.order!r} invalid; valid: {', '.join(ORDERS)}")
        check(self.iteration in ("adaptive", "fixed"), "algo.iteration must be adaptive or fixed")
        check(self.fixed_steps >= 1, "algo.fixed_steps must be >= 1")
        check(self.probe_steps >= 0, "algo.probe_steps must be >= 0")


class SpaceStep(NamedTuple):
    size: int
    """New active-set size."""
    order: np.ndarray
    """All N instance indices, best first; the active set is ``order[:size]``."""
    mean: float
    """Mean value over the *previous* active set (the new ``last_mean``)."""
    delta: float
    grew: bool


def order_instances(values: np.ndarray, prev: np.ndarray | None, mode: str) -> np.ndarray:
    """The original's orderings of all instances (stable sorts, so ties keep the set's order)."""
    v = np.asarray(values, dtype=float)
    if mode == "absolute":
        return np.argsort(v, kind="stable")
    p = np.zeros_like(v) if prev is None else np.asarray(prev, dtype=float)
    gain = v - p
    if mode == "rel-improvement":
        gain = gain / np.maximum(np.abs(p), 1e-8)
    return np.argsort(-gain, kind="stable")


def space_step(
    values: np.ndarray, current: Sequence[int], last_mean: float | None, eta: float, kappa: int,
    mode: str = "absolute", prev_values: np.ndarray | None = None,
) -> SpaceStep:
    """One SPaCE curriculum update from per-instance values (rules 4-5 of the module docstring)."""
    values = np.asarray(values, dtype=float)
    n = len(values)
    size = len(current)
    mean = float(values[list(current)].mean())
    if last_mean is None:
        delta, grew = float("inf"), False
    else:
        delta = abs(abs(mean) - abs(last_mean))
        grew = delta <= eta * abs(mean) and size < n  # last_mean := mean before the test (original)
    if grew:
        size = min(n, size + kappa)
    return SpaceStep(size, order_instances(values, prev_values, mode), mean, delta, grew)


class SPaCEAgent(SACAgent):
    def __init__(self, cfg: RunConfig, task: TaskSpec, device: torch.device, train_set: Contexts,
                 p: SPaCEConfig) -> None:
        super().__init__(cfg, task, device, train_set)
        self.p = p
        self.kappas = np.asarray(train_set.values, dtype=float)
        self.n = len(self.kappas)
        self.order = np.arange(self.n)
        self.size = 1
        self.pos = 0
        self.current = -1
        self.last_mean: float | None = None
        self.prev_values: np.ndarray | None = None
        self.iter_start: int | None = None  # step the current iteration began (None until learning)
        self.iter_episodes = 0  # episodes finished in the current iteration
        self.iterations = 0
        self.probe_env_steps = 0  # env steps spent by the value probes (outside the training budget)
        self.horizon = cfg.task.max_episode_steps or task.max_episode_steps
        self.bodies = cfg.task.scaled_bodies or None
        # One reset seed for every instance and iteration: the probes differ only by kappa (and the policy).
        self.seeds = [derive_seed(cfg.seed, PROBE_SPLIT)] * self.n
        self._envs: list[gym.Env] = []

    # -- choosing contexts ---------------------------------------------------------------------------------
    def next_context(self, rng: np.random.Generator) -> float | tuple[float, ...]:
        self.current = int(self.order[self.pos % self.size])
        self.pos = (self.pos + 1) % self.size
        return as_context(self.kappas[self.current])

    def iteration_done(self, step: int) -> bool:
        """Adaptive: one pass (``size`` episodes) since the iteration began; fixed: ``fixed_steps``."""
        assert self.iter_start is not None
        if self.p.iteration == "adaptive":
            return self.iter_episodes >= self.size
        return step - self.iter_start >= self.p.fixed_steps

    # -- values ----------------------------------------------------------------------------------------------
    def instance_values(self) -> np.ndarray:
        """V_i of every instance (module docstring): the probe, or the critic at the reset state."""
        envs = [self._probe_env(i) for i in range(self.n)]
        if self.p.probe_steps > 0:
            values, steps = probe_rollouts(self.sac, envs, self.kappas, self.seeds, self.p.probe_steps,
                                           self.cfg.sac.gamma, self.device)
            self.probe_env_steps += steps
            return values
        # The original's V(s0): the reset state of each instance (the same here, see the docstring).
        obs = []
        for env, k, seed in zip(envs, self.kappas, self.seeds, strict=True):
            env.set_kappa(as_context(k))
            obs.append(env.reset(seed=seed)[0])
        o = torch.as_tensor(np.stack(obs).astype(np.float32), device=self.device)
        return critic_value(self.sac, o).cpu().numpy().astype(np.float64)

    def _probe_env(self, i: int) -> gym.Env:
        while len(self._envs) <= i:
            self._envs.append(make_env(self.task, bodies=self.bodies, max_episode_steps=self.horizon))
        return self._envs[i]

    # -- the curriculum ----------------------------------------------------------------------------------
    def on_episode_end(self, ep: EpisodeInfo, buffer: ReplayBuffer) -> Mapping[str, Any]:
        out: dict[str, float] = {"curriculum/index": float(self.current)}
        if self.iter_start is None:
            if ep.step > self.cfg.sac.warmup_steps:
                self.iter_start = ep.step
        else:
            self.iter_episodes += 1
            if self.iteration_done(ep.step):
                out.update(self._iterate(ep))
                self.iter_start, self.iter_episodes = ep.step, 0
        out["curriculum/n_instances"] = float(self.size)
        return out

    def _iterate(self, ep: EpisodeInfo) -> dict[str, float]:
        values = self.instance_values()
        s = space_step(values, self.order[: self.size].tolist(), self.last_mean, self.p.eta, self.p.kappa,
                       self.p.order, self.prev_values)
        self.iterations += 1
        self.size, self.order, self.last_mean = s.size, s.order, s.mean
        self.prev_values = values  # pos keeps counting (rule 2)
        out = {"curriculum/mean_value": s.mean, "curriculum/delta": min(s.delta, 1e30),
               "curriculum/grew": float(s.grew), "curriculum/iteration": float(self.iterations),
               "time/probe_env_steps": float(self.probe_env_steps)}
        for j, i in enumerate(self.order[: self.size]):  # a point: one metric per dim
            out.update(context_metrics(f"curriculum/instance{j}", as_context(self.kappas[i]), self.task))
        out.update({f"curriculum/value{i}": float(v) for i, v in enumerate(values)})
        return out

    # -- state -----------------------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {**super().state_dict(), "space": {
            "order": self.order.tolist(), "size": self.size, "pos": self.pos, "current": self.current,
            "last_mean": self.last_mean, "iter_start": self.iter_start, "iterations": self.iterations,
            "iter_episodes": self.iter_episodes, "probe_env_steps": self.probe_env_steps,
            "prev_values": None if self.prev_values is None else self.prev_values.tolist(),
        }}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        s = state["space"]
        self.order = np.asarray(s["order"], dtype=np.int64)
        self.size, self.pos, self.current = s["size"], s["pos"], s["current"]
        self.last_mean, self.iter_start, self.iterations = s["last_mean"], s["iter_start"], s["iterations"]
        self.iter_episodes, self.probe_env_steps = s["iter_episodes"], s["probe_env_steps"]
        self.prev_values = None if s["prev_values"] is None else np.asarray(s["prev_values"], dtype=float)


@register("space", SPaCEConfig, "Self-paced context evaluation over the discrete set (Eimer 2021)")
def build(cfg: RunConfig, task: TaskSpec, device: torch.device) -> SPaCEAgent:
    return SPaCEAgent(cfg, task, device, discrete_train_set(task), cfg.algo_params)
