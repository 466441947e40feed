"""``bcpo bench``: how fast our training loop is against Stable-Baselines3's SAC, measured in the same
invocation (``bcpo_cli.bench``); a benchmark, never a timed test.  Ends with ``ratio vs sb3: X.XX`` (of
the first ``--precision`` mode)."""

from __future__ import annotations

import importlib.util
import statistics

import torch
import typer
from rich.text import Text

from .. import bench
from ..algos import ALGOS
from ..config import PRECISIONS
from ..cores import host_cores
from ..precision import as_fp32_note, takes_effect
from .common import bad_input, out, require_extra
from .launch import check_device


def bench_modes(requested: list[str] | None, device: str) -> tuple[list[str], list[str]]:
    """The precision modes to time (``requested`` in order, else every mode that computes differently from
    fp32 on ``device``, and fp32) and the modes that would compute exactly as fp32 there
    (``precision.takes_effect``), which ``bench`` names so that no one reads an fp32 figure as theirs."""
    idle = [m for m in PRECISIONS if not takes_effect(m, device)]
    if requested:
        return list(dict.fromkeys(requested)), [m for m in dict.fromkeys(requested) if m in idle]
    return [m for m in PRECISIONS if m not in idle], idle


def bench_cmd(
    env: str = typer.Option("hopper", "--env", help=f"MuJoCo task: {', '.join(bench.GYM_IDS)}."),
    algo: str = typer.Option("dr", "--algo", help="Our algorithm to time (SB3 runs plain SAC)."),
    device: str = typer.Option("cpu", "--device", help="cpu, cuda or cuda:N (both learners)."),
    steps: int = typer.Option(2000, "--steps", help="Timed learning steps per run (multiple of 1,000)."),
    repeats: int = typer.Option(3, "--repeats", help="Alternating ours/SB3 repeats."),
    threads: int | None = typer.Option(
        None, "--threads", help="Torch threads for both learners (default: all cores)."),
    seeds: int = typer.Option(0, "--seeds", help="Also time N seeds as `bcpo train --seeds N` runs "
                              "them, against SB3 training N in turn (0 = skip)."),
    eval_episodes: int = typer.Option(50, "--eval-episodes", help="Rollouts of the evaluation timing."),
    precision: list[str] | None = typer.Option(
        None, "--precision", help=f"Our precision modes to time (repeat; default: those of "
        f"{', '.join(PRECISIONS)} that compute differently from fp32 on this hardware, and fp32)."),
) -> None:
    """Env-steps/s of our training loop against SB3's SAC, update GFLOP/s, batched evaluation."""
    if env not in bench.GYM_IDS:
        bad_input(f"unknown --env {env!r} for bench; valid: {', '.join(bench.GYM_IDS)}")
    if algo not in ALGOS:
        bad_input(f"unknown --algo {algo!r}; valid: {', '.join(ALGOS)}")
    device = check_device(device)
    if steps < 1000 or steps % 1000:
        bad_input(f"--steps must be a positive multiple of 1000 (ours logs every 1,000 steps), got {steps}")
    if repeats < 1 or seeds < 0 or eval_episodes < 1:
        bad_input("--repeats and --eval-episodes must be >= 1, --seeds >= 0")
    if threads is not None and threads < 1:
        bad_input(f"--threads must be >= 1, got {threads}")
    for m in precision or ():
        if m not in PRECISIONS:
            bad_input(f"unknown --precision {m!r}; valid: {', '.join(PRECISIONS)}")
    modes, idle = bench_modes(precision, device)
    require_extra("stable_baselines3", "bench", "bcpo bench (Stable-Baselines3 is its yardstick)")
    t = threads or host_cores()
    torch.set_num_threads(t)
    def say(text: str) -> None:  # our own fixed headings' markup; the values are numbers and names
        out.print(Text.from_markup(text))
    say(f"torch {torch.__version__}, device {device}, {t} threads on {host_cores()} cores; env {env}, "
        f"algo {algo}; Table 4 protocol, warm-up {bench.WARMUP}, timed {steps} steps after a "
        f"{bench.BURN}-step burn-in, evaluation off")

    for m in idle:
        say(as_fp32_note(m, device)
            + ("" if m in modes else f", so it is not timed (--precision {m} times it anyway)"))
    say("[bold]update loop[/] (no env; FLOPs counted by torch.utils.flop_counter)")
    mm = bench.matmul_gflops(device)
    say(f"  matmul 256x256x256 float32: {mm:.0f} GFLOP/s")
    for mode in modes:
        speeds = [bench.update_speed(a, env, device, precision=mode) for a in dict.fromkeys([algo, "dr"])]
        for u in speeds:
            say(f"  {mode}: {bench.gflop_line(u)} = {u.gflops / mm:.2f}x matmul")
        if len(speeds) == 2:
            say(f"  {mode}: {algo} / dr GFLOP/s: {speeds[0].gflops / speeds[1].gflops:.2f}")

    say("[bold]evaluation[/] (deterministic rollouts of an untrained policy, 500-step cap)")
    ev = bench.eval_speed(algo, env, device, eval_episodes, 500)
    say(f"  {ev.episodes} rollouts batched {ev.batched_s:.2f} s, one at a time {ev.sequential_s:.2f} s "
        f"-> {ev.ratio:.1f}x; identical returns: {ev.identical}; env.step is {ev.env_share:.0%} of the "
        "batched time")

    sbx = importlib.util.find_spec("sbx") is not None
    peers = "SB3 SAC" + (" and SBX SAC" if sbx else " (SBX not installed: pip install sbx-rl)")
    say(f"[bold]training[/] (ours {algo} at {', '.join(modes)} vs {peers}, alternating, env-steps/s)")
    res = bench.BenchResult()
    for r in range(repeats):
        line = []
        for mode in modes:
            ours, _ = bench.ours_throughput(algo, env, steps, r, device, t, mode)
            res.ours.setdefault(mode, []).append(ours)
            line.append(f"ours {mode} {ours:.1f}")
        sb3, sb3_wall = bench.sb3_throughput(env, steps, r, device, t)
        res.sb3.append(sb3)
        res.sb3_wall.append(sb3_wall)
        line.append(f"SB3 {sb3:.1f}")
        if sbx:
            res.sbx.append(bench.sbx_throughput(env, steps, r, t)[0])
            line.append(f"SBX {res.sbx[-1]:.1f}")
        say(f"  repeat {r}: " + ", ".join(line))
    for mode in modes:
        vs = f"{res.ratio(mode):.2f}x SB3" + (f", {res.ratio(mode, 'sbx'):.2f}x SBX" if sbx else "")
        say(f"  ours {mode}: median (range) {bench.median_spread(res.ours[mode])}: {vs}")
    say(f"  SB3 {bench.median_spread(res.sb3)}" + (f", SBX {bench.median_spread(res.sbx)}" if sbx else ""))

    if seeds > 1:
        wall = bench.seeds_wall(algo, env, seeds, steps, device, threads)
        sb3_total = seeds * statistics.median(res.sb3_wall)
        say(f"[bold]seeds[/]: {seeds} runs through the local executor {wall:.1f} s; SB3 in turn "
            f"{seeds} x {statistics.median(res.sb3_wall):.1f} s (its measured run) = {sb3_total:.1f} s "
            f"-> {sb3_total / wall:.2f}x sooner")
    say(f"ratio vs sb3: {res.ratio(modes[0]):.2f}")
