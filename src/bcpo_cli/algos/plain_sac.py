"""Plain SAC on the default task (kappa = 1 always): the paper's Fig. 3 ("Baseline Training Performance.
Trained on default environments") and the floor of every comparison.

The backbone every other algorithm shares (Table 4; Haarnoja et al. 2018, Fujimoto et al. 2018) with no
context handling at all: every training episode runs at the nominal physics, and the policy sees the
state only.  Its ``train`` evaluation split is therefore kappa = 1; ``test`` is the usual [0.5, 2.5].
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..config import RunConfig
from ..envs import TaskSpec
from . import register
from .base import ContextBox, ContextSet, SACAgent

DEFAULT_TASK = ContextSet(1.0, 1.0, (1.0,))
"""The default environment: every scaled body at its nominal mass."""


@dataclass(frozen=True)
class PlainSACConfig:
    """No hyperparameters beyond Table 4's SAC (``baselines/sac.toml``, which documents this algorithm
    too: plain SAC is that backbone alone).  The context is not a parameter: kappa = 1 is what "default
    environment" means."""


@register("sac", PlainSACConfig, "Plain SAC on the default task, kappa = 1 (Fig. 3; Haarnoja 2018)")
def build(cfg: RunConfig, task: TaskSpec, device: torch.device) -> SACAgent:
    if task.dims:  # every dim at its nominal scale
        one = (1.0,) * len(task.dims)
        return SACAgent(cfg, task, device, ContextBox(one, one, (one,)))
    return SACAgent(cfg, task, device, DEFAULT_TASK)
