"""Batched evaluation rollouts (paper Table 4: 50 deterministic rollouts every 5,000 steps).

All rollouts of one evaluation step together: one policy forward per time step for every live episode,
then each env steps; finished episodes drop out.  Contexts are a stratified sample of the split (strata
midpoints of the continuous range, or the discrete set cycled), the same at every evaluation, and each
rollout's env seed depends only on (run seed, split, rollout index), so curves compare like with like.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable
from typing import NamedTuple

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from torch.overrides import TorchFunctionMode

from .algos.base import Agent
from .buffer import WindowTracker
from .envs import TaskSpec, make_env
from .seeding import derive_seed

SPLIT_CODES = {"train": 1, "test": 2, "stress": 3}


def split_code(split: str) -> int:
    """The seed stream of a split's rollouts: fixed codes for the standard splits, a stable hash of the
    label for custom ones (``bcpo eval --kappa ... --label NAME``)."""
    return SPLIT_CODES.get(split) or 1000 + zlib.crc32(split.encode()) % 1_000_000


class Rollout(NamedTuple):
    kappa: float
    context: np.ndarray
    episode_return: float
    length: int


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
) -> list[Rollout]:
    """Roll out ``len(kappas)`` deterministic episodes together; ``on_done(n)`` hears of episodes as
    they finish (progress bars).  Rollout ``i`` is the split's rollout ``first_index + i`` (its env
    seed), so rollouts done one at a time reproduce a batched evaluation exactly."""
    envs = pool.take(len(kappas))
    scale = ActionScaler(envs[0].action_space)
    n = len(kappas)
    obs = []
    for i, (env, k) in enumerate(zip(envs, kappas, strict=True)):
        env.set_kappa(float(k))
        o, _ = env.reset(seed=derive_seed(seed, split_code(split), first_index + i))
        obs.append(o)
    obs_np = np.stack(obs).astype(np.float32)
    returns = np.zeros(n)
    lengths = np.zeros(n, dtype=np.int64)
    live = np.ones(n, dtype=bool)
    act_dim = envs[0].action_space.shape[0]
    tracker = WindowTracker(n, agent.window, obs_np.shape[1] + act_dim + 1, device)
    while live.any():
        idx = np.flatnonzero(live)
        rows = torch.as_tensor(idx, device=device)
        o = torch.as_tensor(obs_np[idx], device=device)
        window = tracker.get(rows) if agent.window else None
        with RowInvariant():
            a = agent.act(o, window, True).cpu().numpy().astype(np.float64)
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
        Rollout(float(k), np.asarray(env.context), float(ret), int(ln))
        for k, env, ret, ln in zip(kappas, envs, returns, lengths, strict=True)
    ]
