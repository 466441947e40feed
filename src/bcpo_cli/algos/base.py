"""The interface between the training loop and an algorithm, and the pieces several algorithms share.

An ``Agent`` chooses each training episode's context, acts, and updates itself from the replay buffer;
it returns detached statistics and never touches the store (the training loop records them).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import torch

from ..buffer import ReplayBuffer, Window
from ..config import RunConfig
from ..envs import TEST_RANGE, TRAIN_RANGE, TaskSpec
from ..fastsac import FastSAC
from ..sac import SAC, SACBatch


@dataclass(frozen=True)
class EpisodeInfo:
    """A finished training episode, as the training loop saw it."""

    kappa: float | tuple[float, ...]
    """The episode's context: kappa, or a point (one scale per dim) on a task with dims."""
    episode_return: float
    length: int
    step: int
    """Environment steps done when it ended."""
    first_obs: np.ndarray


@dataclass(frozen=True)
class ContextSet:
    """A set of kappa values: continuous ``[low, high]`` or a discrete tuple."""

    low: float
    high: float
    values: tuple[float, ...] = ()

    @property
    def discrete(self) -> bool:
        return bool(self.values)

    def stratified(self, n: int) -> np.ndarray:
        """n evaluation contexts: strata midpoints of the range, or the discrete values cycled."""
        if self.discrete:
            return np.resize(np.asarray(self.values, dtype=float), n)
        edges = np.linspace(self.low, self.high, n + 1)
        return 0.5 * (edges[:-1] + edges[1:])

    def sample(self, rng: np.random.Generator) -> float:
        """One context uniform on the range (DR's draw)."""
        return float(rng.uniform(self.low, self.high))


BOX_SEED = 20240613
"""Seed of the fixed permutations that spread a box's evaluation contexts (``ContextBox.stratified``)."""


@dataclass(frozen=True)
class ContextBox:
    """The context set of a task with dims (``TaskSpec.dims``): the box ``[low, high]`` (one range per
    dimension; the product of the dims' ranges) or a discrete tuple of points.  Contexts are points:
    tuples of one scale per dimension."""

    low: tuple[float, ...]
    high: tuple[float, ...]
    values: tuple[tuple[float, ...], ...] = ()

    @property
    def discrete(self) -> bool:
        return bool(self.values)

    @property
    def ndim(self) -> int:
        return len(self.low)

    def stratified(self, n: int) -> np.ndarray:
        """[n, ndim] evaluation contexts: the discrete points cycled, or a Latin hypercube of the box (each
        dimension's n strata midpoints, in an order fixed by ``BOX_SEED``: every dimension's range is
        covered evenly, and the points are the same at every evaluation and in every run)."""
        if self.discrete:
            return np.asarray(self.values, dtype=float)[np.arange(n) % len(self.values)]
        rng = np.random.default_rng(BOX_SEED)
        cols = []
        for lo, hi in zip(self.low, self.high, strict=True):
            edges = np.linspace(lo, hi, n + 1)
            cols.append(rng.permutation(0.5 * (edges[:-1] + edges[1:])))
        return np.stack(cols, axis=1)

    def sample(self, rng: np.random.Generator) -> tuple[float, ...]:
        """One point uniform on the box (DR's draw, per dimension)."""
        return tuple(float(x) for x in rng.uniform(self.low, self.high))

    def clip(self, point: np.ndarray) -> tuple[float, ...]:
        return tuple(float(x) for x in np.clip(point, self.low, self.high))


def as_context(k: Any) -> float | tuple[float, ...]:
    """A context as ``set_kappa`` and ``EpisodeInfo`` take it: a float, or a point (a tuple) where ``k`` is a
    row of a task-with-dims' contexts."""
    return float(k) if np.ndim(k) == 0 else tuple(float(x) for x in k)


Contexts = ContextSet | ContextBox
"""A set of contexts: kappa values, or points of a task with dims."""

TRAIN_CONTINUOUS = ContextSet(*TRAIN_RANGE)
TEST_SET = ContextSet(*TEST_RANGE)


def discrete_train_set(task: TaskSpec) -> Contexts:
    """The task's discrete training set (Table 5's values; a task with dims: its points)."""
    if task.dims:
        pts = task.discrete_points
        return ContextBox(tuple(map(min, zip(*pts, strict=True))), tuple(map(max, zip(*pts, strict=True))),
                          pts)
    vals = task.discrete_train
    return ContextSet(min(vals), max(vals), vals)


def split_set(task: TaskSpec, split: str) -> Contexts:
    """The continuous ``train``, ``test`` or ``stress`` set of ``task`` (a box on a task with dims)."""
    low, high = task.box(split)
    return ContextBox(low, high) if task.dims else ContextSet(low[0], high[0])


def continuous_train_set(task: TaskSpec, low: float, high: float) -> Contexts:
    """An algorithm's continuous training set: ``[algo] low/high`` (filled with the task's range), or
    on a task with dims the box of the dims' train ranges."""
    return split_set(task, "train") if task.dims else ContextSet(low, high)


def context_metrics(prefix: str, kappa: float | tuple[float, ...], task: TaskSpec) -> dict[str, float]:
    """``{prefix: kappa}``, or on a task with dims ``{prefix/<dim>: scale}`` for each dim."""
    if task.dims:
        return {f"{prefix}/{d.name}": float(x) for d, x in zip(task.dims, kappa, strict=True)}  # type: ignore[arg-type]
    return {prefix: float(kappa)}  # type: ignore[arg-type]


class Agent(Protocol):
    """Optional: ``behaviour_log_prob`` (float), the log-density of the last stochastic ``act`` under the
    behaviour policy; the training loop stores it with the transition (BCPO's importance weights) and
    stores 0 for agents without it.  Optional: ``keepalive`` (a no-argument callable attribute), which
    the training loop replaces with its own; an agent with long phases inside one hook (BCPO's inner
    loop) calls it every few steps so the run's heartbeat and thread share stay current."""

    window: int
    """Window length k the agent needs to act (0 = none)."""
    train_set: Contexts

    def next_context(self, rng: np.random.Generator) -> float | tuple[float, ...]:
        """The next training episode's context: kappa, or a point on a task with dims."""
        ...

    def act(self, obs: torch.Tensor, window: Window | None, deterministic: bool) -> torch.Tensor: ...

    def update(self, buffer: ReplayBuffer, step: int) -> Mapping[str, torch.Tensor]:
        """One environment step's worth of learning; returns detached stats."""
        ...

    def on_episode_end(self, ep: EpisodeInfo, buffer: ReplayBuffer) -> Mapping[str, Any]:
        """Per-episode hook (curricula, inner loops); returns metrics to record."""
        ...

    def policy_modules(self) -> dict[str, torch.nn.Module]:
        """The networks deterministic acting needs (the final-policy artifact, ``bcpo_cli.policy``)."""
        ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


class CodedAgent(Agent, Protocol):
    """An agent whose policy acts on a learned code of its window (BCPO's z, PEARL's posterior, MSE's
    regressed context), split in two so that evaluation can replace the code (``bcpo eval --latent``,
    ``evaluation.LatentSwap``): ``act(obs, w, True)`` is ``act_on_code(obs, code(obs, w), True)``."""

    code_dim: int

    def code(self, obs: torch.Tensor, window: Window) -> torch.Tensor:
        """[B, code_dim] deterministic code of each row's window (what acting at evaluation uses)."""
        ...

    def act_on_code(self, obs: torch.Tensor, code: torch.Tensor, deterministic: bool) -> torch.Tensor: ...


def has_code(agent: object) -> bool:
    """Whether ``agent`` is a ``CodedAgent`` (its code can be replaced at evaluation)."""
    return callable(getattr(agent, "code", None)) and callable(getattr(agent, "act_on_code", None))


class SACAgent:
    """SAC on the observation alone; subclasses change only how contexts are chosen (``next_context``).

    This is the whole of DR, and the backbone of RR, SPaCE and SPDRL (paper Sec. 7.1: "All baselines
    inherit the same SAC backbone, optimizer, and hyperparameters").
    """

    window = 0
    sac_class: type[SAC] = FastSAC
    """The hand-written update (``fastsac``), equal to the autograd reference ``sac.SAC``; PEARL, whose
    critic loss also trains its encoder through autograd, uses the reference."""

    def __init__(self, cfg: RunConfig, task: TaskSpec, device: torch.device, train_set: Contexts):
        self.cfg, self.task, self.device, self.train_set = cfg, task, device, train_set
        hidden = cfg.sac.hidden or task.hidden
        self.sac = self.sac_class(task.obs_dim, task.act_dim, hidden, cfg.sac, device)

    def next_context(self, rng: np.random.Generator) -> float | tuple[float, ...]:
        return self.train_set.sample(rng)

    def act(self, obs: torch.Tensor, window: Window | None, deterministic: bool) -> torch.Tensor:
        return self.sac.act(obs, deterministic)

    def update(self, buffer: ReplayBuffer, step: int) -> Mapping[str, torch.Tensor]:
        b = buffer.sample(self.cfg.sac.batch_size)
        s = self.sac.update(SACBatch(b.obs, b.act, b.rew, b.next_obs, b.terminated))
        return {
            "loss/critic": s.critic_loss,
            "loss/actor": s.actor_loss,
            "train/q_mean": s.q_mean,
            "train/entropy": s.entropy,
        }

    def on_episode_end(self, ep: EpisodeInfo, buffer: ReplayBuffer) -> Mapping[str, Any]:
        return {}

    def policy_modules(self) -> dict[str, torch.nn.Module]:
        return {"actor": self.sac.actor}

    def state_dict(self) -> dict[str, Any]:
        return {"sac": self.sac.state_dict(), "optim": self.sac.optim_state(),
                "n_updates": self.sac.n_updates}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.sac.load_state_dict(state["sac"])
        self.sac.load_optim_state(state["optim"])
        self.sac.n_updates = state["n_updates"]
