"""Env-steps/s of our SAC (the DR learner, paper protocol) against Stable-Baselines3's SAC, same process.

Both learners use Table 4's hyperparameters on Hopper-v5 with 500-step episodes and a kappa drawn per
episode for ours; throughput is measured over the learning phase only (after the 3,000 warm-up steps and
a 200-step burn-in), evaluation disabled for both.  Runs alternate ours/SB3 so background load hits both
alike; we report the ratio of medians.  Needs the ``bench`` extra: ``pip install -e '.[bench]'``.

    python benchmarks/sb3_compare.py --env hopper --steps 3000 --repeats 2
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time

import numpy as np
import torch

from bcpo_cli.experiment import make_run_config
from bcpo_cli.training import run

GYM_IDS = {"hopper": "Hopper-v5", "walker2d": "Walker2d-v5", "halfcheetah": "HalfCheetah-v5",
           "ant": "Ant-v5", "humanoid": "Humanoid-v5"}
WARMUP, BURN = 3000, 200


def ours(env: str, steps: int, seed: int) -> float:
    with tempfile.TemporaryDirectory() as d:
        url = f"sqlite:///{d}/bench.db"
        samples: list[tuple[float, int]] = []

        def progress(info: dict) -> None:
            samples.append((time.perf_counter(), info["step"]))

        cfg = make_run_config("dr", env, seed, WARMUP + BURN + steps,
                              {"eval": {"interval": 10**9, "episodes": 1, "splits": []}})
        # Progress fires every 1,000 steps; time from the first report after warm-up+burn-in.
        run(cfg, url, progress=progress)
    t = [(ts, s) for ts, s in samples if s >= WARMUP + BURN]
    (t0, s0), (t1, s1) = t[0], t[-1]
    return (s1 - s0) / (t1 - t0)


def sb3(env: str, steps: int, seed: int) -> float:
    import gymnasium as gym
    from stable_baselines3 import SAC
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

    e = gym.make(GYM_IDS[env], max_episode_steps=500)
    hidden = [256, 256, 256] if env in ("ant", "humanoid") else [256, 256]
    model = SAC("MlpPolicy", e, learning_rate=3e-4, buffer_size=500_000, learning_starts=WARMUP,
                batch_size=256, tau=0.005, gamma=0.99, train_freq=1, gradient_steps=1,
                ent_coef=0.1, target_update_interval=1, policy_kwargs={"net_arch": hidden},
                seed=seed, device="cpu", verbose=0)
    clock = Clock()
    model.learn(WARMUP + BURN + steps, callback=clock)
    return steps / (clock.t1 - clock.t0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="hopper", choices=sorted(GYM_IDS))
    p.add_argument("--steps", type=int, default=3000, help="timed learning steps per run")
    p.add_argument("--repeats", type=int, default=2)
    a = p.parse_args()
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, env {a.env}")
    mine, theirs = [], []
    for r in range(a.repeats):
        mine.append(ours(a.env, a.steps, r))
        theirs.append(sb3(a.env, a.steps, r))
        print(f"repeat {r}: ours {mine[-1]:.1f} sps, SB3 {theirs[-1]:.1f} sps, "
              f"ratio {mine[-1] / theirs[-1]:.2f}", flush=True)
    ratio = statistics.median(mine) / statistics.median(theirs)
    print(f"median: ours {np.median(mine):.1f} sps, SB3 {np.median(theirs):.1f} sps -> "
          f"ours/SB3 = {ratio:.2f}x")


if __name__ == "__main__":
    main()
