"""Evaluating stored final policies after training: ``bcpo eval`` and the stress test of Fig. 5
(``bcpo stress``).

A plan names the contexts (a standard split, stratified as during training, or an evenly spaced kappa
grid with several rollouts per kappa) and the label its rollouts are stored under.  Each run's final
policy (``bcpo_cli.policy``) is rebuilt from the run's stored config, rolled out in one batch
(``evaluation.evaluate``), and written at the run's final step under that label, replacing an earlier
post-hoc evaluation with the same label: the same command twice never adds duplicates.

Post-hoc evaluations never replace training-time ones.  The splits a run evaluated while training (its
``[eval] splits``, by default train and test) hold the rows the reports read (Tables 2/6, Figs. 4/8); a
post-hoc evaluation under one of those labels is stored as split ``<label>@posthoc`` (``stored_split``),
beside them.  Rollout seeds depend on (run seed, label, rollout index) only, so ``--contexts test`` with
the training protocol's episode count reproduces the run's own final test evaluation exactly, as
``test@posthoc``.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .algos.base import Agent, Contexts, split_set
from .config import ConfigError, RunConfig
from .envs import TaskSpec
from .evaluation import LATENT_MODES, EvalEnvs, Rollout, evaluate
from .limits import MAX_EPISODES, MAX_KAPPA_POINTS, MAX_ROLLOUTS
from .policy import POLICY_FILE, PolicyError, load_policy, run_config
from .precision import apply as apply_precision
from .store import EvalRow, MetricRow, ResultStore, RunRecord

STRESS_POINTS = 50
"""Default number of kappa values of ``bcpo stress`` (evenly spaced over [0.1, 5.0], Fig. 5)."""
STRESS_PER_KAPPA = 5
"""Default rollouts per kappa of ``bcpo stress`` (ours; the paper does not say): 50 x 5 = 250 rollouts
a run, five times Table 4's 50 per evaluation, so each point of the curve is a mean of 5 episodes."""
CONTEXTS = ("train", "test", "stress")
POSTHOC = "@posthoc"
"""Suffix of a post-hoc evaluation's split when its label is one the run's training evaluated."""
LABEL_RE = re.compile(r"^[a-z0-9][a-z0-9_.-]{0,15}$")
SPLIT_MAX = 16
"""Characters of a stored split (``evaluations.split`` is VARCHAR(16) on every backend)."""


@dataclass(frozen=True)
class KappaGrid:
    """``A:B[:N]``: N kappa values evenly spaced from A to B, both ends included."""

    low: float
    high: float
    n: int

    @classmethod
    def parse(cls, text: str, default_n: int = STRESS_POINTS) -> KappaGrid:
        form = "expected A:B or A:B:N with 0 < A < B and N >= 2 (e.g. 0.1:5.0 or 0.1:5.0:50)"
        parts = text.split(":")
        if len(parts) not in (2, 3):
            raise ConfigError(f"invalid kappa range {text!r}; {form}")
        try:
            low, high = float(parts[0]), float(parts[1])
            n = int(parts[2]) if len(parts) == 3 else default_n
        except ValueError:
            raise ConfigError(f"invalid kappa range {text!r}; {form}") from None
        if not (np.isfinite(low) and np.isfinite(high) and 0 < low < high):
            raise ConfigError(f"invalid kappa range {text!r}: need 0 < A < B; {form}")
        if not 2 <= n <= MAX_KAPPA_POINTS:
            raise ConfigError(f"invalid kappa range {text!r}: N = {n} points; valid: N from 2 to "
                              f"{MAX_KAPPA_POINTS:,} ({form})")
        return cls(low, high, n)

    def values(self) -> np.ndarray:
        return np.linspace(self.low, self.high, self.n)

    def __str__(self) -> str:
        return f"{self.low:g}:{self.high:g}:{self.n}"


@dataclass(frozen=True)
class EvalPlan:
    """What to roll out for every selected run, and under which split label to store it."""

    label: str
    contexts: str | None = None
    """A standard split (train, test, stress): ``episodes`` rollouts stratified over it, as in training."""
    grid: KappaGrid | None = None
    """Or an evenly spaced kappa grid with ``episodes`` rollouts per kappa."""
    episodes: int = 50
    latent: str | None = None
    """A ``LATENT_MODES`` name: roll a coded agent out with its code replaced (``evaluation.LatentSwap``),
    stored as ``<label>@<mode>``; its rollouts are the plain evaluation's (same contexts, same seeds)."""
    stress: bool = False
    """This is ``bcpo stress``, the one writer of split ``stress`` (``stored_split``)."""
    own_ranges: bool = False
    """A grid plan on a task with dims: each dim's own stress range (the grid's range unused)."""
    pair: bool = False
    """The 2-D grid of a task's ``stress_pair`` (split ``stress2d``) instead of the per-dim lines."""

    def __post_init__(self) -> None:
        if (self.contexts is None) == (self.grid is None):
            raise ConfigError("give either --contexts or --kappa, not both")
        if self.contexts is not None and self.contexts not in CONTEXTS:
            raise ConfigError(f"invalid --contexts {self.contexts!r}; valid: {', '.join(CONTEXTS)}")
        if not 1 <= self.episodes <= MAX_EPISODES:
            raise ConfigError(f"--episodes must be >= 1 and <= {MAX_EPISODES:,}, got {self.episodes}")
        if self.n_rollouts() > MAX_ROLLOUTS:
            raise ConfigError(f"{self.n_rollouts():,} rollouts per run ({self.grid.n if self.grid else 1} "
                              f"kappa x {self.episodes}); valid: at most {MAX_ROLLOUTS:,}")
        if not LABEL_RE.match(self.label):
            raise ConfigError(f"invalid --label {self.label!r}; valid: 1-16 characters of a-z 0-9 _ . - "
                              "starting with a letter or digit")
        if self.latent is not None:
            if self.latent not in LATENT_MODES:
                raise ConfigError(f"invalid --latent {self.latent!r}; valid: {', '.join(LATENT_MODES)}")
            if len(self.label) + 1 + len(self.latent) > SPLIT_MAX:
                raise ConfigError(f"--label {self.label!r} with --latent {self.latent} makes split "
                                  f"{self.label}@{self.latent}, over {SPLIT_MAX} characters; valid: a "
                                  f"label of at most {SPLIT_MAX - 1 - len(self.latent)} characters")
            if self.n_rollouts() < 2 and self.latent == "shuffle":
                raise ConfigError("--latent shuffle needs at least 2 rollouts (each acts on another's code)")

    def kappas(self, train_set: Contexts | None, task: TaskSpec | None) -> np.ndarray:
        """The contexts to roll out in: the grid's (``grid_points`` on a task with dims), or a stratified
        sample of a split of ``task`` ([n] kappa values, or [n, dims] points)."""
        if self.grid is not None:
            return self.grid_points(task) if task is not None and task.dims else self.grid_kappas()
        if self.contexts == "train":
            assert train_set is not None
            return train_set.stratified(self.episodes)
        assert task is not None
        return split_set(task, str(self.contexts)).stratified(self.episodes)

    def grid_kappas(self) -> np.ndarray:
        """A ``--kappa`` plan's contexts, ``episodes`` per grid point (no run needed to know them)."""
        if self.grid is None:
            raise ConfigError("a --contexts plan's contexts depend on the run: use kappas()")
        return np.repeat(self.grid.values(), self.episodes)

    def grid_points(self, task: TaskSpec) -> np.ndarray:
        """A grid plan on a task with dims, [n, dims], ``episodes`` rollouts per point: each dim's line (N
        values over its stress range, or the grid's range if one was given, the other dims at their
        nominal 1) one after another; or (``pair``) the ``pair_points`` x ``pair_points`` grid of the
        task's ``stress_pair``, the other dims nominal, the first dim varying slowest."""
        assert self.grid is not None
        low, high = task.box("stress")
        span = [(lo, hi) if self.own_ranges else (self.grid.low, self.grid.high)
                for lo, hi in zip(low, high, strict=True)]
        names = [d.name for d in task.dims]
        if self.pair:
            if not task.stress_pair:
                return np.empty((0, len(names)))
            i, j = (names.index(x) for x in task.stress_pair)
            a, b = (np.linspace(*span[k], task.pair_points) for k in (i, j))
            pts = np.ones((len(a) * len(b), len(names)))
            pts[:, i], pts[:, j] = np.repeat(a, len(b)), np.tile(b, len(a))
        else:
            lines = []
            for k, (lo, hi) in enumerate(span):
                line = np.ones((self.grid.n, len(names)))
                line[:, k] = np.linspace(lo, hi, self.grid.n)
                lines.append(line)
            pts = np.concatenate(lines)
        return np.repeat(pts, self.episodes, axis=0)

    def n_rollouts(self, task: TaskSpec | None = None) -> int:
        """Rollouts per run (``task``: of a run on that task, whose dims multiply a grid's)."""
        if task is not None and task.dims and self.grid is not None:
            return len(self.grid_points(task))
        return self.episodes * (self.grid.n if self.grid is not None else 1)


STRESS_SPLIT = "stress"
"""The split ``bcpo stress`` writes (Fig. 5's rows): only that command writes it."""
PAIR_SPLIT = "stress2d"
"""The split of a task's 2-D stress grid (``TaskSpec.stress_pair``), also written by ``bcpo stress``."""


def stored_split(label: str, cfg: RunConfig, latent: str | None = None, stress: bool = False) -> str:
    """The split a post-hoc evaluation labelled ``label`` is stored under for a run trained with ``cfg``:
    ``label@<latent>`` for a latent-use evaluation (never a training split: training stores no ``@``),
    else ``label@posthoc`` if another writer owns ``label`` (training evaluated it, so those rows are the
    run's own; or it is ``bcpo stress``'s split and this is not ``bcpo stress``, ``stress``), else
    ``label``: a post-hoc evaluation never replaces rows it did not write."""
    if latent is not None:
        return f"{label}@{latent}"
    owned = label in cfg.eval.splits or (label in (STRESS_SPLIT, PAIR_SPLIT) and not stress)
    return label + POSTHOC if owned else label


def policy_path(store: ResultStore, rec: RunRecord, artifacts_root: Path) -> Path:
    """Where a run's final policy is: the recorded path, else (a database copied from another machine)
    the same file under this database's own artifacts directory."""
    art = store.artifact(rec.id, "policy")
    if art is None:
        raise PolicyError(
            f"run {rec.id} ({rec.algo}/{rec.env}/seed {rec.seed}) has no final policy"
            + (" (it is not COMPLETED)" if rec.status != "COMPLETED" else
               " (completed before bcpo-cli kept final policies; re-train it into a new database)")
        )
    recorded = Path(art[0])
    if recorded.is_file():
        return recorded
    local = artifacts_root / rec.config_hash / POLICY_FILE
    if local.is_file():
        return local
    raise PolicyError(f"run {rec.id}: final policy file {str(recorded)!r} is missing (also looked in "
                      f"{str(local)!r})")


@dataclass(frozen=True)
class EvalResult:
    run_id: int
    split: str
    """Where the rows are stored (``stored_split``)."""
    step: int
    mean_return: float
    std_return: float
    rollouts: int


def load_run_policy(
    store: ResultStore, rec: RunRecord, artifacts_root: Path, device: torch.device,
) -> tuple[RunConfig, Agent]:
    """A stored run's config and its final policy, ready to act (``PolicyError`` if it cannot be)."""
    try:
        cfg = run_config(rec.config_json)
    except ConfigError as e:
        raise PolicyError(f"run {rec.id}: {e}") from None
    apply_precision(cfg.precision)  # the run acts at the precision it trained at
    return cfg, load_policy(cfg, policy_path(store, rec, artifacts_root), device)


def already_evaluated(store: ResultStore, rec: RunRecord, split: str, kappas: np.ndarray) -> bool:
    """Whether ``rec`` already holds this evaluation: rows of ``split`` at its final step with exactly
    ``kappas`` in episode order.  Rollouts are deterministic (policy mean, seeds from run seed, label and
    index), so evaluating again would store the same rows: ``bcpo eval``/``stress`` skip such runs, and a
    stress test over a sweep that was interrupted resumes where it stopped."""
    rows = [e for e in store.evaluations(rec.id) if e["split"] == split and e["step"] == rec.steps]
    rows.sort(key=lambda e: e["episode"])
    if len(rows) != len(kappas) or [e["episode"] for e in rows] != list(range(len(rows))):
        return False
    if np.ndim(kappas) == 2:  # points (a task with dims): the stored context is the point, to 6 decimals
        return bool(np.allclose([e["context"] for e in rows], kappas, rtol=0, atol=1e-6))
    return bool(np.allclose([e["kappa"] for e in rows], kappas, rtol=0, atol=1e-9))


def evaluate_run(
    store: ResultStore, rec: RunRecord, plan: EvalPlan, artifacts_root: Path, device: torch.device,
    on_done: Callable[[int], None] | None = None,
) -> EvalResult:
    """Roll out ``rec``'s final policy per ``plan`` and store the rollouts at the run's final step."""
    cfg, agent = load_run_policy(store, rec, artifacts_root, device)
    pool = EvalEnvs(cfg.taskspec, cfg.task.scaled_bodies or None, cfg.task.max_episode_steps)
    kappas = plan.kappas(agent.train_set, cfg.taskspec)
    rolls: list[Rollout] = evaluate(agent, pool, kappas, cfg.seed, plan.label, device, on_done,
                                    latent=plan.latent)
    step, split = rec.steps, stored_split(plan.label, cfg, plan.latent, plan.stress)
    rets = np.array([r.episode_return for r in rolls])
    now = time.time()
    store.replace_evaluation(
        rec.id, step, split,
        [EvalRow(step, split, i, r.kappa, r.context.tolist(), r.episode_return, r.length)
         for i, r in enumerate(rolls)],
        [MetricRow(f"eval/{split}_return", step, float(rets.mean()), now),
         MetricRow(f"eval/{split}_return_std", step, float(rets.std()), now)],
    )
    for env in pool.envs:
        env.close()
    return EvalResult(rec.id, split, step, float(rets.mean()), float(rets.std()), len(rolls))
