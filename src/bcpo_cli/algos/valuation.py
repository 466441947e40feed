"""Value signals for the value-guided curricula (SPaCE, SPDRL), shared so both estimate V the same way.

The originals read V(s0) of the *instance* from the learner's value head: SPaCE (Eimer et al. 2021) resets
to each instance and evaluates V(s0); SPDL (Klink et al. 2020) evaluates V(s0, c) of a context-conditioned
learner, or uses the discounted return of the episode.  Here the policy and critic see the state only and
s0 does not depend on kappa, so the critic's ``V(s0) = min_i Q_i(s0, pi(s0))`` is (nearly) the same number
for every instance: a curriculum built on it alone is degenerate.  These helpers give instance-dependent
estimates of the same quantity, V^pi(s0; kappa) with the SAC discount:

* ``critic_value``: ``min_i Q_i(s, tanh(mean_pi(s)))``, the twin-Q minimum at the policy's (mean) action
  (the soft entropy term is left out, as in the issue text);
* ``episode_value``: the episode's discounted return ``sum_t gamma^t r_t``, plus ``gamma^L V(s_L)`` when it
  was truncated rather than terminated (a Monte-Carlo sample of V^pi(s0; kappa) for the behaviour policy);
* ``probe_values``: one deterministic H-step rollout per instance from a fixed reset,
  ``sum_{t<H} gamma^t r_t + gamma^H V(s_H)`` (0 after a termination): an n-step critic estimate that sees
  the instance through its dynamics; H = 0 is exactly the original's critic V(s0).
"""

from __future__ import annotations

from collections.abc import Sequence

import gymnasium as gym
import numpy as np
import torch

from ..buffer import ReplayBuffer
from ..sac import SAC
from .base import as_context


@torch.no_grad()
def critic_value(sac: SAC, obs: torch.Tensor) -> torch.Tensor:
    """``min_i Q_i(s, pi_det(s))`` for a batch of observations [B, obs_dim] -> [B]."""
    a = sac.actor.act(obs, True)
    return sac.critic(obs, a).min(0).values


@torch.no_grad()
def episode_value(sac: SAC, buffer: ReplayBuffer, length: int, gamma: float) -> float:
    """Discounted return of the episode that just ended (the newest ``length`` rows of ``buffer``),
    bootstrapped with ``critic_value`` at its last next-state if it was truncated."""
    idx = torch.arange(buffer.t - length, buffer.t, device=buffer.device)
    b = buffer.get(idx)
    disc = gamma ** torch.arange(length, dtype=b.rew.dtype, device=b.rew.device)
    v = float((disc * b.rew).sum())
    if float(b.terminated[-1]) == 0.0:
        v += gamma**length * float(critic_value(sac, b.next_obs[-1:])[0])
    return v


@torch.no_grad()
def probe_values(
    sac: SAC, envs: Sequence[gym.Env], kappas: Sequence[float], seeds: Sequence[int], steps: int,
    gamma: float, device: torch.device,
) -> np.ndarray:
    """The values of ``probe_rollouts`` (without its step count)."""
    return probe_rollouts(sac, envs, kappas, seeds, steps, gamma, device)[0]


@torch.no_grad()
def probe_rollouts(
    sac: SAC, envs: Sequence[gym.Env], kappas: Sequence[float], seeds: Sequence[int], steps: int,
    gamma: float, device: torch.device,
) -> tuple[np.ndarray, int]:
    """One batched deterministic rollout of at most ``steps`` steps per (env, kappa, seed); see module doc.
    Returns the values and the number of env steps taken (all instances together).

    Uses no global RNG (mean actions, seeded resets), so it does not perturb training.
    """
    n = len(envs)
    obs = []
    for env, k, s in zip(envs, kappas, seeds, strict=True):
        env.set_kappa(as_context(k))
        obs.append(env.reset(seed=int(s))[0])
    obs_np = np.stack(obs).astype(np.float32)
    space = envs[0].action_space
    low = space.low.astype(np.float64)
    half = (space.high.astype(np.float64) - low) / 2.0
    ret = np.zeros(n)
    disc = np.ones(n)
    live = np.ones(n, dtype=bool)  # still accumulating rewards
    taken = 0
    boot = np.ones(n, dtype=bool)  # bootstrap at the end (not terminated)
    for _ in range(steps):
        idx = np.flatnonzero(live)
        if idx.size == 0:
            break
        a = sac.actor.act(torch.as_tensor(obs_np[idx], device=device), True).cpu().numpy()
        taken += idx.size
        for j, i in enumerate(idx):
            o, r, term, trunc, _ = envs[i].step(low + (a[j].astype(np.float64) + 1.0) * half)
            ret[i] += disc[i] * float(r)
            disc[i] *= gamma
            obs_np[i] = o
            if term or trunc:
                live[i] = False
                boot[i] = not term
    if boot.any():
        v = critic_value(sac, torch.as_tensor(obs_np, device=device)).cpu().numpy().astype(np.float64)
        ret += np.where(boot, disc * v, 0.0)
    return ret, taken
