"""Domain randomization (Tobin et al. 2017; Peng et al. 2018), paper Sec. 7.1.

"Uniform sampling from the full continuous context range every episode": kappa ~ U[0.75, 2.0] at each
reset; SAC sees the observation only (the context stays hidden).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..config import RunConfig, check
from ..envs import TaskSpec
from . import register
from .base import TRAIN_CONTINUOUS, SACAgent, continuous_train_set


@dataclass(frozen=True)
class DRConfig:
    """DR has no hyperparameters beyond SAC's; the training range is the paper's continuous set."""

    low: float = TRAIN_CONTINUOUS.low
    """Lower end of the training kappa range."""
    high: float = TRAIN_CONTINUOUS.high
    """Upper end of the training kappa range."""

    def __post_init__(self) -> None:
        check(0 < self.low < self.high, "algo.low must be > 0 and < algo.high (kappa scales a mass)")


@register("dr", DRConfig, "Domain randomization: kappa ~ U[0.75, 2.0] each episode (Tobin 2017)")
def build(cfg: RunConfig, task: TaskSpec, device: torch.device) -> SACAgent:
    p: DRConfig = cfg.algo_params
    return SACAgent(cfg, task, device, continuous_train_set(task, p.low, p.high))
