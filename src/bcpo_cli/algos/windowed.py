"""A SAC agent whose actor and critics see the observation augmented by features of the k-step window.

Shared by MSE (features = the regressed context estimate) and ObsAug (features = the flattened window):
the paper's "MSE, ObsAug, PEARL and our BCPO share the same k = 10 step context window" (Sec. 7.1).
Each update samples one batch with its windows ``o_t`` (the k steps before t) and ``o'_t`` (ending with t),
forms ``s~ = (s, f(o_t))`` and ``s~' = (s', f(o'_t))`` and runs the plain SAC update on them.  ``f`` is
computed without gradient, so the SAC losses never move whatever produces the features; a subclass may
train that producer with its own loss in ``extra_update`` (on the same batch).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import torch

from ..buffer import Batch, ReplayBuffer, Window
from ..config import RunConfig
from ..encoders import WINDOW
from ..envs import TaskSpec
from ..sac import SACBatch
from .base import Contexts, SACAgent


class WindowedSACAgent(SACAgent):
    """SAC on ``(s, f(window))``; subclasses define ``feature_dim`` and ``features``."""

    window = WINDOW

    def __init__(self, cfg: RunConfig, task: TaskSpec, device: torch.device, train_set: Contexts,
                 feature_dim: int) -> None:
        # SACAgent builds the SAC for obs_dim inputs; build it here for the augmented input instead.
        self.feature_dim = feature_dim
        super().__init__(cfg, dataclasses.replace(task, obs_dim=task.obs_dim + feature_dim), device,
                         train_set)
        self.task = task
        self.sar_dim = task.obs_dim + task.act_dim + 1

    # -- to be defined by subclasses ---------------------------------------------------------------------
    def features(self, w: Window) -> torch.Tensor:
        """[B, feature_dim] features of a window batch (called under ``torch.no_grad``)."""
        raise NotImplementedError

    def extra_update(self, b: Batch) -> Mapping[str, torch.Tensor]:
        """Train the feature producer on batch ``b`` (if it learns); return detached stats."""
        return {}

    def extra_state(self) -> dict[str, Any]:
        return {}

    def load_extra_state(self, state: dict[str, Any]) -> None:
        pass

    # -- the agent ---------------------------------------------------------------------------------------
    @torch.no_grad()
    def augment(self, obs: torch.Tensor, w: Window) -> torch.Tensor:
        return torch.cat([obs, self.features(w)], -1)

    def act(self, obs: torch.Tensor, window: Window | None, deterministic: bool) -> torch.Tensor:
        assert window is not None, "a windowed agent needs its window to act"
        return self.sac.act(self.augment(obs, window), deterministic)

    def update(self, buffer: ReplayBuffer, step: int) -> Mapping[str, torch.Tensor]:
        b = buffer.sample(self.cfg.sac.batch_size, window=self.window)
        assert b.window is not None and b.next_window is not None
        x, x_next = self.augment(b.obs, b.window), self.augment(b.next_obs, b.next_window)
        s = self.sac.update(SACBatch(x, b.act, b.rew, x_next, b.terminated))
        return {
            "loss/critic": s.critic_loss,
            "loss/actor": s.actor_loss,
            "train/q_mean": s.q_mean,
            "train/entropy": s.entropy,
            **self.extra_update(b),
        }

    def state_dict(self) -> dict[str, Any]:
        return {**super().state_dict(), "extra": self.extra_state()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.load_extra_state(state["extra"])
