"""Observation augmentation (ObsAug): Yang et al. 2021 (``yang2021learning``) and Cao et al. 2022
(``cao2022cloud``), as the paper describes it in Sec. 7.1 and App. (the "BCPO without the bottleneck").

"Concatenates a fixed k-step (s, a, r) history to the current state ... a pure window method, which
effectively skips the encoding stage."  Update rules: the plain SAC losses (``bcpo_cli.sac``) on the
augmented state ``s~_t = (s_t, flat(o_t))`` and ``s~'_t = (s_{t+1}, flat(o'_t))``, where ``flat`` is
``encoders.flatten_window``: the k x (obs + act + 1) window values followed by its k mask bits (so the
zero padding at an episode's start is distinguishable from zero data).  Actor and critic input size is
therefore ``obs + k (obs + act + 1) + k``; the SAC hidden layers are unchanged (Table 3).  No encoder.
Training contexts: the continuous range, kappa ~ U[0.75, 2.0] each episode (the paper's Table 6).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..buffer import Window
from ..config import RunConfig, check
from ..encoders import WINDOW, flatten_window, window_features
from ..envs import TaskSpec
from . import register
from .base import TRAIN_CONTINUOUS, Contexts, continuous_train_set
from .windowed import WindowedSACAgent


@dataclass(frozen=True)
class ObsAugConfig:
    """ObsAug has no hyperparameters beyond SAC's and the shared window (k = 10)."""

    low: float = TRAIN_CONTINUOUS.low
    """Lower end of the (continuous) training kappa range."""
    high: float = TRAIN_CONTINUOUS.high
    """Upper end of the training kappa range."""

    def __post_init__(self) -> None:
        check(0 < self.low < self.high, "algo.low must be > 0 and < algo.high (kappa scales a mass)")


class ObsAugAgent(WindowedSACAgent):
    def __init__(self, cfg: RunConfig, task: TaskSpec, device: torch.device, train_set: Contexts):
        sar = task.obs_dim + task.act_dim + 1
        super().__init__(cfg, task, device, train_set, window_features(WINDOW, sar))

    def features(self, w: Window) -> torch.Tensor:
        return flatten_window(w)


@register("obsaug", ObsAugConfig, "ObsAug: SAC on (s, flattened k=10 (s,a,r) window) (Yang 2021; Cao 2022)")
def build(cfg: RunConfig, task: TaskSpec, device: torch.device) -> ObsAugAgent:
    p: ObsAugConfig = cfg.algo_params
    return ObsAugAgent(cfg, task, device, continuous_train_set(task, p.low, p.high))
