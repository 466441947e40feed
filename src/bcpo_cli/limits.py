"""Upper bounds on the counts a user types: seeds, steps, rollouts, kappa points, workers, threads, sizes.

Each is far above anything the paper runs (5 seeds, 500k steps, 50 rollouts, a 50-point kappa grid) and
low enough that a slip of the keyboard (three zeros too many) is refused at once, with exit code 2 and
the valid range, instead of hanging while it builds a billion configs or allocates a buffer that does
not fit (``bcpo train --seeds 1000000000 --dry-run`` and ``bcpo stress --kappa 0.1:5.0:100000000``
did).  The seed and step ceilings also keep every value inside the database's 32-bit integer columns
(PostgreSQL ``INTEGER``).  ``config.check_count`` checks a value against one; docs/bad-input.md
lists them.
"""

from __future__ import annotations

MAX_SEEDS = 1_000
"""Seeds one command or sweep cell trains (paper: 5)."""
MAX_SEED = 2**31 - 1
"""Largest seed value (a 32-bit integer column)."""
MAX_STEPS = 100_000_000
"""Environment steps per run (paper: 500k, so 200 times that)."""
MAX_EPISODES = 10_000
"""Rollouts of one evaluation, or per kappa of a grid (Table 4: 50; ``bcpo stress``: 5)."""
MAX_KAPPA_POINTS = 10_000
"""Points of a kappa grid ``A:B:N`` (Fig. 5: 50)."""
MAX_ROLLOUTS = 100_000
"""Rollouts per run of one post-hoc evaluation (points x rollouts per kappa; Fig. 5: 50 x 5 = 250, so
400 times that).  `stress --kappa 0.1:5.0:10000 --episodes 100` asked for 1,000,000."""
MAX_WORKERS = 256
"""Local worker processes (each is a whole training process)."""
MAX_THREADS = 256
"""Torch threads per run."""
MAX_UPDATES_PER_STEP = 1_000
"""SAC gradient steps per environment step (Table 4: 1)."""
TAG_KEY_CHARS = 64
"""Characters of a tag key (``tags.key``, VARCHAR(64)): checked before writing, so SQLite (which does not
enforce a VARCHAR length) and PostgreSQL (which refuses) take the same tags."""
TAG_VALUE_CHARS = 255
"""Characters of a tag value (``tags.value``, VARCHAR(255))."""
TASK_NAME_CHARS = 32
"""Characters of a task's name (``runs.env``, VARCHAR(32))."""
MAX_WIDTH = 65_536
"""A hidden layer's width or a batch size (Table 3: 256)."""
MAX_SETTING_INT = MAX_STEPS
"""Largest integer any config setting takes (a step count, an interval, a buffer size): 100,000,000."""
MAX_SETTING_FLOAT = 1e6
"""Largest magnitude of any real-valued config setting (learning rates, weights, context bounds: the paper's
are <= 10); each setting's own range then narrows it."""
MAX_RUN_CORE_HOURS = 1_000_000
"""The estimated core-hours of one run (``cost.run_cpu_seconds``; the paper's largest run is ~100 here):
a run estimated past it is refused before anything is written."""
MAX_RUN_MEMORY_FRACTION = 0.9
"""A run's networks, optimiser state and replay buffer (``cost.run_memory_bytes``) must fit in this share
of the machine's physical memory."""
