"""Keep an annotated results page in step with its database: every generated block of the page is the
output of the ``bcpo report`` command written in its opening marker, and only the text between blocks is
written by hand.

    <!-- bcpo report --table testing --format markdown --db results.db.example -->
    ...the command's output, written by this script...
    <!-- end -->

    <!-- bcpo report --figure stress --out docs/results/stress.png --db results.db.example -->
    ![stress](results/stress.png)
    <!-- end -->

``python scripts/results_page.py docs/results.md`` re-runs every block's command (from the repository
root, where the paths in the markers are relative) and rewrites the blocks; ``--check`` rewrites nothing
and exits 1 when a table block differs from what its command prints now (figures are images: ``--check``
only checks that the command still runs).

Numbers in the prose come from the database too (issue 21: a reader found stale hand-written ones):
``<!-- = KIND ARGS -->366-488<!-- /= -->`` is rewritten with ``VALUES[KIND](store, *ARGS)``, and
``--check`` reports one that differs.  The kinds (the database is the page's ``--db``, ``PAGE_DB``; the
runs are the main COMPLETED runs of ALGO on ENV, or with ARM the runs of ``--arm ARM`` in their place):

- ``curve ALGO ENV SPLIT STEP [ARM]``: the seed mean of ``eval/{SPLIT}_return`` at STEP, "%.0f";
- ``asym ALGO ENV SPLIT [ARM]``: the seed mean of the asymptotic return (each run's last 5 evaluations,
  as Tables 2 and 6 take it), "%.1f";
- ``asym-se ALGO ENV SPLIT [ARM]``: that mean ± its standard error (seed sd / sqrt n), "%.1f ± %.1f";
- ``rank ALGO ENV SPLIT [ARM]``: its rank by seed mean in the Table 2 / Table 6 column, "r of n";
- ``per-run ALGO ENV SPLIT [ARM]``: each run's asymptotic return, lowest first, "{:,.0f}" joined by
  ", " (so 1,234);
- ``last ALGO ENV KEY [ARM]``: the mean over runs of metric KEY's last logged value, "%.3g";
- ``stress-range ALGO ENV [ARM]``: lowest and highest over kappa of the seed-mean stress return, "lo-hi";
- ``wall ALGO ENV [ARM]``: the mean over the runs of the recorded wall minutes (ended - started),
  "%.1f";
- ``runs ALGO ENV [ARM]``: the number of runs;
- ``warmup ENV``: the mean return of the warm-up's training episodes (Table 4: uniform-random actions,
  no updates, so a random policy's return on each run's training contexts), per run and then the mean
  over every main COMPLETED run on ENV, "%.0f": the floor a return is read against for "learned";
- ``claim KEY ENV [ARM]``: the claims table's value and 95 % CI of claim KEY (``claims.CLAIMS``) on ENV,
  "v [lo, hi]" as the table prints it (with ARM, ``--arm ARM``'s runs in place of the main ones);
- ``verdict KEY ENV [ARM]``: that row's verdict;
- ``verdict-tasks KEY VERDICT``: the tasks whose claim KEY has VERDICT, joined by ", " ("none");
- ``data-date``: the day the newest COMPLETED run ended, "%Y-%m-%d" (the page's status date);
- ``beta-end``: the largest β a main BCPO run ended at, "%.2g" (what the budget says of β);
- ``paper-ratio ENV SPLIT``: lowest and highest over the methods with runs on ENV of our seed-mean
  asymptotic return over the paper's (Table 2 / Table 6), "%.2f-%.2f", leaving out a paper cell under 5 %
  of its column's largest |mean| (the tables' † rule).
"""

from __future__ import annotations

import argparse
import inspect
import os
import re
import shlex
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BLOCK = re.compile(r"(<!-- (bcpo report [^\n]*?) -->\n)(.*?)(<!-- end -->)", re.S)
VALUE = re.compile(r"(<!-- = ([^\n]*?) -->)(.*?)(<!-- /= -->)", re.S)
PAGE_DB = "sqlite:///results.db.example"


def _main_runs(store, algo: str, env: str, arm: str = ""):
    from bcpo_cli.reports.data import Selection, completed, load_runs

    runs = completed(load_runs(store, Selection(algo, env, arm=arm or None)))
    if runs.empty:
        raise SystemExit(f"no COMPLETED {'main' if not arm else arm} {algo}/{env} run in the page's database")
    # an arm stands in only for the (algo, env) it covers: elsewhere --arm gives the main runs, which
    # would put a main number where the page means the arm's
    if arm and not any(t.get("arm") == arm for t in runs.tags):
        arms = sorted({t["arm"] for t in load_runs(store, Selection(algo, env), main_only=False).tags
                       if "arm" in t})
        raise SystemExit(f"arm {arm!r} has no COMPLETED {algo}/{env} run; arms there: "
                         f"{', '.join(arms) or 'none'}")
    return runs


def _curve(store, algo: str, env: str, split: str, step: str, arm: str = "") -> str:
    from bcpo_cli.reports.data import curves

    c = curves(store, _main_runs(store, algo, env, arm), split)
    at = c[c.step == int(step)]
    if at.empty:
        raise SystemExit(f"no {split} evaluation of {algo}/{env} at step {step}")
    return f"{at.value.mean():.0f}"


def _scores(store, algo: str, env: str, split: str, arm: str = ""):
    from bcpo_cli.reports.data import curves
    from bcpo_cli.reports.tables import asymptotic_returns

    scores = asymptotic_returns(curves(store, _main_runs(store, algo, env, arm), split)).score
    if scores.empty:
        raise SystemExit(f"no {split} evaluations of {algo}/{env}{f' (arm {arm})' if arm else ''}")
    return scores


def _asym(store, algo: str, env: str, split: str, arm: str = "") -> str:
    return f"{_scores(store, algo, env, split, arm).mean():.1f}"


def _asym_se(store, algo: str, env: str, split: str, arm: str = "") -> str:
    s = _scores(store, algo, env, split, arm)
    return f"{s.mean():.1f} ± {s.std(ddof=1) / len(s) ** 0.5:.1f}"


def _rank(store, algo: str, env: str, split: str, arm: str = "") -> str:
    from bcpo_cli.reports.data import Selection
    from bcpo_cli.reports.tables import results_table

    _main_runs(store, algo, env, arm)  # the same refusals as every kind
    t = results_table(store, split, Selection(arm=arm or None))
    row = t[(t.algo == algo) & (t.env == env)]
    if row.empty or row["rank"].isna().all():
        raise SystemExit(f"{algo}/{env} has no rank in the {split} table (a reference row, no runs, or "
                         "too few methods with 3+ runs to rank the column)")
    return f"{int(row['rank'].iloc[0])} of {int(((t.env == env) & t['rank'].notna()).sum())}"


def _per_run(store, algo: str, env: str, split: str, arm: str = "") -> str:
    return ", ".join(f"{v:,.0f}" for v in sorted(_scores(store, algo, env, split, arm)))


def _last(store, algo: str, env: str, key: str, arm: str = "") -> str:
    from bcpo_cli.reports.data import metric_frame

    m = metric_frame(store, _main_runs(store, algo, env, arm), key)
    if m.empty:
        raise SystemExit(f"no {key} rows of {algo}/{env} in the page's database")
    return f"{m.sort_values('step').groupby('run_id').value.last().mean():.3g}"


def _stress_range(store, algo: str, env: str, arm: str = "") -> str:
    from bcpo_cli.reports.data import evaluation_rows

    e = evaluation_rows(store, _main_runs(store, algo, env, arm), "stress")
    per_kappa = e.groupby(["seed", "kappa"]).episode_return.mean().groupby("kappa").mean()
    return f"{per_kappa.min():.0f}-{per_kappa.max():.0f}"


def _wall(store, algo: str, env: str, arm: str = "") -> str:
    ids = [int(i) for i in _main_runs(store, algo, env, arm).run_id]
    mins = [(r.ended_at - r.started_at).total_seconds() / 60 for r in store.list_runs(ids=ids)
            if r.ended_at and r.started_at]
    return f"{sum(mins) / len(mins):.1f}"


def _runs(store, algo: str, env: str, arm: str = "") -> str:
    return str(len(_main_runs(store, algo, env, arm)))


def _warmup(store, env: str) -> str:
    from bcpo_cli.reports.data import Selection, completed, load_runs, metric_frame

    runs = completed(load_runs(store, Selection(env=env)))
    m = metric_frame(store, runs, "train/episode_return")
    warm = dict(zip(runs.run_id, (int(p.get("sac.warmup_steps", 0)) for p in runs.params), strict=True))
    m = m[m.step <= m.run_id.map(warm)]  # episodes that ended within their run's warm-up
    if m.empty:
        raise SystemExit(f"no warm-up episode of a COMPLETED {env} run in the page's database")
    return f"{m.groupby('run_id').value.mean().mean():.0f}"


def _paper_ratio(store, env: str, split: str) -> str:
    """"lo-hi" of our seed-mean asymptotic return over the paper's (Table 2 for test, Table 6 for train)
    across the methods with main runs on ``env``, leaving out a paper cell under ``NEAR_ZERO`` of its
    column's largest |mean| (the tables' † rule: a ratio to a number near zero says nothing)."""
    from bcpo_cli.reports import paper
    from bcpo_cli.reports.data import Selection, completed, load_runs
    from bcpo_cli.reports.tables import NEAR_ZERO

    ref = {a: v[0] for (a, e), v in paper.table(split).items() if e == env}
    if not ref:
        raise SystemExit(f"the paper has no {env!r} column")
    top = max(abs(v) for v in ref.values())
    have = set(completed(load_runs(store, Selection(env=env))).algo)
    ratios = [float(_scores(store, a, env, split).mean()) / v for a, v in ref.items()
              if a in have and abs(v) >= NEAR_ZERO * top]
    if not ratios:
        raise SystemExit(f"no method with runs on {env!r} has a paper value to compare")
    lo, hi = f"{min(ratios):.2f}", f"{max(ratios):.2f}"
    return lo if lo == hi else f"{lo}-{hi}"


_CLAIMS: dict[str, object] = {}


def _claims_table(store, arm: str = ""):
    """The claims table of the page's database (with ARM, of ``--arm ARM``), once per arm and page: its
    bootstraps are the slow part."""
    from bcpo_cli.reports.claims import claims
    from bcpo_cli.reports.data import Selection

    if arm not in _CLAIMS:
        _CLAIMS[arm] = claims(store, Selection(arm=arm or None))
    return _CLAIMS[arm]


def _claim_row(store, key: str, env: str, arm: str = ""):
    from bcpo_cli.reports.claims import CLAIMS

    if key not in CLAIMS:
        raise SystemExit(f"unknown claim {key!r}; valid: {', '.join(CLAIMS)}")
    t = _claims_table(store, arm)
    row = t[(t.claim == key) & (t.env == env)]
    if row.empty:
        where = f" (arm {arm})" if arm else ""
        raise SystemExit(f"no claim {key!r} on {env!r} in the page's database{where}")
    return row.iloc[0]


def _claim(store, key: str, env: str, arm: str = "") -> str:
    from bcpo_cli.reports.formats import claim_value

    r = _claim_row(store, key, env, arm)
    return claim_value(r.value, r.lo, r.hi)


def _verdict(store, key: str, env: str, arm: str = "") -> str:
    return str(_claim_row(store, key, env, arm).verdict)


def _verdict_tasks(store, key: str, verdict: str) -> str:
    """The tasks (labels, in the tables' order) whose claim KEY has VERDICT, joined; "none"."""
    from bcpo_cli.reports.data import env_label, order_envs

    t = _claims_table(store)
    envs = [e for e in order_envs(t.env) if ((t.claim == key) & (t.env == e) & (t.verdict == verdict)).any()]
    return ", ".join(env_label(e) for e in envs) or "none"


def _data_date(store) -> str:
    """The day the newest COMPLETED run of the database ended, "%Y-%m-%d": the data's date."""
    ends = [r.ended_at for r in store.list_runs(status="COMPLETED") if r.ended_at is not None]
    if not ends:
        raise SystemExit("no COMPLETED run with an end time in the page's database")
    return max(ends).strftime("%Y-%m-%d")


def _beta_end(store) -> str:
    """The largest β a main COMPLETED BCPO run ended at (``ib/beta``'s last row), "%.2g"."""
    from bcpo_cli.reports.claims import summary

    return f"{summary(store).attrs['beta_end']:.2g}"


VALUES = {"curve": _curve, "asym": _asym, "asym-se": _asym_se, "rank": _rank, "per-run": _per_run,
          "last": _last, "stress-range": _stress_range, "wall": _wall, "runs": _runs, "warmup": _warmup,
          "claim": _claim, "verdict": _verdict, "paper-ratio": _paper_ratio,
          "verdict-tasks": _verdict_tasks, "data-date": _data_date, "beta-end": _beta_end}


def value(store, spec: str) -> str:
    """The text of one inline number ``KIND ARGS``."""
    kind, *args = shlex.split(spec)
    if kind not in VALUES:
        raise SystemExit(f"unknown inline value {kind!r}; valid: {', '.join(VALUES)}")
    f = VALUES[kind]
    try:
        inspect.signature(f).bind(store, *args)
    except TypeError:
        params = list(inspect.signature(f).parameters.values())[1:]
        want = " ".join(p.name.upper() if p.default is p.empty else f"[{p.name.upper()}]" for p in params)
        raise SystemExit(f"inline value {spec!r}: {kind} takes {want}") from None
    return f(store, *args)


def run(command: str) -> str:
    """The output of one ``bcpo report`` command line, run in-process (exit status 0 required)."""
    from typer.testing import CliRunner

    from bcpo_cli.cli import app

    args = shlex.split(command)[1:]
    r = CliRunner().invoke(app, args, catch_exceptions=False)
    if r.exit_code != 0:
        raise SystemExit(f"`{command}` exited {r.exit_code}:\n{r.output}")
    return r.stdout


def block_body(command: str, page: Path, check: bool) -> str:
    """A block's new text: a table command's output, or a figure command's image link (drawn anew, or
    with ``check`` drawn into a scratch directory so the committed image stays)."""
    args = shlex.split(command)
    if "--figure" not in args:
        return run(command)
    i = args.index("--out") + 1
    target = ROOT / args[i]
    if check:
        with tempfile.TemporaryDirectory() as d:
            args[i] = str(Path(d) / target.name)
            run(shlex.join(args))
    else:
        target.parent.mkdir(parents=True, exist_ok=True)
        run(command)
    name = args[args.index("--figure") + 1]
    return f"![{name}]({os.path.relpath(target, page.parent)})\n"


def _no_line_starts_with_a_value(text: str) -> str:
    """Join each prose line that begins with an inline value to the line before it.  In CommonMark (and
    GitHub's renderer) a line starting with ``<!--`` opens an HTML block that breaks off the paragraph
    or list item it continues: the rest of the line is shown raw, outside its bullet."""
    out: list[str] = []
    for line in text.split("\n"):
        prev = out[-1].strip() if out else ""
        if (line.lstrip().startswith("<!-- = ") and prev
                and not prev.startswith(("<!--", "#", "|", "```", "![", "**"))):
            out[-1] = out[-1].rstrip() + " " + line.lstrip()
        else:
            out.append(line)
    return "\n".join(out)


def refresh(page: Path, check: bool = False) -> list[str]:
    """Rewrite (or, with ``check``, compare) every block of ``page``; returns the commands whose table
    output differs from the page."""
    text = page.read_text(encoding="utf-8")
    stale: list[str] = []

    def sub(m: re.Match[str]) -> str:
        body = block_body(m.group(2), page, check)
        if check and "--figure" not in m.group(2) and body != m.group(3):
            stale.append(m.group(2))
        return m.group(1) + body + m.group(4)

    new = BLOCK.sub(sub, text)
    joined = _no_line_starts_with_a_value(new)
    if check and joined != new:
        stale.append("prose lines that begin with an inline value (they render outside their paragraph)")
    new = joined
    if VALUE.search(new):
        from bcpo_cli.store import ResultStore

        store = ResultStore(PAGE_DB, migrate=False)
        _CLAIMS.clear()
        try:
            def sub_value(m: re.Match[str]) -> str:
                v = value(store, m.group(2))
                if check and v != m.group(3):
                    stale.append(f"inline {m.group(2)!r}: page says {m.group(3)!r}, the database {v!r}")
                return m.group(1) + v + m.group(4)

            new = VALUE.sub(sub_value, new)
        finally:
            store.close()
    if not check and new != text:
        page.write_text(new, encoding="utf-8")
    return stale


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("page", type=Path)
    ap.add_argument("--check", action="store_true", help="compare, write nothing; exit 1 if stale")
    a = ap.parse_args()
    os.chdir(ROOT)
    stale = refresh(a.page.resolve(), a.check)
    for c in stale:
        print(f"stale: {c}", file=sys.stderr)
    sys.exit(1 if stale else 0)


if __name__ == "__main__":
    main()
