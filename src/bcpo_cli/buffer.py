"""Replay buffer as one preallocated, packed tensor, with (s, a, r) windows rebuilt at sample time.

Row layout ``[obs | act | rew | next_obs | terminated | context | log_prob]``; the first ``obs+act+1``
columns are the window features, so a k-step window is one gather.  ``log_prob`` is the behaviour policy's
log-density of the stored action (BCPO's importance weights, paper Sec. 5 "Replay gap"; 0 for agents that
do not report one).  Only ``terminated`` is stored: a time-limit
truncation keeps its real ``next_obs`` and is bootstrapped (SB3 ``handle_timeout_termination``).

Windows (BCPO Alg. 1, shared by MSE/ObsAug/PEARL): ``o_t`` is the k transitions of the current episode
before step t, zero-padded with a mask at the episode start; ``o'_t`` is the window after step t (it ends
with transition t).  Latent codes are never stored ("z not stored").
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch


class Window(NamedTuple):
    """A batch of (s, a, r) windows: ``sar`` [B, k, obs+act+1], ``mask`` [B, k] (True = real step)."""

    sar: torch.Tensor
    mask: torch.Tensor


class Batch(NamedTuple):
    obs: torch.Tensor
    act: torch.Tensor
    rew: torch.Tensor
    next_obs: torch.Tensor
    terminated: torch.Tensor
    context: torch.Tensor
    window: Window | None = None
    next_window: Window | None = None
    index: torch.Tensor | None = None
    """Absolute step index of each sampled transition."""
    log_prob: torch.Tensor | None = None
    """Behaviour log-density of each stored action (the ``log_prob`` column)."""


class ReplayBuffer:
    """Ring buffer of ``capacity`` transitions on ``device``."""

    def __init__(
        self, capacity: int, obs_dim: int, act_dim: int, ctx_dim: int, device: torch.device | str
    ) -> None:
        self.capacity, self.obs_dim, self.act_dim, self.ctx_dim = capacity, obs_dim, act_dim, ctx_dim
        self.device = torch.device(device)
        o, a = obs_dim, act_dim
        self.sar_dim = o + a + 1
        self._cols = {
            "obs": slice(0, o),
            "act": slice(o, o + a),
            "rew": slice(o + a, o + a + 1),
            "next_obs": slice(o + a + 1, 2 * o + a + 1),
            "terminated": slice(2 * o + a + 1, 2 * o + a + 2),
            "context": slice(2 * o + a + 2, 2 * o + a + 2 + ctx_dim),
            "log_prob": slice(2 * o + a + 2 + ctx_dim, 2 * o + a + 3 + ctx_dim),
        }
        self.row_dim = 2 * o + a + 3 + ctx_dim
        self.data = torch.zeros(capacity, self.row_dim, device=self.device)
        self.ep_start = torch.zeros(capacity, dtype=torch.long, device=self.device)
        self.t = 0  # transitions ever added; absolute index of the next one
        self._row = np.zeros(self.row_dim, dtype=np.float32)

    def __len__(self) -> int:
        return min(self.t, self.capacity)

    def add(
        self,
        obs: np.ndarray,
        act: np.ndarray,
        rew: float,
        next_obs: np.ndarray,
        terminated: bool,
        context: np.ndarray,
        episode_start: int,
        log_prob: float = 0.0,
    ) -> None:
        """Append one transition; ``episode_start`` is the absolute index of its episode's first step,
        ``log_prob`` the behaviour policy's log-density of ``act``."""
        row, c = self._row, self._cols
        row[c["obs"]] = obs
        row[c["act"]] = act
        row[c["rew"]] = rew
        row[c["next_obs"]] = next_obs
        row[c["terminated"]] = float(terminated)
        row[c["context"]] = context
        row[c["log_prob"]] = log_prob
        i = self.t % self.capacity
        self.data[i] = torch.from_numpy(row).to(self.device, non_blocking=False)
        self.ep_start[i] = episode_start
        self.t += 1

    # -- sampling ----------------------------------------------------------------------------------------
    def sample_index(self, batch_size: int, newest: int | None = None) -> torch.Tensor:
        """Absolute indices of ``batch_size`` uniform draws, from the newest ``newest`` if given."""
        n = len(self) if newest is None else max(1, min(newest, len(self)))
        offset = torch.randint(0, n, (batch_size,), device=self.device)
        return self.t - n + offset

    def get(self, index: torch.Tensor, window: int = 0, prev: bool = True) -> Batch:
        """Transitions at absolute ``index``, with k=``window`` windows when ``window > 0`` (``o'_t``
        only, ``window = None``, when ``prev`` is false: BCPO's inner step needs no ``o_t``)."""
        rows = self.data.index_select(0, index % self.capacity)
        c = self._cols
        w = nw = None
        if window > 0:
            ep0 = self.ep_start.index_select(0, index % self.capacity)
            w = self._window(index, ep0, window) if prev else None
            nw = self._window(index + 1, ep0, window)
        return Batch(
            rows[:, c["obs"]],
            rows[:, c["act"]],
            rows[:, c["rew"]].squeeze(-1),
            rows[:, c["next_obs"]],
            rows[:, c["terminated"]].squeeze(-1),
            rows[:, c["context"]],
            w,
            nw,
            index,
            rows[:, c["log_prob"]].squeeze(-1),
        )

    def sample(self, batch_size: int, window: int = 0, newest: int | None = None,
               prev: bool = True) -> Batch:
        return self.get(self.sample_index(batch_size, newest), window, prev)

    def _window(self, end: torch.Tensor, ep0: torch.Tensor, k: int) -> Window:
        """Windows of steps ``[end - k, end)`` restricted to the episode starting at ``ep0``.

        ``o_t`` is ``_window(t, ...)`` and ``o'_t`` is ``_window(t + 1, ...)`` with the same episode start;
        steps before the episode start, or already overwritten in the ring, are masked out (zeros).
        """
        steps = end.unsqueeze(1) - k + torch.arange(k, device=self.device).unsqueeze(0)
        oldest = self.t - len(self)
        mask = (steps >= ep0.unsqueeze(1)) & (steps >= oldest)
        rows = self.data.index_select(0, (steps.clamp_min(0) % self.capacity).reshape(-1))
        sar = rows[:, : self.sar_dim].reshape(end.shape[0], k, self.sar_dim)
        return Window(sar * mask.unsqueeze(-1), mask)

    def column(self, name: str) -> slice:
        """Where field ``name`` (obs, act, rew, next_obs, terminated, context, log_prob) sits in a row."""
        return self._cols[name]

    def history(self, index: torch.Tensor, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Full rows of the ``n`` steps ending with each ``index`` (steps ``[index - n + 1, index]``),
        [B, n, row_dim], zeroed where masked, and the mask [B, n]: as ``_window``, steps before the
        episode start of ``index`` or already overwritten in the ring are masked."""
        ep0 = self.ep_start.index_select(0, index % self.capacity)
        steps = index.unsqueeze(1) - n + 1 + torch.arange(n, device=self.device).unsqueeze(0)
        mask = (steps >= ep0.unsqueeze(1)) & (steps >= self.t - len(self))
        rows = self.data.index_select(0, (steps.clamp_min(0) % self.capacity).reshape(-1))
        return rows.reshape(index.shape[0], n, self.row_dim) * mask.unsqueeze(-1), mask

    # -- persistence (checkpoints append rows; nothing is rewritten) --------------------------------------
    def export_rows(self, start: int) -> dict[str, torch.Tensor | int]:
        """Rows with absolute index in ``[max(start, oldest), t)`` as CPU tensors."""
        lo = max(start, self.t - len(self))
        idx = torch.arange(lo, self.t, device=self.device) % self.capacity
        return {
            "start": lo,
            "data": self.data.index_select(0, idx).cpu(),
            "ep_start": self.ep_start.index_select(0, idx).cpu(),
        }

    def import_rows(self, chunk: dict[str, torch.Tensor | int]) -> None:
        start = int(chunk["start"])  # type: ignore[arg-type]
        data = chunk["data"]
        assert isinstance(data, torch.Tensor) and start == self.t, "chunks must be imported in order"
        if data.shape[1] == self.row_dim - 1:  # a chunk saved before the log_prob column: log_prob 0
            data = torch.cat([data, data.new_zeros(data.shape[0], 1)], 1)
        n = data.shape[0]
        idx = torch.arange(start, start + n, device=self.device) % self.capacity
        self.data.index_copy_(0, idx, data.to(self.device))
        self.ep_start.index_copy_(0, idx, chunk["ep_start"].to(self.device))  # type: ignore[union-attr]
        self.t = start + n


class WindowTracker:
    """Rolling (s, a, r) windows of E live episodes, for acting (train: E=1; batched eval: E=n)."""

    def __init__(self, n: int, k: int, sar_dim: int, device: torch.device | str) -> None:
        self.k = k
        self.sar = torch.zeros(n, max(k, 1), sar_dim, device=device)
        self.mask = torch.zeros(n, max(k, 1), dtype=torch.bool, device=device)

    def reset(self, i: int | None = None) -> None:
        if i is None:
            self.sar.zero_()
            self.mask.zero_()
        else:
            self.sar[i].zero_()
            self.mask[i] = False

    def push(self, sar: torch.Tensor, rows: torch.Tensor | None = None) -> None:
        """Append one step ``sar`` [E or len(rows), sar_dim] to every (or the given) window."""
        if self.k == 0:
            return
        if rows is None:
            self.sar = torch.cat([self.sar[:, 1:], sar.unsqueeze(1)], 1)
            self.mask = torch.cat([self.mask[:, 1:], self.mask.new_ones(sar.shape[0], 1)], 1)
        else:
            self.sar[rows] = torch.cat([self.sar[rows, 1:], sar.unsqueeze(1)], 1)
            self.mask[rows] = torch.cat([self.mask[rows, 1:], self.mask.new_ones(len(rows), 1)], 1)

    def get(self, rows: torch.Tensor | None = None) -> Window:
        if rows is None:
            return Window(self.sar, self.mask)
        return Window(self.sar[rows], self.mask[rows])
