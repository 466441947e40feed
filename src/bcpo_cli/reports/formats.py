"""Rendering the table DataFrames: rich (terminal), markdown, LaTeX (booktabs, like Tables 2 and 6),
CSV (tidy, for machines) and HTML (the ``--all`` page).

Best / 2nd / 3rd per column: LaTeX bold + dark / medium / light ``\\cellcolor`` (the paper's ``\\best``,
``\\second``, ``\\third``: RoyalBlue!25/15/7).  Every text rendering (rich, its ``.txt`` export,
markdown, HTML) puts a ¹ ² ³ mark after the value, so the rank survives a pipe, ``NO_COLOR``, a
16-colour terminal and greyscale print; rich's and HTML's shading is an extra on top.
"""

from __future__ import annotations

import html
import io
import math
import re
from collections.abc import Iterator
from dataclasses import dataclass, field, replace

import pandas as pd
from rich.cells import cell_len
from rich.console import Console, ConsoleOptions, RenderResult
from rich.padding import Padding
from rich.table import Table
from rich.text import Text

from .data import PAPER_ENVS, algo_label, env_label, order_algos, order_envs
from .tables import FIXED_ALGOS, LAST_K, NEAR_ZERO, RANK_MIN_METHODS, RANK_MIN_RUNS, REFERENCE, THRESHOLD

FORMATS = ("rich", "markdown", "latex", "csv")
LATEX_SHADE = {1: "RoyalBlue!25", 2: "RoyalBlue!15", 3: "RoyalBlue!7"}
HTML_SHADE = {1: "rgba(65,105,225,.25)", 2: "rgba(65,105,225,.15)", 3: "rgba(65,105,225,.07)"}
RICH_SHADE = {1: "bold black on #8da6f0", 2: "black on #b9c9f5", 3: "black on #e3eafb"}
RANK_MARK = {1: "¹", 2: "²", 3: "³"}
FLAG = "†"


@dataclass(frozen=True)
class Cell:
    text: str
    latex: str
    rank: int | None = None


@dataclass
class Grid:
    """A rendered-agnostic table: a header, rows of cells, rule positions and notes."""

    title: str
    label: str
    header: list[str]
    rows: list[tuple[str, list[Cell]]]
    notes: list[str] = field(default_factory=list)
    rules_after: set[int] = field(default_factory=set)
    """Row indices followed by a ``\\midrule`` (BCPO's row, as in Table 2)."""
    groups: list[tuple[str, int]] = field(default_factory=list)
    """LaTeX header groups (text, column span) over the value columns (Table 6)."""
    ranked: bool = True
    wrap: bool = False
    """Let rich wrap the value columns (long text cells, e.g. the claims)."""
    lead: tuple[str, ...] = ()
    """A ``wrap`` grid printed as records (too wide for the console): the columns its first line shows
    after the row's key (the claims: verdict, value, n); the others follow, indented."""


def _num(x: float) -> str:
    return f"{x:.2f}"


def _value_cell(r: pd.Series) -> Cell:
    if r.n == 0 or not math.isfinite(r["mean"]):
        return Cell("N/A", "N/A")
    rank = int(r["rank"]) if pd.notna(r["rank"]) and int(r["rank"]) <= 3 else None
    flag, tflag = (FLAG, "^\\dagger") if r.near_zero else ("", "")
    if r.n == 1:
        return Cell(f"{_num(r['mean'])} (n=1){flag}", f"${_num(r['mean'])}{tflag}$ ($n{{=}}1$)", rank)
    few = r.n < RANK_MIN_RUNS  # too few runs for a rank: the cell says how many
    text, latex = (f" (n={r.n})", f" ($n{{=}}{r.n}$)") if few else ("", "")
    return Cell(f"{_num(r['mean'])} ± {_num(r['cov'])}{flag}{text}",
                f"${_num(r['mean'])}\\!\\pm\\!{_num(r['cov'])}{tflag}${latex}", rank)


def seeds_note(t: pd.DataFrame, envs: list[str]) -> str:
    """How many seeds the cells rest on: one number when all columns agree, else per column, so a
    reader can tell which task has fewer ("CartPole 5, Hopper 3, Walker 2–3")."""
    per = {e: sorted({int(n) for n in t.n[t.env == e] if n > 0}) for e in envs}
    per = {e: ns for e, ns in per.items() if ns}
    counts = sorted({n for ns in per.values() for n in ns})
    if len(counts) <= 1:
        return str(counts[0]) if counts else "none"
    return ", ".join(f"{env_label(e)} {ns[0]}" + (f"–{ns[-1]}" if len(ns) > 1 else "")
                     for e, ns in per.items())


def results_grid(t: pd.DataFrame, split: str, k: int = LAST_K) -> Grid:
    """Table 2 (``split='test'``) or Table 6 (``'train'``, with Cont./Disc.) from results_table."""
    envs, algos = order_envs(t.env), order_algos(t.algo)
    train = split == "train"
    header = ["Method", *[env_label(e) for e in envs]] + (["Cont.", "Disc."] if train else [])
    rows = []
    for a in algos:
        sub = t[t.algo == a].set_index("env")
        cells = [_value_cell(sub.loc[e]) for e in envs]
        if train:
            kinds = set(str(sub.context.iloc[0]).split(","))
            cells += [Cell("✓", "$\\checkmark$") if kind in kinds else Cell("", "")
                      for kind in ("continuous", "discrete")]
        rows.append((algo_label(a), cells))
    notes = [
        f"Asymptotic return (mean of each run's last {k} evaluations on the {split} contexts), "
        "mean ± coefficient of variation (sample std / |mean|) over seeds; "
        f"seeds per cell: {seeds_note(t, envs)}.",
        f"{FLAG}: |mean| < {NEAR_ZERO * 100:.0f} % of the "
        "column's largest |mean|, so its CoV is unreliable. "
        "N/A: no COMPLETED run with evaluations of this split.",
    ]
    for a in [a for a in algos if a in FIXED_ALGOS]:
        notes.append(f"{algo_label(a)} trains on the default task κ = 1 alone: a reference row, "
                     "not ranked.")
    unranked = [env_label(e) for e in envs if t[(t.env == e)]["rank"].isna().all()]
    if unranked:
        notes.append(f"Not ranked: {', '.join(unranked)} (fewer than {RANK_MIN_METHODS} methods with "
                     f"{RANK_MIN_RUNS}+ runs each); (n=k): a cell of only k runs.")
    if train:
        notes.append("Training context: Cont. = continuous κ ∈ [0.75, 2.0], Disc. = the discrete set "
                     "(8 values CartPole, 4 others); SAC trains on κ = 1 only.")
    own = [env_label(e) for e in envs if e not in PAPER_ENVS]
    if own:  # task files and entry points: their own context sets (stored with each run, bcpo runs show)
        notes.append(f"{', '.join(own)}: not a paper task; its training and test contexts are its task "
                     "file's own (bcpo runs show RUN).")
    name = "training" if train else "testing"
    test_range = "κ ∈ [0.5, 2.5]" if not own else "of each task"
    title = ("Training performance (Table 6)" if train else
             f"Average episodic return on the test contexts {test_range} (Table 2)")
    g = Grid(title, f"tab:{name}-results", header, rows, notes)
    if algos and algos[0] == REFERENCE and len(algos) > 1:
        g.rules_after.add(0)
    if train:
        g.groups = [("Average Return", len(envs)), ("Training Context", 2)]
    return g


def _steps(s: int) -> str:
    if s < 1000:
        return str(s)
    if s < 1_000_000:
        return f"{s / 1000:g}k"
    return f"{s / 1e6:g}M"


def sample_efficiency_grid(t: pd.DataFrame) -> Grid:
    envs, algos = order_envs(t.env), order_algos(t.algo)
    header = ["Method", *[env_label(e) for e in envs]]
    target = t.groupby("env").target.first()
    rows = [(f"target ({THRESHOLD * 100:.0f} % of BCPO)",
             [Cell(_num(target[e]), f"${_num(target[e])}$") if math.isfinite(target[e]) else
              Cell("N/A", "N/A") for e in envs])]
    for a in algos:
        sub = t[t.algo == a].set_index("env")
        cells = []
        for e in envs:
            r = sub.loc[e]
            if not math.isfinite(r.target) or not r.has_runs:
                cells.append(Cell("N/A", "N/A"))
            elif pd.isna(r.step):
                cells.append(Cell("—", "---"))
            elif r["first"]:  # above the target at the first evaluation: "at most this"
                cells.append(Cell(f"≤ {_steps(int(r.step))}", f"$\\leq$ {_steps(int(r.step))}"))
            else:
                m = f" ({r.multiple:.2f}×)" if math.isfinite(r.multiple) else ""
                ml = f" (${r.multiple:.2f}\\times$)" if math.isfinite(r.multiple) else ""
                cells.append(Cell(f"{_steps(int(r.step))}{m}", f"{_steps(int(r.step))}{ml}"))
        rows.append((algo_label(a), cells))
    notes = [f"First env step at which the seed-mean test curve reaches {THRESHOLD * 100:.0f} % of "
             "BCPO's final score (its Table 2 value; for a negative score, final − 20 % of |final|), "
             "and that step as a multiple of BCPO's. ≤: already reached at the first evaluation, so the "
             "step is only a bound and no multiple is formed with it (on either side). —: never reached. "
             "N/A: no COMPLETED run, or no BCPO run to set the target."]
    return Grid("Sample efficiency: steps to 80 % of BCPO's final test score (Sec. 7.2)",
                "tab:sample-efficiency", header, rows, notes, {0}, ranked=False)


SURE = "*"
"""After a probability of improvement whose 95 % CI excludes 0.5: the only cells that say who is ahead."""


def rliable_grids(iqm: pd.DataFrame, poi: pd.DataFrame, tasks: list[str], split: str) -> list[Grid]:
    """The aggregate (rliable): methods by IQM, highest first, and the PoI matrix in the same order, its
    cells whose CI excludes 0.5 marked ``SURE``."""
    iqm = iqm.sort_values("iqm", ascending=False, kind="stable")
    algos = list(iqm.algo)
    rows = [(algo_label(r.algo), [Cell(f"{r.iqm:.3f} [{r.lo:.3f}, {r.hi:.3f}]",
                                       f"${r.iqm:.3f}$ [${r.lo:.3f}$, ${r.hi:.3f}$]"),
                                  Cell(str(r.runs), str(r.runs))]) for r in iqm.itertuples()]
    tl = ", ".join(env_label(e) for e in tasks)
    g1 = Grid(f"IQM of min-max normalised {split} return with 95 % stratified-bootstrap CI (rliable)",
              "tab:rliable-iqm", ["Method", "IQM [95 % CI]", "runs per task"], rows,
              [f"Tasks: {tl}. Scores: each run's asymptotic return, min-max normalised per task over "
               "the selected runs. rliable get_interval_estimates, percentile method, fixed seed. "
               "Highest IQM first."],
              ranked=False)
    p = poi.set_index(["x", "y"])
    rows2 = []
    for x in algos:
        cells = []
        for y in algos:
            if x == y:
                cells.append(Cell("—", "---"))
            else:
                r = p.loc[(x, y)]
                sure = SURE if r.lo > 0.5 or r.hi < 0.5 else ""
                cells.append(Cell(f"{r.poi:.2f} [{r.lo:.2f}, {r.hi:.2f}]{sure}",
                                  f"${r.poi:.2f}$ [${r.lo:.2f}$, ${r.hi:.2f}$]{'$^*$' if sure else ''}"))
        rows2.append((algo_label(x), cells))
    g2 = Grid("Probability of improvement P(row > column) with 95 % CI (rliable)", "tab:rliable-poi",
              ["P(X > Y)", *[algo_label(a) for a in algos]], rows2,
              ["rliable probability_of_improvement (Mann-Whitney U per task, averaged over tasks), "
               f"stratified independent bootstrap over runs. {SURE}: the CI excludes 0.5 (the row is "
               "measurably ahead of, or behind, the column); methods in the order of their IQM."],
              ranked=False)
    return [g1, g2]


def vs_paper_grid(t: pd.DataFrame, split: str, k: int = LAST_K) -> Grid:
    """Ours beside Table 2 (``test``) or Table 6 (``train``): ``ours / paper (ratio)`` and both ranks."""
    envs, algos = order_envs(t.env), order_algos(t.algo)
    rows = []
    for a in algos:
        sub = t[t.algo == a].set_index("env")
        cells = []
        for e in envs:
            if e not in sub.index:
                cells.append(Cell("N/A", "N/A"))
                continue
            r = sub.loc[e]
            txt = (f"{r['mean']:.1f} / {r.paper_mean:.1f} (×{r.ratio:.2f}), "
                   f"rank {int(r['rank'])} / {int(r.paper_rank)}")
            cells.append(Cell(txt, _latex_escape(txt)))
        rows.append((algo_label(a), cells))
    table = "Table 6" if split == "train" else "Table 2"
    notes = [f"Ours (seed mean of the asymptotic {split} return, last {k} evaluations, at our budget) / "
             f"the paper's {table} (5 seeds, ~5e5 steps), the ratio, and the rank in the column among the "
             "paper's algorithms present here / in the paper's table. "
             f"Seeds per cell here: {seeds_note(t, envs)}."]
    return Grid(f"Ours beside the paper: {split} return ({table})", f"tab:vs-paper-{split}",
                ["Method", *[env_label(e) for e in envs]], rows, notes, ranked=False)


def efficiency_vs_paper_grid(t: pd.DataFrame) -> Grid:
    envs = list(t.env)
    r = t.set_index("env")

    def steps(v: float) -> Cell:
        return Cell(_steps(int(v)), _steps(int(v))) if math.isfinite(v) else Cell("—", "---")

    def mult(v: float) -> Cell:
        return Cell(f"{v:.2f}×", f"${v:.2f}\\times$") if math.isfinite(v) else Cell("—", "---")

    rows = [("target (80 % of our BCPO final)",
             [Cell(_num(r.target[e]), f"${_num(r.target[e])}$") for e in envs]),
            ("BCPO's step to target, ours", [steps(r.bcpo_step[e]) for e in envs]),
            ("BCPO's step to target, paper", [steps(r.paper_bcpo_step[e]) for e in envs]),
            ("DR's step / BCPO's, ours", [mult(r.dr_multiple[e]) for e in envs]),
            ("DR's step / BCPO's, paper", [Cell("2–3×", "2--3$\\times$") for _ in envs])]
    notes = ["Sec. 7.2: steps at which the seed-mean test curve first reaches 80 % of BCPO's final "
             "score. Our final score is taken at our (reduced) budget, the paper's at ~5e5 steps, so the "
             "two targets differ. —: never reached (or no DR run)."]
    return Grid("Sample efficiency beside the paper (Sec. 7.2)", "tab:vs-paper-efficiency",
                ["", *[env_label(e) for e in envs]], rows, notes, ranked=False)


def claim_value(value: float, lo: float, hi: float) -> str:
    """A claim's statistic and 95 % CI as the claims table prints it ("—" when it has none; ``inf``, a
    bound past the data such as a step never reached, as ∞)."""
    g = lambda v: "∞" if v == math.inf else f"{v:.3g}"  # noqa: E731
    return f"{g(value)} [{g(lo)}, {g(hi)}]" if math.isfinite(value) or value == math.inf else "—"


VERDICT_MARKS = {"holds": "✓", "does not hold": "✗", "not resolved": "?", "no data": ""}
"""The summary's marks after a statistic: its claim holds, does not hold, is not resolved."""


def _summary_cell(d: dict) -> str:
    if not (math.isfinite(d["value"]) or d["value"] == math.inf):
        return "no data" if d["verdict"] == "no data" else "—"
    return f"{claim_value(d['value'], d['lo'], d['hi'])} {VERDICT_MARKS[d['verdict']]}".strip()


def summary_lines(t: pd.DataFrame) -> list[str]:
    """The verdict summary as one line per task (the terminal's form; it wraps, never cuts)."""
    g = summary_grid(t)
    out = []
    for r in t.itertuples():
        rival = f"vs {algo_label(r.rival)} {_summary_cell(r.vs_rival)}" if r.rival else "no rival"
        out.append(f"{env_label(r.env)} (runs BCPO/DR/SAC {r.runs}): BCPO {r.rank}; "
                   f"vs DR {_summary_cell(r.vs_dr)}; vs SAC(κ=1) {_summary_cell(r.vs_sac)}; {rival}; "
                   f"uses z: {_summary_cell(r.latent)}; DR's data / BCPO's {_summary_cell(r.data)}")
    return [g.title, *out, *g.notes]


def summary_grid(t: pd.DataFrame) -> Grid:
    """The verdict summary (``claims.summary``): one line per task."""
    cell = _summary_cell

    rows = [(env_label(r.env), [r.runs, r.rank, cell(r.vs_dr), cell(r.vs_sac),
                                f"{algo_label(r.rival)} {cell(r.vs_rival)}" if r.rival else "—",
                                cell(r.latent), cell(r.data)]) for r in t.itertuples()]
    beta = t.attrs.get("beta_end", math.nan)
    notes = ["P(X > Y): the probability that a run of X beats a run of Y on the asymptotic test return "
             "(Table 2's metric), with its 95 % bootstrap CI; ✓ the CI lies above ½ (or, for the code, "
             "excludes 0), ✗ below it, ? not resolved (it straddles, or a side has fewer than 3 runs). "
             "Runs: BCPO / DR / SAC(κ = 1). Rank: BCPO's among the contextual methods by seed mean. Best "
             "rival: the other contextual method with the highest seed mean. Uses z: the share of BCPO's "
             "test return lost when its code is shuffled across contexts. DR's data: DR's steps over "
             "BCPO's to 80 % of BCPO's final score (the paper: 2-3×). Rows in full: --table claims."]
    if math.isfinite(beta):
        notes.append(f"What this budget cannot test: the main BCPO runs end at β ≤ {beta:.2g} (Table 5's "
                     "schedule reaches 0.1 at 500k steps), so the bottleneck barely compresses; "
                     "β-dependent claims (annealing, Fig. 6's final β, Fig. 7's late clusters) are not "
                     "tested here.")
    return _plain_grid("The answer at a glance: is BCPO ahead, where, how sure?", "tab:summary",
                       ["Task", "Runs", "BCPO's rank", "P(BCPO > DR)", "P(BCPO > SAC κ=1)",
                        "Best rival: P(BCPO > it)", "Uses z: return lost", "DR's data / BCPO's"], rows, notes)


def claims_grid(t: pd.DataFrame) -> Grid:
    from .claims import CLAIMS, LATENT_EQUIV

    rows = []
    for r in t.itertuples():
        val = claim_value(r.value, r.lo, r.hi)
        thr = f"{r.threshold:.3g}" if math.isfinite(r.threshold) else "—"
        cells = [env_label(r.env), r.paper, r.statistic or "—", r.n, val, thr, r.verdict, r.detail]
        rows.append((CLAIMS.get(r.claim, r.claim), [Cell(c, _latex_escape(c)) for c in cells]))
    notes = ["The paper, this task: the paper's own cells (Tables 2 and 6, ~5e5 steps) where the claim rests "
             "on them, else where it says so in words. "
             "Value: the statistic with its 95 % stratified-bootstrap CI over runs (rliable; IQM of a "
             "per-run score, or the probability of improvement P(X > Y)). n: runs (X/Y for a comparison). "
             "Verdict: holds / does not hold when the CI lies wholly above / below the threshold, "
             "not resolved when it straddles it or a side has fewer than 3 runs (docs/reports.md); the "
             "latent-use claim is two-sided: holds when the CI excludes 0, does not hold when it lies "
             f"within ±{LATENT_EQUIV * 100:g} % (the return does not depend on the code)."]
    if t.attrs.get("arm_left_out"):
        notes.append(f"Arm {t.attrs['arm']}: tasks it has no run on are left out (their rows would be the "
                     f"main runs'): {', '.join(env_label(e) for e in t.attrs['arm_left_out'])}.")
    return Grid("The paper's claims, measured", "tab:claims",
                ["Claim", "Task", "The paper, this task", "Statistic (ours)", "n", "Value [95 % CI]",
                 "Threshold", "Verdict", "Detail"],
                rows, notes, ranked=False, wrap=True, lead=("Verdict", "Value [95 % CI]", "n"))


# -- renderers ------------------------------------------------------------------------------------------
RANK_KEY = {
    "text": "¹ ² ³: best / 2nd / 3rd per column (by the seed mean).",
    "markdown": "Bold with ¹ ² ³: best / 2nd / 3rd per column (by the seed mean).",
    "latex": "Best / 2nd / 3rd per column (by the seed mean) shaded dark / medium / light, the best in bold.",
}
"""The caption's key to the rank marks, per rendering (each ranked grid's notes start with it)."""


def _notes(g: Grid, kind: str) -> list[str]:
    marked = g.ranked and any(c.rank for _, cells in g.rows for c in cells)
    return [RANK_KEY[kind], *g.notes] if marked else list(g.notes)


def with_mark(text: str, mark: str) -> str:
    """``text`` with ``mark`` after its mean, before any ``± spread``: "264.57³ ± 0.11", which
    "264.57 ± 0.11³" read as 0.11 cubed."""
    head, sep, tail = text.partition(" ± ")
    return f"{head}{mark}{sep}{tail}"


def _marked(g: Grid, c: Cell) -> str:
    """A cell's text with its rank mark (¹ ² ³) after the mean when the grid ranks."""
    return with_mark(c.text, RANK_MARK[c.rank]) if g.ranked and c.rank else c.text


def to_markdown(g: Grid) -> str:
    def cell(c: Cell) -> str:
        t = c.text.replace("|", "\\|")
        return f"**{with_mark(t, RANK_MARK[c.rank])}**" if g.ranked and c.rank else t

    lines = [f"**{g.title}**", "", "| " + " | ".join(g.header) + " |",
             "|" + "|".join([":---"] + [":---:"] * (len(g.header) - 1)) + "|"]
    lines += ["| " + " | ".join([label, *map(cell, cells)]) + " |" for label, cells in g.rows]
    notes = _notes(g, "markdown")
    return "\n".join([*lines, "", *notes]) + "\n"


LATEX_CHARS: dict[str, str] = {
    "\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "_": r"\_", "#": r"\#", "$": r"\$", "{": r"\{",
    "}": r"\}", "~": r"$\sim$", "^": r"\textasciicircum{}", "|": "$|$", "<": "$<$", ">": "$>$",
    "κ": r"$\kappa$", "β": r"$\beta$", "±": r"$\pm$", "†": r"$^\dagger$", "×": r"$\times$", "∈": r"$\in$",
    "−": "$-$", "—": "---", "–": "--", "’": "'", "Î": r"$\hat{I}$", "≥": r"$\geq$", "≤": r"$\leq$",
    "≈": r"$\approx$", "·": r"$\cdot$", "½": r"$\frac{1}{2}$", "↗": r"$\nearrow$", "→": r"$\to$",
    "α": r"$\alpha$", "φ": r"$\phi$", "μ": r"$\mu$", "σ": r"$\sigma$", "Σ": r"$\Sigma$", "√": r"$\surd$",
    "≫": r"$\gg$", "¹": r"$^{1}$", "²": r"$^{2}$", "³": r"$^{3}$", "₁": r"$_{1}$", "₂": r"$_{2}$",
    "ᵀ": r"$^{\top}$", "✓": r"$\checkmark$", "✗": r"$\times$", "∞": r"$\infty$", "π": r"$\pi$",
}
"""Every character of plain text that LaTeX would not print as itself (``~`` is a tie, ``%`` a comment,
``_``/``^`` math-only, ``&`` a column, ``#`` a parameter), and the Unicode our texts use, which pdflatex's
default fonts lack."""


def _latex_escape(s: str) -> str:
    """Plain text as LaTeX, one character at a time (so an escape is never escaped again); a hyphen
    before a hyphen is kept apart (``--table`` is an option, not an en dash)."""
    return "".join(LATEX_CHARS.get(ch, ch) + ("{}" if ch == "-" and s[i + 1:i + 2] == "-" else "")
                   for i, ch in enumerate(s))


def _bold(latex: str) -> str:
    """Bold a cell like the paper's ``\\best{$\\mathbf{...}$}``: math in \\mathbf, text in \\textbf."""
    return "\\textbf{" + re.sub(r"\$([^$]+)\$", r"$\\mathbf{\1}$", latex) + "}"


TEXT_WIDTH_PT = 345.0
"""``\textwidth`` of a 10 pt ``article`` (the narrowest common body; the paper's JMLR 11 pt is ~433 pt)."""
CHAR_PT, COLSEP_PT = 5.0, 12.0
"""Width estimate of a tabular: about 5 pt per character of 10 pt Computer Modern (digits are exactly
5 pt) and 2 x ``\tabcolsep`` (6 pt) between columns."""
WRAP_MIN_CHARS = 12
"""In a ``wrap`` grid, a column with a cell longer than this wraps (a ``p`` column)."""
WRAP_CHAR_PT, WRAP_COLSEP_PT = 4.0, 2.0
"""A ``wrap`` grid is set in 8 pt (``\footnotesize``, ~4 pt a character) with 2 pt column gaps."""


def _col_chars(g: Grid) -> list[int]:
    return [max(len(x) for x in [g.header[0], *(lab for lab, _ in g.rows)])] + [
        max(len(x) for x in [g.header[i + 1], *(cs[i].text for _, cs in g.rows)])
        for i in range(len(g.header) - 1)]


EMPTY = ("N/A", "—", "")
"""Cells that say only that there is nothing to show."""


def sub_grid(g: Grid, cols: list[int], keep_empty: bool = True) -> Grid:
    """``g`` with only the value columns ``cols`` (a part of a table split by width): its header groups
    cut to the columns the part holds, and, unless ``keep_empty``, without the rows whose cells are all
    empty (``EMPTY``) in this part (vs-paper's tasks without the paper's or our numbers)."""
    keep = [r for r, (_, cells) in enumerate(g.rows)
            if keep_empty or any(cells[i].text not in EMPTY for i in cols)]
    groups, start = [], 0
    for text, span in g.groups:
        inside = [i for i in cols if start <= i < start + span]
        if inside:
            groups.append((text, len(inside)))
        start += span
    return replace(g, header=[g.header[0], *(g.header[i + 1] for i in cols)],
                   rows=[(g.rows[r][0], [g.rows[r][1][i] for i in cols]) for r in keep],
                   rules_after={k for k, r in enumerate(keep) if r in g.rules_after}, groups=groups)


def part_grids(g: Grid, parts: list[list[int]]) -> list[Grid]:
    """The sub-grids of a table split into ``parts``: a row empty in a part is left out of it, unless it
    is empty in every part (then the first part keeps it, so that every row is shown once)."""
    if len(parts) == 1:
        return [g]
    out = [sub_grid(g, cols, keep_empty=False) for cols in parts]
    shown = {lab for sg in out for lab, _ in sg.rows}
    if any(lab not in shown for lab, _ in g.rows):
        out[0] = sub_grid(g, parts[0], keep_empty=True)
        empty_elsewhere = {lab for lab, _ in g.rows if lab not in shown}
        keep = [k for k, (lab, cells) in enumerate(out[0].rows)
                if lab in empty_elsewhere or any(c.text not in EMPTY for c in cells)]
        out[0] = replace(out[0], rows=[out[0].rows[k] for k in keep],
                         rules_after={j for j, k in enumerate(keep) if k in out[0].rules_after})
    return out


def pack_columns(widths: list[float], base: float, limit: float,
                 groups: list[tuple[str, int]]) -> list[list[int]]:
    """Value columns in consecutive parts whose ``base`` (the label column) plus column ``widths`` fit
    ``limit``: one part when all fit; a header group that fits beside the labels stays in one part
    (Table 6's Cont./Disc. pair), a wider one (all the tasks) is split column by column."""
    n = len(widths)
    if base + sum(widths) <= limit:
        return [list(range(n))]
    units: list[list[int]] = []
    start = 0
    for _, span in groups or [("", n)]:
        cols = list(range(start, start + span))
        start += span
        whole = base + sum(widths[i] for i in cols) <= limit
        units += [cols] if whole and groups else [[i] for i in cols]
    units += [[i] for i in range(start, n)]
    return _balanced([sum(widths[i] for i in u) for u in units], units, limit - base)


def _balanced(uw: list[float], units: list[list[int]], cap: float) -> list[list[int]]:
    """``units`` (of widths ``uw``) in as few consecutive parts as fit ``cap`` each (a unit wider than
    ``cap`` alone is a part of its own), split as evenly as those allow: the widest part is as narrow as
    it can be (six tasks in 3 + 3, not 5 + 1)."""
    k, used = 1, 0.0
    for j, w in enumerate(uw):  # greedy: the fewest parts
        if j and used + w > cap:
            k, used = k + 1, 0.0
        used += w
    n = len(uw)
    pre = [0.0]
    for w in uw:
        pre.append(pre[-1] + w)
    inf = float("inf")
    # best[m][j]: the least widest part of the first j units in m parts; cut[m][j]: where the last begins
    best = [[inf] * (n + 1) for _ in range(k + 1)]
    cut = [[0] * (n + 1) for _ in range(k + 1)]
    best[0][0] = 0.0
    for m in range(1, k + 1):
        for j in range(1, n + 1):
            for i in range(m - 1, j):
                w = pre[j] - pre[i]
                if w > cap and j - i > 1:
                    continue
                cand = max(best[m - 1][i], w)
                if cand < best[m][j]:
                    best[m][j], cut[m][j] = cand, i
    parts, j = [], n
    for m in range(k, 0, -1):
        i = cut[m][j]
        parts.append([c for u in units[i:j] for c in u])
        j = i
    return parts[::-1]


def latex_width_pt(g: Grid) -> float:
    """Estimated natural width of a grid's tabular in points (used to shrink only a table that is wider
    than the text: ``\resizebox`` would blow a narrow one up to the full width)."""
    chars = _col_chars(g)
    return CHAR_PT * sum(chars) + COLSEP_PT * (len(chars) - 1)


def _wrap_spec(g: Grid, char_pt: float = WRAP_CHAR_PT, line_pt: float = TEXT_WIDTH_PT) -> tuple[str, bool]:
    """Column spec of a ``wrap`` grid's longtable at ``char_pt`` points a character, and whether it fits
    the line: short columns ``l``; the long ones ``p`` columns that share what is left of the line by their
    text (between 24 characters' share and 40's), each at least as wide as its longest word (a ``p``
    column cannot break a word: an overfull box)."""
    chars = _col_chars(g)
    long = {i: min(max(c, 24), 40) for i, c in enumerate(chars) if c > WRAP_MIN_CHARS}
    fixed = sum(char_pt * c for i, c in enumerate(chars) if i not in long)
    free = 0.97 - (fixed + 2 * WRAP_COLSEP_PT * (len(chars) - 1)) / line_pt  # 3 %: estimate's slack
    texts = [[g.header[0], *(lab for lab, _ in g.rows)]] + [
        [g.header[i + 1], *(cs[i].text for _, cs in g.rows)] for i in range(len(g.header) - 1)]
    floor = {i: 1.1 * char_pt * max(len(w) for s in texts[i] for w in s.split()) / line_pt
             for i in long}
    held: dict[int, float] = {}  # columns at their floor; the others share what they leave
    while True:
        rest = {i: w for i, w in long.items() if i not in held}
        left = free - sum(held.values())
        share = {**held, **{i: left * w / sum(rest.values()) for i, w in rest.items()}}
        low = [i for i in rest if share[i] < floor[i]]
        if not low:
            break
        held.update({i: floor[i] for i in low})
    spec = "".join(f">{{\\raggedright\\arraybackslash}}p{{{share[i]:.3f}\\linewidth}}" if i in long else "l"
                   for i in range(len(chars)))
    return spec, sum(share.values()) <= free + 1e-9


LATEX_SIZES = (("", CHAR_PT), ("\\small", 4.5), ("\\footnotesize", WRAP_CHAR_PT))
"""Type sizes a table tries, largest first (10, 9 and 8 pt), with their points a character; nothing
smaller: a table too wide at 8 pt is split into parts of whole columns, never shrunk."""
TEXT_HEIGHT_PT = 550.0
"""``\textheight`` of a 10 pt ``article``: the line of a landscape page, where a ``wrap`` grid too wide
for a portrait line at 8 pt is set (the claims)."""


def latex_layout(g: Grid) -> tuple[str, list[list[int]]]:
    """The type size of a (non-``wrap``) grid's tabular and its parts: the largest size of LATEX_SIZES at
    which it fits the text width, in one part; else 8 pt, in parts of whole columns that each fit
    (pack_columns: the six tasks of Table 2 in two tables of three)."""
    chars = _col_chars(g)
    n = len(chars) - 1
    for size, char_pt in LATEX_SIZES:
        if char_pt * sum(chars) + COLSEP_PT * n <= TEXT_WIDTH_PT:
            return size, [list(range(n))]
    size, char_pt = LATEX_SIZES[-1]
    return size, pack_columns([char_pt * c + COLSEP_PT for c in chars[1:]], char_pt * chars[0],
                              TEXT_WIDTH_PT, g.groups)


def _latex_rows(g: Grid) -> tuple[list[str], list[str]]:
    """(header lines, body lines) of a grid's tabular."""
    lat_cell = {1: lambda s: f"\\cellcolor{{{LATEX_SHADE[1]}}}{_bold(s)}",
                2: lambda s: f"\\cellcolor{{{LATEX_SHADE[2]}}}{s}",
                3: lambda s: f"\\cellcolor{{{LATEX_SHADE[3]}}}{s}"}
    method = "\\textbf{" + _latex_escape(g.header[0]) + "}"
    head = ["    \\toprule"]
    if g.groups:
        spans, rules, col = [], [], 2
        for text, w in g.groups:
            spans.append(f"\\multicolumn{{{w}}}{{c}}{{{_latex_escape(text)}}}")
            rules.append(f"\\cmidrule(lr){{{col}-{col + w - 1}}}")
            col += w
        head.append(f"    {method} & " + " & ".join(spans) + " \\\\")
        head.append("    " + " ".join(rules))
        head.append("     & " + " & ".join(_latex_escape(h) for h in g.header[1:]) + " \\\\")
    else:
        head.append(f"    {method} & " + " & ".join(_latex_escape(h) for h in g.header[1:]) + " \\\\")
    head.append("    \\midrule")
    body = []
    for i, (lab, cells) in enumerate(g.rows):
        lab_tex = _latex_escape(lab).replace("(ours)", "(\\textbf{ours})")
        vals = [lat_cell[c.rank](c.latex) if g.ranked and c.rank else c.latex for c in cells]
        body.append(f"    {lab_tex} & " + " & ".join(vals) + " \\\\")
        if i in g.rules_after:
            body.append("    \\midrule")
    return head, body


def to_latex(g: Grid) -> str:
    """A booktabs table like the paper's, never in type below 8 pt: at the largest size that fits the
    text width (latex_layout), else in parts of whole columns stacked in one float, each part without
    the rows it has nothing for.  A ``wrap`` grid (the claims: long text) is a ``longtable`` in 8 pt whose
    long columns wrap, so it breaks across pages; on a landscape page when a portrait line is too
    narrow for its columns."""
    stop = "" if g.title.endswith(("?", ".", "!")) else "."
    caption = f"\\caption{{{_latex_escape(g.title)}{stop} {_latex_escape(' '.join(_notes(g, 'latex')))}}}"
    packages = ["booktabs", "[table,dvipsnames]{xcolor}"]
    packages += ["longtable", "array"] if g.wrap else []
    if any("checkmark" in c.latex for _, cs in g.rows for c in cs):
        packages.append("amssymb")
    if g.wrap:
        spec, fits = _wrap_spec(g)
        if not fits:
            spec, _ = _wrap_spec(g, line_pt=TEXT_HEIGHT_PT)
            packages.append("pdflscape")
        needs = ", ".join(f"\\usepackage{p if p.startswith('[') else '{' + p + '}'}" for p in packages)
        head, body = _latex_rows(g)
        table = ["{\\footnotesize\\setlength{\\tabcolsep}{" + f"{WRAP_COLSEP_PT:g}pt" + "}",
                 f"\\begin{{longtable}}{{@{{}}{spec}@{{}}}}",
                 f"  {caption}\\label{{{g.label}}} \\\\", *head, "  \\endfirsthead", *head, "  \\endhead",
                 "    \\bottomrule", "  \\endlastfoot", *body, "\\end{longtable}}"]
        if not fits:
            table = ["\\begin{landscape}", *table, "\\end{landscape}"]
        return "\n".join([f"% Generated by `bcpo report`. Needs {needs}.", *table]) + "\n"
    needs = ", ".join(f"\\usepackage{p if p.startswith('[') else '{' + p + '}'}" for p in packages)
    size, parts = latex_layout(g)
    out = [f"% Generated by `bcpo report`. Needs {needs}.", "\\begin{table}[ht]", "  \\centering",
           f"  {caption}", f"  \\label{{{g.label}}}"]
    if size:
        out.append(f"  {size}")
    for k, sub in enumerate(part_grids(g, parts)):
        head, body = _latex_rows(sub)
        if k:
            out.append("  \\par\\medskip")
        out += [f"  \\begin{{tabular}}{{@{{}}l{'c' * (len(sub.header) - 1)}@{{}}}}", *head, *body,
                "    \\bottomrule", "  \\end{tabular}"]
    out.append("\\end{table}")
    return "\n".join(out) + "\n"


LATEX_PREAMBLE = r"""\documentclass{article}
\usepackage[T1]{fontenc}
\usepackage{booktabs}
\usepackage[table,dvipsnames]{xcolor}
\usepackage{graphicx}
\usepackage{amssymb}
\usepackage{longtable}
\usepackage{array}
\IfFileExists{pdflscape.sty}{\usepackage{pdflscape}}{\usepackage{lscape}}
"""


def latex_document(tables: list[str]) -> str:
    """A standalone document of ``to_latex`` tables (``bcpo report --all`` writes it as tables.tex): it
    compiles with pdflatex as it is, and shows how the tables look in a 10 pt article's text width."""
    body = "\n\\clearpage\n".join(tables)
    return (f"% Generated by `bcpo report --all`: every table, compiled with `pdflatex tables.tex`.\n"
            f"{LATEX_PREAMBLE}\\begin{{document}}\n{body}\\end{{document}}\n")


def two_line_header(title: str, cells: int) -> str:
    """A column title wider than its ``cells`` on two lines, broken at the space that makes the wider
    line narrowest ("Hours per run" over 9-character cells: "Hours" / "per run")."""
    words = title.split(" ")
    if cell_len(title) <= cells or len(words) < 2:
        return title
    k = min(range(1, len(words)),
            key=lambda k: max(cell_len(" ".join(words[:k])), cell_len(" ".join(words[k:]))))
    return " ".join(words[:k]) + "\n" + " ".join(words[k:])


class RichGrid:
    """A grid for a rich console, laid out at the console's width when printed: the title and the
    caption wrap at that width (not the table's), the row labels are never cut, and a table too wide for
    the terminal is split into parts of whole columns, each repeating the row labels, so every cell
    keeps its full text (the probability-of-improvement matrix at 80 columns).  A ``wrap`` grid (long
    text cells) is one table whose value columns wrap instead."""

    def __init__(self, g: Grid) -> None:
        self.g = g

    def _table(self, cols: list[int], two_line: bool = False) -> Table:
        g = self.g
        t = Table()
        label_w = max(cell_len(x) for x in [g.header[0], *(lab for lab, _ in g.rows)])
        t.add_column(g.header[0], justify="left", no_wrap=True, min_width=label_w)
        for i in cols:
            head = g.header[i + 1]
            if two_line:
                head = two_line_header(head, max(cell_len(_marked(g, cs[i])) for _, cs in g.rows))
            t.add_column(head, justify="left" if g.wrap else "right", no_wrap=not g.wrap)
        for r, (lab, cells) in enumerate(g.rows):
            t.add_row(lab, *[Text(_marked(g, cells[i]), style=RICH_SHADE[cells[i].rank])
                             if g.ranked and cells[i].rank else Text(cells[i].text) for i in cols],
                      end_section=r in g.rules_after)
        return t

    def layout(self, width: int) -> tuple[list[list[int]], bool]:
        """The value columns of each table and whether their titles take two lines: all in one table
        when they fit ``width`` (or the grid wraps); else with each title wider than its cells on two
        lines (the cost table's "Hours per run", "Hours, all"), if that makes them fit; else
        consecutive runs of whole columns that fit beside the labels, titles on two lines."""
        g = self.g
        n = len(g.header) - 1
        cells = [max(cell_len(_marked(g, cs[i])) for _, cs in g.rows) if g.rows else 0 for i in range(n)]
        full = [max(cell_len(g.header[i + 1]), cells[i]) for i in range(n)]
        two = [max(cell_len(line) for line in two_line_header(g.header[i + 1], cells[i]).split("\n"))
               for i in range(n)]
        two = [max(t, c) for t, c in zip(two, cells, strict=True)]
        label = max(cell_len(x) for x in [g.header[0], *(lab for lab, _ in g.rows)])
        # a rich box column is its text plus one space each side and a rule: 3 cells, plus the last rule
        if g.wrap or label + 4 + sum(w + 3 for w in full) <= width:
            return [list(range(n))], False
        return pack_columns([w + 3 for w in two], label + 4, width, g.groups), two != full

    def parts(self, width: int) -> list[list[int]]:
        """The value columns of each table (``layout``)."""
        return self.layout(width)[0]

    def natural_width(self) -> int:
        """Columns the table needs with no cell wrapped (a rich box: 3 a column, plus the last rule)."""
        g = self.g
        widths = [max(cell_len(x) for x in [g.header[i], *((lab if i == 0 else cs[i - 1].text)
                                                           for lab, cs in g.rows)])
                  for i in range(len(g.header))]
        return sum(w + 3 for w in widths) + 1

    def records(self) -> Iterator[Text | Padding]:
        """A ``wrap`` grid too wide for the console, as records: each label once, as a heading; per row, a
        line with its key and the ``lead`` columns, then the other columns as ``Header: value``, wrapped
        at the console's width under an indent.  Nothing is cut at any width (the claims at 80 columns
        showed only the label column)."""
        g = self.g
        named = list(zip(g.header[2:], range(1, len(g.header) - 1), strict=True))
        first = [(h, i) for lead in g.lead for h, i in named if h == lead]
        rest = [(h, i) for h, i in named if h not in g.lead]
        last = None
        for lab, cells in g.rows:
            if lab != last:
                yield Text(lab, style="bold")
                last = lab
            for cols, indent, key in ((first, 2, cells[0].text), (rest, 6, "")):
                line = Text()
                if key:
                    line.append(key, style="bold")  # the row's key (the claims: the task)
                for h, i in cols:
                    text = cells[i].text
                    if text and text != "—":
                        line.append(f"{' · ' if line.plain else ''}{h}: ", style="dim")
                        line.append(text)
                if line.plain:
                    yield Padding(line, (0, 0, 0, indent))  # wrapped lines stay under their indent

    def __rich_console__(self, console: Console, options: ConsoleOptions) -> RenderResult:
        g = self.g
        yield Text(g.title, style="bold")
        if g.wrap and self.natural_width() > options.max_width:
            yield from self.records()
            for note in _notes(g, "text"):
                yield Text(note)
            return
        parts, two_line = self.layout(options.max_width)
        for k, (cols, sub) in enumerate(zip(parts, part_grids(g, parts), strict=True)):
            if len(parts) > 1:
                names = ", ".join(g.header[i + 1] for i in cols)
                gone = " (rows with nothing here left out)" if len(sub.rows) < len(g.rows) else ""
                yield Text(f"part {k + 1} of {len(parts)}: columns {names}{gone}", style="italic")
            yield RichGrid(sub)._table(list(range(len(cols))), two_line)
        for note in _notes(g, "text"):
            yield Text(note)


def to_rich(g: Grid) -> RichGrid:
    return RichGrid(g)


def to_html(g: Grid) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in g.header)
    body = []
    for i, (lab, cells) in enumerate(g.rows):
        tds = []
        for c in cells:
            if g.ranked and c.rank:
                tds.append(f'<td style="background:{HTML_SHADE[c.rank]}"'
                           f'{" class=best" if c.rank == 1 else ""}>{html.escape(_marked(g, c))}</td>')
            else:
                tds.append(f"<td>{html.escape(c.text)}</td>")
        cls = ' class="rule"' if i in g.rules_after else ""
        body.append(f"<tr{cls}><th>{html.escape(lab)}</th>{''.join(tds)}</tr>")
    notes = "".join(f"<p class=note>{html.escape(n)}</p>" for n in _notes(g, "text"))
    return (f"<table><caption>{html.escape(g.title)}</caption><thead><tr>{head}</tr></thead>"
            f"<tbody>{''.join(body)}</tbody></table>{notes}")


def to_csv(frame: pd.DataFrame) -> str:
    buf = io.StringIO()
    frame.to_csv(buf, index=False, float_format="%.6g")
    return buf.getvalue()


def render(grids: list[Grid], fmt: str) -> str:
    """Text of ``grids`` in ``markdown`` or ``latex`` (rich goes through to_rich, csv through to_csv)."""
    if fmt == "markdown":
        return "\n".join(to_markdown(g) for g in grids)
    if fmt == "latex":
        return "\n".join(to_latex(g) for g in grids)
    raise ValueError(f"render: unsupported format {fmt!r}")


# -- issue 21's diagnostics (reports.diagnostics) -------------------------------------------------------
ROBUST_TITLES = {"worst": "Worst-case return over the stress set",
                 "cvar": "Worst-10 % mean return (CVaR) over the stress set"}


def robustness_grids(t: pd.DataFrame) -> list[Grid]:
    """``--table robustness``: per statistic of ``tables.robustness`` (worst case, CVaR) a methods ×
    tasks grid of the mean over runs with its 95 % bootstrap CI."""
    envs, algos = order_envs(t.env), order_algos(t.algo)
    grids = []
    for stat, title in ROBUST_TITLES.items():
        rows = []
        for a in algos:
            cells = []
            for e in envs:
                r = t[(t.algo == a) & (t.env == e) & (t.stat == stat)]
                if r.empty:
                    cells.append("N/A")
                    continue
                r = r.iloc[0]
                ci = f" [{_g(r.lo, '.4g')}, {_g(r.hi, '.4g')}]" if math.isfinite(r.lo) else ""
                cells.append(f"{_g(r['mean'], '.4g')}{ci}" + (f" (n={r.n})" if r.n < RANK_MIN_RUNS else ""))
            rows.append((algo_label(a), cells))
        contexts = sorted(set(int(c) for c in t.contexts))
        share = "the mean of each run's ceil(0.1 K) lowest per-context returns" if stat == "cvar" else \
            "each run's lowest per-context mean return"
        notes = [f"Per run, {share} over its K = {'/'.join(map(str, contexts))} stress contexts (rollouts "
                 "averaged within each context, each run's final policy); mean over runs with its 95 % "
                 "percentile-bootstrap CI over runs (none for one run); (n=k): a cell of k runs."]
        if stat == "worst":
            w = t[(t.stat == "worst")].drop_duplicates(["algo", "env"])
            modes = {e: w[w.env == e]["where"].mode().iloc[0] for e in envs}
            where = ", ".join(f"{env_label(e)} " + (m if isinstance(m, str) else f"κ = {_g(float(m), '.3g')}")
                              for e, m in modes.items())
            notes.append(f"Where the worst case lies most often (all methods): {where}.")
        grids.append(_plain_grid(title, f"tab:robustness-{stat}", ["Method", *[env_label(e) for e in envs]],
                                 rows, notes))
    return grids


def _g(x: float, fmt: str = ".3g") -> str:
    """A number, or an em dash for a missing one."""
    return format(x, fmt) if x is not None and math.isfinite(x) else "—"


def _plain_grid(title: str, label: str, header: list[str], rows: list[tuple[str, list[str]]],
                notes: list[str]) -> Grid:
    body = [(lab, [Cell(c, _latex_escape(c)) for c in cells]) for lab, cells in rows]
    return Grid(title, label, header, body, notes, ranked=False)


def _study_notes(kind: str, decided: str | None, why: str, rule: str, legend: str) -> list[str]:
    """A study grid's notes: its decision (``kind``: "Decision" / "Reading"; ``decided`` None while the
    study lacks runs), the rule fixed before the runs, and the columns' legend."""
    head = f"{kind}: {decided} ({why})." if decided is not None else f"{kind}: {why}."
    return [head, f"Rule (fixed before the runs): {rule}", legend]


def enc_ratio_grids(summary: pd.DataFrame, study: pd.DataFrame, decision: tuple[float | None, str],
                    rule: str) -> list[Grid]:
    """The encoder-ratio study (``diagnostics.ratio_summary`` / ``enc_ratio_study``): per ratio, then per
    run, the decision and its rule in the first grid's notes."""
    rows = [(f"{r.ratio:g}", [str(int(r.seeds)), f"{_g(r.final_test, '.1f')} ± {_g(r.final_se, '.1f')}",
                              _g(r.mean_test, ".1f"), _g(r.probe_acc), _g(r.nce_eval), _g(r.encoder_share),
                              _g(r.wall_min, ".1f")])
            for r in summary.itertuples()]
    ratio, why = decision
    notes = _study_notes(
        "Decision", None if ratio is None else f"enc_ratio = {ratio:g}", why, rule,
        "Final test: the seed mean ± standard error (seed sd / √n) of the 50-rollout test evaluation at "
        "the run's last step; mean test: over all of a run's test evaluations; probe, Î_NCE: the last "
        "whole-buffer diagnostic (ib/probe_acc, ib/nce_eval); encoder share: time/encoder_share; wall: "
        "minutes of the run's last stretch (ended − started), a share of a loaded machine.")
    per_ratio = _plain_grid("Encoder-ratio study: per ratio", "tab:enc-ratio",
                            ["Ratio", "Seeds", "Final test", "Mean test", "Probe", "Î_NCE (eval)",
                             "Encoder share", "Wall (min)"], rows, notes)
    runs = [(str(r.run_id), [f"{r.ratio:g}", str(r.seed), _g(r.final_test, ".1f"), _g(r.mean_test, ".1f"),
                             _g(r.probe_acc), _g(r.nce_eval), _g(r.encoder_share), _g(r.wall_min, ".1f")])
            for r in study.itertuples()]
    per_run = _plain_grid("Encoder-ratio study: per run", "tab:enc-ratio-runs",
                          ["Run", "Ratio", "Seed", "Final test", "Mean test", "Probe", "Î_NCE (eval)",
                           "Encoder share", "Wall (min)"], runs, [])
    return [per_ratio, per_run]


def order_grids(summary: pd.DataFrame, study: pd.DataFrame, decision: tuple[str | None, str],
                rule: str) -> list[Grid]:
    """The SPaCE-ordering study (``diagnostics.order_summary`` / ``order_study``): per arm, then per run."""
    rows = [(r.order, [str(int(r.seeds)), f"{_g(r.final_test, '.1f')} ± {_g(r.final_se, '.1f')}",
                       _g(r.mean_test, ".1f"), _g(r.wall_min, ".1f")]) for r in summary.itertuples()]
    order, why = decision
    notes = _study_notes(
        "Decision", None if order is None else f"order = {order}", why, rule,
        "Final test: the seed mean ± standard error of the 50-rollout test evaluation at the run's "
        "last step; mean test: over all of a run's test evaluations; wall: minutes of the run's last "
        "stretch.")
    per_arm = _plain_grid("SPaCE ordering study: per arm", "tab:space-order",
                          ["Order", "Seeds", "Final test", "Mean test", "Wall (min)"], rows, notes)
    runs = [(str(r.run_id), [r.order, str(r.seed), _g(r.final_test, ".1f"), _g(r.mean_test, ".1f"),
                             _g(r.wall_min, ".1f")]) for r in study.itertuples()]
    per_run = _plain_grid("SPaCE ordering study: per run", "tab:space-order-runs",
                          ["Run", "Order", "Seed", "Final test", "Mean test", "Wall (min)"], runs, [])
    return [per_arm, per_run]


def recency_grids(summary: pd.DataFrame, study: pd.DataFrame, decision: tuple[str | None, str],
                  rule: str) -> list[Grid]:
    """The replay-gap ablation (``diagnostics.recency_summary`` / ``recency_study``): per task and
    recency, then per run, the reading and its rule in the first grid's notes."""
    def pm(m: float, se: float, f: str) -> str:
        return f"{_g(m, f)} ± {_g(se, f)}"

    rows = [(f"{r.recency:g}", [env_label(r.env), str(int(r.seeds)), pm(r.probe_acc, r.probe_se, ".2f"),
                                _g(r.age0, ".2f"), pm(r.age4, r.age4_se, ".2f"), _g(r.nce_eval, ".2f"),
                                pm(r.final_test, r.final_se, ".1f"), _g(r.mean_test, ".1f"),
                                _g(r.wall_min, ".1f")])
            for r in summary.itertuples()]
    verdict, why = decision
    notes = _study_notes(
        "Reading", verdict, why, rule,
        "Recency: the newest share of the buffer the encoder's inner steps draw from (0.2, the "
        "default: D_rec; 1: the whole buffer). Probe: the last whole-buffer diagnostic (ib/probe_acc), "
        "newest and oldest fifth its split by insertion time; mean ± standard error over runs. Final "
        "test: the test evaluation at the run's last step; mean test: over all of a run's test "
        "evaluations; wall: minutes of the run's last stretch.")
    per_arm = _plain_grid("Replay-gap ablation: per recency", "tab:replay-ablation",
                          ["Recency", "Task", "Runs", "Probe", "Newest fifth", "Oldest fifth", "Î_NCE (eval)",
                           "Final test", "Mean test", "Wall (min)"], rows, notes)
    runs = [(str(r.run_id), [f"{r.recency:g}", f"{env_label(r.env)} s{r.seed}", _g(r.probe_acc, ".2f"),
                             _g(r.age0, ".2f"), _g(r.age4, ".2f"), _g(r.nce_eval, ".2f"),
                             _g(r.final_test, ".1f"), _g(r.mean_test, ".1f"), _g(r.wall_min, ".1f")])
            for r in study.itertuples()]
    per_run = _plain_grid("Replay-gap ablation: per run", "tab:replay-ablation-runs",
                          ["Run", "Recency", "Task, seed", "Probe", "Newest fifth", "Oldest fifth",
                           "Î_NCE (eval)", "Final test", "Mean test", "Wall (min)"], runs, [])
    return [per_arm, per_run]


def _span(lo: float, hi: float, f: str) -> str:
    """``lo–hi``, or one number when they agree at the shown precision."""
    a, b = _g(lo, f), _g(hi, f)
    return a if a == b else f"{a}–{b}"


def cost_grids(summary: pd.DataFrame, costs: pd.DataFrame) -> list[Grid]:
    """What the runs cost (``diagnostics.cost_summary`` / ``run_costs``): per task and algorithm, then per
    run."""
    rows = [(f"{env_label(r.env)}, {algo_label(r.algo)}",
             [str(r.runs), r.steps, _span(r.sps_lo, r.sps_hi, ".1f"), _span(r.hours_lo, r.hours_hi, ".2f"),
              _g(r.total_hours, ".2f")]) for r in summary.itertuples()]
    notes = ["From each run's time/sps rows: the env steps between two log points (every 1,000) over the "
             "wall seconds between them, evaluations and BCPO's encoder phases included. Env-steps/s: the "
             "training phase (after the warm-up's random steps), lowest–highest run. Hours: the run's "
             "rows summed, each step counted once over a resumed run's stretches. Each is a share of "
             "whatever else ran on that machine at the time, not a cost of the algorithm alone; runs "
             "without time/sps rows are not listed."]
    per_cell = _plain_grid("Measured cost: per task and algorithm", "tab:cost",
                           ["Task, method", "Runs", "Steps", "Env-steps/s", "Hours per run", "Hours, all"],
                           rows, notes)
    order_env = {e: i for i, e in enumerate(order_envs(costs.env.unique()))}
    order_algo = {a: i for i, a in enumerate(order_algos(costs.algo.unique()))}
    by_cell = costs.assign(_e=costs.env.map(order_env), _a=costs.algo.map(order_algo)).sort_values(
        ["_e", "_a", "seed", "run_id"])  # by task, method, seed (by run id, the tasks interleaved)
    runs = [(f"{env_label(r.env)}, {algo_label(r.algo)}", [str(r.run_id), str(r.seed), f"{r.steps:,}",
                                                             _g(r.train_sps, ".1f"), _g(r.hours, ".2f")])
            for r in by_cell.itertuples()]
    per_run = _plain_grid("Measured cost: per run", "tab:cost-runs",
                          ["Task, method", "Run", "Seed", "Steps", "Env-steps/s", "Hours"], runs, [])
    return [per_cell, per_run]


def spdrl_alpha_grid(t: pd.DataFrame, need: float, on_target_kl: float) -> Grid:
    """SPDRL's target term per run (``diagnostics.spdrl_alpha``) and how many runs pass issue 21's check."""
    rows = [(str(r.run_id), [env_label(r.env), str(r.seed), str(r.updates), str(r.alpha_on),
                             _g(r.share, ".2f"), _g(r.first_alpha_step, ",.0f"), _g(r.on_target_step, ",.0f"),
                             _g(r.updates_to_target, ".0f")]) for r in t.itertuples()]
    ok = int((t.share >= need).sum())
    notes = [f"{ok} of {len(t)} runs have curriculum/alpha > 0 at ≥ {need:.0%} of their teacher updates. "
             "Teacher updates: logged iterations whose curriculum/teacher_updates count rose. On target: "
             f"the first step with KL(p || target) < {on_target_kl:g}, and the updates made by then "
             "(after it SPDRL samples its target Gaussian: domain randomisation). spdl makes ≈ 400 "
             "updates, its first 24 at α = 0 (baselines/spdrl.toml)."]
    return _plain_grid("SPDRL: teacher updates with the target term on (α > 0)", "tab:spdrl-alpha",
                       ["Run", "Task", "Seed", "Teacher updates", "With α > 0", "Share", "First step α > 0",
                        "On target at step", "Updates by then"], rows, notes)


def replay_gap_grids(t: pd.DataFrame) -> list[Grid]:
    """BCPO's whole-buffer probe by data age and by context (``diagnostics.replay_gap``), per run and its
    task's mean."""
    ages = [c for c in ("age0", "age1", "age2", "age3", "age4") if c in t]
    cells = sorted((c for c in t.columns if re.fullmatch(r"c\d+", c)), key=lambda c: int(c[1:]))
    rows, ctx_rows = [], []
    for env, g in t.groupby("env", sort=False):
        for r in [*g.itertuples(), None]:
            src = g.mean(numeric_only=True) if r is None else pd.Series(r._asdict())
            lab = (f"{env_label(env)} mean (n={len(g)})" if r is None
                   else f"{r.run_id} ({env_label(env)} s{r.seed})")
            rows.append((lab, [_g(src.probe_acc, ".2f"), *(_g(src[a], ".2f") for a in ages)]))
            ctx_rows.append((lab, [f"{_g(src[c], '.2f')} ({_g(src.get('share' + c[1:], math.nan), '.2f')})"
                                   for c in cells]))
    head = ["Run", "Whole buffer", "Newest fifth", "2nd", "3rd", "4th", "Oldest fifth"][:2 + len(ages)]
    age = _plain_grid("BCPO's whole-buffer probe accuracy by data age", "tab:replay-gap-age", head, rows,
                      ["The last diagnostic of each run: the probe's accuracy on the whole replay buffer, "
                       "then on each fifth of it by insertion time (ib/probe_acc_age0 = newest)."])
    ctx = _plain_grid("BCPO's whole-buffer probe accuracy by training context (share of D_rec)",
                      "tab:replay-gap-context", ["Run", *(f"c{c[1:]}" for c in cells)], ctx_rows,
                      ["Per context cell i: the probe's accuracy on its windows in the whole buffer "
                       "(ib/probe_acc_c<i>), with the cell's share of the newest windows D_rec the encoder "
                       "trains on (ib/recent_share_c<i>) in brackets."])
    return [age, ctx]
