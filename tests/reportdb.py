"""A synthetic result store with known numbers for the report tests (written through ResultStore only,
so it works on any backend the ``db_url`` fixture gives).

Every main run has 1,000 steps and an evaluation every 100 (steps 100..1000).  Its test curve is
``A * step / 1000 + offset``, the seed offsets being -D, 0, +D for seeds 0, 1, 2, so the asymptotic
return (mean of the last 5 evaluations, steps 600..1000) is ``0.8 A + offset``: the seed mean is
``0.8 A`` and the sample std (ddof=1) is exactly ``D``.  The train curve uses ``TRAIN_A``.
"""

from __future__ import annotations

import json

from bcpo_cli.store import EvalRow, MetricRow, ResultStore

STEPS, INTERVAL, D = 1000, 100, 10.0
TEST_A = {  # (algo, env) -> A
    ("bcpo", "cartpole"): 400.0, ("dr", "cartpole"): 500.0, ("rr", "cartpole"): 300.0,
    ("mse", "cartpole"): 100.0,
    ("bcpo", "hopper"): 1000.0, ("dr", "hopper"): 900.0, ("mse", "hopper"): 2.0,
}
TRAIN_A = {k: v * 1.1 for k, v in TEST_A.items()}
FAILED = [("rr", "hopper")]
"""Cells whose only run FAILED: N/A in the tables."""
SEEDS = (0, 1, 2)
OFFSETS = (-D, 0.0, D)
STRESS_KAPPAS = (0.1, 0.5, 1.0, 2.0, 3.0, 5.0)
SNAP_FRACTIONS = (0.01, 0.02, 0.15, 0.25, 0.85)
WARMUP = 100
"""sac.warmup_steps of every run: the snapshots at 1 % and 2 % (steps 10, 20) lie within it."""


def _params(algo: str, env: str, seed: int, extra: dict | None = None) -> dict:
    p = {"algo": algo, "env": env, "seed": seed, "steps": STEPS, "eval.interval": INTERVAL,
         "sac.warmup_steps": WARMUP}
    if algo == "bcpo":
        p.update({"algo_params.discrete": True, "algo_params.beta_schedule": "linear"})
    if algo in ("dr", "mse"):
        p.update({"algo_params.low": 0.75, "algo_params.high": 2.0})
    p.update(extra or {})
    return p


def _run(store: ResultStore, algo: str, env: str, seed: int, tag: dict | None = None,
         extra: dict | None = None) -> int:
    params = _params(algo, env, seed, extra)
    h = f"{algo}-{env}-{seed}-{json.dumps(tag, sort_keys=True)}-{json.dumps(extra, sort_keys=True)}"
    rid = store.create_run(config_hash=h[:64], algo=algo, env=env, seed=seed, steps=STEPS, config=params,
                           params=params, provenance={})
    if tag:
        store.set_tags(rid, tag)
    return rid


def _curve(a: float, offset: float, split: str) -> list[MetricRow]:
    return [MetricRow(f"eval/{split}_return", s, a * s / STEPS + offset, 0.0)
            for s in range(INTERVAL, STEPS + 1, INTERVAL)]


def build(url: str, *, sac: bool = True, stress: bool = True, ablation: bool = True,
          latent: bool = True) -> ResultStore:
    store = ResultStore(url)
    for (algo, env), a in TEST_A.items():
        for seed, off in zip(SEEDS, OFFSETS, strict=True):
            # the default-schedule BCPO runs double as the ablation's default variant (same runs)
            tag = ({"ablation": "beta:linear-1e-4-0.1"} if ablation and (algo, env) == ("bcpo", "cartpole")
                   else None)
            rid = _run(store, algo, env, seed, tag)
            rows = _curve(a, off, "test") + _curve(TRAIN_A[algo, env], off, "train")
            if algo == "bcpo":
                rows += [MetricRow("ib/beta", s, 1e-4 + (0.1 - 1e-4) * s / STEPS, 0.0)
                         for s in range(0, STEPS + 1, 50)]
            evals = []
            if stress:
                evals = [EvalRow(STEPS, "stress", 2 * i + j, k, [k],
                                 a * (1 - abs(k - 1.4) / 4) + off + j, 500)
                         for i, k in enumerate(STRESS_KAPPAS) for j in (0, 1)]
            if latent and algo == "bcpo" and seed == 0:
                rows += _latent(env)
            store.record(rid, rows, evals, steps_done=STEPS)
            store.finish_run(rid, "COMPLETED")
    for algo, env in FAILED:
        rid = _run(store, algo, env, 0)
        store.record(rid, _curve(123.0, 0.0, "test")[:3], steps_done=300)
        store.finish_run(rid, "FAILED", "boom")
    if sac:
        for env in ("cartpole", "hopper"):
            for seed in (0, 1):
                rid = _run(store, "sac", env, seed)
                store.record(rid, _curve(450.0 if env == "cartpole" else 1500.0, 5.0 * seed, "train"),
                             steps_done=STEPS)
                store.finish_run(rid, "COMPLETED")
    if ablation:
        for name, a, beta in (("static-0.1", 300.0, True), ("static-1.0", 200.0, False)):
            for seed in (0, 1):
                rid = _run(store, "bcpo", "cartpole", seed, {"ablation": f"beta:{name}"},
                           {"algo_params.beta_schedule": "constant"})
                rows = _curve(a, 5.0 * seed, "test")
                if beta:
                    rows += [MetricRow("ib/beta", s, 0.1, 0.0) for s in range(0, STEPS + 1, 50)]
                store.record(rid, rows, steps_done=STEPS)
                store.finish_run(rid, "COMPLETED")
    return store


def _latent(env: str) -> list[MetricRow]:
    """Snapshots of 6 (CartPole, 2-D z) or 4 (Hopper, 4-D z) contexts that separate as training goes."""
    n_ctx, dim = (6, 2) if env == "cartpole" else (4, 4)
    rows = []
    for f in SNAP_FRACTIONS:
        step = round(f * STEPS)
        for c in range(n_ctx):
            vals = {"kappa": 0.75 + 0.25 * c, "n": 128.0}
            for d in range(dim):
                vals[f"mean{d}"] = (c - n_ctx / 2) * f * (1 if d % 2 == 0 else 0.5)
                for e in range(d, dim):
                    vals[f"cov{d}_{e}"] = (0.05 + 0.2 * (1 - f)) if d == e else 0.01
            rows += [MetricRow(f"latent/c{c}/{k}", step, v, 0.0) for k, v in vals.items()]
    return rows


SIX_TASKS = ("cartpole", "hopper", "walker2d", "halfcheetah", "ant", "humanoid")


def build_six(url: str) -> ResultStore:
    """BCPO and DR, 3 seeds each, on every paper task (issue 24: the report's columns beyond CartPole and
    Hopper): test curve A = 100 (task index + 1) for BCPO and 0.9 of it for DR, train 1.1 A, a stress
    grid at every kappa of ``STRESS_KAPPAS``."""
    store = ResultStore(url)
    for i, env in enumerate(SIX_TASKS):
        for algo, scale in (("bcpo", 1.0), ("dr", 0.9)):
            a = 100.0 * (i + 1) * scale
            for seed, off in zip(SEEDS, OFFSETS, strict=True):
                rid = _run(store, algo, env, seed)
                evals = [EvalRow(STEPS, "stress", j, k, [k], a * (1 - abs(k - 1.4) / 4) + off, 500)
                         for j, k in enumerate(STRESS_KAPPAS)]
                store.record(rid, _curve(a, off, "test") + _curve(1.1 * a, off, "train"), evals,
                             steps_done=STEPS)
                store.finish_run(rid, "COMPLETED")
    return store
