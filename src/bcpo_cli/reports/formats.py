"""Rendering the table DataFrames: rich (terminal), markdown, LaTeX (booktabs, like Tables 2 and 6),
CSV (tidy, for machines) and HTML (the ``--all`` page).

Best / 2nd / 3rd per column: LaTeX bold + dark / medium / light ``\\cellcolor`` (the paper's ``\\best``,
``\\second``, ``\\third``: RoyalBlue!25/15/7), rich background colours, markdown bold with a rank mark.
"""

from __future__ import annotations

import html
import io
import math
import re
from dataclasses import dataclass, field

import pandas as pd
from rich.table import Table
from rich.text import Text

from .data import algo_label, env_label, order_algos, order_envs
from .tables import LAST_K, NEAR_ZERO, REFERENCE, THRESHOLD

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


def _num(x: float) -> str:
    return f"{x:.2f}"


def _value_cell(r: pd.Series) -> Cell:
    if r.n == 0 or not math.isfinite(r["mean"]):
        return Cell("N/A", "N/A")
    rank = int(r["rank"]) if pd.notna(r["rank"]) and int(r["rank"]) <= 3 else None
    flag, tflag = (FLAG, "^\\dagger") if r.near_zero else ("", "")
    if r.n == 1:
        return Cell(f"{_num(r['mean'])} (n=1){flag}", f"${_num(r['mean'])}{tflag}$ ($n{{=}}1$)", rank)
    return Cell(f"{_num(r['mean'])} ± {_num(r['cov'])}{flag}",
                f"${_num(r['mean'])}\\!\\pm\\!{_num(r['cov'])}{tflag}$", rank)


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
    seeds = sorted({int(n) for n in t.n if n > 0})
    notes = [
        f"Asymptotic return (mean of each run's last {k} evaluations on the {split} contexts), "
        "mean ± coefficient of variation (sample std / |mean|) over seeds; "
        f"seeds per cell: {', '.join(map(str, seeds)) or 'none'}.",
        f"Best / 2nd / 3rd per column marked. {FLAG}: |mean| < {NEAR_ZERO * 100:.0f} % of the "
        "column's largest |mean|, so its CoV is unreliable. "
        "N/A: no COMPLETED run with evaluations of this split.",
    ]
    if train:
        notes.append("Training context: Cont. = continuous κ ∈ [0.75, 2.0], Disc. = the discrete set "
                     "(8 values CartPole, 4 others); SAC trains on κ = 1 only.")
    name = "training" if train else "testing"
    title = ("Training performance (Table 6)" if train else
             "Average episodic return on the test contexts κ ∈ [0.5, 2.5] (Table 2)")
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
            else:
                m = f" ({r.multiple:.2f}×)" if math.isfinite(r.multiple) else ""
                ml = f" (${r.multiple:.2f}\\times$)" if math.isfinite(r.multiple) else ""
                cells.append(Cell(f"{_steps(int(r.step))}{m}", f"{_steps(int(r.step))}{ml}"))
        rows.append((algo_label(a), cells))
    notes = [f"First env step at which the seed-mean test curve reaches {THRESHOLD * 100:.0f} % of "
             "BCPO's final score (its Table 2 value; for a negative score, final − 20 % of |final|), "
             "and that step as a multiple of BCPO's. —: never reached. "
             "N/A: no COMPLETED run, or no BCPO run to set the target."]
    return Grid("Sample efficiency: steps to 80 % of BCPO's final test score (Sec. 7.2)",
                "tab:sample-efficiency", header, rows, notes, {0}, ranked=False)


def rliable_grids(iqm: pd.DataFrame, poi: pd.DataFrame, tasks: list[str], split: str) -> list[Grid]:
    algos = list(iqm.algo)
    rows = [(algo_label(r.algo), [Cell(f"{r.iqm:.3f} [{r.lo:.3f}, {r.hi:.3f}]",
                                       f"${r.iqm:.3f}$ [${r.lo:.3f}$, ${r.hi:.3f}$]"),
                                  Cell(str(r.runs), str(r.runs))]) for r in iqm.itertuples()]
    tl = ", ".join(env_label(e) for e in tasks)
    g1 = Grid(f"IQM of min-max normalised {split} return with 95 % stratified-bootstrap CI (rliable)",
              "tab:rliable-iqm", ["Method", "IQM [95 % CI]", "runs per task"], rows,
              [f"Tasks: {tl}. Scores: each run's asymptotic return, min-max normalised per task over "
               "the selected runs. rliable get_interval_estimates, percentile method, fixed seed."],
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
                cells.append(Cell(f"{r.poi:.2f} [{r.lo:.2f}, {r.hi:.2f}]",
                                  f"${r.poi:.2f}$ [${r.lo:.2f}$, ${r.hi:.2f}$]"))
        rows2.append((algo_label(x), cells))
    g2 = Grid("Probability of improvement P(row > column) with 95 % CI (rliable)", "tab:rliable-poi",
              ["P(X > Y)", *[algo_label(a) for a in algos]], rows2,
              ["rliable probability_of_improvement (Mann-Whitney U per task, averaged over tasks), "
               "stratified independent bootstrap over runs."], ranked=False)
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
    seeds = sorted({int(n) for n in t.n})
    table = "Table 6" if split == "train" else "Table 2"
    notes = [f"Ours (seed mean of the asymptotic {split} return, last {k} evaluations, at our budget) / "
             f"the paper's {table} (5 seeds, ~5e5 steps), the ratio, and the rank in the column among the "
             "paper's algorithms present here / in the paper's table. "
             f"Seeds per cell here: {', '.join(map(str, seeds))}."]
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


def claims_grid(t: pd.DataFrame) -> Grid:
    from .claims import CLAIMS

    rows = []
    for r in t.itertuples():
        val = (f"{r.value:.3g} [{r.lo:.3g}, {r.hi:.3g}]" if math.isfinite(r.value) else "—")
        thr = f"{r.threshold:.3g}" if math.isfinite(r.threshold) else "—"
        cells = [env_label(r.env), r.statistic or "—", r.n, val, thr, r.verdict, r.detail]
        rows.append((CLAIMS.get(r.claim, r.claim), [Cell(c, _latex_escape(c)) for c in cells]))
    notes = ["Value: the statistic with its 95 % stratified-bootstrap CI over runs (rliable; IQM of a "
             "per-run score, or the probability of improvement P(X > Y)). n: runs (X/Y for a comparison). "
             "Verdict: holds / does not hold when the CI lies wholly above / below the threshold, "
             "not resolved when it straddles it or a side has fewer than 3 runs (docs/reports.md)."]
    return Grid("The paper's claims, measured", "tab:claims",
                ["Claim", "Task", "Statistic", "n", "Value [95 % CI]", "Threshold", "Verdict", "Detail"],
                rows, notes, ranked=False, wrap=True)


# -- renderers ------------------------------------------------------------------------------------------
def to_markdown(g: Grid) -> str:
    def cell(c: Cell) -> str:
        t = c.text.replace("|", "\\|")
        return f"**{t}**{RANK_MARK[c.rank]}" if g.ranked and c.rank else t

    lines = [f"**{g.title}**", "", "| " + " | ".join(g.header) + " |",
             "|" + "|".join([":---"] + [":---:"] * (len(g.header) - 1)) + "|"]
    lines += ["| " + " | ".join([label, *map(cell, cells)]) + " |" for label, cells in g.rows]
    notes = list(g.notes)
    if g.ranked:
        notes.insert(0, "Bold: the best three per column (¹ best, ² second, ³ third).")
    return "\n".join([*lines, "", *notes]) + "\n"


def _latex_escape(s: str) -> str:
    return (s.replace("\\", "\\textbackslash{}").replace("&", "\\&").replace("%", "\\%")
            .replace("_", "\\_").replace("#", "\\#").replace("κ", "$\\kappa$").replace("±", "$\\pm$")
            .replace("†", "$^\\dagger$").replace("—", "---").replace("×", "$\\times$")
            .replace("∈", "$\\in$").replace("−", "$-$").replace("’", "'").replace("|", "$|$")
            .replace("<", "$<$").replace(">", "$>$").replace("Î", "$\\hat{I}$"))


def _bold(latex: str) -> str:
    """Bold a cell like the paper's ``\\best{$\\mathbf{...}$}``: math in \\mathbf, text in \\textbf."""
    return "\\textbf{" + re.sub(r"\$([^$]+)\$", r"$\\mathbf{\1}$", latex) + "}"


def to_latex(g: Grid) -> str:
    n = len(g.header)
    lat_cell = {1: lambda s: f"\\cellcolor{{{LATEX_SHADE[1]}}}{_bold(s)}",
                2: lambda s: f"\\cellcolor{{{LATEX_SHADE[2]}}}{s}",
                3: lambda s: f"\\cellcolor{{{LATEX_SHADE[3]}}}{s}"}
    label = g.header[0]
    method = "\\textbf{" + _latex_escape(label) + "}"
    needs = "\\usepackage{booktabs}, \\usepackage[table,dvipsnames]{xcolor}, \\usepackage{graphicx}"
    if any("checkmark" in c.latex for _, cs in g.rows for c in cs):
        needs += ", \\usepackage{amssymb}"
    out = [f"% Generated by `bcpo report`. Needs {needs}.",
           "\\begin{table}[ht]", "  \\centering",
           f"  \\caption{{{_latex_escape(g.title)}. {_latex_escape(' '.join(g.notes))}}}",
           f"  \\label{{{g.label}}}",
           "  \\resizebox{\\textwidth}{!}{",
           f"  \\begin{{tabular}}{{@{{}}l{'c' * (n - 1)}@{{}}}}", "    \\toprule"]
    if g.groups:
        spans, rules, col = [], [], 2
        for text, w in g.groups:
            spans.append(f"\\multicolumn{{{w}}}{{c}}{{{_latex_escape(text)}}}")
            rules.append(f"\\cmidrule(lr){{{col}-{col + w - 1}}}")
            col += w
        out.append(f"    {method} & " + " & ".join(spans) + " \\\\")
        out.append("    " + " ".join(rules))
        out.append("     & " + " & ".join(_latex_escape(h) for h in g.header[1:]) + " \\\\")
    else:
        out.append(f"    {method} & " + " & ".join(_latex_escape(h) for h in g.header[1:]) + " \\\\")
    out.append("    \\midrule")
    for i, (lab, cells) in enumerate(g.rows):
        lab_tex = _latex_escape(lab).replace("(ours)", "(\\textbf{ours})")
        vals = [lat_cell[c.rank](c.latex) if g.ranked and c.rank else c.latex for c in cells]
        out.append(f"    {lab_tex} & " + " & ".join(vals) + " \\\\")
        if i in g.rules_after:
            out.append("    \\midrule")
    out += ["    \\bottomrule", "  \\end{tabular}", "  }", "\\end{table}"]
    return "\n".join(out) + "\n"


def to_rich(g: Grid) -> Table:
    t = Table(title=g.title, caption="\n".join(g.notes), caption_justify="left", title_justify="left")
    for i, h in enumerate(g.header):
        t.add_column(h, justify="left" if i == 0 or g.wrap else "right", no_wrap=i > 0 and not g.wrap)
    for i, (lab, cells) in enumerate(g.rows):
        t.add_row(lab, *[Text(c.text, style=RICH_SHADE[c.rank]) if g.ranked and c.rank else Text(c.text)
                         for c in cells], end_section=i in g.rules_after)
    return t


def to_html(g: Grid) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in g.header)
    body = []
    for i, (lab, cells) in enumerate(g.rows):
        tds = []
        for c in cells:
            if g.ranked and c.rank:
                tds.append(f'<td style="background:{HTML_SHADE[c.rank]}"'
                           f'{" class=best" if c.rank == 1 else ""}>{html.escape(c.text)}</td>')
            else:
                tds.append(f"<td>{html.escape(c.text)}</td>")
        cls = ' class="rule"' if i in g.rules_after else ""
        body.append(f"<tr{cls}><th>{html.escape(lab)}</th>{''.join(tds)}</tr>")
    notes = "".join(f"<p class=note>{html.escape(n)}</p>" for n in g.notes)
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
