"""Batched evaluation rollouts (paper Table 4: 50 deterministic rollouts every 5,000 steps).

All rollouts of one evaluation step together: one policy forward per time step for every live episode,
then each env steps; finished episodes drop out.  Contexts are a stratified sample of the split (strata
midpoints of the continuous range, or the discrete set cycled), the same at every evaluation, and each
rollout's env seed depends only on (run seed, split, rollout index), so curves compare like with like.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from torch.overrides import TorchFunctionMode

from . import precision
from .algos.base import Agent, as_context, has_code
from .buffer import WindowTracker
from .envs import TaskSpec, make_env
from .seeding import derive_seed

SPLIT_CODES = {"train": 1, "test": 2, "stress": 3}
LATENT_MODES = ("shuffle", "prior", "zero")
"""How ``bcpo eval --latent`` replaces a coded agent's code (``LatentSwap``)."""
PRIOR_STREAM = 77
"""Seed stream of the ``prior`` mode's draws (beside the rollouts' own env seeds)."""


def split_code(split: str) -> int:
    """The seed stream of a split's rollouts: fixed codes for the standard splits, a stable hash of the
    label for custom ones (``bcpo eval --kappa ... --label NAME``)."""
    return SPLIT_CODES.get(split) or 1000 + zlib.crc32(split.encode()) % 1_000_000


class Rollout(NamedTuple):
    kappa: float
    """The rollout's kappa; on a task with dims, its first dim's scale (``context`` holds every dim's)."""
    context: np.ndarray
    episode_return: float
    length: int


def half_shift_donors(kappas: np.ndarray) -> np.ndarray:
    """For each rollout, the rollout whose code it acts on under ``--latent shuffle``: in κ order, the
    one half the list away (cyclically), so every donor's context is as far from the rollout's own as the
    split allows (about half its range: on the test range κ ± 1.0).  A stable sort keeps equal κ in
    rollout order; the donor's κ differs from the rollout's whenever no κ holds more than half the
    rollouts (always on the test range and the stress grid).  Points (a task with dims, rows of
    ``kappas``) are ordered by their first scale, then the next (lexicographically)."""
    k = np.asarray(kappas, dtype=float)
    n = len(k)
    order = (np.argsort(k, kind="stable") if k.ndim == 1
             else np.lexsort(k.T[::-1]))  # lexsort is stable; its last key is the primary one
    donors = np.empty(n, dtype=np.int64)
    donors[order] = order[(np.arange(n) + n // 2) % n]
    return donors


class LatentSwap:
    """What a coded agent (``algos.base.CodedAgent``) acts on instead of its own code, for the latent-use
    test (``bcpo eval --latent``): does the policy use its code at all?

    * ``shuffle``: rollout i acts on the code of rollout ``half_shift_donors(kappas)[i]``, computed from
      that rollout's own window and observation as it goes (a finished donor's last window stays);
    * ``prior``: one z ~ N(0, I) per episode, drawn from (run seed, split, ``PRIOR_STREAM``);
    * ``zero``: z = 0 (BCPO's and PEARL's prior mean; MSE's mid-range context estimate).

    The rollouts' env seeds and contexts stay those of the plain evaluation, so each rollout is paired
    with the one that acted on its own code."""

    def __init__(self, mode: str, kappas: np.ndarray, code_dim: int, seed: int, split: str,
                 device: torch.device) -> None:
        if mode not in LATENT_MODES:
            raise ValueError(f"latent mode {mode!r}; valid: {', '.join(LATENT_MODES)}")
        self.mode = mode
        self.donors = torch.as_tensor(half_shift_donors(kappas), device=device)
        g = torch.Generator().manual_seed(derive_seed(seed, split_code(split), PRIOR_STREAM))
        self.prior = torch.randn(len(kappas), code_dim, generator=g).to(device)

    def code(self, agent: Any, obs: torch.Tensor, tracker: WindowTracker, rows: torch.Tensor) -> torch.Tensor:
        """[len(rows), code_dim] codes for the live ``rows``; ``obs`` holds every rollout's newest
        observation [n, obs_dim] (finished ones' last)."""
        if self.mode == "zero":
            return torch.zeros(len(rows), self.prior.shape[1], device=obs.device)
        if self.mode == "prior":
            return self.prior[rows]
        d = self.donors[rows]
        return agent.code(obs[d], tracker.get(d))


class ActionScaler:
    """Map policy actions in [-1, 1] to the env's box."""

    def __init__(self, space: gym.spaces.Box) -> None:
        self.low = space.low.astype(np.float64)
        self.half = (space.high.astype(np.float64) - self.low) / 2.0

    def __call__(self, a: np.ndarray) -> np.ndarray:
        return self.low + (a + 1.0) * self.half


class EvalEnvs:
    """A pool of evaluation envs for one task, built once and reused across evaluations."""

    def __init__(self, task: str | TaskSpec, bodies: tuple[str, ...] | None, horizon: int) -> None:
        self.task, self.bodies, self.horizon = task, bodies, horizon
        self.envs: list[gym.Env] = []

    def take(self, n: int) -> list[gym.Env]:
        while len(self.envs) < n:
            self.envs.append(make_env(self.task, bodies=self.bodies, max_episode_steps=self.horizon))
        return self.envs[:n]


class RowInvariant(TorchFunctionMode):
    """Inside, every linear layer computes each row as its own ``[1, in] x [in, out]`` product (one
    ``baddbmm`` over the rows), so a rollout's actions do not depend on how many rollouts share its batch.

    BLAS picks its kernel, and with it the summation order, by batch size: on this CPU ``F.linear``
    rounds differently for 1-10 rows than for more, and a chaotic MuJoCo rollout turns a last-bit
    difference into a different return.  With this, one rollout at a time and all 50 together give the
    same returns, bit for bit (``tests/test_contract.py``), at about 3x the cost of the policy forward,
    which is small against the env steps.  Row-wise ops (activations, LayerNorm) are batch-invariant.
    """

    def __torch_function__(self, func, types, args=(), kwargs=None):  # type: ignore[no-untyped-def]
        kwargs = kwargs or {}
        if func is F.linear or func is torch._C._nn.linear:
            x, w = args[0], args[1]
            b = args[2] if len(args) > 2 else kwargs.get("bias")
            rows = x.reshape(-1, 1, x.shape[-1])
            wt = w.t().unsqueeze(0).expand(rows.shape[0], -1, -1)
            out = (torch.bmm(rows, wt) if b is None
                   else torch.baddbmm(b.view(1, 1, -1).expand(rows.shape[0], 1, -1), rows, wt))
            return out.reshape(*x.shape[:-1], w.shape[0])
        return func(*args, **kwargs)


@torch.no_grad()
def evaluate(
    agent: Agent, pool: EvalEnvs, kappas: np.ndarray, seed: int, split: str,
    device: torch.device, on_done: Callable[[int], None] | None = None, first_index: int = 0,
    latent: str | None = None,
) -> list[Rollout]:
    """Roll out ``len(kappas)`` deterministic episodes together; ``on_done(n)`` hears of episodes as
    they finish (progress bars).  Rollout ``i`` is the split's rollout ``first_index + i`` (its env
    seed), so rollouts done one at a time reproduce a batched evaluation exactly.  ``latent`` (a
    ``LATENT_MODES`` name, coded agents only) replaces the agent's code (``LatentSwap``); a shuffle's
    donors are within this batch."""
    envs = pool.take(len(kappas))
    scale = ActionScaler(envs[0].action_space)
    n = len(kappas)
    obs = []
    for i, (env, k) in enumerate(zip(envs, kappas, strict=True)):
        env.set_kappa(as_context(k))
        o, _ = env.reset(seed=derive_seed(seed, split_code(split), first_index + i))
        obs.append(o)
    obs_np = np.stack(obs).astype(np.float32)
    returns = np.zeros(n)
    lengths = np.zeros(n, dtype=np.int64)
    live = np.ones(n, dtype=bool)
    act_dim = envs[0].action_space.shape[0]
    tracker = WindowTracker(n, agent.window, obs_np.shape[1] + act_dim + 1, device)
    swap = None
    if latent is not None:
        if not has_code(agent):
            raise ValueError(f"{type(agent).__name__} has no code to replace (--latent)")
        swap = LatentSwap(latent, kappas, agent.code_dim, seed, split, device)  # type: ignore[attr-defined]
    while live.any():
        idx = np.flatnonzero(live)
        rows = torch.as_tensor(idx, device=device)
        o = torch.as_tensor(obs_np[idx], device=device)
        window = tracker.get(rows) if agent.window else None
        with RowInvariant(), precision.full():  # float32 in every mode: batch-invariant rows
            if swap is None:
                a = agent.act(o, window, True)
            else:
                z = swap.code(agent, torch.as_tensor(obs_np, device=device), tracker, rows)
                a = agent.act_on_code(o, z, True)  # type: ignore[attr-defined]
            a = a.cpu().numpy().astype(np.float64)
        rew = np.zeros(len(idx), dtype=np.float32)
        finished = 0
        for j, i in enumerate(idx):
            nxt, r, term, trunc, _ = envs[i].step(scale(a[j]))
            returns[i] += r
            lengths[i] += 1
            rew[j] = r
            obs_np[i] = nxt
            if term or trunc:
                live[i] = False
                finished += 1
        if finished and on_done is not None:
            on_done(finished)
        if agent.window:
            sar = torch.cat(
                [o, torch.as_tensor(a, dtype=torch.float32, device=device),
                 torch.as_tensor(rew, device=device).unsqueeze(1)], 1
            )
            tracker.push(sar, rows)
    return [
        Rollout(float(np.ravel(k)[0]), np.asarray(env.context), float(ret), int(ln))
        for k, env, ret, ln in zip(kappas, envs, returns, lengths, strict=True)
    ]
