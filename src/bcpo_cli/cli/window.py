"""``bcpo window --env E``: choose the context window k by the paper's own procedure (Remark 4.2,
Assumption 4.1, Corollary 4.1).

Fill a replay buffer with random-policy episodes of every discrete training context (the warm-up's data),
then for k = 1, 2, ... estimate the window's Bayes error P_e(O_k) by the held-out error of a small MLP
probe on the raw windows o'_t of the last k transitions (``ib.window_probe_error``; a finite probe
upper-bounds the Bayes error, so the answer is conservative), and stop at the first k with
P_e <= delta.  For each k it prints the error, the Fano lower bound on I(C; O_k),
``(1 - P_e) log N - log 2`` (Lemma 4.3), and Corollary 4.1's bound on the processing gap,
``h_2(P_e) + P_e log(N - 1)``.  The project's k = 10 (Sec. 7.1) is the paper's; this command checks it.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import typer

from ..buffer import ReplayBuffer
from ..encoders import flatten_window
from ..envs import TASKS, TaskError, TaskSpec, make_env, resolve_task
from ..ib import fano_threshold, processing_gap_bound, window_probe_error
from ..limits import MAX_EPISODES
from .common import bad_input


def random_buffer(env: str | TaskSpec, episodes: int, horizon: int, seed: int) -> ReplayBuffer:
    """``episodes`` uniform-random-action episodes per discrete training context."""
    task = resolve_task(env)
    contexts = task.discrete_points if task.dims else task.discrete_train
    buf = ReplayBuffer(episodes * len(contexts) * horizon + 1, task.obs_dim, task.act_dim,
                       task.context_dim, "cpu")
    rng = np.random.default_rng(seed)
    e = make_env(task, max_episode_steps=horizon)
    n = 0
    for _ in range(episodes):
        for kappa in contexts:
            e.set_kappa(kappa)
            obs, _ = e.reset(seed=seed * 100_003 + n)
            n += 1
            start, done = buf.t, False
            while not done:
                a = rng.uniform(-1.0, 1.0, task.act_dim)
                nxt, r, term, trunc, _ = e.step(e.action_space.low + (a + 1.0) * 0.5 * (
                    e.action_space.high - e.action_space.low))
                buf.add(obs, a, r, nxt, term, e.context, start)
                obs, done = nxt, term or trunc
    return buf


def window(
    env: str = typer.Option(..., "--env", help=f"Task: {', '.join(TASKS)} or a task file (.toml)."),
    delta: float = typer.Option(0.1, "--delta", help="Target Bayes error of the window (Assumption 4.1)."),
    max_k: int = typer.Option(20, "--max-k", help="Largest window to try."),
    episodes: int = typer.Option(6, "--episodes", help="Random-policy episodes per training context."),
    horizon: int = typer.Option(100, "--horizon", help="Steps per random episode."),
    per_context: int = typer.Option(256, "--per-context", help="Probe windows per context."),
    seed: int = typer.Option(0, "--seed", help="Seed of the random policy, resets and probe."),
) -> None:
    """Grow the window k until a probe's error on random-policy windows is <= delta (Remark 4.2)."""
    try:
        task = resolve_task(env)
    except TaskError as e:
        bad_input(str(e))
    if not (0 < delta < 1 and 1 <= max_k <= 1_000 and 1 <= episodes <= MAX_EPISODES
            and 2 <= horizon <= 100_000 and 4 <= per_context <= 100_000):
        bad_input(f"need 0 < delta < 1, 1 <= max_k <= 1,000, 1 <= episodes <= {MAX_EPISODES:,}, "
                  "2 <= horizon <= 100,000, 4 <= per_context <= 100,000")
    torch.manual_seed(seed)
    buf = random_buffer(task, episodes, horizon, seed)
    context = buf.get(torch.arange(buf.t)).context
    if task.dims:  # the context is the point itself: its label is the nearest discrete point
        points = torch.as_tensor(task.discrete_points, dtype=torch.float32)
        n = len(points)
        labels = torch.cdist(context, points).argmin(1)
    else:
        values = torch.as_tensor(task.discrete_train, dtype=torch.float32)
        n = len(values)
        kappa = context[:, 0] / float(make_env(task).context[0])
        labels = (kappa.unsqueeze(1) - values).abs().argmin(1)
    g = torch.Generator().manual_seed(seed)
    idx = torch.cat([torch.nonzero(labels == c).squeeze(1)[
        torch.randperm(int((labels == c).sum()), generator=g)[:per_context]] for c in range(n)])
    idx = idx[torch.randperm(idx.numel(), generator=g)]
    typer.echo(f"{task.name}: {n} contexts, {buf.t} random-policy steps, {idx.numel()} probe windows, "
               f"delta = {delta}, H(C) = log {n} = {math.log(n):.3f} nats")
    typer.echo(f"{'k':>3} {'P_e(O)':>8} {'I(C;O) >=':>10} {'gap <=':>8}")
    chosen = None
    for k in range(1, max_k + 1):
        w = buf.get(idx, window=k).next_window
        assert w is not None
        err = window_probe_error(flatten_window(w), labels[idx], n, seed=seed)
        typer.echo(f"{k:>3} {err:>8.3f} {fano_threshold(err, n):>10.3f} "
                   f"{processing_gap_bound(err, n):>8.3f}")
        if err <= delta:
            chosen = (k, err)
            break
    if chosen is None:
        typer.echo(f"no k <= {max_k} reaches P_e <= {delta}")
        raise typer.Exit(1)
    k, err = chosen
    typer.echo(f"k = {k}: P_e = {err:.3f} <= {delta}; Fano: I(C; O) >= {fano_threshold(err, n):.3f} "
               f"nats, processing gap <= {processing_gap_bound(err, n):.3f} nats")
