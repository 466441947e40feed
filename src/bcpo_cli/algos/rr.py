"""Round robin (RR) over the discrete training set (Speck et al. 2021, "Learning heuristic selection with
dynamic algorithm configuration", the round-robin instance baseline; paper Sec. 7.1: "cyclic traversal of
a fixed, discrete context set").

Update rule: episode ``e`` trains on ``values[(start + e) mod N]``, with ``values`` the paper's discrete
set in ascending order (4 MuJoCo values, 8 CartPole values) and ``start`` = 0.  SAC sees the observation
only.  Curriculum trace: ``curriculum/index`` (index into the set of the episode that just ended) and
``curriculum/kappa`` at every episode end.  State: the position in the cycle (restored on resume).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from ..buffer import ReplayBuffer
from ..config import RunConfig, check
from ..envs import TaskSpec
from . import register
from .base import Contexts, EpisodeInfo, SACAgent, as_context, context_metrics, discrete_train_set


@dataclass(frozen=True)
class RRConfig:
    """RR has no hyperparameters beyond SAC's and the task's discrete set (fixed by the paper)."""

    start: int = 0
    """Index (into the ascending discrete set) of the first episode's context."""

    def __post_init__(self) -> None:
        check(self.start >= 0, "algo.start must be >= 0 (an index into the discrete set)")


class RoundRobin:
    """The pure cycle: ``next()`` returns the index of the next instance and advances."""

    def __init__(self, n: int, start: int = 0) -> None:
        if n <= 0:
            raise ValueError("round robin needs at least one instance")
        self.n, self.pos = n, start % n

    def next(self) -> int:
        i = self.pos
        self.pos = (self.pos + 1) % self.n
        return i


class RRAgent(SACAgent):
    def __init__(self, cfg: RunConfig, task: TaskSpec, device: torch.device, train_set: Contexts,
                 start: int = 0) -> None:
        super().__init__(cfg, task, device, train_set)
        self.cycle = RoundRobin(len(train_set.values), start)
        self.current = -1

    def next_context(self, rng: np.random.Generator) -> float | tuple[float, ...]:
        self.current = self.cycle.next()
        return as_context(self.train_set.values[self.current])

    def on_episode_end(self, ep: EpisodeInfo, buffer: ReplayBuffer) -> Mapping[str, Any]:
        return {"curriculum/index": float(self.current),
                **context_metrics("curriculum/kappa", ep.kappa, self.task)}

    def state_dict(self) -> dict[str, Any]:
        return {**super().state_dict(), "rr": {"pos": self.cycle.pos, "current": self.current}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.cycle.pos, self.current = state["rr"]["pos"], state["rr"]["current"]


@register("rr", RRConfig, "Round robin over the discrete training set, fixed order (Speck 2021)")
def build(cfg: RunConfig, task: TaskSpec, device: torch.device) -> RRAgent:
    p: RRConfig = cfg.algo_params
    return RRAgent(cfg, task, device, discrete_train_set(task), p.start)
