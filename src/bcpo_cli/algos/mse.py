"""Parameter identification (MSE): system identification after RMA (Kumar et al. 2021, ``kumar2021rma``).

Paper Sec. 7.1: "jointly trains a system-ID network (i.e., minimizing MSE loss) and an estimated
context-conditioned policy"; App.: "MSE and encoders of PEARL and BCPO are sharing the same backbone".
RMA's two phases are collapsed into one joint phase that regresses the *physical* context directly
(classic system ID; the research notes, Sec. 7, list this as the simpler reading of "MSE"):

* regressor ``g_psi``: ``encoders.backbone`` (Table 5 hidden layers, GeLU + LayerNorm) over the
  flattened k = 10 window ``flat(o_t)`` (values + mask bits), output ``c^_t`` of the context's size
  (3 for CartPole: pole mass, pole length, cart mass; 1 for MuJoCo: kappa);
* target: the true context normalised to [-1, 1] over the training range,
  ``c_norm = 2 (c / c_nominal - low) / (high - low) - 1`` (per dimension; c = kappa x c_nominal), so every
  dimension has the same scale whatever its units;
* loss ``L_sysid = mean ||g_psi(o_t) - c_norm||^2``, one Adam step of the regressor per SAC step, on the
  same batch as the SAC step (after it); it moves only the regressor;
* SAC (``bcpo_cli.sac``) on ``s~_t = (s_t, c^_t.detach())`` and ``s~'_t = (s_{t+1}, g_psi(o'_t).detach())``:
  the SAC losses never move the regressor, and the policy only ever sees the estimate, in training and
  at evaluation (it never sees the true context).
* training contexts: the continuous range, kappa ~ U[0.75, 2.0] each episode (the paper's Table 6).

Recorded: ``loss/sysid`` (the MSE in normalised units) and ``train/sysid_kappa_mae`` (the mean absolute
error of the estimate in kappa units, averaged over context dimensions).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from ..buffer import Batch, Window
from ..config import ConfigError, RunConfig
from ..encoders import WINDOW, backbone, encoder_shape, flatten_window, window_features
from ..envs import TaskSpec, make_env
from ..sac import make_adam
from . import register
from .base import TRAIN_CONTINUOUS, continuous_train_set
from .windowed import WindowedSACAgent


@dataclass(frozen=True)
class MSEConfig:
    low: float = TRAIN_CONTINUOUS.low
    """Lower end of the (continuous) training kappa range; also the -1 of the normalised target."""
    high: float = TRAIN_CONTINUOUS.high
    """Upper end of the training kappa range; the +1 of the normalised target."""
    encoder_hidden: tuple[int, ...] = ()
    """Regressor hidden layers; empty = Table 5 ([256, 256, 64] CartPole, [512, 512, 128] otherwise)."""
    lr: float = 3e-4
    """Adam learning rate of the regressor (the SAC learning rate of Table 4; the paper gives none)."""

    def __post_init__(self) -> None:
        if not self.high > self.low:
            raise ConfigError("algo.high must be > algo.low")
        if not self.lr > 0 or any(h <= 0 for h in self.encoder_hidden):
            raise ConfigError("algo.lr and algo.encoder_hidden sizes must be > 0")


class MSEAgent(WindowedSACAgent):
    def __init__(self, cfg: RunConfig, task: TaskSpec, device: torch.device, p: MSEConfig) -> None:
        super().__init__(cfg, task, device, continuous_train_set(task, p.low, p.high), task.context_dim)
        hidden = p.encoder_hidden or encoder_shape(task).hidden
        self.regressor = backbone(window_features(WINDOW, self.sar_dim), hidden, task.context_dim).to(device)
        self.reg_opt = make_adam(list(self.regressor.parameters()), p.lr, device)
        env = make_env(task, 1.0)
        nominal = np.asarray(env.context, dtype=np.float32)
        env.close()
        self.nominal = torch.as_tensor(nominal, device=device)
        self.low: float | torch.Tensor = p.low
        self.high: float | torch.Tensor = p.high
        if task.dims:  # the context is the dims' scales (nominal 1): each normalised over its train range
            lows, highs = task.box("train")
            self.low = torch.tensor(lows, dtype=torch.float32, device=device)
            self.high = torch.tensor(highs, dtype=torch.float32, device=device)

    def normalise(self, context: torch.Tensor) -> torch.Tensor:
        return 2 * (context / self.nominal - self.low) / (self.high - self.low) - 1

    def features(self, w: Window) -> torch.Tensor:
        return self.regressor(flatten_window(w))

    @property
    def code_dim(self) -> int:
        return self.feature_dim

    @torch.no_grad()
    def code(self, obs: torch.Tensor, window: Window) -> torch.Tensor:
        """The evaluation code: the regressed context, normalised to [-1, 1] over the training range."""
        return self.features(window)

    @torch.no_grad()
    def act_on_code(self, obs: torch.Tensor, code: torch.Tensor, deterministic: bool) -> torch.Tensor:
        return self.sac.act(torch.cat([obs, code], -1), deterministic)

    def extra_update(self, b: Batch) -> Mapping[str, torch.Tensor]:
        assert b.window is not None
        pred = self.regressor(flatten_window(b.window))
        loss = (pred - self.normalise(b.context)).pow(2).mean()
        self.reg_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.reg_opt.step()
        err = (pred.detach() - self.normalise(b.context)).abs()
        mae = (err.mean() * (self.high - self.low) / 2 if isinstance(self.high, float)
               else (err * (self.high - self.low) / 2).mean())  # per dim, in each dim's scale units
        return {"loss/sysid": loss.detach(), "train/sysid_kappa_mae": mae}

    def policy_modules(self) -> dict[str, torch.nn.Module]:
        return {**super().policy_modules(), "regressor": self.regressor}

    def extra_state(self) -> dict[str, Any]:
        return {"regressor": self.regressor.state_dict(), "optim": self.reg_opt.state_dict()}

    def load_extra_state(self, state: dict[str, Any]) -> None:
        self.regressor.load_state_dict(state["regressor"])
        self.reg_opt.load_state_dict(state["optim"])


@register("mse", MSEConfig, "MSE system ID: SAC on (s, c^) with c^ regressed from the k=10 window (RMA)")
def build(cfg: RunConfig, task: TaskSpec, device: torch.device) -> MSEAgent:
    return MSEAgent(cfg, task, device, cfg.algo_params)
