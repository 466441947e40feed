"""The training loop: one run, from its config to a COMPLETED (or FAILED / KILLED) row in the store.

Per environment step: act (uniform random during the Table 4 warm-up), step, store the transition, then
``agent.update`` (one SAC step per env step once warm-up is over).  Per episode: record the return and
``agent.on_episode_end``'s metrics, choose the next context.  Every ``eval.interval`` steps and at the end:
batched evaluation on each split.  Statistics stay tensors until a log step (no host sync in the update);
a non-finite loss then fails the run with a clear reason.

Checkpoints (exact resume): at the first episode boundary after each evaluation, and after every
``CHECKPOINT_SECONDS`` of wall time, we flush the metrics and save the agent, optimizers, NumPy/torch
RNG states and the replay rows added since the last checkpoint.
Env resets are seeded per episode index, so a resumed run continues exactly as the uninterrupted run
would; metrics after the checkpoint step are deleted on resume.  Ctrl-C / SIGTERM mark the run KILLED,
an exception marks it FAILED with its reason.

Fencing: every write of the run carries the claim this process won (``attempt``).  A process that stalls
past the heartbeat limit (suspended, swapped out, cut off from the database) may find the run claimed and
resumed by another; its next write raises ``RunLost`` and it stops at once, writing no more rows.  Its
checkpoint files cannot harm the run either: each checkpoint's files have new names, and only the one the
store records (a fenced write) is ever resumed (``_save_checkpoint``).

On completion the run keeps only its final policy (``policy.pt``, see ``bcpo_cli.policy``) as artifact
kind ``policy``; the resume checkpoint and its replay chunks are deleted (a paper-budget Humanoid buffer
is about 1.4 GB, and a COMPLETED run is never resumed).

Mutation testing (docs/testing.md) covers the transition path, ``Trainer._loop`` and
``Trainer._begin_episode``; the bookkeeping around it carries ``# pragma: no mutate block``.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from sqlalchemy.exc import DatabaseError

from . import checkpoint, precision
from .algos import ALGOS
from .algos.base import Agent, Contexts, EpisodeInfo, context_metrics, split_set
from .buffer import ReplayBuffer, WindowTracker
from .config import RunConfig, flatten
from .cores import CoreShare
from .envs import make_env
from .evaluation import ActionScaler, EvalEnvs, evaluate
from .policy import save_policy
from .provenance import provenance
from .seeding import derive_seed, seed_everything
from .store import EvalRow, MetricRow, ResultStore, RunLost, RunRecord

LOG_INTERVAL = 1000
"""Env steps between loss/throughput log rows."""
FLUSH_SECONDS = 5.0
"""Longest time metrics wait in memory before being written (also the heartbeat period)."""
CHECKPOINT_SECONDS = 120.0
"""Longest wall time between checkpoints: besides the one after each evaluation, a checkpoint is taken at
the first episode boundary once this long has passed since the last, so a Ctrl-C, SIGTERM, crash or
``kill -9`` costs at most this plus one episode of recomputation.  Every ``eval.interval`` (5,000 steps)
alone would cost up to 6.5 minutes of a BCPO Walker2d run at 13 env steps/s (20 at 4).  Which steps
checkpoint never changes what a run computes (resume is exact from any episode boundary); a checkpoint
writes only the replay rows added since the last one, plus the agent's state."""

Progress = Callable[[dict[str, Any]], None]

CODE_TAG = "code_history"
"""Run tag: the code that produced the run's rows, as ``<commit>[+dirty]@<step>`` entries, one per change
of code (a run resumed after an upgrade has two).  The row's ``git_commit``/``versions``/``device`` are
those of the process training it now or last (every claim writes them); rows from an entry's step up to
the next entry's were made by that entry's code."""
GEMM_TAG = "gemm_history"
"""Run tag: what computed the run's matrix products (``precision.units``: ``cpu-avx2``,
``cpu-avx512-bf16``, ``cuda-tf32``, ...), as ``<units>@<step>`` entries, one per change of hardware (a run
resumed on another machine has two).  A ``medium`` run whose entries are not in
``precision.REDUCED_UNITS`` computed at fp32 over those steps."""


class RunKilled(BaseException):
    """Raised in the training thread on SIGTERM (a BaseException, like KeyboardInterrupt)."""


class NonFiniteLoss(RuntimeError):
    pass


class ArtifactWriteError(RuntimeError):  # pragma: no mutate block
    """The artifacts directory is unwritable or full: the run fails with this reason, no traceback."""

    def __init__(self, where: Path, err: OSError) -> None:
        super().__init__(
            f"cannot write checkpoints in {str(where)!r}: {err.strerror or err} "
            "(free space or fix permissions there, or pass --artifacts DIR; then re-run to resume)"
        )


def _chunk_end(name: str) -> int:  # pragma: no mutate block
    """``buffer-<start>-<end>[-a<attempt>].pt`` -> end (the replay index one past its last row)."""
    return int(name.removesuffix(".pt").split("-")[2])


def _file_attempt(name: str) -> int:  # pragma: no mutate block
    """The claim that wrote a checkpoint file, from its ``-a<attempt>.pt[.tmp]`` suffix (0 for the names
    before 2026-12-15, which carry none)."""
    tail = name.removesuffix(".tmp").removesuffix(".pt").rsplit("-", 1)[-1]
    return int(tail[1:]) if tail[:1] == "a" and tail[1:].isdigit() else 0


CHECKPOINT_FILES = ("buffer-*.pt", "state*.pt", "buffer-*.pt.tmp", "state*.pt.tmp")
"""A run directory's checkpoint files, with the temporary files of a write killed midway."""


@dataclass(frozen=True)
class RunResult:
    run_id: int
    config_hash: str
    algo: str
    env: str
    seed: int
    status: str
    """COMPLETED, FAILED, KILLED, or SKIPPED (already completed / running elsewhere / taken over by
    another process while this one stalled)."""
    steps_done: int
    detail: str = ""


ARTIFACTS_ENV = "BCPO_ARTIFACTS"
DEFAULT_ARTIFACTS = "bcpo-artifacts"
"""The artifacts folder (in the current directory) of a database that is not a SQLite file."""


def resolve_artifacts(option: str | Path | None, sqlite_path: Path | None) -> Path:  # pragma: no mutate block
    """The artifacts root, as an absolute path: ``option`` (``--artifacts``), else ``$BCPO_ARTIFACTS``,
    else ``<db>.artifacts/`` beside a SQLite file, else ``./bcpo-artifacts``.

    The driver resolves it once and hands it to every run, so a worker (a Ray task on another node, with
    its own environment and working directory) writes where the driver said, never somewhere of its own."""
    raw = option or os.environ.get(ARTIFACTS_ENV)
    if raw:
        return Path(raw).expanduser().resolve()
    if sqlite_path is not None:
        return sqlite_path.expanduser().resolve().with_suffix(".artifacts")
    return Path(DEFAULT_ARTIFACTS).resolve()


def artifacts_root(store: ResultStore, option: str | Path | None = None) -> Path:  # pragma: no mutate block
    """``resolve_artifacts`` for ``store``'s database."""
    return resolve_artifacts(option, store.sqlite_path)


def register(
    cfg: RunConfig, store: ResultStore, device: str, tags: dict[str, str] | None = None,
) -> tuple[int, str | None]:  # pragma: no mutate block
    """Find or create (QUEUED) the run of ``cfg`` and attach ``tags``; return its id and why it would be
    skipped, if so."""
    rec, skip = _register(cfg, store, device, tags)
    return rec.id, skip


def _register(
    cfg: RunConfig, store: ResultStore, device: str, tags: dict[str, str] | None = None,
    code: dict[str, Any] | None = None,
) -> tuple[RunRecord, str | None]:  # pragma: no mutate block
    """``register``, returning the run's record as read (what ``ResultStore.claim_run`` compares);
    ``code``: this process's ``provenance``, if the caller has it already."""
    rec = store.find_run(cfg.config_hash())
    if rec is None:
        store.create_run(
            config_hash=cfg.config_hash(), algo=cfg.algo, env=cfg.env, seed=cfg.seed,
            steps=cfg.steps, config=cfg.to_dict(), params=flatten(cfg.to_dict()),
            provenance=code or provenance(device),
        )
        rec = store.find_run(cfg.config_hash())  # the row as stored: what a claim compares
        assert rec is not None
    store.set_tags(rec.id, tags or {})
    if rec.status == "COMPLETED":
        return rec, "already completed"
    if rec.status == "RUNNING" and not rec.stale:
        return rec, RUNNING_ELSEWHERE
    return rec, None


RUNNING_ELSEWHERE = "running in another process"


def run(
    cfg: RunConfig, url: str, *, device: str = "cpu", progress: Progress | None = None,
    threads: int | None = None, store: Any = None, artifacts: Path | None = None,
) -> RunResult:  # pragma: no mutate block
    """Train ``cfg`` into the store at ``url``: skip if COMPLETED, resume if interrupted.

    ``threads``: torch threads for this run; ``None`` shares the host's cores with the other runs training
    on it (``bcpo_cli.cores``).  ``store`` replaces opening ``url`` (an object with ``ResultStore``'s
    methods: the Ray executor's proxy to its single SQLite writer).  ``artifacts`` is the artifacts root
    the driver resolved (see ``resolve_artifacts``); without it this process resolves the default."""
    store = store if store is not None else ResultStore(url)
    try:
        h = cfg.config_hash()
        code = provenance(device)  # what trains the run from here: its row records it with the claim
        seen: RunRecord | None = None
        try:
            seen, skip = _register(cfg, store, device, code=code)
            # Claim before anything else touches the run (its checkpoint load rewinds the store): a process
            # that loses the race to another one resuming the same stale run leaves everything as it was.
            claim = {"host": socket.gethostname(), "pid": os.getpid(),
                     **{k: code[k] for k in ("git_commit", "git_dirty", "versions", "device")}}
            if skip is None and not store.claim_run(seen, claim):
                skip = RUNNING_ELSEWHERE
        except (DatabaseError, OSError) as e:  # a full disk or a lost server before the run started
            why = (f"the database could not be written before training began ({_first_line(e)}); nothing "
                   "was trained and the run keeps its status: free space (or fix the database) and re-run "
                   "the same command")
            return RunResult(seen.id if seen else -1, h, cfg.algo, cfg.env, cfg.seed, "FAILED",
                             seen.steps_done if seen else 0, why)
        if skip:
            current = store.get_run(str(seen.id))
            return RunResult(seen.id, h, cfg.algo, cfg.env, cfg.seed, "SKIPPED",
                             current.steps_done if current else 0, skip)
        root = artifacts if artifacts is not None else artifacts_root(store)
        try:
            trainer = Trainer(cfg, store, seen.id, root / h, torch.device(device), progress,
                              attempt=seen.attempt + 1,  # the claim just won: claim_run increments it
                              code=code_label(code))
        except Exception as e:  # networks, buffer or env could not be made (memory, a broken task): the
            # run ends FAILED saying why, instead of staying RUNNING behind a traceback
            reason = f"could not start: {type(e).__name__}: {_first_line(e)}"
            store.finish_run(seen.id, "FAILED", reason, attempt=seen.attempt + 1)
            return RunResult(seen.id, h, cfg.algo, cfg.env, cfg.seed, "FAILED", 0, reason)
        with _StopOnSignal() as stop, CoreShare(threads) as cores:
            trainer.cores = cores
            trainer.stop = stop
            status, detail = trainer.train()
        return RunResult(seen.id, h, cfg.algo, cfg.env, cfg.seed, status, trainer.step, detail)
    finally:
        store.close()


def code_label(prov: dict[str, Any]) -> str:  # pragma: no mutate block
    """``<commit 12>[+dirty]`` of a ``provenance`` dict, or ``bcpo-cli-<version>`` outside a git checkout."""
    if prov.get("git_commit"):
        return str(prov["git_commit"])[:12] + ("+dirty" if prov.get("git_dirty") else "")
    return "bcpo-cli-" + str(json.loads(prov.get("versions") or "{}").get("bcpo-cli"))


def code_history(previous: str, code: str, step: int) -> str:  # pragma: no mutate block
    """``CODE_TAG``'s new value when ``code`` trains the run from ``step``: entries at or after ``step``
    describe rows the resume has just rewound, so they go; ``code`` is appended if it differs from the
    code of the rows that remain."""
    kept = [e for e in previous.split() if int(e.rsplit("@", 1)[1]) < step]
    if not kept or kept[-1].rsplit("@", 1)[0] != code:
        kept.append(f"{code}@{step}")
    return " ".join(kept)


class _StopOnSignal:  # pragma: no mutate block
    """While training in the main thread, SIGINT and SIGTERM only *request* a stop: the handler records
    the first signal and the training loop raises at the next env step.  Nothing is
    ever interrupted mid-write (an exception raised inside a SQLite transaction could leave its write lock
    held while the other workers wait), and later signals cannot cut the KILLED bookkeeping short.  The
    previous handlers are restored on exit."""

    def __init__(self) -> None:
        self.signum: int | None = None

    def __enter__(self) -> _StopOnSignal:
        self._old: tuple[Any, Any] | None = None
        if threading.current_thread() is threading.main_thread():
            self._old = (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM))
            signal.signal(signal.SIGINT, self._request)
            signal.signal(signal.SIGTERM, self._request)
        return self

    def _request(self, signum: int, frame: Any) -> None:
        if self.signum is None:
            self.signum = signum

    def __exit__(self, *exc: Any) -> None:
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old[0])
            signal.signal(signal.SIGTERM, self._old[1])


def _first_line(e: BaseException) -> str:  # pragma: no mutate block
    text = str(getattr(e, "orig", None) or e).strip()
    return f"{type(e).__name__}: {text.splitlines()[0] if text else ''}"


def recorded_checkpoint(
    store: ResultStore, run_id: int, ckpt_dir: Path,
) -> tuple[Path, int] | None:  # pragma: no mutate block
    """The file and env step of the checkpoint the store records for a run, if its file is still in the
    run's checkpoint directory ``ckpt_dir`` (``<artifacts>/<config hash>``); None when the run has none
    or its file is gone (it then trains from step 0).  ``Trainer`` loads it and ``bcpo train``'s estimate
    and dry run count from its step, so the three agree; only an old-format ``state.pt`` (before
    2026-12-15) whose own step disagrees with the record can still be refused by ``Trainer`` on load."""
    recorded = store.artifact(run_id, "checkpoint")
    if recorded is None:
        return None
    name = Path(recorded[0]).name
    path = ckpt_dir / (name if name.startswith("state-") else "state.pt")  # state.pt: before 2026-12-15
    return (path, recorded[1]) if path.exists() else None


class Trainer:
    def __init__(
        self, cfg: RunConfig, store: ResultStore, run_id: int, ckpt_dir: Path,
        device: torch.device, progress: Progress | None, attempt: int | None = None,
        code: str | None = None,
    ) -> None:  # pragma: no mutate block
        self.cfg, self.store, self.run_id, self.ckpt_dir = cfg, store, run_id, ckpt_dir
        self.attempt = attempt
        """The claim this process holds on the run; every write is fenced by it (``None``: unfenced)."""
        self.code = code
        """``code_label`` of this process's code, recorded in ``CODE_TAG`` (``None``: not recorded)."""
        self.device, self.progress = device, progress
        self.task = cfg.taskspec
        self.horizon = cfg.task.max_episode_steps or self.task.max_episode_steps
        self.bodies = cfg.task.scaled_bodies or None
        seed_everything(cfg.seed)
        # Denormal floats (|x| < 1.2e-38, e.g. in Adam's second moments) run ~3x slower through the
        # optimizer on x86; flush them to zero, as XLA does on CPU (issue 11: fused Adam 165 -> 49 us).
        torch.set_flush_denormal(True)
        precision.apply(cfg.precision)
        self.rng = np.random.default_rng(cfg.seed)
        self.agent: Agent = ALGOS[cfg.algo].build(cfg, self.task, device)
        self.buffer = ReplayBuffer(
            min(cfg.sac.buffer_size, cfg.steps), self.task.obs_dim, self.task.act_dim,
            self.task.context_dim, device,
        )
        self.env = make_env(self.task, bodies=self.bodies, max_episode_steps=self.horizon)
        self.scale = ActionScaler(self.env.action_space)
        self.eval_envs = EvalEnvs(self.task, self.bodies, self.horizon)
        self.step = 0
        self.episode = 0
        self.saved_rows = 0
        self.chunks: list[str] = []
        """Names of the replay chunks the last checkpoint needs (its manifest)."""
        self.state_file: Path | None = None
        """The last checkpoint's state file (recorded in the store as artifact ``checkpoint``)."""
        self.ckpt_step = 0
        """The env step of the last checkpoint (0: none yet), where a re-run resumes."""
        self._last_ckpt = time.monotonic()
        self.stats_sum: dict[str, torch.Tensor] = {}
        """Sums of the update statistics since the last log step (checkpointed: exact loss means)."""
        self.n_stats = 0
        self.pending_metrics: list[MetricRow] = []
        self.pending_evals: list[EvalRow] = []
        self.last_eval: dict[str, float] = {}
        self.stop: _StopOnSignal | None = None
        self.cores: CoreShare | None = None
        self._last_beat = self._last_flush = self._last_report = time.monotonic()
        if hasattr(self.agent, "keepalive"):
            self.agent.keepalive = self._keepalive

    # -- bookkeeping -------------------------------------------------------------------------------------
    def _metric(self, key: str, value: float, step: int | None = None) -> None:  # pragma: no mutate block
        self.pending_metrics.append(
            MetricRow(key, self.step if step is None else step, float(value), time.time())
        )

    def _flush(self) -> None:  # pragma: no mutate block
        self.store.record(self.run_id, self.pending_metrics, self.pending_evals, self.step,
                          attempt=self.attempt)
        self.pending_metrics, self.pending_evals = [], []
        self._last_flush = time.monotonic()

    def _keepalive(self) -> None:  # pragma: no mutate block
        """Called by an agent inside a long phase between env steps (BCPO's inner loop: 20 encoder steps
        per SAC update, a minute or more per episode end).  A requested stop (Ctrl-C, SIGTERM) is raised
        here, as at the next env step: the run resumes from its last checkpoint either way, so stopping
        mid-phase loses nothing more and answers within a fraction of a second.  Every FLUSH_SECONDS it
        also writes the heartbeat (another host must not take the run for dead) and re-divides the cores
        (a run that kept 2 threads after a second run started beside it fell from ~130 to ~14 encoder
        steps/s).  None of this changes what the run computes."""
        self._raise_if_stopped()
        now = time.monotonic()
        if self.step == self.cfg.sac.warmup_steps + 1 and now - self._last_report > 1.0:
            self._last_report = now  # the first update: BCPO pre-trains its encoder here
            self._report(0.0, pretraining=True)
        if now - max(self._last_beat, self._last_flush) < FLUSH_SECONDS:
            return
        self._last_beat = now
        self.store.heartbeat(self.run_id, self.step, attempt=self.attempt)
        if self.cores is not None:
            self.cores.refresh()

    def _raise_if_stopped(self) -> None:  # pragma: no mutate block
        if self.stop is not None and self.stop.signum is not None:
            raise KeyboardInterrupt if self.stop.signum == signal.SIGINT else RunKilled("SIGTERM")

    def _report(self, sps: float, **extra: Any) -> None:  # pragma: no mutate block
        """Tell the parent's progress bar (``bcpo_cli.eta``): the step, the warm-up's length (the ETA
        counts the training rate only), the last evaluation; ``pretraining=True`` inside the first
        update (BCPO's encoder pre-training, minutes without an env step)."""
        if self.progress is not None:
            self.progress({"run_id": self.run_id, "step": self.step, "total": self.cfg.steps,
                           "warmup": self.cfg.sac.warmup_steps, "sps": sps, **self.last_eval, **extra})

    # -- checkpoints -------------------------------------------------------------------------------------
    def _tag(self) -> str:  # pragma: no mutate block
        return f"a{self.attempt or 0}"

    def _save_checkpoint(self) -> None:  # pragma: no mutate block
        """Flush the metrics, write the replay rows added since the last checkpoint as a new chunk, then
        the state, whose ``chunks`` list is the manifest of the chunks it needs; recording the state file
        (a fenced write) is the commit point.

        Every file name is new (``state-<step>-a<attempt>.pt``, ``buffer-<start>-<end>-a<attempt>.pt``),
        so nothing here overwrites a file a checkpoint needs: a crash anywhere leaves the recorded
        checkpoint intact, and a process that lost the run to another while it was writing (the flush
        passed its fence, then it stalled) leaves only files that no recorded checkpoint names.  Only
        after the commit are the files this process knows to be obsolete deleted: its previous state
        file and the chunks whose rows the ring has all overwritten."""
        self._flush()
        live = list(self.chunks)
        try:
            self.ckpt_dir.mkdir(parents=True, exist_ok=True)
            chunk = self.buffer.export_rows(self.saved_rows)
            if chunk["data"].shape[0]:  # type: ignore[union-attr]
                end = int(chunk["start"]) + chunk["data"].shape[0]  # type: ignore[union-attr]
                name = f"buffer-{int(chunk['start']):09d}-{end:09d}-{self._tag()}.pt"
                checkpoint.save(chunk, self.ckpt_dir / name)
                live.append(name)
            live = [c for c in live if _chunk_end(c) > self.buffer.t - self.buffer.capacity]
            state = {
                "step": self.step, "episode": self.episode, "buffer_t": self.buffer.t,
                "agent": self.agent.state_dict(), "np_rng": self.rng.bit_generator.state,
                "torch_rng": torch.get_rng_state(),
                "cuda_rng": torch.cuda.get_rng_state_all() if self.device.type == "cuda" else None,
                "stats_sum": dict(self.stats_sum), "n_stats": self.n_stats, "chunks": live,
            }
            state_file = self.ckpt_dir / f"state-{self.step:09d}-{self._tag()}.pt"
            checkpoint.save(state, state_file)
        except OSError as e:
            raise ArtifactWriteError(self.ckpt_dir, e) from None
        self.store.set_artifact(self.run_id, "checkpoint", str(state_file), self.step,
                                attempt=self.attempt)
        obsolete = [c for c in self.chunks if c not in live]
        if self.state_file is not None and self.state_file != state_file:
            self.state_file.unlink(missing_ok=True)
        for c in obsolete:
            (self.ckpt_dir / c).unlink(missing_ok=True)
        self.saved_rows, self.chunks, self.state_file = self.buffer.t, live, state_file
        self.ckpt_step, self._last_ckpt = self.step, time.monotonic()

    def _recorded_checkpoint(self) -> tuple[dict, Path] | None:  # pragma: no mutate block
        """The state of the checkpoint the store records for this run, with its ``chunks`` manifest, and
        the state's file; or None (no checkpoint recorded: a new run, one killed before its first
        checkpoint, or a checkpoint of another database sharing the artifacts root; or its file is gone).

        The file is looked up in this run's checkpoint directory by the recorded name, so a database
        moved with its artifacts still resumes.  Checkpoints written before 2026-12-15 recorded the
        directory, held ``state.pt`` and named no chunks: their chunks are those ending at or before the
        state's ``buffer_t`` (and such a state, renamed into place just before a crash kept it from being
        recorded, may be newer than the record)."""
        found = recorded_checkpoint(self.store, self.run_id, self.ckpt_dir)
        if found is None:
            return None
        path, step = found
        if path.name.startswith("state-"):
            return checkpoint.load(path, self.device), path
        state = checkpoint.load(path, self.device)  # the format before 2026-12-15
        if state is None or step > state["step"]:
            return None
        state["chunks"] = sorted(f.name for f in self.ckpt_dir.glob("buffer-*.pt")
                                 if _chunk_end(f.name) <= state["buffer_t"])
        return state, path

    def _load_checkpoint(self) -> bool:  # pragma: no mutate block
        """Restore the recorded checkpoint, or start from step 0; either way the store forgets every row
        written after the step training continues from (a run killed before its first checkpoint has
        flushed rows that its re-run writes again).  Then the files of the directory that the checkpoint
        does not need (left by a crash mid-checkpoint, or by a process that lost the run) are deleted,
        after the fenced rewind and never a later claim's (``_delete_unneeded_files``)."""
        recorded = self._recorded_checkpoint()
        if recorded is None:
            self.store.rewind(self.run_id, 0, attempt=self.attempt)
            self._delete_unneeded_files()
            return False
        state, self.state_file = recorded
        self.chunks = list(state["chunks"])
        for name in self.chunks:
            chunk = checkpoint.load(self.ckpt_dir / name)
            if self.buffer.t < int(chunk["start"]):
                self.buffer.t = int(chunk["start"])
            self.buffer.import_rows(chunk)
        if self.buffer.t != state["buffer_t"]:
            raise RuntimeError(f"replay chunks {self.chunks} hold rows up to {self.buffer.t}, "
                               f"the checkpoint expects {state['buffer_t']}")
        self.agent.load_state_dict(state["agent"])
        self.rng.bit_generator.state = state["np_rng"]
        torch.set_rng_state(state["torch_rng"])
        if state["cuda_rng"] is not None and self.device.type == "cuda":
            torch.cuda.set_rng_state_all(state["cuda_rng"])
        self.step, self.episode, self.saved_rows = state["step"], state["episode"], self.buffer.t
        self.stats_sum, self.n_stats = dict(state["stats_sum"]), state["n_stats"]
        self.store.rewind(self.run_id, self.step, attempt=self.attempt)
        self._delete_unneeded_files()
        self.ckpt_step = self.step
        return True

    def _delete_unneeded_files(self) -> None:  # pragma: no mutate block
        """Delete the checkpoint files the resumed checkpoint does not need, except those of a later
        claim: claims only increase, so such a file is a newer owner's, written while this process
        stalled after its fenced rewind (it learns it lost the run at its next write)."""
        keep = set(self.chunks) | ({self.state_file.name} if self.state_file is not None else set())
        mine = self.attempt if self.attempt is not None else float("inf")
        for pattern in CHECKPOINT_FILES:
            for f in self.ckpt_dir.glob(pattern):
                if f.name not in keep and _file_attempt(f.name) <= mine:
                    f.unlink(missing_ok=True)

    def _record_code(self) -> None:  # pragma: no mutate block
        """Add this process's code to the run's ``CODE_TAG``, and what computes its GEMMs to its
        ``GEMM_TAG``, from the step training resumes at."""
        if self.code is not None:
            old = self.store.tags(self.run_id)
            units = precision.units(self.device)
            self.store.set_tags(self.run_id, {
                CODE_TAG: code_history(old.get(CODE_TAG, ""), self.code, self.step),
                GEMM_TAG: code_history(old.get(GEMM_TAG, ""), units, self.step)}, attempt=self.attempt)

    def _check_artifacts_writable(self) -> None:  # pragma: no mutate block
        """Fail at once (not at the first checkpoint, minutes later) if checkpoints cannot be written."""
        probe = self.ckpt_dir / ".write-test"
        try:
            self.ckpt_dir.mkdir(parents=True, exist_ok=True)
            probe.write_bytes(b"ok")
            probe.unlink()
        except OSError as e:
            raise ArtifactWriteError(self.ckpt_dir, e) from None

    # -- evaluation --------------------------------------------------------------------------------------
    def _split_set(self, split: str) -> Contexts:  # pragma: no mutate block
        return self.agent.train_set if split == "train" else split_set(self.task, split)

    def _evaluate(self) -> None:  # pragma: no mutate block
        for split in self.cfg.eval.splits:
            kappas = self._split_set(split).stratified(self.cfg.eval.episodes)
            rolls = evaluate(self.agent, self.eval_envs, kappas, self.cfg.seed, split, self.device)
            rets = np.array([r.episode_return for r in rolls])
            if not np.isfinite(rets).all():  # a diverged policy: NaN actions, NaN rewards
                raise NonFiniteLoss(f"eval/{split}_return became {rets[~np.isfinite(rets)][0]} by step "
                                    f"{self.step} (the policy diverged)")
            self.pending_evals += [
                EvalRow(self.step, split, i, r.kappa, r.context.tolist(), r.episode_return, r.length)
                for i, r in enumerate(rolls)
            ]
            self._metric(f"eval/{split}_return", rets.mean())
            self._metric(f"eval/{split}_return_std", rets.std())
            self.last_eval[f"{split}_return"] = float(rets.mean())
        self._flush()

    # -- the loop ----------------------------------------------------------------------------------------
    def train(self) -> tuple[str, str]:  # pragma: no mutate block
        """Resume (or start) and train the run, which the caller has claimed (``ResultStore.claim_run``):
        only the claim's winner may load the checkpoint, as loading rewinds the store."""
        try:
            try:
                self._load_checkpoint()
                self._record_code()
                self._check_artifacts_writable()
                self._loop()
            except (KeyboardInterrupt, RunKilled) as e:
                try:
                    self._finish_safely("KILLED", f"interrupted ({type(e).__name__}) at step {self.step}; "
                                                  f"{self._resumes_from()}")
                except RunLost:  # still KILLED to the caller: a Ctrl-C must stop the whole batch
                    return "KILLED", f"interrupted at step {self.step}; the run had been taken over"
                return "KILLED", (f"interrupted at step {self.step}; re-run the same command to resume "
                                  f"({self._resumes_from()})")
            except RunLost:
                raise
            except Exception as e:
                reason = f"{type(e).__name__}: {e}"
                if not isinstance(e, (NonFiniteLoss, ArtifactWriteError)):
                    reason += "\n" + traceback.format_exc(limit=8)
                status, detail = self._finish_safely("FAILED", reason)
                return status, f"{type(e).__name__}: {e}" + detail.partition(reason)[2]
            try:
                self._finish_completed()
            except ArtifactWriteError as e:  # the final policy could not be written: not COMPLETED
                return self._finish_safely("FAILED", f"{type(e).__name__}: {e}")
        except RunLost as e:  # the run is another process's now: write nothing more, not even a status
            return "SKIPPED", f"stopped at step {self.step}: {e}"
        return "COMPLETED", ""

    def _resumes_from(self) -> str:  # pragma: no mutate block
        if self.ckpt_step:
            return f"it resumes from step {self.ckpt_step}, its last checkpoint"
        return "no checkpoint yet: it starts over"

    def _finish_completed(self) -> None:  # pragma: no mutate block
        """Keep the final policy, mark COMPLETED, then drop the replay chunks (in that order: a crash in
        between leaves either a resumable run or a completed one with some disk still to free)."""
        self._flush()
        try:
            path = save_policy(self.agent, self.ckpt_dir)
        except OSError as e:
            raise ArtifactWriteError(self.ckpt_dir, e) from None
        self.store.set_artifact(self.run_id, "policy", str(path), self.step, attempt=self.attempt)
        self.store.finish_run(self.run_id, "COMPLETED", attempt=self.attempt)
        self.store.delete_artifact(self.run_id, "checkpoint", attempt=self.attempt)
        for f in [f for pattern in CHECKPOINT_FILES for f in self.ckpt_dir.glob(pattern)]:
            f.unlink(missing_ok=True)

    def _finish_safely(self, status: str, reason: str) -> tuple[str, str]:  # pragma: no mutate block
        """Record the final ``status`` with ``reason``; returns ``(status, reason)`` plus what could not be
        written.  A flush that fails (the database's disk is full too, or it is unreachable) loses only
        the metrics since the last flush; the status is still written if it can be, and if it cannot the
        caller is told plainly (the run stays RUNNING until its process is seen to have exited)."""
        try:
            self._flush()
        except RunLost:
            raise
        except Exception as e:
            self.pending_metrics, self.pending_evals = [], []
            reason += f" (its last metrics could not be written: {_first_line(e)})"
        try:
            self.store.finish_run(self.run_id, status, reason, attempt=self.attempt)
        except RunLost:
            raise
        except Exception as e:
            return status, (f"{reason}; and the database could not be written ({_first_line(e)}): the run "
                            "shows as RUNNING there until it is seen to have stopped; re-run to resume")
        return status, reason

    def _begin_episode(self) -> tuple[np.ndarray, float | tuple[float, ...]]:
        kappa = self.agent.next_context(self.rng)
        self.env.set_kappa(kappa)
        obs, _ = self.env.reset(seed=derive_seed(self.cfg.seed, 0, self.episode))
        return obs, kappa

    def _loop(self) -> None:
        """One iteration per env step.  Everything logged at a step (episode, losses, evaluation) is logged
        before that step's checkpoint, and the next episode begins after it, so a checkpoint at step S
        holds exactly what an uninterrupted run has at S: resuming re-creates every later row as it was."""
        cfg, dev, buf, agent = self.cfg, self.device, self.buffer, self.agent
        act_dim = self.task.act_dim
        tracker = WindowTracker(1, agent.window, buf.sar_dim, dev)
        obs, kappa = self._begin_episode()
        first_obs, ep_start, ep_ret, ep_len = obs, buf.t, 0.0, 0
        ckpt_due = False
        t_log, s_log = time.perf_counter(), self.step
        self._last_flush = self._last_ckpt = time.monotonic()
        sps = 0.0
        while self.step < cfg.steps:
            self._raise_if_stopped()
            if self.step < cfg.sac.warmup_steps:
                a = self.rng.uniform(-1.0, 1.0, act_dim)
                log_prob = -act_dim * math.log(2.0)  # behaviour density of U[-1, 1]^d (BCPO's IW clip)
            else:
                o = torch.as_tensor(obs, dtype=torch.float32, device=dev).unsqueeze(0)
                w = tracker.get() if agent.window else None
                a = agent.act(o, w, False)[0].cpu().numpy().astype(np.float64)
                log_prob = getattr(agent, "behaviour_log_prob", 0.0)  # 0 where an agent keeps none
            nxt, r, term, trunc, _ = self.env.step(self.scale(a))
            buf.add(obs, a, r, nxt, term, self.env.context, ep_start, log_prob)
            if agent.window:
                sar = np.concatenate([obs, a, [r]]).astype(np.float32)
                tracker.push(torch.as_tensor(sar, device=dev).unsqueeze(0))
            obs, ep_ret, ep_len = nxt, ep_ret + r, ep_len + 1
            self.step += 1

            if self.step > cfg.sac.warmup_steps:
                for _ in range(cfg.sac.updates_per_step):
                    stats = agent.update(buf, self.step)
                    if list(self.stats_sum) == list(stats):  # one fused add, no new tensors
                        torch._foreach_add_(list(self.stats_sum.values()), list(stats.values()))
                    else:
                        for k, v in stats.items():
                            self.stats_sum[k] = self.stats_sum[k] + v if k in self.stats_sum else v.clone()
                    self.n_stats += 1
                if self.step == cfg.sac.warmup_steps + 1:
                    self._report(sps)  # the first update (and any pre-training) is over: training starts

            episode_over = term or trunc
            if episode_over:
                if not math.isfinite(ep_ret):
                    raise NonFiniteLoss(f"train/episode_return became {ep_ret} by step {self.step} "
                                        "(the policy diverged)")
                info = EpisodeInfo(kappa, ep_ret, ep_len, self.step, first_obs)
                self._metric("train/episode_return", ep_ret)
                self._metric("train/episode_length", ep_len)
                for k, v in context_metrics("train/kappa", kappa, self.task).items():
                    self._metric(k, v)
                for k, v in agent.on_episode_end(info, buf).items():
                    self._metric(k, float(v))
                self.episode += 1

            if self.step % LOG_INTERVAL == 0 or self.step == cfg.steps:
                now = time.perf_counter()
                sps = (self.step - s_log) / max(now - t_log, 1e-9)
                self._metric("time/sps", sps)
                if self.n_stats:
                    names = list(self.stats_sum)
                    # One host sync per log interval, never inside the update.
                    means = (torch.stack([self.stats_sum[k] for k in names]) / self.n_stats).tolist()
                    for k, v in zip(names, means, strict=True):
                        if not np.isfinite(v):
                            raise NonFiniteLoss(f"{k} became {v} by step {self.step}")
                        self._metric(k, v)
                    self.stats_sum, self.n_stats = {}, 0
                self._report(sps)
                if self.cores is not None:  # re-divide the host's cores (runs start and finish)
                    self._metric("time/threads", self.cores.refresh())
                t_log, s_log = time.perf_counter(), self.step

            if self.step % cfg.eval.interval == 0 or self.step == cfg.steps:
                self._evaluate()
                self._report(sps)
                ckpt_due = self.step < cfg.steps

            if episode_over:
                if ckpt_due or (self.step < cfg.steps
                                and time.monotonic() - self._last_ckpt >= CHECKPOINT_SECONDS):
                    self._save_checkpoint()
                    ckpt_due = False
                obs, kappa = self._begin_episode()
                first_obs, ep_start, ep_ret, ep_len = obs, buf.t, 0.0, 0
                tracker.reset()
            if time.monotonic() - self._last_flush > FLUSH_SECONDS:
                self._flush()
