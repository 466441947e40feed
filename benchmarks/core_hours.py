"""Per-step CPU rates of each (algorithm, task), measured in short runs (one thread, process CPU time),
written to the rates file that ``bcpo_cli.cost`` reads (``bcpo train``'s estimate line, ``bcpo sweep show
--estimate``).

For each (algorithm, task): paper defaults (Table 4), ``--warmup`` random steps, then ``--updates`` env steps
with one SAC update each, timed in *process CPU time* (so a busy shared machine inflates it far less than
wall-clock time), then one full evaluation (50 rollouts on each of the train and test splits).  Measured:

* ``cpu_s_per_warmup_step``: an env step with a uniform random action and no update;
* ``cpu_s_per_update_step``: an env step, an action and one SAC update (with whatever the algorithm does at
  episode ends), *without* BCPO's encoder steps, diagnostics and snapshots, which are timed apart:
* ``cpu_s_per_encoder_step`` (BCPO): one inner IB step (pre-training and inner phases alike).  BCPO takes
  ``ceil(enc_ratio * N_rl)`` of them per episode (``BCPOConfig.enc_ratio``), so its cost per training step
  is ``cpu_s_per_update_step + enc_ratio * cpu_s_per_encoder_step``; measured at ``--enc-ratio`` (cheaper
  than the default 20; the per-step cost does not depend on it) and re-scaled by ``bcpo_cli.cost``;
* ``cpu_s_per_diagnostic`` (BCPO): one gap diagnostic (every evaluation interval by default);
* ``cpu_s_per_eval_env_step``: an evaluation's CPU time over its rollouts' env steps; the cost model charges
  evaluations at full-length (500-step) episodes, as a trained policy runs them (an untrained one falls
  early, so ``cpu_s_per_evaluation_untrained`` is a lower bound).

It is an extrapolation: the replay buffer is nearly empty (sampling cost grows little with its size).  Each
entry records the date, the CPU model (``lscpu``), the torch threads, the load average before and after
its measurement, and the machine's one-thread matrix-product speed (``cost.gemm_gflops`` in CPU time,
before and after, averaged), by which ``bcpo_cli.cost`` scales the rates to another machine.  A new
measurement of the same (algorithm, task) replaces the old entry.

    python benchmarks/core_hours.py --algos dr bcpo --envs cartpole hopper walker2d halfcheetah ant humanoid
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import subprocess
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from bcpo_cli.cost import RATES_FILE, cpu_model, gemm_gflops
from bcpo_cli.experiment import make_run_config
from bcpo_cli.store import ResultStore
from bcpo_cli.training import Trainer, register

TIMED_APART = ("_inner", "diagnose", "snapshot")
"""BCPO's methods whose CPU time is measured on its own (not part of the per-update-step cost)."""


def git_commit() -> str | None:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              check=True, cwd=Path(__file__).parent).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def measure(algo: str, env: str, warmup: int, updates: int, enc_ratio: float, tmp: Path,
            precision: str = "fp32") -> dict[str, Any]:
    load_before = [round(x, 2) for x in os.getloadavg()]
    gemm_before = gemm_gflops(cpu_time=True)
    over: dict[str, dict[str, Any]] = {"sac": {"warmup_steps": warmup}, "eval": {"interval": 10**8},
                                       "run": {"precision": precision}}
    if algo == "bcpo":
        over["algo"] = {"enc_ratio": enc_ratio, "n_pretrain": 200}
    cfg = make_run_config(algo, env, 0, warmup + updates, over)
    store = ResultStore(f"sqlite:///{tmp / f'{algo}-{env}.db'}")
    rid, _ = register(cfg, store, "cpu")
    tr = Trainer(cfg, store, rid, tmp / cfg.config_hash(), torch.device("cpu"), None)
    agent = tr.agent
    marks: dict[str, float] = {"t0": time.process_time()}
    apart = dict.fromkeys(TIMED_APART, 0.0)

    def timed(name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def wrapper(*a: Any, **k: Any) -> Any:
            t = time.process_time()
            try:
                return fn(*a, **k)
            finally:
                apart[name] += time.process_time() - t
        return wrapper

    for name in TIMED_APART:
        if hasattr(agent, name):
            setattr(agent, name, timed(name, getattr(agent, name)))
    real_update = agent.update

    def update(buf: Any, step: int) -> Any:
        marks.setdefault("first_update", time.process_time())
        return real_update(buf, step)

    agent.update = update  # type: ignore[method-assign]
    real_eval = tr._evaluate
    tr._evaluate = lambda: None  # type: ignore[method-assign]
    enc0 = getattr(agent, "enc_steps", 0)
    tr._loop()
    t_end = time.process_time()
    enc_steps = getattr(agent, "enc_steps", 0) - enc0
    loop_apart = sum(apart.values())
    t0 = time.process_time()
    real_eval()
    t_eval = time.process_time() - t0
    eval_steps = sum(e["length"] for e in store.evaluations(rid))
    row: dict[str, Any] = {"algo": algo, "env": env}
    if precision != "fp32":
        row["precision"] = precision
    row["cpu_s_per_warmup_step"] = round((marks["first_update"] - marks["t0"]) / warmup, 6)
    row["cpu_s_per_update_step"] = round((t_end - marks["first_update"] - loop_apart) / updates, 6)
    if enc_steps:
        row["cpu_s_per_encoder_step"] = round(apart["_inner"] / enc_steps, 6)
    if hasattr(agent, "diagnose"):
        t0 = time.process_time()
        agent.diagnose(tr.buffer, tr.step)
        row["cpu_s_per_diagnostic"] = round(time.process_time() - t0, 4)
    row["cpu_s_per_eval_env_step"] = round(t_eval / max(eval_steps, 1), 7)
    row["cpu_s_per_evaluation_untrained"] = round(t_eval, 3)
    row["eval_env_steps_untrained"] = eval_steps
    store.close()
    row["measured"] = {
        "date": dt.date.today().isoformat(), "machine": cpu_model(), "cores": os.cpu_count(),
        "torch_threads": torch.get_num_threads(), "torch": torch.__version__, "commit": git_commit(),
        "warmup_steps": warmup, "update_steps": updates, "encoder_steps": enc_steps,
        "enc_ratio": enc_ratio if algo == "bcpo" else None,
        "loadavg_before": load_before, "loadavg_after": [round(x, 2) for x in os.getloadavg()],
        # the machine's speed beside its rates, so that bcpo_cli.cost can scale them to another machine
        "gemm_gflops": round((gemm_before + gemm_gflops(cpu_time=True)) / 2, 1),
    }
    return row


def merge(path: Path, rows: list[dict[str, Any]]) -> None:
    """Put ``rows`` into the rates file, replacing the entries of the same (algo, env, precision); atomic
    write."""
    data = json.loads(path.read_text()) if path.exists() else {}

    def key(r: dict[str, Any]) -> tuple[str, str, str]:
        return r["algo"], r["env"], r.get("precision", "fp32")

    new = {key(r): r for r in rows}
    kept = [r for r in data.get("rates", []) if key(r) not in new]
    data["about"] = ("Per-step CPU seconds (one torch thread, process CPU time) measured by "
                     "benchmarks/core_hours.py, each with the machine's one-thread matrix-product speed "
                     "(gemm_gflops, cost.gemm_gflops in CPU time) by which bcpo_cli.cost scales them to the "
                     "machine that estimates; read by bcpo_cli.cost.")
    data["rates"] = sorted(kept + list(new.values()), key=lambda r: (r["env"], r["algo"],
                                                                   r.get("precision", "fp32")))
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=1) + "\n")
    tmp.replace(path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--algos", nargs="+", default=["dr", "bcpo"])
    ap.add_argument("--envs", nargs="+", default=["cartpole", "hopper", "walker2d", "halfcheetah", "ant",
                                                  "humanoid"])
    ap.add_argument("--warmup", type=int, default=300)
    ap.add_argument("--updates", type=int, default=200)
    ap.add_argument("--enc-ratio", type=float, default=5.0,
                    help="BCPO's encoder ratio while measuring (the per-encoder-step cost does not "
                    "depend on it)")
    ap.add_argument("--out", type=Path, default=RATES_FILE,
                    help="Rates file to update (default: %(default)s)")
    ap.add_argument("--no-write", action="store_true", help="Print the measurements only.")
    ap.add_argument("--precision", default="fp32", help="The run precision to measure at (config.PRECISIONS)")
    a = ap.parse_args()
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as t:
        for env in a.envs:
            for algo in a.algos:
                row = measure(algo, env, a.warmup, a.updates, a.enc_ratio, Path(t), a.precision)
                print(json.dumps(row), flush=True)
                if not a.no_write:
                    merge(a.out, [row])


if __name__ == "__main__":
    main()
