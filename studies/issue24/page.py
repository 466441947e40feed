# ruff: noqa: E501  (the edits are the page's own lines, which are longer)
"""Issue 24's additions to docs/results.md, kept here until every cell of both sweeps is in the example.

    python studies/issue24/page.py            # after `bcpo runs prune ... --out results.db.example`
    python scripts/results_page.py docs/results.md && python scripts/results_page.py docs/results.md --check

The page's ``--check`` runs against the committed ``results.db.example``, which holds no issue-24 run until
the sweeps are done, so these edits cannot land before the data: each is an (anchor, replacement) pair on
the page as it is on main, applied once, and an anchor that is gone is an error (the page changed: merge
by hand).  The structure and the inline values are written; what the final numbers say (the "Reading it"
judgments and "What agrees") is written by whoever applies this, from the rendered page.
"""

from __future__ import annotations

import sys
from pathlib import Path

PAGE = Path(__file__).resolve().parents[2] / "docs" / "results.md"

EDITS: list[tuple[str, str]] = [
    ("""- `sweeps/cartpole-small.toml`: 9 algorithms × 5 seeds × 30k steps. `sweeps/hopper-small.toml`: 9 × 3 ×
  60k. The β ablation: six schedules × 2 seeds on CartPole.
""", """- `sweeps/cartpole-small.toml`: 9 algorithms × 5 seeds × 30k steps. `sweeps/hopper-small.toml`: 9 × 3 ×
  60k. The β ablation: six schedules × 2 seeds on CartPole.
- Issue 24: `sweeps/walker2d-small.toml`, 9 × 3 × 60k on Walker2d (the task of the README's first
  command), and `sweeps/tasks-small.toml`, BCPO and DR × 2 seeds × 30k on HalfCheetah, Ant and Humanoid:
  whether BCPO learns there at all at this budget.
"""),
    ("""and no ratio study ran there, so Hopper's BCPO change is not attributed to either. Walker2d,
  HalfCheetah, Ant and Humanoid have no runs here yet (issue 24).""",
     """and no ratio study ran there, so Hopper's BCPO change is not attributed to either. HalfCheetah, Ant
  and Humanoid have BCPO and DR only, 2 seeds each: below this page's 3-run rule for a verdict."""),
    ("""- Every "n" below says how many runs a number rests on: 5 per CartPole cell, 3 per Hopper cell, 2 per
  ablation schedule.""",
     """- Every "n" below says how many runs a number rests on: 5 per CartPole cell, 3 per Hopper and Walker2d
  cell, 2 per HalfCheetah, Ant and Humanoid cell and per ablation schedule."""),
    ("""bcpo sweep run sweeps/hopper-small.toml --db $DB        # 9 algorithms x 3 seeds x 60k steps
""", """bcpo sweep run sweeps/hopper-small.toml --db $DB        # 9 algorithms x 3 seeds x 60k steps
bcpo sweep run sweeps/walker2d-small.toml --db $DB      # issue 24: 9 algorithms x 3 seeds x 60k steps
bcpo sweep run sweeps/tasks-small.toml --db $DB         # issue 24: BCPO, DR x 3 tasks x 2 seeds x 30k
"""),
    ("""- **Steps.** A run lasts 30k steps on CartPole (60k on Hopper). The paper trains for 500k.""",
     """- **Steps.** A run lasts 30k steps on CartPole, HalfCheetah, Ant and Humanoid, 60k on Hopper and
  Walker2d. The paper trains for 500k."""),
    ("""Hopper <!-- = last bcpo hopper ib/beta -->0.0121<!-- /= -->.""",
     """Hopper <!-- = last bcpo hopper ib/beta -->0.0121<!-- /= -->, Walker2d <!-- = last bcpo walker2d ib/beta -->0<!-- /= -->."""),
    ("""  - The order says more about the box's load at the time than about the algorithms: one process timing
    two of them on the same box gave DR 125-133 and ObsAug 94-100 env steps/s.
""", """  - The order says more about the box's load at the time than about the algorithms: one process timing
    two of them on the same box gave DR 125-133 and ObsAug 94-100 env steps/s.
  - Issue 24's runs kept their `time/sps` rows, so their cost is a table (`bcpo report --table cost`):
    the training rate and the hours of each run, each step counted once over the sessions a run was
    resumed in. Two trainings shared the box throughout, on two machines of different speed (README,
    "What it costs"): the Walker2d runs of the first session ran 3-4× slower than the later ones.

<!-- bcpo report --table cost --format markdown --db results.db.example -->
<!-- end -->
"""),
    ("""## Figures
""", """## Walker2d, HalfCheetah, Ant and Humanoid (issue 24)

Walker2d has all nine methods at Hopper's budget (60k steps, 3 seeds); the other three tasks have BCPO
and DR at 30k steps, 2 seeds, to see whether either learns there at this budget. A return is read
against the warm-up's: the 3,000 uniform-random steps each run starts with (Table 4) score, per
episode, Walker2d <!-- = warmup walker2d -->0<!-- /= -->, HalfCheetah <!-- = warmup halfcheetah -->0<!-- /= -->, Ant <!-- = warmup ant -->0<!-- /= -->, Humanoid <!-- = warmup humanoid -->0<!-- /= --> (mean over every run's warm-up episodes, on its
training contexts).

- **Walker2d.** BCPO <!-- = asym-se bcpo walker2d test -->0<!-- /= --> (test return, seed mean ± SE), rank <!-- = rank bcpo walker2d test -->0<!-- /= -->; DR <!-- = asym-se dr walker2d test -->0<!-- /= -->;
  the paper's Table 2: BCPO 1652.0, DR 1715.5. BCPO's runs <!-- = per-run bcpo walker2d test -->0<!-- /= -->, DR's <!-- = per-run dr walker2d test -->0<!-- /= -->. Seed-mean
  test curve, BCPO <!-- = curve bcpo walker2d test 30000 -->0<!-- /= --> at 30k and <!-- = curve bcpo walker2d test 60000 -->0<!-- /= --> at 60k, DR <!-- = curve dr walker2d test 30000 -->0<!-- /= --> and <!-- = curve dr walker2d test 60000 -->0<!-- /= -->.
- **HalfCheetah** (30k): BCPO <!-- = asym-se bcpo halfcheetah test -->0<!-- /= -->, DR <!-- = asym-se dr halfcheetah test -->0<!-- /= --> (Table 2: 2449.7 for DR); at the first
  evaluation (5k) BCPO <!-- = curve bcpo halfcheetah test 5000 -->0<!-- /= -->, DR <!-- = curve dr halfcheetah test 5000 -->0<!-- /= -->.
- **Ant** (30k): BCPO <!-- = asym-se bcpo ant test -->0<!-- /= -->, DR <!-- = asym-se dr ant test -->0<!-- /= -->; at 5k BCPO <!-- = curve bcpo ant test 5000 -->0<!-- /= -->, DR <!-- = curve dr ant test 5000 -->0<!-- /= -->.
- **Humanoid** (30k): BCPO <!-- = asym-se bcpo humanoid test -->0<!-- /= -->, DR <!-- = asym-se dr humanoid test -->0<!-- /= -->; at 5k BCPO <!-- = curve bcpo humanoid test 5000 -->0<!-- /= -->, DR <!-- = curve dr humanoid test 5000 -->0<!-- /= -->.
- With 2 runs a side no claim on these three tasks gets a verdict (the claims table says "not
  resolved"): the numbers say whether each method left the random policy's return, not which is ahead.

BCPO's latent embedding on Walker2d's first BCPO run (as Fig. 7, its z projected onto each snapshot's top
two principal axes):

<!-- bcpo report --figure embedding --env walker2d --out docs/results/embedding-walker2d.png --db results.db.example -->
<!-- end -->

## Figures
"""),
    ("""- **Not measured here:** the other four MuJoCo tasks (Walker2d, HalfCheetah, Ant, Humanoid) and the
  paper's 500k-step budget.""",
     """- **Not measured here:** the paper's 500k-step budget, the six methods besides BCPO and DR on
  HalfCheetah, Ant and Humanoid, and any of the three at more than 2 seeds or 30k steps."""),
]


def main() -> None:
    text = PAGE.read_text(encoding="utf-8")
    missing = [old[:70] for old, _ in EDITS if text.count(old) != 1]
    if missing:
        sys.exit("anchors not found once on the page (merge by hand):\n  " + "\n  ".join(missing))
    for old, new in EDITS:
        text = text.replace(old, new, 1)
    PAGE.write_text(text, encoding="utf-8")
    print(f"applied {len(EDITS)} edits to {PAGE}; now run scripts/results_page.py on it")


if __name__ == "__main__":
    main()
