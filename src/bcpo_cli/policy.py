"""The final policy of a COMPLETED run: a small, code-free artifact that ``bcpo eval`` and ``bcpo
stress`` rebuild from the run's stored config.

It holds only the tensors of the networks that deterministic acting needs (``Agent.policy_modules``:
the actor, plus the encoder or regressor where the algorithm has one), keyed ``<module>.<param>``, and
is loaded with ``torch.load(weights_only=True)``, which refuses to unpickle arbitrary objects: a file
copied from another machine is data, never code.  Loading is strict (a missing or extra tensor is an
error), so a policy can only be loaded into the architecture that produced it.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from . import checkpoint
from .algos import ALGOS
from .algos.base import Agent
from .config import RunConfig
from .experiment import config_from_dict

POLICY_FILE = "policy.pt"


class PolicyError(RuntimeError):
    """A final policy is missing, unreadable or does not fit its run's config."""


def policy_tensors(agent: Agent) -> dict[str, torch.Tensor]:
    return {
        f"{name}.{key}": t.detach().cpu().clone()
        for name, module in agent.policy_modules().items()
        for key, t in module.state_dict().items()
    }


def save_policy(agent: Agent, directory: Path) -> Path:
    """Write ``directory/policy.pt`` atomically (a crash leaves no half-written file)."""
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / POLICY_FILE
    tensors = policy_tensors(agent)
    checkpoint.save_atomic(path, lambda tmp: torch.save(tensors, tmp))
    return path


def load_policy(cfg: RunConfig, path: str | Path, device: torch.device) -> Agent:
    """A fresh agent built from ``cfg`` with the stored policy networks loaded (strictly)."""
    p = Path(path)
    if not p.is_file():
        raise PolicyError(f"final policy file {str(p)!r} does not exist")
    try:
        tensors = torch.load(p, map_location=device, weights_only=True)
    except Exception as e:  # unpickling refused, truncated or not a torch file
        raise PolicyError(f"cannot read final policy {str(p)!r}: {type(e).__name__}: {e}") from None
    if not isinstance(tensors, dict) or not all(isinstance(v, torch.Tensor) for v in tensors.values()):
        raise PolicyError(f"{str(p)!r} is not a bcpo policy file (expected a dict of tensors)")
    agent = ALGOS[cfg.algo].build(cfg, cfg.taskspec, device)
    for name, module in agent.policy_modules().items():
        prefix = f"{name}."
        own = {k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix)}
        try:
            module.load_state_dict(own, strict=True)
        except RuntimeError as e:
            raise PolicyError(f"{str(p)!r} does not fit run config ({name}): {e}") from None
    expected = {f"{n}.{k}" for n, m in agent.policy_modules().items() for k in m.state_dict()}
    extra = sorted(set(tensors) - expected)
    if extra:
        raise PolicyError(f"{str(p)!r} has tensors this config does not use: {extra[:5]}")
    return agent


def run_config(config_json: str) -> RunConfig:
    """Rebuild a stored run's ``RunConfig`` from its ``config_json`` (the store's runs.config_json)."""
    return config_from_dict(json.loads(config_json))
