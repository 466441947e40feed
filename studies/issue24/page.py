# ruff: noqa: E501  (the edits are the page's own lines, which are longer)
"""Issue 24's additions to docs/results.md, in two stages: Walker2d's sweep, then the other three tasks'.

    python studies/issue24/page.py walker     # after `bcpo runs prune ... --out results.db.example`
    python studies/issue24/page.py tasks      # the same, once sweeps/tasks-small.toml is in as well
    python scripts/results_page.py docs/results.md && python scripts/results_page.py docs/results.md --check

The page's ``--check`` runs against the committed ``results.db.example``, so a stage's edits cannot land
before its data: each is an (anchor, replacement) pair on the page as the previous stage left it, applied
once, and an anchor that is gone is an error (the page changed: merge by hand).  A stage applied is
deleted from this file.  The structure and the inline values are written; what the final numbers say (the "Reading it"
judgments and "What agrees") is written by whoever applies this, from the rendered page.
"""

from __future__ import annotations

import sys
from pathlib import Path

PAGE = Path(__file__).resolve().parents[2] / "docs" / "results.md"

# Stage "walker": Walker2d's 27 cells, landed while the second sweep still runs.
WALKER: list[tuple[str, str]] = [
    ("""- `sweeps/cartpole-small.toml`: 9 algorithms × 5 seeds × 30k steps. `sweeps/hopper-small.toml`: 9 × 3 ×
  60k. The β ablation: six schedules × 2 seeds on CartPole.
""", """- `sweeps/cartpole-small.toml`: 9 algorithms × 5 seeds × 30k steps. `sweeps/hopper-small.toml`: 9 × 3 ×
  60k. The β ablation: six schedules × 2 seeds on CartPole.
- Issue 24: `sweeps/walker2d-small.toml`, 9 × 3 × 60k on Walker2d (the task of the README's first
  command). Its second sweep, `sweeps/tasks-small.toml` (BCPO and DR × 2 seeds × 30k on HalfCheetah, Ant
  and Humanoid), is still running across sessions (`studies/issue24/README.md`); none of its runs is in
  the example yet.
"""),
    ("""and no ratio study ran there, so Hopper's BCPO change is not attributed to either. Walker2d,
  HalfCheetah, Ant and Humanoid have no runs here yet (issue 24).""",
     """and no ratio study ran there, so Hopper's BCPO change is not attributed to either (nor Walker2d's,
  whose runs are at the same settings). HalfCheetah, Ant and Humanoid have no runs here yet (issue 24)."""),
    ("""- Every "n" below says how many runs a number rests on: 5 per CartPole cell, 3 per Hopper cell, 2 per
  ablation schedule.""",
     """- Every "n" below says how many runs a number rests on: 5 per CartPole cell, 3 per Hopper and Walker2d
  cell, 2 per ablation schedule."""),
    ("""bcpo sweep run sweeps/hopper-small.toml --db $DB        # 9 algorithms x 3 seeds x 60k steps
""", """bcpo sweep run sweeps/hopper-small.toml --db $DB        # 9 algorithms x 3 seeds x 60k steps
bcpo sweep run sweeps/walker2d-small.toml --db $DB      # issue 24: 9 algorithms x 3 seeds x 60k steps
"""),
    ("""- **Steps.** A run lasts 30k steps on CartPole (60k on Hopper). The paper trains for 500k.""",
     """- **Steps.** A run lasts 30k steps on CartPole, 60k on Hopper and Walker2d. The paper trains for 500k."""),
    ("""Hopper <!-- = last bcpo hopper ib/beta -->0.0121<!-- /= -->.""",
     """Hopper <!-- = last bcpo hopper ib/beta -->0.0121<!-- /= -->, Walker2d <!-- = last bcpo walker2d ib/beta -->0<!-- /= -->."""),
    ("""  - The order says more about the box's load at the time than about the algorithms: one process timing
    two of them on the same box gave DR 125-133 and ObsAug 94-100 env steps/s.
""", """  - The order says more about the box's load at the time than about the algorithms: one process timing
    two of them on the same box gave DR 125-133 and ObsAug 94-100 env steps/s.
  - Issue 24's runs kept their `time/sps` rows, so their cost is a table (`bcpo report --table cost`):
    the training rate and the hours of each run, each step counted once over the sessions a run was
    resumed in. Two trainings shared the box throughout, on session machines of different speed
    (README, "What it costs"), so a rate belongs to its run's machine: the three BCPO Walker2d runs,
    one config on three machines, are the per-run table's first rows.

<!-- bcpo report --table cost --format markdown --db results.db.example -->
<!-- end -->
"""),
    ("""## Figures
""", """## Walker2d (issue 24)

Walker2d has all nine methods at Hopper's budget (60k steps, 3 seeds). A return is read against the
warm-up's: the 3,000 uniform-random steps each run starts with (Table 4) score, per episode, <!-- = warmup walker2d -->0<!-- /= -->
(mean over every run's warm-up episodes, on its training contexts).

- **Walker2d.** BCPO <!-- = asym-se bcpo walker2d test -->0<!-- /= --> (test return, seed mean ± SE), rank <!-- = rank bcpo walker2d test -->0<!-- /= -->; DR <!-- = asym-se dr walker2d test -->0<!-- /= -->;
  the paper's Table 2: BCPO 1652.0, DR 1715.5. BCPO's runs <!-- = per-run bcpo walker2d test -->0<!-- /= -->, DR's <!-- = per-run dr walker2d test -->0<!-- /= -->. Seed-mean
  test curve, BCPO <!-- = curve bcpo walker2d test 30000 -->0<!-- /= --> at 30k and <!-- = curve bcpo walker2d test 60000 -->0<!-- /= --> at 60k, DR <!-- = curve dr walker2d test 30000 -->0<!-- /= --> and <!-- = curve dr walker2d test 60000 -->0<!-- /= -->.

BCPO's latent embedding on Walker2d's first BCPO run (as Fig. 7, its z projected onto each snapshot's top
two principal axes):

<!-- bcpo report --figure embedding --env walker2d --out docs/results/embedding-walker2d.png --db results.db.example -->
<!-- end -->

## Figures
"""),
    ("""- **Not measured here:** the other four MuJoCo tasks (Walker2d, HalfCheetah, Ant, Humanoid) and the
  paper's 500k-step budget.""",
     """- **Not measured here:** HalfCheetah, Ant and Humanoid (issue 24's second sweep, still running) and
  the paper's 500k-step budget."""),
    # the judgments, written from a preview with Walker2d's MSE and two PEARL runs still missing: re-read
    # each against the rendered numbers before landing
    ('| BCPO ahead of DR | Hopper | DR ahead: 1266.3 vs 1233.7 (Table 2) | <!-- = verdict bcpo-ahead-of-dr hopper -->not resolved<!-- /= -->: <!-- = claim bcpo-ahead-of-dr hopper -->0.667 [0.111, 1]<!-- /= --> | <!-- = verdict bcpo-ahead-of-dr hopper beta-over-run -->holds<!-- /= -->: <!-- = claim bcpo-ahead-of-dr hopper beta-over-run -->1 [1, 1]<!-- /= --> |\n',
     '| BCPO ahead of DR | Hopper | DR ahead: 1266.3 vs 1233.7 (Table 2) | <!-- = verdict bcpo-ahead-of-dr hopper -->not resolved<!-- /= -->: <!-- = claim bcpo-ahead-of-dr hopper -->0.667 [0.111, 1]<!-- /= --> | <!-- = verdict bcpo-ahead-of-dr hopper beta-over-run -->holds<!-- /= -->: <!-- = claim bcpo-ahead-of-dr hopper beta-over-run -->1 [1, 1]<!-- /= --> |\n| BCPO ahead of DR | Walker2d | DR ahead: 1715.5 vs 1652.0 (Table 2) | <!-- = verdict bcpo-ahead-of-dr walker2d -->0<!-- /= -->: <!-- = claim bcpo-ahead-of-dr walker2d -->0<!-- /= --> | no `beta-over-run` run on Walker2d |\n'),
    ('| MSE degrades out of distribution | Hopper | MSE keeps 0.03, DR 0.95 (Tables 2/6) | <!-- = verdict mse-degrades-ood hopper -->not resolved<!-- /= -->: <!-- = claim mse-degrades-ood hopper -->0.667 [0, 1]<!-- /= --> | (no BCPO in it: same as left) |\n',
     '| MSE degrades out of distribution | Hopper | MSE keeps 0.03, DR 0.95 (Tables 2/6) | <!-- = verdict mse-degrades-ood hopper -->not resolved<!-- /= -->: <!-- = claim mse-degrades-ood hopper -->0.667 [0, 1]<!-- /= --> | (no BCPO in it: same as left) |\n| MSE degrades out of distribution | Walker2d | MSE keeps 0.02, DR 0.99 (Tables 2/6) | <!-- = verdict mse-degrades-ood walker2d -->0<!-- /= -->: <!-- = claim mse-degrades-ood walker2d -->0<!-- /= --> | (no BCPO in it: same as left) |\n'),
    ('| BCPO degrades gracefully | Hopper | in words (Sec. 7.2, Fig. 5) | <!-- = verdict bcpo-graceful-stress hopper -->holds<!-- /= -->: <!-- = claim bcpo-graceful-stress hopper -->1.09 [0.975, 1.21]<!-- /= --> | <!-- = verdict bcpo-graceful-stress hopper beta-over-run -->not resolved<!-- /= -->: <!-- = claim bcpo-graceful-stress hopper beta-over-run -->0.958 [0.777, 1.15]<!-- /= --> |\n',
     '| BCPO degrades gracefully | Hopper | in words (Sec. 7.2, Fig. 5) | <!-- = verdict bcpo-graceful-stress hopper -->holds<!-- /= -->: <!-- = claim bcpo-graceful-stress hopper -->1.09 [0.975, 1.21]<!-- /= --> | <!-- = verdict bcpo-graceful-stress hopper beta-over-run -->not resolved<!-- /= -->: <!-- = claim bcpo-graceful-stress hopper beta-over-run -->0.958 [0.777, 1.15]<!-- /= --> |\n| BCPO degrades gracefully | Walker2d | in words (Sec. 7.2, Fig. 5) | <!-- = verdict bcpo-graceful-stress walker2d -->0<!-- /= -->: <!-- = claim bcpo-graceful-stress walker2d -->0<!-- /= --> | no `beta-over-run` run on Walker2d |\n'),
    ("| BCPO's clusters separate | Hopper | — (Fig. 7 is CartPole's) | <!-- = verdict latent-clusters hopper -->does not hold<!-- /= -->: <!-- = claim latent-clusters hopper -->0 [0, 0]<!-- /= --> | <!-- = verdict latent-clusters hopper beta-over-run -->does not hold<!-- /= -->: <!-- = claim latent-clusters hopper beta-over-run -->0 [0, 0]<!-- /= --> |\n",
     "| BCPO's clusters separate | Hopper | — (Fig. 7 is CartPole's) | <!-- = verdict latent-clusters hopper -->does not hold<!-- /= -->: <!-- = claim latent-clusters hopper -->0 [0, 0]<!-- /= --> | <!-- = verdict latent-clusters hopper beta-over-run -->does not hold<!-- /= -->: <!-- = claim latent-clusters hopper beta-over-run -->0 [0, 0]<!-- /= --> |\n| BCPO's clusters separate | Walker2d | — (Fig. 7 is CartPole's) | <!-- = verdict latent-clusters walker2d -->0<!-- /= -->: <!-- = claim latent-clusters walker2d -->0<!-- /= --> | no `beta-over-run` run on Walker2d |\n"),
    ('| Î_NCE → log N, probe high | Hopper | in words (Sec. 6) | <!-- = verdict nce-approaches-log-n hopper -->does not hold<!-- /= -->: <!-- = claim nce-approaches-log-n hopper -->0.987 [0.986, 0.989]<!-- /= --> | <!-- = verdict nce-approaches-log-n hopper beta-over-run -->does not hold<!-- /= -->: <!-- = claim nce-approaches-log-n hopper beta-over-run -->0.975 [0.974, 0.975]<!-- /= --> |\n',
     '| Î_NCE → log N, probe high | Hopper | in words (Sec. 6) | <!-- = verdict nce-approaches-log-n hopper -->does not hold<!-- /= -->: <!-- = claim nce-approaches-log-n hopper -->0.987 [0.986, 0.989]<!-- /= --> | <!-- = verdict nce-approaches-log-n hopper beta-over-run -->does not hold<!-- /= -->: <!-- = claim nce-approaches-log-n hopper beta-over-run -->0.975 [0.974, 0.975]<!-- /= --> |\n| Î_NCE → log N, probe high | Walker2d | in words (Sec. 6) | <!-- = verdict nce-approaches-log-n walker2d -->0<!-- /= -->: <!-- = claim nce-approaches-log-n walker2d -->0<!-- /= --> | no `beta-over-run` run on Walker2d |\n'),
    ('- **Sample efficiency** is measured against 80 % of *our own* BCPO final score,',
     "- **Walker2d** (60k steps, 3 runs each): every method but MSE is at <!-- = paper-ratio walker2d test -->0<!-- /= --> of Table 2's\n  value (ours over the paper's; MSE's 31.8 there is near zero, and ours did not collapse), and the seed means lie close together, BCPO <!-- = asym-se bcpo walker2d test -->0<!-- /= -->, DR <!-- = asym-se dr walker2d test -->0<!-- /= -->, SPaCE\n  <!-- = asym-se space walker2d test -->0<!-- /= -->, SPDRL <!-- = asym-se spdrl walker2d test -->0<!-- /= --> (seed mean ± SE), far above the warm-up's random\n  policy (<!-- = warmup walker2d -->0<!-- /= --> per episode): every method learns, and the order among them is inside seed noise.\n  The paper's Walker2d column is close together too (1389.9-1762.9 but for MSE's 31.8), with SPaCE\n  first.\n- **Sample efficiency** is measured against 80 % of *our own* BCPO final score,"),
    ('**Each claim, as measured** (CartPole, 5 runs a side; Hopper, 3):',
     '**Each claim, as measured** (CartPole, 5 runs a side; Hopper and Walker2d, 3):'),
    ('     the change.\n2. **MSE degrades out of distribution.**',
     "     the change.\n   - Walker2d: <!-- = claim bcpo-ahead-of-dr walker2d -->0<!-- /= -->, <!-- = verdict bcpo-ahead-of-dr walker2d -->0<!-- /= -->. The paper's Table 2 has DR ahead here as well\n     (1715.5 against 1652.0); BCPO's runs <!-- = per-run bcpo walker2d test -->0<!-- /= -->, DR's <!-- = per-run dr walker2d test -->0<!-- /= -->.\n2. **MSE degrades out of distribution.**"),
    ("Hopper <!-- = asym mse hopper test -->409.2<!-- /= --> / <!-- = asym mse hopper train -->416.5<!-- /= -->), unlike the paper's.",
     "Hopper <!-- = asym mse hopper test -->409.2<!-- /= --> / <!-- = asym mse hopper train -->416.5<!-- /= -->), unlike the paper's. Walker2d: <!-- = claim mse-degrades-ood walker2d -->0<!-- /= -->,\n   <!-- = verdict mse-degrades-ood walker2d -->0<!-- /= --> (MSE <!-- = asym mse walker2d test -->0<!-- /= --> / <!-- = asym mse walker2d train -->0<!-- /= -->)."),
    ("Hopper changes little anywhere (<!-- = stress-range dr hopper -->366-488<!-- /= --> over the whole grid), BCPO's spans <!-- = stress-range bcpo hopper -->370-541<!-- /= -->.",
     "Hopper changes little anywhere (<!-- = stress-range dr hopper -->366-488<!-- /= --> over the whole grid), BCPO's spans <!-- = stress-range bcpo hopper -->370-541<!-- /= -->.\n   Walker2d: <!-- = claim bcpo-graceful-stress walker2d -->0<!-- /= -->, <!-- = verdict bcpo-graceful-stress walker2d -->0<!-- /= -->; DR's seed mean spans <!-- = stress-range dr walker2d -->0<!-- /= -->\n   over the grid, BCPO's <!-- = stress-range bcpo walker2d -->0<!-- /= -->."),
    ('Hopper: <!-- = claim latent-clusters hopper -->0 [0, 0]<!-- /= -->, <!-- = verdict latent-clusters hopper -->does not hold<!-- /= -->.',
     'Hopper: <!-- = claim latent-clusters hopper -->0 [0, 0]<!-- /= -->, <!-- = verdict latent-clusters hopper -->does not hold<!-- /= -->; Walker2d: <!-- = claim latent-clusters walker2d -->0<!-- /= -->, <!-- = verdict latent-clusters walker2d -->0<!-- /= -->.'),
    ('Hopper: <!-- = claim nce-approaches-log-n hopper -->0.987 [0.986, 0.989]<!-- /= -->, <!-- = verdict nce-approaches-log-n hopper -->does not hold<!-- /= -->.',
     'Hopper: <!-- = claim nce-approaches-log-n hopper -->0.987 [0.986, 0.989]<!-- /= -->, <!-- = verdict nce-approaches-log-n hopper -->does not hold<!-- /= -->;\n   Walker2d: <!-- = claim nce-approaches-log-n walker2d -->0<!-- /= -->, <!-- = verdict nce-approaches-log-n walker2d -->0<!-- /= -->.'),
    ("- MSE does not collapse out of distribution, on CartPole or on Hopper.",
     "- MSE does not collapse out of distribution, on CartPole, Hopper or Walker2d (Table 2's Walker2d MSE\n  is 31.8; ours <!-- = asym mse walker2d test -->0<!-- /= -->)."),
    ("- Hopper's returns are a quarter to a half of Table 2's for most methods at 1/8 of its budget.",
     "- Hopper's returns are a quarter to a half of Table 2's for most methods at 1/8 of its budget, and\n  Walker2d's <!-- = paper-ratio walker2d test -->0<!-- /= --> of it for all but MSE."),
    ('  buffer the CartPole claim <!-- = verdict latent-clusters cartpole replay-gap-recency-1 -->holds<!-- /= --> (3 runs).',
     '  buffer the CartPole claim <!-- = verdict latent-clusters cartpole replay-gap-recency-1 -->holds<!-- /= --> (3 runs). On Walker2d, as on Hopper, no pair is disjoint at any\n  snapshot.'),
    ('ahead on both tasks; ours is in the claims table, per task and per β horizon.',
     'ahead on CartPole, Hopper and Walker2d; ours is in the claims table, per task and per β horizon.'),
]

# Stage "tasks": on the page as the "walker" stage left it, once `sweeps/tasks-small.toml` is in.
TASKS: list[tuple[str, str]] = [
    ("""command). Its second sweep, `sweeps/tasks-small.toml` (BCPO and DR × 2 seeds × 30k on HalfCheetah, Ant
  and Humanoid), is still running across sessions (`studies/issue24/README.md`); none of its runs is in
  the example yet.
""", """command), and `sweeps/tasks-small.toml`, BCPO and DR × 2 seeds × 30k on HalfCheetah, Ant and Humanoid:
  whether BCPO learns there at all at this budget.
"""),
    ("""whose runs are at the same settings). HalfCheetah, Ant and Humanoid have no runs here yet (issue 24).""",
     """whose runs are at the same settings). HalfCheetah, Ant and Humanoid have BCPO and DR only, 2 seeds
  each: below this page's 3-run rule for a verdict."""),
    ("""3 per Hopper and Walker2d
  cell, 2 per ablation schedule.""",
     """3 per Hopper and Walker2d
  cell, 2 per HalfCheetah, Ant and Humanoid cell and per ablation schedule."""),
    ("""bcpo sweep run sweeps/walker2d-small.toml --db $DB      # issue 24: 9 algorithms x 3 seeds x 60k steps
""", """bcpo sweep run sweeps/walker2d-small.toml --db $DB      # issue 24: 9 algorithms x 3 seeds x 60k steps
bcpo sweep run sweeps/tasks-small.toml --db $DB         # issue 24: BCPO, DR x 3 tasks x 2 seeds x 30k
"""),
    ("""- **Steps.** A run lasts 30k steps on CartPole, 60k on Hopper and Walker2d.""",
     """- **Steps.** A run lasts 30k steps on CartPole, HalfCheetah, Ant and Humanoid, 60k on Hopper and
  Walker2d."""),
    ("""## Walker2d (issue 24)

Walker2d has all nine methods at Hopper's budget (60k steps, 3 seeds). A return is read against the
warm-up's: the 3,000 uniform-random steps each run starts with (Table 4) score, per episode, <!-- = warmup walker2d -->""",
     """## Walker2d, HalfCheetah, Ant and Humanoid (issue 24)

Walker2d has all nine methods at Hopper's budget (60k steps, 3 seeds); the other three tasks have BCPO
and DR at 30k steps, 2 seeds, to see whether either learns there at this budget. A return is read
against the warm-up's: the 3,000 uniform-random steps each run starts with (Table 4) score, per
episode, HalfCheetah <!-- = warmup halfcheetah -->0<!-- /= -->, Ant <!-- = warmup ant -->0<!-- /= -->, Humanoid <!-- = warmup humanoid -->0<!-- /= -->, Walker2d <!-- = warmup walker2d -->"""),
    ("""
BCPO's latent embedding on Walker2d's first BCPO run""",
     """- **HalfCheetah** (30k): BCPO <!-- = asym-se bcpo halfcheetah test -->0<!-- /= -->, DR <!-- = asym-se dr halfcheetah test -->0<!-- /= --> (Table 2: BCPO 3129.1, DR 2449.7); at the
  first evaluation (5k) BCPO <!-- = curve bcpo halfcheetah test 5000 -->0<!-- /= -->, DR <!-- = curve dr halfcheetah test 5000 -->0<!-- /= -->.
- **Ant** (30k): BCPO <!-- = asym-se bcpo ant test -->0<!-- /= -->, DR <!-- = asym-se dr ant test -->0<!-- /= --> (Table 2: BCPO 1964.6, DR 1685.3); at 5k BCPO <!-- = curve bcpo ant test 5000 -->0<!-- /= -->, DR <!-- = curve dr ant test 5000 -->0<!-- /= -->.
- **Humanoid** (30k): BCPO <!-- = asym-se bcpo humanoid test -->0<!-- /= -->, DR <!-- = asym-se dr humanoid test -->0<!-- /= --> (Table 2: BCPO 2105.6, DR 2018.5); at 5k BCPO <!-- = curve bcpo humanoid test 5000 -->0<!-- /= -->, DR <!-- = curve dr humanoid test 5000 -->0<!-- /= -->.
- With 2 runs a side no claim on these three tasks gets a verdict (the claims table says "not
  resolved"): the numbers say whether each method left the random policy's return, not which is ahead.

BCPO's latent embedding on Walker2d's first BCPO run"""),
    ("""- **Not measured here:** HalfCheetah, Ant and Humanoid (issue 24's second sweep, still running) and
  the paper's 500k-step budget.""",
     """- **Not measured here:** the paper's 500k-step budget, the six methods besides BCPO and DR on
  HalfCheetah, Ant and Humanoid, and any of the three at more than 2 seeds or 30k steps."""),
    ("""ahead on CartPole, Hopper and Walker2d; ours is in the claims table""",
     """ahead on CartPole, Hopper and Walker2d and BCPO ahead on HalfCheetah, Ant and Humanoid; ours is in
the claims table"""),
]

TASKS.append(("""**Reading it.**
- The aggregate needs the same number of runs on each task, so CartPole contributes its seeds 0-2 of 5
  (the claims below use all five).
- The probability of improvement averages the two tasks. ObsAug's row reads 0.50 against nearly
  everyone because it is last on CartPole (P = 0) and first on Hopper (P = 1): its place depends on the
  task, it is not level with the others.""", """**Reading it.**
- The aggregate keeps the tasks every method has runs on: CartPole, Hopper and Walker2d. HalfCheetah,
  Ant and Humanoid, with BCPO and DR only, are left out (their numbers are in Table 2 and in the
  Walker2d-and-three-tasks section).
- It needs the same number of runs on each task, so CartPole contributes its seeds 0-2 of 5 (the claims
  below use all five).
- The probability of improvement averages the three tasks. ObsAug's row reads about 0.50 against
  everyone because it is last on CartPole (P = 0), first on Hopper (P = 1) and in the middle on
  Walker2d: its place depends on the task, it is not level with the others."""))

STAGES = {"walker": WALKER, "tasks": TASKS}


def main() -> None:
    if len(sys.argv) != 2 or sys.argv[1] not in STAGES:
        sys.exit(f"usage: page.py {{{'|'.join(STAGES)}}}")
    edits = STAGES[sys.argv[1]]
    text = PAGE.read_text(encoding="utf-8")
    missing = [old[:70] for old, _ in edits if text.count(old) != 1]
    if missing:
        sys.exit("anchors not found once on the page (merge by hand):\n  " + "\n  ".join(missing))
    for old, new in edits:
        text = text.replace(old, new, 1)
    PAGE.write_text(text, encoding="utf-8")
    print(f"applied {len(edits)} edits ({sys.argv[1]}) to {PAGE}; now run scripts/results_page.py on it")


if __name__ == "__main__":
    main()
