"""Speed measurements behind ``bcpo bench`` (issue 11): ratios against a yardstick measured in the same
invocation, never bare times.

* **Training throughput**: our training loop (``training.run``, the paper protocol of Table 4, evaluation
  off) against Stable-Baselines3's SAC with the same hyperparameters, alternating repeats so that
  background load hits both alike; env-steps/s over the learning phase only (after the 3,000-step warm-up
  and a 1,000-step burn-in).  SB3 is the ``bench`` extra.
* **Arithmetic efficiency**: the update loop's FLOPs (counted by ``torch.utils.flop_counter`` over one
  cycle of ``agent.update`` calls and the episode-end hook, i.e. BCPO's inner steps at its default
  ``enc_ratio``) divided by its time, next to a 256x256x256 float32 matmul measured with the same threads.
* **Batched evaluation** against one rollout at a time, with the same seeds: returns must be identical.
* **Precision**: every figure of ours per ``config.PRECISIONS`` mode (``--precision``), in the same
  alternation; SBX (``sbx-rl``, SB3 in JAX) as a second yardstick where it is installed.
* **Seeds**: ``N`` seeds through the local executor (what ``bcpo train --seeds N`` runs) against N times
  SB3's measured wall time for one run (SB3 trains them in turn).
"""

from __future__ import annotations

import statistics
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from .algos import ALGOS
from .algos.base import EpisodeInfo
from .buffer import ReplayBuffer
from .config import RunConfig
from .envs import TASKS
from .envs.mujoco_mass import model_warnings
from .evaluation import EvalEnvs, evaluate
from .experiment import make_run_config
from .precision import apply as apply_precision

GYM_IDS = {"hopper": "Hopper-v5", "walker2d": "Walker2d-v5", "halfcheetah": "HalfCheetah-v5",
           "ant": "Ant-v5", "humanoid": "Humanoid-v5"}
WARMUP = 3000
"""Table 4's warm-up (uniform random actions, no updates), for both learners."""
BURN = 1000
"""Learning steps left out of the timed window (the first log step of ours; SB3 the same)."""
NO_EVAL = {"eval": {"interval": 10**8, "episodes": 1, "splits": []}}  # the largest interval a setting takes

def bench_config(algo: str, env: str, seed: int, timed_steps: int, precision: str = "fp32") -> RunConfig:
    return make_run_config(algo, env, seed, WARMUP + BURN + timed_steps,
                           NO_EVAL | {"run": {"precision": precision}})


# -- training throughput ---------------------------------------------------------------------------------
def ours_throughput(algo: str, env: str, timed_steps: int, seed: int, device: str,
                    threads: int, precision: str = "fp32") -> tuple[float, float]:
    """(env-steps/s over the timed window, wall seconds of the whole run) of one run of ours at
    ``precision`` (config.PRECISIONS)."""
    from .training import run

    samples: list[tuple[float, int]] = []

    def progress(info: dict[str, Any]) -> None:
        samples.append((time.perf_counter(), int(info["step"])))

    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        r = run(bench_config(algo, env, seed, timed_steps, precision), f"sqlite:///{d}/bench.db",
                device=device, progress=progress, threads=threads)
        wall = time.perf_counter() - t0
    if r.status != "COMPLETED":
        raise RuntimeError(f"benchmark run ended {r.status}: {r.detail}")
    timed = [(t, s) for t, s in samples if s >= WARMUP + BURN]
    (ta, sa), (tb, sb) = timed[0], timed[-1]
    return (sb - sa) / (tb - ta), wall


def sb3_throughput(env: str, timed_steps: int, seed: int, device: str,
                   threads: int) -> tuple[float, float]:
    """(env-steps/s over the same window, wall seconds) of SB3's SAC with Table 4's settings."""
    from stable_baselines3 import SAC

    return _sb_throughput(SAC, env, timed_steps, seed, threads, device=device, target_update_interval=1)


def sbx_throughput(env: str, timed_steps: int, seed: int, threads: int) -> tuple[float, float]:
    """The same for SBX (``sbx-rl``: Stable-Baselines3 in JAX, its whole gradient step one XLA program),
    the fastest peer we know of: Table 4's settings, timed exactly as SB3 (JAX on the CPU; its compile time
    falls in the warm-up and burn-in, outside the timed window)."""
    from sbx import SAC

    return _sb_throughput(SAC, env, timed_steps, seed, threads)


def _sb_throughput(sac: Any, env: str, timed_steps: int, seed: int, threads: int,
                   **extra: Any) -> tuple[float, float]:
    """One SAC run of a Stable-Baselines3-style library ``sac`` with Table 4's settings: (env-steps/s
    after the warm-up and burn-in, wall seconds)."""
    import gymnasium as gym
    from stable_baselines3.common.callbacks import BaseCallback

    class Clock(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.t0 = self.t1 = 0.0

        def _on_step(self) -> bool:
            if self.num_timesteps == WARMUP + BURN:
                self.t0 = time.perf_counter()
            self.t1 = time.perf_counter()
            return True

    torch.set_num_threads(threads)
    with model_warnings():  # no MUJOCO_LOG.TXT for gymnasium's HalfCheetah (envs.mujoco_mass)
        e = gym.make(GYM_IDS[env], max_episode_steps=500)
    model = sac("MlpPolicy", e, learning_rate=3e-4, buffer_size=500_000, learning_starts=WARMUP,
                batch_size=256, tau=0.005, gamma=0.99, train_freq=1, gradient_steps=1, ent_coef=0.1,
                policy_kwargs={"net_arch": list(TASKS[env].hidden)}, seed=seed, verbose=0, **extra)
    clock = Clock()
    t0 = time.perf_counter()
    model.learn(WARMUP + BURN + timed_steps, callback=clock)
    wall = time.perf_counter() - t0
    e.close()
    return timed_steps / (clock.t1 - clock.t0), wall


# -- FLOPs ---------------------------------------------------------------------------------------------
def _filled_agent(algo: str, env: str, device: str, n: int = 6000) -> tuple[Any, ReplayBuffer]:
    """An agent and a buffer of ``n`` random transitions over 4 contexts in 200-step episodes."""
    task = TASKS[env]
    cfg = make_run_config(algo, env, 0, 10**7, NO_EVAL | {"sac": {"warmup_steps": 0}})
    agent = ALGOS[algo].build(cfg, task, torch.device(device))
    buf = ReplayBuffer(n, task.obs_dim, task.act_dim, task.context_dim, device)
    rng = np.random.default_rng(0)
    for i in range(n):
        kappa = float(rng.choice(agent.train_set.values or (0.75, 1.25, 1.75, 2.25)))
        buf.add(rng.normal(size=task.obs_dim), rng.uniform(-1, 1, task.act_dim), rng.normal(),
                rng.normal(size=task.obs_dim), False, np.full(task.context_dim, kappa), (i // 200) * 200)
    return agent, buf


@dataclass(frozen=True)
class UpdateSpeed:
    algo: str
    flop_per_step: float
    """FLOPs per env step of learning (one SAC update, plus the inner steps it buys)."""
    steps_per_s: float

    @property
    def gflops(self) -> float:
        return self.flop_per_step * self.steps_per_s / 1e9


def update_speed(algo: str, env: str, device: str, seconds: float = 6.0, episode: int = 100,
                 precision: str = "fp32") -> UpdateSpeed:
    """The update loop alone (no env): cycles of ``episode`` updates and one episode-end hook, at
    ``precision``."""
    torch.set_flush_denormal(True)  # as training.Trainer does
    apply_precision(precision)
    agent, buf = _filled_agent(algo, env, device)
    kappa = float(agent.train_set.values[0] if agent.train_set.values else 1.0)
    info = EpisodeInfo(kappa, 0.0, episode, 1000, np.zeros(TASKS[env].obs_dim))

    def cycle() -> None:
        for _ in range(episode):
            agent.update(buf, 1000)
        agent.on_episode_end(info, buf)

    cycle()  # first call: BCPO's encoder pre-training, lazy allocations
    with FlopCounterMode(display=False) as fc:
        cycle()
    flop = fc.get_total_flops() / episode
    _sync(device)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        cycle()
        n += 1
    _sync(device)
    speed = UpdateSpeed(algo, flop, n * episode / (time.perf_counter() - t0))
    apply_precision("fp32")
    return speed


def matmul_gflops(device: str, n: int = 256, windows: int = 5, seconds: float = 0.4) -> float:
    """Best of ``windows`` timed windows of an n x n x n float32 matmul (the best is the machine's rate;
    lower windows are other load or clock ramp-up)."""
    a, b = torch.randn(n, n, device=device), torch.randn(n, n, device=device)
    out = torch.empty(n, n, device=device)
    for _ in range(200):
        torch.mm(a, b, out=out)
    best = 0.0
    for _ in range(windows):
        _sync(device)
        k, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            for _ in range(50):
                torch.mm(a, b, out=out)
            k += 50
        _sync(device)
        best = max(best, 2 * n**3 * k / (time.perf_counter() - t0) / 1e9)
    return best


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


# -- evaluation --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class EvalSpeed:
    episodes: int
    batched_s: float
    sequential_s: float
    identical: bool
    env_share: float
    """Share of the batched time spent inside ``env.step`` (the part batching cannot shorten)."""

    @property
    def ratio(self) -> float:
        return self.sequential_s / self.batched_s


def eval_speed(algo: str, env: str, device: str, episodes: int, horizon: int) -> EvalSpeed:
    """``episodes`` deterministic rollouts batched (one policy forward per step for all) against one
    rollout at a time with the same contexts and env seeds."""
    task = TASKS[env]
    cfg = make_run_config(algo, env, 0, 10**6, NO_EVAL | {"env": {"max_episode_steps": horizon}})
    agent = ALGOS[algo].build(cfg, task, torch.device(device))
    pool = EvalEnvs(env, None, horizon)
    kappas = agent.train_set.stratified(episodes)
    pool.take(episodes)
    dev = torch.device(device)
    # Warm both paths up on everything they will touch (each env's first reset and step, the batch
    # shapes): a first call timed cold counted that set-up in whichever path ran first (0.1x, then 2.2x).
    evaluate(agent, pool, kappas, 0, "test", dev)
    evaluate(agent, pool, kappas[:1], 0, "test", dev)

    env_time = [0.0]
    real_steps = [e.step for e in pool.envs]

    def timed(i: int) -> Callable[..., Any]:
        def step(a: Any) -> Any:
            t = time.perf_counter()
            out = real_steps[i](a)
            env_time[0] += time.perf_counter() - t
            return out
        return step

    for i, e in enumerate(pool.envs):
        e.step = timed(i)  # type: ignore[method-assign]
    t0 = time.perf_counter()
    batched = evaluate(agent, pool, kappas, 0, "test", dev)
    t_batched = time.perf_counter() - t0
    env_share = env_time[0] / t_batched
    t0 = time.perf_counter()
    seq = [evaluate(agent, pool, kappas[i:i + 1], 0, "test", dev, first_index=i)[0]
           for i in range(episodes)]
    t_seq = time.perf_counter() - t0
    for i, e in enumerate(pool.envs):
        e.step = real_steps[i]  # type: ignore[method-assign]
    same = all(a.episode_return == b.episode_return and a.length == b.length
               for a, b in zip(batched, seq, strict=True))
    return EvalSpeed(episodes, t_batched, t_seq, same, env_share)


# -- seeds ---------------------------------------------------------------------------------------------
def seeds_wall(algo: str, env: str, seeds: int, timed_steps: int, device: str,
               threads: int | None) -> float:
    """Wall seconds of ``seeds`` runs through the local executor, as ``bcpo train --seeds N`` runs them
    (workers = min(N, cores), threads shared unless fixed)."""
    from .executor import default_workers, run_local
    from .store import ResultStore

    cfgs = [bench_config(algo, env, s, timed_steps) for s in range(seeds)]
    with tempfile.TemporaryDirectory() as d:
        url = f"sqlite:///{Path(d) / 'seeds.db'}"
        t0 = time.perf_counter()
        ResultStore(url).close()  # create and migrate once, as `bcpo train` does before its workers
        res = run_local(cfgs, url, device, default_workers(seeds), None, None,
                        artifacts=Path(d) / "artifacts", threads=threads)
        wall = time.perf_counter() - t0
    bad = [r for r in res if r.status != "COMPLETED"]
    if bad:
        raise RuntimeError(f"benchmark seed run ended {bad[0].status}: {bad[0].detail}")
    return wall


# -- the whole benchmark -------------------------------------------------------------------------------
@dataclass
class BenchResult:
    ours: dict[str, list[float]] = field(default_factory=dict)
    """env-steps/s per precision mode."""
    sb3: list[float] = field(default_factory=list)
    sb3_wall: list[float] = field(default_factory=list)
    sbx: list[float] = field(default_factory=list)

    def ratio(self, mode: str = "fp32", against: str = "sb3") -> float:
        """Median of ours at ``mode`` over the median of the yardstick (``sb3`` or ``sbx``)."""
        return statistics.median(self.ours[mode]) / statistics.median(getattr(self, against))


def median_spread(xs: list[float]) -> str:
    m = statistics.median(xs)
    return f"{m:.1f} [{min(xs):.1f}..{max(xs):.1f}]"


def gflop_line(u: UpdateSpeed) -> str:
    return (f"{u.algo}: {u.flop_per_step / 1e9:.2f} GFLOP per env step, {u.steps_per_s:.1f} steps/s "
            f"-> {u.gflops:.0f} GFLOP/s")
