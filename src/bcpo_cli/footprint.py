"""What a run needs before it starts: its memory (networks, optimiser state, replay buffer) and its work
(core-hours), checked against ``bcpo_cli.limits`` so a run that cannot fit is refused with exit 2 before
anything is written, instead of failing mid-allocation.

A task file with ``hidden = [65536, 65536]`` asked for 17 GB in one tensor, printed a raw traceback and
left its run RUNNING; ``algo.enc_ratio = 1e300`` printed a 300-digit number of core-hours.  The memory is
measured, not modelled: the agent is built on PyTorch's ``meta`` device (shapes without storage, so any
size costs nothing to build) and its ``state_dict`` counted, whatever the algorithm and its networks.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Sequence
from functools import cache
from typing import Any

from . import limits
from .config import ConfigError, RunConfig

BYTES_PER_VALUE = 4
"""float32."""
STATE_COPIES = 2
"""The agent's state (parameters, target networks, optimiser moments as a checkpoint holds them) plus as
much again for gradients and the update's temporaries: an estimate, not a bound."""


def _numel(x: Any) -> int:
    import torch

    if isinstance(x, torch.Tensor):
        return x.numel()
    if isinstance(x, dict):
        return sum(_numel(v) for v in x.values())
    if isinstance(x, (list, tuple)):
        return sum(_numel(v) for v in x)
    return 0


@cache
def _agent_values(key: str) -> int:
    """Values in the state of the agent of ``key`` (a config's JSON without its seed), built on ``meta``."""
    import torch

    from .algos import ALGOS
    from .experiment import config_from_dict

    cfg = config_from_dict(json.loads(key))
    with torch.device("meta"):
        agent = ALGOS[cfg.algo].build(cfg, cfg.taskspec, torch.device("meta"))
    return _numel(agent.state_dict())


def replay_bytes(cfg: RunConfig) -> int:
    """The replay buffer's preallocated rows (``buffer.ReplayBuffer``: 2 obs + act + reward + terminated +
    context + log-prob per transition, and an int64 episode start)."""
    t = cfg.taskspec
    rows = min(cfg.sac.buffer_size, cfg.steps)
    return rows * ((2 * t.obs_dim + t.act_dim + 3 + t.context_dim) * BYTES_PER_VALUE + 8)


def run_memory_bytes(cfg: RunConfig) -> int:
    """Estimated resident bytes of training ``cfg``: agent state (measured on ``meta``) times
    ``STATE_COPIES``, plus the replay buffer."""
    d = cfg.to_dict()
    d["seed"] = 0  # seeds share their networks' sizes
    agent = _agent_values(json.dumps(d, sort_keys=True)) * BYTES_PER_VALUE * STATE_COPIES
    return agent + replay_bytes(cfg)


def physical_memory() -> int:
    """This machine's physical memory in bytes (``BCPO_MEMORY_BYTES`` overrides it, e.g. for a cluster
    node larger than the machine that launches)."""
    pinned = os.environ.get("BCPO_MEMORY_BYTES")
    if pinned:
        try:
            value = int(pinned)
        except ValueError:
            value = 0
        if value <= 0:
            raise ConfigError(f"$BCPO_MEMORY_BYTES must be a positive integer (bytes), got {pinned!r}")
        return value
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def _gib(n: float) -> str:
    return f"{n / 2**30:,.1f} GiB"


def check_memory(cfgs: Iterable[RunConfig]) -> None:
    """Raise ``ConfigError`` if one run's estimated memory exceeds ``MAX_RUN_MEMORY_FRACTION`` of the
    machine's (each run is one process; workers run several at once, each checked alone)."""
    room = physical_memory() * limits.MAX_RUN_MEMORY_FRACTION
    for cfg in cfgs:
        need = run_memory_bytes(cfg)
        if need > room:
            t = cfg.taskspec
            raise ConfigError(
                f"run {cfg.algo}/{cfg.env} would need about {_gib(need)} (networks and optimiser state, "
                f"sac.hidden {list(cfg.sac.hidden)}: {_gib(need - replay_bytes(cfg))}; replay buffer of "
                f"{min(cfg.sac.buffer_size, cfg.steps):,} × {2 * t.obs_dim + t.act_dim + 3 + t.context_dim} "
                f"values: {_gib(replay_bytes(cfg))}), more than {limits.MAX_RUN_MEMORY_FRACTION:.0%} of "
                f"this machine's {_gib(room / limits.MAX_RUN_MEMORY_FRACTION)}; valid: smaller layer widths, "
                "sac.buffer_size or steps ($BCPO_MEMORY_BYTES sets the memory of the machines that train)")


def check_work(cfgs: Sequence[RunConfig]) -> None:
    """Raise ``ConfigError`` if one run's estimated core-hours (reference rates, ``cost.run_cpu_seconds``)
    exceed ``limits.MAX_RUN_CORE_HOURS``."""
    from .cost import load_rates, rate_for, run_cpu_seconds

    rates = load_rates()
    for c in cfgs:
        r = rate_for(c, rates)
        if r is None:
            continue
        hours = run_cpu_seconds(c, r) / 3600
        if hours > limits.MAX_RUN_CORE_HOURS:
            raise ConfigError(
                f"run {c.algo}/{c.env} of {c.steps:,} steps is estimated at {hours:.3g} core-hours, more "
                f"than the limit of {limits.MAX_RUN_CORE_HOURS:,} a run; valid: fewer steps, "
                "sac.updates_per_step or algo.enc_ratio")


def check_run_limits(cfgs: Sequence[RunConfig]) -> None:
    """Both checks, before anything is written (``cli.launch``)."""
    check_work(cfgs)
    check_memory(cfgs)
