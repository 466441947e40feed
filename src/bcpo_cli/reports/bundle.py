"""``bcpo report --all --out DIR``: every table in every format, every figure as PNG and PDF, and an
``index.html`` that shows them all on one page with the exact command behind each.

Every file goes through ``bcpo_cli.outputs`` (a temporary file renamed into place, never through a link).
The directory's manifest (``MANIFEST``) lists the files a ``bcpo report --all`` wrote there: those are
ours and a later ``--all`` replaces them; any other file of the same name, or a link, is refused
(``check_out_dir``) unless ``--force``.  The database URL in the commands and the index is shown with its
password masked (``store.redact``)."""

from __future__ import annotations

import html
import io
import shlex
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd
from rich.console import Console

from .. import outputs
from ..store import ResultStore, redact
from . import claims as C
from . import diagnostics as D
from . import figures as F
from . import formats as fm
from . import plots as P
from . import stats as S
from . import tables as T
from .data import NoData, Selection

TABLES = ("summary", "testing", "training", "sample-efficiency", "vs-paper", "claims", "robustness")
DIAGNOSTIC_TABLES = ("enc-ratio", "space-order", "spdrl-alpha", "replay-gap", "replay-ablation", "cost")
"""Issue 21's diagnostics and the runs' measured cost (``reports.diagnostics``): ``--table`` only, not in
``--all`` (most databases hold no study)."""
SPLITS = {"testing": "test", "training": "train"}
TABLE_FORMATS = ("md", "tex", "csv", "txt")
FIGURE_FORMATS = ("png", "pdf")
INDEX = "index.html"
LATEX_DOC = "tables.tex"
"""Every table's LaTeX in one standalone document (``pdflatex tables.tex`` compiles it)."""
MANIFEST = ".bcpo-report"
"""In a ``--all`` directory: the names of the files bcpo wrote there, one a line."""


@dataclass
class Item:
    kind: str  # "table" | "figure"
    name: str
    command: str
    files: list[str] = field(default_factory=list)
    html: str = ""
    caption: str = ""
    message: str = ""


def command(what: list[str], db: str, sel: Selection, k: int = T.LAST_K) -> str:
    """The ``bcpo report`` command line that reproduces one output."""
    args = ["bcpo", "report", *what, "--db", redact(db)]
    for name, v in (("--algo", sel.algo), ("--env", sel.env), ("--tag", sel.tag), ("--arm", sel.arm),
                    ("--precision", sel.precision if sel.precision != "fp32" else None)):
        if v:
            args += [name, v]
    if k != T.LAST_K and what and what[0] == "--table":
        args += ["--last-k", str(k)]
    return shlex.join(args)


def table_grids(store: ResultStore, name: str, sel: Selection, k: int,
                memo: dict[str, pd.DataFrame] | None = None) -> tuple[list[fm.Grid], pd.DataFrame]:
    """The grids and the tidy frame (for CSV) of one table.  ``memo``: a dict shared by the calls of one
    rendering (``write_all``, a ``bcpo serve`` page), so the claims table the summary is made of is
    computed once for both."""
    if name in DIAGNOSTIC_TABLES:
        return diagnostic_grids(store, name, sel)
    if name == "sample-efficiency":
        t = T.sample_efficiency(store, sel, k)
        return [fm.sample_efficiency_grid(t)], t.drop(columns="has_runs")
    if name == "vs-paper":
        grids, tidy = [], []
        for split in ("test", "train"):
            try:
                v = C.vs_paper(store, split, sel, k)
            except NoData:
                continue
            grids.append(fm.vs_paper_grid(v, split, k))
            tidy.append(v.assign(split=split))
        if not grids:
            raise NoData("no COMPLETED run of the paper's algorithms and tasks has evaluations")
        try:
            eff = C.efficiency_vs_paper(store, sel, k)
            grids.append(fm.efficiency_vs_paper_grid(eff))
        except NoData:
            pass
        return grids, pd.concat(tidy, ignore_index=True)
    if name == "summary":
        t = C.summary(store, sel, k, claims_table=_claims(store, sel, k, memo))
        tidy = pd.json_normalize(t.to_dict("records"), sep="_")
        return [fm.summary_grid(t)], tidy
    if name == "robustness":
        t = T.robustness(store, sel)
        return fm.robustness_grids(t), t
    if name == "claims":
        t = _claims(store, sel, k, memo)
        return [fm.claims_grid(t)], t.drop(columns="env_label")
    split = SPLITS[name]
    t = T.results_table(store, split, sel, k)
    if name == "testing":
        t = t.drop(columns="context")
    return [fm.results_grid(t, split, k)], t


def _claims(store: ResultStore, sel: Selection, k: int, memo: dict[str, pd.DataFrame] | None) -> pd.DataFrame:
    if memo is None:
        return C.claims(store, sel, k)
    if "claims" not in memo:
        memo["claims"] = C.claims(store, sel, k)
    return memo["claims"]


STUDIES = {
    "enc-ratio": (D.STUDY_TAG, D.enc_ratio_study, D.ratio_summary, D.choose_ratio, D.RULE,
                  fm.enc_ratio_grids),
    "space-order": (D.SPACE_TAG, D.order_study, D.order_summary, D.choose_order, D.ORDER_RULE,
                    fm.order_grids),
    "replay-ablation": (D.REPLAY_TAG, D.recency_study, D.recency_summary, D.choose_recency, D.REPLAY_RULE,
                        fm.recency_grids),
}
"""The studies among DIAGNOSTIC_TABLES: default tag, per-run reader, per-arm summary, the rule fixed before
the runs, its words, and the grids."""


def diagnostic_grids(store: ResultStore, name: str, sel: Selection) -> tuple[list[fm.Grid], pd.DataFrame]:
    """One of ``DIAGNOSTIC_TABLES``: the encoder-ratio and SPaCE-ordering studies (runs tagged
    ``study=enc-ratio`` / ``study=space-order``, or ``--tag``'s), SPDRL's target term per run, BCPO's probe
    by data age and context."""
    if name in STUDIES:
        default_tag, runs_of, summarise, decide, rule, grids = STUDIES[name]
        tag = sel.tag or default_tag
        study = runs_of(store, tag)
        if study.empty:
            raise NoData(f"no COMPLETED run tagged {tag}")
        summary = summarise(study)
        return grids(summary, study, decide(summary), rule), study
    if name == "cost":
        costs = D.run_costs(store, sel)
        if costs.empty:
            raise NoData("no COMPLETED run with time/sps rows")
        return fm.cost_grids(D.cost_summary(costs), costs), costs
    if name == "spdrl-alpha":
        t = D.spdrl_alpha(store, sel)
        if t.empty:
            raise NoData("no COMPLETED SPDRL run")
        return [fm.spdrl_alpha_grid(t, D.ALPHA_SHARE, D.ON_TARGET_KL)], t
    t = D.replay_gap(store, sel)
    if t.empty:
        raise NoData("no COMPLETED BCPO run with the probe split by data age (runs since issue 21)")
    return fm.replay_gap_grids(t), t


def stats_grids(store: ResultStore, name: str, sel: Selection, k: int,
                iqm_reps: int | None = None, poi_reps: int | None = None,
                ) -> tuple[list[fm.Grid], pd.DataFrame]:
    split = SPLITS[name]
    iqm, poi, tasks = S.rliable_stats(store, split, sel, k, iqm_reps, poi_reps)
    cols = ["stat", "x", "y", "value", "lo", "hi"]
    parts = [f for f in (iqm.assign(stat="iqm", x=iqm.algo, y="").rename(columns={"iqm": "value"}),
                         poi.assign(stat="poi").rename(columns={"poi": "value"})) if not f.empty]
    # an empty part (one algorithm: no pair for P(X > Y)) is left out: pandas' concat of it is deprecated
    tidy = pd.concat([f[cols] for f in parts], ignore_index=True) if parts else pd.DataFrame(columns=cols)
    return fm.rliable_grids(iqm, poi, tasks, split), tidy


def rich_text(grids: list[fm.Grid], width: int = 160) -> str:
    c = Console(record=True, width=width, file=io.StringIO())
    for g in grids:
        c.print(fm.to_rich(g))
    return c.export_text()


def figure(store: ResultStore, name: str, sel: Selection, band: str | None = None,
           warmup: bool = False) -> tuple[object, str]:
    """(matplotlib Figure, caption) of one figure; raises NoData when the store lacks its data.  ``band``
    replaces the figure's default band (figures.FIGURE_BANDS); ``warmup`` keeps Fig. 7's warm-up
    snapshots."""
    b = band or F.FIGURE_BANDS.get(name, "se")
    if name == "eval-curves":
        return P.plot_curves(F.curve_bands(store, "test", sel, b), "test",
                             "Evaluation performance: test return vs. training steps (Fig. 4)",
                             notes=C.panel_notes(store, "test", sel)), ""
    if name == "train-curves":
        return P.plot_curves(F.curve_bands(store, "train", sel, b), "train",
                             "Training performance: training-context return vs. steps (Fig. 8)",
                             notes=C.panel_notes(store, "train", sel)), ""
    if name == "stress":
        try:
            grid = F.stress_grid(store, sel)
        except NoData:  # no task with a 2-D stress grid: the lines alone
            grid = None
        return P.plot_stress(F.stress_bands(store, sel, b), notes=C.panel_notes(store, "stress", sel),
                             grid=grid), ""
    if name == "beta":
        return P.plot_beta(*F.beta_frames(store, sel, b)), ""
    if name == "embedding":
        return P.plot_embedding(*F.embedding_frame(store, sel, warmup=warmup))
    if name == "sac-baseline":
        return P.plot_curves(F.sac_bands(store, sel, b), "train",
                             "Baseline training performance: SAC on the default task (Fig. 3)",
                             ylabel="Return (κ = 1)"), ""
    raise ValueError(f"unknown figure {name!r}; valid: {', '.join(P.FIGURES)}")


def targets() -> list[str]:
    """Every file name ``write_all`` may write (a table or figure without data is skipped)."""
    tables = [*TABLES, "rliable-testing"]
    return ([f"{n}.{e}" for n in tables for e in TABLE_FORMATS]
            + [f"{n}.{e}" for n in P.FIGURES for e in FIGURE_FORMATS] + [LATEX_DOC, INDEX])


def manifest(out: Path) -> set[str]:
    """The files a previous ``write_all`` wrote into ``out`` (none if it has no manifest)."""
    m = out / MANIFEST
    if m.is_symlink() or not m.is_file():
        return set()
    return {line for line in m.read_text(encoding="utf-8").splitlines() if line and not line.startswith("#")}


def check_out_dir(out: Path, force: bool = False) -> None:
    """Raise ``outputs.OutputRefused`` (before anything is written) if ``write_all`` into ``out`` would
    replace a link or a file that a previous ``--all`` did not write, and ``force`` is not given."""
    outputs.check_dir(out, force=force, need=outputs.REPORT_BYTES)
    if not out.is_dir():
        return
    ours = manifest(out)
    for name in [*targets(), MANIFEST]:
        outputs.check(out / name, force=force, ours=lambda p: p.name in ours or p.name == MANIFEST,
                      option=f"--out {str(out)!r}: file")


def write_all(store: ResultStore, out: Path, db: str, sel: Selection = Selection(), k: int = T.LAST_K,
              progress: Callable[[str], None] = lambda _: None, force: bool = False,
              band: str | None = None, warmup: bool = False) -> list[Item]:
    check_out_dir(out, force)
    out.mkdir(parents=True, exist_ok=True)
    written = manifest(out)
    # Every file this run may write is listed before the first is written: if the disk fills (or Ctrl-C)
    # halfway, what was written is still ours, so re-running replaces it instead of refusing it.
    outputs.write_text(out / MANIFEST, _manifest_text(written | set(targets())))
    items: list[Item] = []
    latex: list[str] = []
    memo: dict[str, pd.DataFrame] = {}
    jobs: list[tuple[str, Callable[[], tuple[list[fm.Grid], pd.DataFrame]]]] = [
        (n, lambda n=n: table_grids(store, n, sel, k, memo)) for n in TABLES]
    jobs.append(("rliable-testing", lambda: stats_grids(store, "testing", sel, k)))
    for name, make in jobs:
        progress(f"table {name}")
        what = (["--table", "testing", "--stats", "rliable"] if name == "rliable-testing"
                else ["--table", name])
        it = Item("table", name, command([*what, "--format", "latex"], db, sel, k))
        try:
            grids, tidy = make()
        except NoData as e:
            it.message = str(e)
            items.append(it)
            continue
        texts = {"md": fm.render(grids, "markdown"), "tex": fm.render(grids, "latex"),
                 "csv": fm.to_csv(tidy), "txt": rich_text(grids)}
        for ext, text in texts.items():
            outputs.write_text(out / f"{name}.{ext}", text)
            it.files.append(f"{name}.{ext}")
        it.html = "".join(fm.to_html(g) for g in grids)
        items.append(it)
        latex.append(texts["tex"])
    if latex:
        outputs.write_text(out / LATEX_DOC, fm.latex_document(latex))
    for name in P.FIGURES:
        progress(f"figure {name}")
        what = (["--figure", name, "--out", f"{name}.pdf"] + (["--band", band] if band and name != "embedding"
                else []) + (["--warmup-snapshots"] if warmup and name == "embedding" else []))
        it = Item("figure", name, command(what, db, sel))
        try:
            fig, it.caption = figure(store, name, sel, band, warmup)
        except NoData as e:
            it.message = str(e)
            items.append(it)
            continue
        for ext in FIGURE_FORMATS:
            with outputs.replacing(out / f"{name}.{ext}") as tmp:
                P.save(fig, tmp)
            it.files.append(f"{name}.{ext}")
        items.append(it)
    outputs.write_text(out / INDEX, index_html(items, db, sel))
    written |= {f for it in items for f in it.files} | {INDEX} | ({LATEX_DOC} if latex else set())
    outputs.write_text(out / MANIFEST, _manifest_text(written))
    return items


def _manifest_text(names: set[str]) -> str:
    return ("# files written by bcpo report --all (replaced by the next one)\n"
            + "".join(f"{f}\n" for f in sorted(names)))


CSS = """body{font-family:system-ui,sans-serif;margin:2em auto;max-width:1200px;color:#222}
h1{font-size:1.4em}h2{font-size:1.1em;margin-top:2em;border-bottom:1px solid #ccc}
table{border-collapse:collapse;margin:.5em 0;font-size:.9em}caption{text-align:left;font-weight:600;
padding:.3em 0;white-space:nowrap}th,td{padding:.25em .6em;text-align:right;border-top:1px solid #eee}
th:first-child{text-align:left}thead th{border-bottom:2px solid #333;border-top:2px solid #333}
tbody tr:last-child td,tbody tr:last-child th{border-bottom:2px solid #333}
tr.rule td,tr.rule th{border-bottom:1px solid #333}td.best{font-weight:700}
pre{background:#f4f4f4;padding:.5em;overflow-x:auto}.note{font-size:.85em;color:#555;margin:.2em 0}
.missing{color:#a33}img{max-width:100%;border:1px solid #ddd}"""


def index_html(items: list[Item], db: str, sel: Selection) -> str:
    filt = ", ".join(f"{k}={v}" for k, v in (("algo", sel.algo), ("env", sel.env), ("tag", sel.tag)) if v)
    parts = [f"<!doctype html><html><head><meta charset=utf-8><title>bcpo report</title><style>{CSS}"
             "</style></head><body>", "<h1>bcpo report</h1>",
             f"<p>Database <code>{html.escape(redact(db))}</code>"
             f"{' · filters ' + html.escape(filt) if filt else ''}"
             ". Regenerate everything with (a password is shown as ***):</p>",
             f"<pre>{html.escape(command(['--all', '--out', 'DIR'], db, sel))}</pre>"]
    for it in items:
        parts.append(f"<h2 id={it.name}>{it.kind.title()}: {html.escape(it.name)}</h2>")
        parts.append(f"<pre>{html.escape(it.command)}</pre>")
        if it.message:
            parts.append(f"<p class=missing>Not produced: {html.escape(it.message)}</p>")
            continue
        if it.kind == "table":
            parts.append(it.html)
        else:
            parts.append(f'<img src="{it.name}.png" alt="{html.escape(it.name)}">')
            if it.caption:
                parts.append(f"<p class=note>{html.escape(it.caption)}</p>")
        links = " · ".join(f'<a href="{f}">{f}</a>' for f in it.files)
        parts.append(f"<p class=note>Files: {links}</p>")
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"
