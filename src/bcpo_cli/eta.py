"""What a run's progress bar says: the phase it is in and an ETA from the rate of the phase that takes the
rest of the run.

A run has up to three phases: the warm-up (Table 4: 3,000 uniform-random steps, no updates: ~1,000 env
steps/s here), BCPO's encoder pre-training (``n_pretrain`` encoder steps inside the first update, minutes
during which no env step is taken), then training (an update per step: 1-10 env steps/s for BCPO).  A
rate measured over the warm-up predicted 10 minutes for a 14-hour run, and the bar then froze with that
ETA through the pre-training.  So the ETA is the remaining steps over the *training* rate only, measured
from the first report after the pre-training ended (the trainer reports right after the first update);
during the warm-up and the pre-training, and until training has advanced, the ETA is unknown (shown as
"?"), which is the truth: nothing measured yet says how fast training will go.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .store import ResultStore, RunRecord

WARMUP = "warm-up"
PRETRAIN = "encoder pre-training"
TRAINING = "training"


def phase_of(step: int, warmup: int, pretraining: bool = False) -> str:
    """The phase of a run at ``step`` (``pretraining``: the trainer said the first update is running)."""
    if pretraining:
        return PRETRAIN
    return WARMUP if step <= warmup else TRAINING


def eta_seconds(step: int, now: float, total: int, start: tuple[int, float] | None) -> float | None:
    """Seconds left at ``step`` (time ``now``) of a ``total``-step run, at the rate since ``start`` =
    (step, time) of the first training-phase report; None while that rate is unknown."""
    if start is None or step <= start[0] or now <= start[1]:
        return None
    rate = (step - start[0]) / (now - start[1])
    return max(total - step, 0) / rate


@dataclass
class RunClock:
    """Per run: turns the trainer's reports into (phase, ETA) for the bar."""

    total: int
    warmup: int
    start: tuple[int, float] | None = field(default=None)
    """The first report of the training phase (after any pre-training): where the training rate starts."""

    def observe(self, step: int, now: float, pretraining: bool = False) -> tuple[str, float | None]:
        phase = phase_of(step, self.warmup, pretraining)
        if phase == TRAINING and self.start is None:
            self.start = (step, now)
        return phase, eta_seconds(step, now, self.total, self.start) if phase == TRAINING else None


def format_eta(seconds: float | None) -> str:
    """``h:mm:ss``, or ``?`` when unknown."""
    if seconds is None:
        return "?"
    s = round(seconds)
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


# -- rate and ETA of a RUNNING run from the store alone (``bcpo runs list``, from any terminal or host) ---

STALE = "stale"


@dataclass(frozen=True)
class StoredProgress:
    """What ``bcpo runs list`` shows for a RUNNING run: env steps/s of its training phase and seconds left;
    None where unknown.  ``note`` says why: ``stale``, ``warm-up``, ``encoder pre-training``, ``measuring``
    (training, but no stored progress since its first stored point yet), else ""."""

    rate: float | None
    eta: float | None
    note: str = ""


def training_start(rows: Sequence[tuple[int, float]], warmup: int, attempt_start: float,
                   ) -> tuple[int, float] | None:
    """The first stored point of the current attempt's training phase: the earliest (step, wall time) of
    ``rows`` (the run's ``time/sps`` rows, logged every ``LOG_INTERVAL`` steps) with step > ``warmup``
    (after the first update, so after BCPO's encoder pre-training) and a wall time at or after
    ``attempt_start`` (when this attempt claimed the run: a resumed run keeps the rows of its earlier
    attempts up to its checkpoint, and an interval reaching back to them would count the time it lay dead)."""
    pts = [(s, t) for s, t in rows if s > warmup and t >= attempt_start]
    return min(pts) if pts else None


def stored_progress(steps: int, warmup: int, steps_done: int, heartbeat: float | None,
                    start: tuple[int, float] | None, now: float, stale: bool = False) -> StoredProgress:
    """Rate and ETA of a RUNNING run from stored numbers: ``steps_done`` at ``heartbeat`` (the runs row,
    written together by the training process), ``start`` (``training_start``).  The rate is the steps
    advanced between the two over the seconds between them (both stamped by the training host's clock);
    the ETA is the steps left at that rate less the time since the heartbeat (the viewer's clock).  A
    ``stale`` run (``RunRecord.stale_reason``) has neither: its process is gone or cut off."""
    if stale:
        return StoredProgress(None, None, STALE)
    if start is None:  # nothing stored yet says how fast training goes (the warm-up's rate is not it)
        return StoredProgress(None, None, WARMUP if steps_done <= warmup else
                              PRETRAIN if steps_done == warmup + 1 else "measuring")
    if heartbeat is None or steps_done <= start[0] or heartbeat <= start[1]:
        return StoredProgress(None, None, "measuring")  # no training progress since the start point yet
    rate = (steps_done - start[0]) / (heartbeat - start[1])
    return StoredProgress(rate, max(max(steps - steps_done, 0) / rate - max(now - heartbeat, 0.0), 0.0))


def epoch(t: datetime) -> float:
    """A stored naive-UTC timestamp (``store.utcnow``) in epoch seconds, as metric wall times are."""
    return t.replace(tzinfo=timezone.utc).timestamp()


def run_progress(store: ResultStore, rec: RunRecord, now: float) -> StoredProgress:
    """A RUNNING run's training rate and ETA from its row and its ``time/sps`` rows (``bcpo runs list``,
    ``bcpo serve``)."""
    warmup = int(json.loads(rec.config_json).get("sac", {}).get("warmup_steps", 0))
    start = None
    if rec.started_at is not None:
        start = training_start(store.metric_times(rec.id, "time/sps", warmup), warmup, epoch(rec.started_at))
    beat = epoch(rec.heartbeat_at) if rec.heartbeat_at is not None else None
    return stored_progress(rec.steps, warmup, rec.steps_done, beat, start, now, stale=rec.stale)
