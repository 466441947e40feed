"""Report functions on a synthetic store with known numbers (tests/reportdb.py) give the exact values."""

from __future__ import annotations

import io
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bcpo_cli.reports import bundle, figures, plots, stats, tables
from bcpo_cli.reports import formats as fm
from bcpo_cli.reports.data import NoData, Selection, load_runs
from bcpo_cli.store import MetricRow, ResultStore
from reportdb import D, _curve, build

EXPECTED = Path(__file__).parent / "data"


@pytest.fixture()
def store(db_url):
    s = build(db_url)
    yield s
    s.close()


def cell(t, algo, env):
    return t[(t.algo == algo) & (t.env == env)].iloc[0]


def test_testing_table_mean_cov_rank(store):
    t = tables.testing_table(store)
    # seed mean = 0.8 A; sample std (ddof=1) of offsets -D, 0, +D is exactly D
    for algo, env, mean in (("bcpo", "cartpole", 320.0), ("dr", "cartpole", 400.0), ("rr", "cartpole", 240.0),
                            ("mse", "cartpole", 80.0), ("bcpo", "hopper", 800.0), ("dr", "hopper", 720.0)):
        c = cell(t, algo, env)
        assert c.n == 3
        assert c["mean"] == pytest.approx(mean)
        assert c["std"] == pytest.approx(D)
        assert c["cov"] == pytest.approx(D / mean)
    ranks = {a: int(cell(t, a, "cartpole")["rank"]) for a in ("dr", "bcpo", "rr", "mse")}
    assert ranks == {"dr": 1, "bcpo": 2, "rr": 3, "mse": 4}
    assert int(cell(t, "bcpo", "hopper")["rank"]) == 1
    # rr's only hopper run FAILED -> N/A; sac has runs but no test evaluations -> N/A
    assert cell(t, "rr", "hopper").n == 0 and math.isnan(cell(t, "rr", "hopper")["mean"])
    assert cell(t, "sac", "cartpole").n == 0
    # mse/hopper: mean 1.6 is < 5 % of 800, so its CoV (10 / 1.6) is flagged
    assert cell(t, "mse", "hopper").near_zero and not cell(t, "mse", "cartpole").near_zero
    assert cell(t, "mse", "hopper")["cov"] == pytest.approx(D / 1.6)
    assert list(dict.fromkeys(t.algo)) == ["bcpo", "dr", "rr", "mse", "sac"]


def test_a_column_is_ranked_only_with_three_methods_of_three_runs():
    """tables.rank_cells: 3 ranked methods with 3 runs each rank their column; one at 2 runs (or SAC's
    reference row as the third) leaves it unranked; a 2-run cell of a ranked column keeps its rank."""
    def frame(ns, contexts=("continuous",) * 4):
        k = len(ns)
        return pd.DataFrame({"env": "hopper", "algo": list("abcd")[:k], "mean": [4.0, 3.0, 2.0, 1.0][:k],
                             "n": ns, "context": list(contexts)[:k]})
    assert tables.rank_cells(frame([3, 3, 3])).tolist() == [1, 2, 3]
    assert tables.rank_cells(frame([3, 3, 2])).isna().all()
    assert tables.rank_cells(frame([3, 3, 3], ("continuous", "continuous", "fixed"))).isna().all()
    assert tables.rank_cells(frame([3, 3, 3, 2])).tolist() == [1, 2, 3, 4]


def test_main_runs_exclude_ablation_variants_unless_tagged(store):
    assert cell(tables.testing_table(store), "bcpo", "cartpole").n == 3  # not the 2 + 2 static-β runs
    t = tables.testing_table(store, Selection(tag="ablation=beta:static-0.1"))
    assert list(t.algo.unique()) == ["bcpo"] and cell(t, "bcpo", "cartpole").n == 2
    assert len(load_runs(store, Selection(tag="ablation=beta:*"))) == 3 + 4


def test_training_table_and_context_kinds(store):
    t = tables.training_table(store)
    assert cell(t, "bcpo", "cartpole")["mean"] == pytest.approx(0.8 * 440.0)
    kinds = t.groupby("algo").context.first().to_dict()
    assert kinds == {"bcpo": "discrete", "dr": "continuous", "rr": "discrete", "mse": "continuous",
                     "sac": "fixed"}
    assert tables.training_context("bcpo", {"algo_params.discrete": False}) == "continuous"
    assert tables.training_context("pearl", {}) == "discrete"
    assert tables.training_context("spdrl", {}) == "continuous"


def test_asymptotic_return_uses_the_last_k_evaluations(store):
    t = tables.testing_table(store, k=1)  # the final evaluation only: A + offset
    assert cell(t, "bcpo", "cartpole")["mean"] == pytest.approx(400.0)
    t = tables.testing_table(store, k=100)  # all 10: mean of step/1000 over 100..1000 is 0.55
    assert cell(t, "bcpo", "cartpole")["mean"] == pytest.approx(0.55 * 400.0)


def test_sample_efficiency_80_percent_step_and_multiple(store):
    t = tables.sample_efficiency(store).set_index(["algo", "env"])
    # target = 0.8 * 320 = 256; the seed-mean curve is A * step / 1000 at steps 100, 200, ...
    assert t.loc[("bcpo", "cartpole")].target == pytest.approx(256.0)
    assert t.loc[("bcpo", "cartpole")].step == 700  # 400 s >= 256 from s = 640
    for algo, env, step, multiple in (("dr", "cartpole", 600, 6 / 7), ("rr", "cartpole", 900, 9 / 7),
                                      ("dr", "hopper", 800, 8 / 7)):
        assert t.loc[(algo, env)].step == step
        assert t.loc[(algo, env)].multiple == pytest.approx(multiple)
    assert pd.isna(t.loc[("mse", "cartpole")].step)  # never reaches 256
    assert not t.loc[("rr", "hopper")].has_runs
    md = fm.render([fm.sample_efficiency_grid(tables.sample_efficiency(store))], "markdown")
    assert "| DR | 600 (0.86×) | 800 (1.14×) |" in md and "| MSE | — | — |" in md
    assert "| RR | 900 (1.29×) | N/A |" in md


def test_a_target_reached_at_the_first_evaluation_is_a_bound_and_forms_no_multiple(db_url):
    """Ant in the example: BCPO above its own target at 5k, then dipping; such a step is "≤ 5k" and
    no multiple is formed with it, on either side."""
    s = ResultStore(db_url)
    curves = {"bcpo": (90.0, 60.0, 100.0), "dr": (10.0, 85.0, 90.0), "rr": (85.0, 85.0, 85.0)}
    for algo, vals in curves.items():
        rid = s.create_run(config_hash=algo, algo=algo, env="ant", seed=0, steps=300, config={},
                           params={"steps": 1}, provenance={})
        s.record(rid, [MetricRow("eval/test_return", st, v, 0.0)
                       for st, v in zip((100, 200, 300), vals, strict=True)])
        s.finish_run(rid, "COMPLETED")
    t = tables.sample_efficiency(s, k=1).set_index("algo")  # target 80
    assert t.loc["bcpo"].step == 100 and t.loc["bcpo"]["first"] and not t.loc["dr"]["first"]
    assert t.loc["dr"].step == 200 and np.isnan(t.loc["dr"].multiple)  # BCPO's 100 is only a bound
    assert t.loc["rr"]["first"] and np.isnan(t.loc["rr"].multiple)
    md = fm.render([fm.sample_efficiency_grid(t.reset_index())], "markdown")
    assert "| BCPO (ours) | ≤ 100 |" in md and "| DR | 200 |" in md and "first evaluation" in md
    s.close()


def test_negative_final_score_target(db_url):
    s = ResultStore(db_url)
    rid = s.create_run(config_hash="neg", algo="bcpo", env="pendulum", seed=0, steps=300, config={},
                       params={"steps": 1}, provenance={})
    s.record(rid, [MetricRow("eval/test_return", st, v, 0.0) for st, v in ((100, -900.), (200, -300.),
                                                                          (300, -200.))])
    s.finish_run(rid, "COMPLETED")
    t = tables.sample_efficiency(s, k=1)
    assert t.target.iloc[0] == pytest.approx(-240.0)  # final - 20 % of |final|
    assert t.step.iloc[0] == 300


def test_rliable_iqm_and_probability_of_improvement_by_hand(db_url):
    s = ResultStore(db_url)
    for algo, scores in (("x", (0.0, 1.0, 2.0, 3.0)), ("y", (4.0, 5.0, 6.0, 7.0))):
        for seed, v in enumerate(scores):
            rid = s.create_run(config_hash=f"{algo}{seed}", algo=algo, env="hopper", seed=seed, steps=200,
                               config={}, params={"steps": 1}, provenance={})
            s.record(rid, [MetricRow("eval/test_return", st, v, 0.0) for st in (100, 200)])
            s.finish_run(rid, "COMPLETED")
    iqm, poi, tasks = stats.rliable_stats(s, iqm_reps=200, poi_reps=50)
    assert tasks == ["hopper"]
    # min-max normalised: x = (0, 1, 2, 3) / 7, y = (4, 5, 6, 7) / 7; the IQM of 4 values is the mean
    # of the middle two
    got = iqm.set_index("algo")
    assert got.loc["x", "iqm"] == pytest.approx(1.5 / 7)
    assert got.loc["y", "iqm"] == pytest.approx(5.5 / 7)
    assert got.loc["x", "lo"] <= 1.5 / 7 <= got.loc["x", "hi"]
    p = poi.set_index(["x", "y"])
    assert p.loc[("y", "x")].poi == 1.0 and p.loc[("x", "y")].poi == 0.0  # every y run beats every x run
    assert (p.loc[("y", "x")].lo, p.loc[("y", "x")].hi) == (1.0, 1.0)
    np.random.seed(123)  # rliable resamples with the global RNG: its state must not leak into the result
    again, again_poi, _ = stats.rliable_stats(s, iqm_reps=200, poi_reps=50)
    assert again.equals(iqm) and again_poi.equals(poi)
    assert np.random.randint(1 << 30) == np.random.RandomState(123).randint(1 << 30)  # state restored


def test_rliable_bootstrap_is_reproducible_whatever_the_global_rng():
    mats = {"a": np.sqrt(np.arange(24.0)).reshape(12, 2), "b": np.arange(24.0).reshape(12, 2) / 24}
    np.random.seed(1)
    first = stats.iqm_table(mats, reps=300), stats.improvement_table(mats, reps=100)
    np.random.seed(2)
    second = stats.iqm_table(mats, reps=300), stats.improvement_table(mats, reps=100)
    assert first[0].equals(second[0]) and first[1].equals(second[1])
    other = stats.iqm_table(mats, reps=300, seed=1)
    assert not other[["lo", "hi"]].equals(first[0][["lo", "hi"]])  # the seed does drive the resamples


def _rliable_ci(score_dict, func, reps):
    """rliable's own get_interval_estimates, its global-RNG resampling seeded."""
    import warnings

    from rliable import library as rly

    state = np.random.get_state()
    np.random.seed(7)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            _, ci = rly.get_interval_estimates(score_dict, func, reps=reps)
    finally:
        np.random.set_state(state)
    return np.ravel(next(iter(ci.values())))


def test_vectorised_statistics_equal_rlables_on_each_sample():
    from rliable import metrics

    rng = np.random.default_rng(3)
    x = rng.integers(0, 4, size=(6, 5, 2)).astype(float)  # integer scores: many ties
    y = rng.integers(0, 4, size=(6, 3, 2)).astype(float)
    assert np.allclose(stats.iqm_of(x), [metrics.aggregate_iqm(s) for s in x])
    assert np.allclose(stats.poi_of(x, y),
                       [metrics.probability_of_improvement(a, b) for a, b in zip(x, y, strict=True)])
    m = np.arange(12.0).reshape(4, 3)
    r = stats.resample(m, 50, rng)  # each task's column drawn from its own runs only
    assert r.shape == (50, 4, 3) and all(np.isin(r[:, :, t], m[:, t]).all() for t in range(3))


def test_vectorised_bootstrap_gives_rlables_intervals_within_monte_carlo_error():
    from rliable import metrics

    rng = np.random.default_rng(0)
    a = np.round(rng.normal(0.5, 0.2, size=(5, 2)), 2)  # IQM: 5 runs on 2 tasks, a few ties
    x, y = rng.normal(0.5, 0.2, size=(10, 2)), rng.normal(0.6, 0.2, size=(8, 2))  # P(X > Y): a finer grid
    reps = 4000
    ours_iqm = np.array([stats.iqm_table({"a": a}, reps, seed=s).iloc[0][["lo", "hi"]].to_numpy(float)
                         for s in range(8)])
    ours_poi = np.array([stats.improvement_table({"x": x, "y": y}, reps, seed=s).iloc[0][["lo", "hi"]]
                         .to_numpy(float) for s in range(8)])
    theirs_iqm = _rliable_ci({"a": a}, lambda v: np.array([metrics.aggregate_iqm(v)]), reps)
    theirs_poi = _rliable_ci({"p": [x, y]}, metrics.probability_of_improvement, reps)
    for ours, theirs in ((ours_iqm, theirs_iqm), (ours_poi, theirs_poi)):
        # two independent Monte-Carlo estimates of the same end point differ by about sqrt(2) sd
        tol = 4 * np.sqrt(2) * ours.std(axis=0, ddof=1) + 1e-9
        assert np.all(np.abs(ours.mean(axis=0) - theirs) <= tol), (ours.mean(axis=0), theirs, tol)
        assert np.all(tol < 0.03)  # tight enough to catch a wrong percentile or resampling scheme


def test_latex_matches_the_stored_table(store):
    t = tables.testing_table(store)
    got = fm.to_latex(fm.results_grid(t.drop(columns="context"), "test"))
    assert got == (EXPECTED / "testing_table.tex").read_text(encoding="utf-8")


def test_latex_escapes_every_special_character():
    assert fm._latex_escape("~5e5 & 5 % of x_y #1 {a} $b ^c \\d") == (
        r"$\sim$5e5 \& 5 \% of x\_y \#1 \{a\} \$b \textasciicircum{}c \textbackslash{}d")
    assert fm._latex_escape("κ ∈ [0.5, 2.5] ± † — β ≥ 1") == (
        r"$\kappa$ $\in$ [0.5, 2.5] $\pm$ $^\dagger$ --- $\beta$ $\geq$ 1")


def _cells_grid(n: int, text: str = "1234.56 ± 0.12") -> fm.Grid:
    cells = [fm.Cell(text, "$" + text.replace(" ± ", "\\!\\pm\\!") + "$")] * n
    return fm.Grid("t", "tab:t", ["Method", *"ABCDEF"[:n]], [("BCPO (ours)", cells)])


def test_latex_takes_the_largest_type_that_fits_and_never_shrinks_below_8_pt(store):
    """Known answers of formats.latex_layout (5 / 4.5 / 4 pt a character at 10 / 9 / 8 pt, 12 pt between
    columns, a 345 pt line): the label "BCPO (ours)" is 11 characters.  3 cells of 14: 5 x 53 + 36 = 301
    fits at 10 pt; 4 cells of 13: 363 at 10 pt, 331.5 at 9 pt (\\small); 4 of 14: 349.5 at 9 pt, 316 at
    8 pt (\\footnotesize); 6 of 14: 452 at 8 pt, so two tables of three, never a \\resizebox."""
    assert fm.latex_layout(fm.results_grid(tables.testing_table(store), "test")) == ("", [[0, 1]])
    assert fm.latex_layout(_cells_grid(3)) == ("", [[0, 1, 2]])
    assert fm.latex_layout(_cells_grid(4, "1234.56 ± 0.1")) == ("\\small", [[0, 1, 2, 3]])
    assert fm.latex_layout(_cells_grid(4)) == ("\\footnotesize", [[0, 1, 2, 3]])
    assert fm.latex_layout(_cells_grid(6)) == ("\\footnotesize", [[0, 1, 2], [3, 4, 5]])
    six = fm.to_latex(_cells_grid(6))
    assert "\\resizebox" not in six and six.count("\\begin{tabular}") == 2
    first, second = six.split("\\begin{tabular}")[1:]
    assert "& A & B & C \\\\" in first and "& D & E & F \\\\" in second


def test_a_table_split_in_parts_keeps_a_group_whole_and_drops_rows_empty_in_a_part():
    """Table 6's Cont./Disc. pair stays in one part; a row with nothing in a part is left out of it,
    unless it has nothing anywhere (then the first part keeps it)."""
    na = fm.Cell("N/A", "N/A")
    v = fm.Cell("1234.56 ± 0.12", "$1234.56$")
    g = fm.Grid("t", "tab:t", ["Method", *"ABCD", "Cont.", "Disc."],
                [("BCPO (ours)", [v] * 4 + [fm.Cell("✓", "x")] * 2), ("RR", [v, v, na, na, na, na]),
                 ("none", [na] * 6)], groups=[("Average Return", 4), ("Training Context", 2)],
                rules_after={0})
    parts = fm.pack_columns([60.0] * 4 + [20.0, 20.0], 40.0, 200.0, g.groups)
    assert parts == [[0, 1], [2, 3, 4, 5]]
    first, second = fm.part_grids(g, parts)
    assert [lab for lab, _ in first.rows] == ["BCPO (ours)", "RR", "none"]
    assert [lab for lab, _ in second.rows] == ["BCPO (ours)"]
    assert second.groups == [("Average Return", 2), ("Training Context", 2)]
    assert first.rules_after == {0} and second.rules_after == {0}
    # evened column by column the pair would part ([0, 1] | [2]: widest 55 against [0] | [1, 2]'s 70)
    pair = [("Task", 1), ("Training Context", 2)]
    assert fm.pack_columns([20.0, 35.0, 35.0], 0.0, 70.0, pair) == [[0], [1, 2]]
    assert fm.pack_columns([20.0, 35.0, 35.0], 0.0, 70.0, []) == [[0, 1], [2]]


def test_balanced_parts_known_answers():
    """The fewest parts, evened: six equal tasks in 3 + 3 (the greedy packing gave 5 + 1); a unit too
    wide for any part stands alone."""
    six = [[i] for i in range(6)]
    assert fm._balanced([13.0] * 6, six, 70.0) == [[0, 1, 2], [3, 4, 5]]
    assert fm._balanced([13.0] * 6, six, 27.0) == [[0, 1], [2, 3], [4, 5]]
    assert fm._balanced([50.0, 10.0, 10.0], [[0], [1], [2]], 40.0) == [[0], [1, 2]]


def _wrap_grid(*columns: str) -> fm.Grid:
    """A ``wrap`` grid (as the claims table is): header Claim + one column per text, one row "x"."""
    head = ["Claim", *(f"c{i}" for i in range(len(columns)))]
    return fm.Grid("t", "tab:t", head, [("x", [fm.Cell(c, c) for c in columns])], ranked=False, wrap=True)


def test_wrap_columns_share_the_line_and_hold_their_longest_word():
    """Known answers of formats._wrap_spec at 4 pt a character (345 pt line, 3 % slack, 2 pt gaps): the
    label column "Claim" is fixed (5 chars = 20 pt), so the long columns share 0.97 - (20 + 4 n) / 345.
    One column takes it all; of two equal ones (weights 40 and 40), one whose longest word (40 chars)
    needs 1.1 * 4 * 40 / 345 = 0.510 of the line is held there and the other gets the rest, 0.379."""
    spec, fits = fm._wrap_spec(_wrap_grid("word " * 6), 4.0)
    assert fits and spec == "l>{\\raggedright\\arraybackslash}p{0.900\\linewidth}", spec
    spec, fits = fm._wrap_spec(_wrap_grid("w" * 40, "word " * 8), 4.0)
    assert fits and "p{0.510\\linewidth}" in spec and spec.endswith("p{0.379\\linewidth}"), spec


def test_a_wrap_table_is_set_in_8_pt_on_a_landscape_page_when_a_portrait_line_is_too_narrow():
    """Three columns of one unbreakable word: 26 characters do not fit a portrait line at 8 pt
    (3 x 0.332 = 0.995 > 0.877 of it) and go to a landscape page (550 pt); short words stay portrait;
    no size below \\footnotesize is ever used."""
    short = fm.to_latex(_wrap_grid(*["word " * 4] * 3))
    assert short.count("{\\footnotesize") == 1 and "landscape" not in short
    wide = fm.to_latex(_wrap_grid(*["w" * 26] * 3))
    assert "\\begin{landscape}" in wide and "{\\footnotesize" in wide
    assert not fm._wrap_spec(_wrap_grid(*["w" * 26] * 3), 4.0)[1]
    assert fm._wrap_spec(_wrap_grid(*["w" * 26] * 3), 4.0, fm.TEXT_HEIGHT_PT)[1]
    for tex in (short, wide):
        assert "\\scriptsize" not in tex and "\\tiny" not in tex


def test_latex_keeps_a_double_hyphen_an_option_and_ends_a_question_without_a_stop():
    assert fm._latex_escape("--table claims") == "-{}-table claims"
    tex = fm.to_latex(fm.Grid("Is it?", "tab:t", ["Method", "A"], [("x", [fm.Cell("1", "1")])]))
    assert "\\caption{Is it? " in tex


@pytest.mark.skipif(shutil.which("pdflatex") is None, reason="pdflatex not installed (texlive-latex-base)")
def test_the_examples_tables_tex_compiles_in_8_pt_or_more_and_nothing_overflows(tmp_path):
    """Every table of results.db.example (six tasks, the claims' long text) in pdflatex: no overfull box,
    no float too large, no type below 8 pt and no shrinking."""
    store = ResultStore(f"sqlite:///{Path(__file__).resolve().parents[1] / 'results.db.example'}",
                        migrate=False)
    try:
        bundle.write_all(store, tmp_path, "sqlite:///x.db")
    finally:
        store.close()
    tex = (tmp_path / "tables.tex").read_text(encoding="utf-8")
    for small in ("\\scriptsize", "\\tiny", "\\resizebox", "\\scalebox"):
        assert small not in tex, small
    r = subprocess.run(["pdflatex", "-interaction=nonstopmode", "-halt-on-error", "tables.tex"], cwd=tmp_path,
                       capture_output=True, text=True, timeout=300)
    log = (tmp_path / "tables.log").read_text(encoding="latin-1")
    assert r.returncode == 0, log[-3000:]
    assert "Overfull \\hbox" not in log and "Float too large" not in log, log[-3000:]


@pytest.mark.skipif(shutil.which("pdflatex") is None, reason="pdflatex not installed (texlive-latex-base)")
def test_all_writes_a_tables_tex_that_compiles(store, tmp_path):
    out = tmp_path / "rep"
    bundle.write_all(store, out, "sqlite:///x.db")
    tex = (out / "tables.tex").read_text(encoding="utf-8")
    assert tex.count("\\begin{document}") == 1 and "\\label{tab:testing-results}" in tex
    r = subprocess.run(["pdflatex", "-interaction=nonstopmode", "-halt-on-error", "tables.tex"], cwd=out,
                       capture_output=True, text=True, timeout=120)
    log = (out / "tables.log").read_text(encoding="latin-1")
    assert r.returncode == 0, log[-3000:]
    assert (out / "tables.pdf").read_bytes()[:4] == b"%PDF"
    # nothing wider than the text: a table not shrunk fits, and no long cell pokes out
    assert "Overfull \\hbox" not in log and "Float too large" not in log, log[-3000:]


def test_training_latex_has_cont_disc_columns(store):
    tex = fm.to_latex(fm.results_grid(tables.training_table(store), "train"))
    assert "\\multicolumn{2}{c}{Training Context}" in tex and "& Cont. & Disc." in tex
    # one tick per algorithm row except SAC's (it trains on kappa = 1 only)
    assert tex.count("$\\checkmark$") == 4
    assert "RR & " in tex and tex.split("SAC ($\\kappa$=1) & ")[1].split("\n")[0].endswith("&  &  \\\\")


def test_markdown_bolds_the_top_three(store):
    md = fm.to_markdown(fm.results_grid(tables.testing_table(store), "test"))
    assert "| DR | **400.00¹ ± 0.03** |" in md
    assert "**320.00² ± 0.03**" in md and "**240.00³ ± 0.04**" in md
    assert "| MSE | 80.00 ± 0.12 | 1.60 ± 6.25† |" in md.replace("**1.60³ ± 6.25†**", "1.60 ± 6.25†")


def _row(text: str, label: str) -> str:
    return next(line for line in text.splitlines() if line.lstrip("│| ").startswith(label))


def test_rank_marks_go_to_the_best_three_per_column_and_never_to_sac(db_url):
    s = build(db_url)
    for r in load_runs(s, Selection(algo="sac")).itertuples():  # SAC tops both test columns
        s.record(int(r.run_id), _curve(900.0 if r.env == "cartpole" else 2000.0, 0.0, "test"))
    t = tables.testing_table(s)
    assert pd.isna(cell(t, "sac", "cartpole")["rank"]) and pd.isna(cell(t, "sac", "hopper")["rank"])
    assert {a: int(cell(t, a, "cartpole")["rank"]) for a in ("dr", "bcpo", "rr", "mse")} == \
        {"dr": 1, "bcpo": 2, "rr": 3, "mse": 4}
    g = fm.results_grid(t, "test")
    txt = bundle.rich_text([g], width=160)  # what the .txt files and a piped terminal show
    md = fm.to_markdown(g)
    # CartPole: DR, BCPO, RR; Hopper: BCPO, DR, MSE (RR has no COMPLETED Hopper run)
    marks = {"BCPO": "²¹", "DR": "¹²", "RR": "³", "MSE": "³", "SAC": ""}
    for text in (txt, md):
        assert "**400.00¹ ± 0.03**" in md and "400.00¹ ± 0.03" in txt  # the mark after the mean
        for label, want in marks.items():
            assert "".join(ch for ch in _row(text, label) if ch in "¹²³") == want, (label, _row(text, label))
    assert txt.count("¹") == 2 + 1 and txt.count("²") == 2 + 1 and txt.count("³") == 2 + 1  # + the key
    assert "reference row" in txt and txt.count("SAC") == 2  # its row, and once in the caption
    csv = pd.read_csv(io.StringIO(fm.to_csv(t)))
    assert csv[csv.algo == "sac"]["rank"].isna().all() and csv[csv.algo == "dr"]["rank"].tolist() == [1, 2]


def _poi_grids(algos=("bcpo", "dr", "rr", "space", "spdrl", "mse", "obsaug", "pearl", "sac")):
    iqm = pd.DataFrame({"algo": list(algos), "iqm": 0.5, "lo": 0.25, "hi": 0.75, "runs": 5, "tasks": 2})
    rows = [{"x": x, "y": y, "poi": 0.5, "lo": 0.125, "hi": 0.875} for x in algos for y in algos if x != y]
    return fm.rliable_grids(iqm, pd.DataFrame(rows), ["cartpole", "hopper"], "test")


@pytest.mark.parametrize("width", [80, 120])
def test_rich_tables_fit_the_terminal_with_full_labels_and_cells(width):
    from rich.console import Console

    grids = _poi_grids()
    c = Console(width=width, record=True, file=io.StringIO())
    for g in grids:
        c.print(fm.to_rich(g))
    text = c.export_text()
    assert max(map(len, text.splitlines())) <= width
    labels = [fm.algo_label(a) for a in ("bcpo", "dr", "rr", "space", "spdrl", "mse", "obsaug", "pearl",
                                          "sac")]
    poi = text[text.index("Probability of improvement"):]
    rows = [line for line in poi.splitlines() if line.startswith("│")]
    parts = sum(line.startswith("┃ P(X > Y)") for line in poi.splitlines())  # one header row per part
    assert parts >= 1
    for lab in labels:  # every row label in full in every part of the split matrix
        assert sum(line.lstrip("│ ").startswith(lab + " ") for line in rows) == parts, lab
    assert poi.count("0.50 [0.12, 0.88]") == 9 * 8  # every CI in full
    # the caption wraps at the terminal's width, not the table's: its first line is nearly full
    cap = next(line for line in text.splitlines() if line.startswith("Tasks: "))
    assert len(cap) > width - 25


def test_figure_frames(store):
    b = figures.curve_bands(store, "test")  # Fig. 4's default band: ± 1 standard error of the seed mean
    g = b[(b.algo == "bcpo") & (b.env == "cartpole") & (b.step == 1000)].iloc[0]
    half = D / math.sqrt(3)  # s / sqrt(n), s = D exactly
    assert (g["mean"], g.lo, g.hi, g.n) == pytest.approx((400.0, 400.0 - half, 400.0 + half, 3))
    assert g.seeds == (390.0, 400.0, 410.0) and g.band == "se"
    b = figures.curve_bands(store, "test", band="ci")
    g = b[(b.algo == "bcpo") & (b.env == "cartpole") & (b.step == 1000)].iloc[0]
    half = 4.302652729911275 * D / math.sqrt(3)  # t(0.975, 2) * s / sqrt(n)
    assert (g.lo, g.hi) == pytest.approx((400.0 - half, 400.0 + half))
    st = figures.stress_bands(store)
    assert sorted(st.kappa.unique()) == [0.1, 0.5, 1.0, 2.0, 3.0, 5.0]
    sched, ret = figures.beta_frames(store)
    src = {v: set(g.source) for v, g in sched.groupby("variant")}
    assert src == {"linear-1e-4-0.1": {"stored ib/beta"}, "static-0.1": {"stored ib/beta"},
                   "static-1.0": {"definition"}}
    assert sched[sched.variant == "static-1.0"].beta.eq(1.0).all()
    assert sched.groupby("variant").step.min().eq(0).all()  # every schedule drawn from its true start
    assert set(ret.variant) == set(src) and (ret.band == "range").all()
    emb, info = figures.embedding_frame(store)
    assert (info["env"], info["dim"], info["warmup_steps"]) == ("cartpole", 2, 100)
    # the 1 % and 2 % snapshots (steps 10, 20) lie in the 100-step warm-up: left out unless asked for
    assert sorted(emb.step.unique()) == [150, 250, 850] and emb.context.nunique() == 6
    emb, _ = figures.embedding_frame(store, warmup=True)
    assert sorted(emb.step.unique()) == [10, 20, 150, 250, 850]
    assert emb.groupby("step").before_training.first().to_dict() == {10: True, 20: True, 150: False,
                                                                      250: False, 850: False}
    emb, info = figures.embedding_frame(store, Selection(env="hopper"))
    assert info["dim"] == 4 and emb["cov"].iloc[0].shape == (4, 4)
    assert np.isnan(emb["sigma"].iloc[0]).all()  # this store logged no latent/c*/sigma*


def test_bands_known_answers_and_clipping():
    v = pd.DataFrame({"env": ["hopper"] * 3 + ["cartpole"] * 3, "algo": "a", "step": 5,
                      "run_id": [1, 2, 3, 4, 5, 6], "value": [10.0, 20.0, 60.0, 480.0, 495.0, 500.0]})
    se = figures.seed_band(v, ["env", "algo"], "step", "se").set_index("env")
    sd = np.std([10.0, 20.0, 60.0], ddof=1)
    assert (se.loc["hopper", "mean"], se.loc["hopper", "lo"], se.loc["hopper", "hi"]) == pytest.approx(
        (30.0, 30.0 - sd / math.sqrt(3), 30.0 + sd / math.sqrt(3)))
    rg = figures.seed_band(v, ["env", "algo"], "step", "range").set_index("env")
    assert (rg.loc["hopper", "lo"], rg.loc["hopper", "hi"]) == (10.0, 60.0)
    seeds = figures.seed_band(v, ["env", "algo"], "step", "seeds").set_index("env")
    assert seeds.loc["hopper", "seeds"] == (10.0, 20.0, 60.0) and pd.isna(seeds.loc["hopper", "lo"])
    ci = figures.clip_bands(figures.seed_band(v, ["env", "algo"], "step", "ci")).set_index("env")
    # CartPole returns lie in [0, 500]; Hopper's band stops at the lowest and highest seed drawn
    assert ci.loc["cartpole", "hi"] == 500.0 and ci.loc["cartpole", "lo"] > 400
    assert (ci.loc["hopper", "lo"], ci.loc["hopper", "hi"]) == (10.0, 60.0)
    lim = figures.bounds(ci.reset_index())
    assert lim["cartpole"] == (0.0, 500.0, "task") and lim["hopper"] == (10.0, 60.0, "observed")
    with pytest.raises(ValueError, match="valid: se, range, seeds, ci"):
        figures.seed_band(v, ["env"], "step", "sd")


def test_band_with_one_seed_is_none():
    v = pd.DataFrame({"env": "hopper", "algo": ["a", "a", "b"], "step": [5, 5, 5], "run_id": [1, 2, 3],
                      "value": [10.0, 30.0, 7.0]})
    b = figures.seed_band(v, ["env", "algo"], "step", "se").set_index("algo")
    assert (b.loc["a", "mean"], b.loc["a", "lo"], b.loc["a", "hi"]) == (20.0, 10.0, 30.0)  # SE of 2 = range
    assert b.loc["b", "mean"] == 7.0 and pd.isna(b.loc["b", "lo"]) and pd.isna(b.loc["b", "hi"])


def test_beta_schedule_definition_honours_beta_horizon():
    full = figures.schedule_definition("linear-1e-4-0.1", 0, 30_000, 30_000, 0)
    assert full.beta.iloc[0] == pytest.approx(1e-4) and full.beta.iloc[-1] == pytest.approx(0.1)
    early = figures.schedule_definition("linear-1e-4-0.1", 0, 30_000, 30_000, 500_000)  # issue 21's runs
    assert early.beta.iloc[-1] == pytest.approx(1e-4 + 0.0999 * 0.06)
    held = figures.schedule_definition("linear-1e-4-0.1", 0, 30_000, 30_000, 10_000)
    assert held.beta.iloc[-1] == pytest.approx(0.1) and held[held.step >= 10_000].beta.eq(0.1).all()


def test_projection_keeps_its_axis_signs_from_panel_to_panel():
    means = np.array([[-2.0, 0, 0, 0], [0, 0, 0, 0], [2.0, 0, 0, 0]])
    covs = np.stack([np.diag([0.1, 0.5, 0.01, 0.01])] * 3)
    _, _, p = figures.project_2d(means, covs)
    assert p[0, 0] > 0 and p[1, 1] > 0  # the first panel: each axis's largest component positive
    flipped = np.array([[-1.0, 0, 0, 0], [0, 1.0, 0, 0]])
    mu, _, p2 = figures.project_2d(means, covs, prev=flipped)
    assert np.allclose(p2, flipped) and np.allclose(mu[:, 0], [2, 0, -2])


def test_snapshot_progress_labels():
    snaps = (0.01, 0.02, 0.15, 0.25, 0.85)
    assert figures.nominal_progress(1052, 1200, snaps) == 0.85  # taken at the episode end after 1020
    assert figures.nominal_progress(150, 1000, snaps) == 0.15
    assert figures.nominal_progress(500, 1000, snaps) == 0.5  # no snapshot fraction there: the actual one
    assert figures.nominal_progress(100, 1000, ()) == 0.1


def test_projection_keeps_the_dominant_axis():
    means = np.array([[-2.0, 0, 0, 0], [0, 0, 0, 0], [2.0, 0, 0, 0]])
    covs = np.stack([np.diag([0.1, 0.5, 0.01, 0.01])] * 3)
    mu, cov, p = figures.project_2d(means, covs)
    assert np.allclose(p @ p.T, np.eye(2))
    assert np.allclose(np.abs(p[0]), [1, 0, 0, 0]) and np.allclose(np.abs(p[1]), [0, 1, 0, 0])
    assert np.allclose(np.abs(mu[:, 0]), [2, 0, 2]) and np.allclose(cov[0], np.diag([0.1, 0.5]))


@pytest.mark.parametrize("name", plots.FIGURES)
def test_every_figure_renders_png_and_pdf(store, tmp_path, name):
    fig, _ = bundle.figure(store, name, Selection())
    for ext, magic in (("png", b"\x89PNG"), ("pdf", b"%PDF")):
        out = plots.save(fig, tmp_path / f"{name}.{ext}")
        assert out.read_bytes()[:4] == magic and out.stat().st_size > 5000


def test_missing_data_is_a_clear_message(db_url):
    s = build(db_url, sac=False, stress=False, ablation=False, latent=False)
    for name, needle in (("sac-baseline", "bcpo train --algo sac"), ("stress", "bcpo stress"),
                         ("beta", "bcpo ablate --beta"), ("embedding", "latent/")):
        with pytest.raises(NoData, match=needle.replace("/", ".")):
            bundle.figure(s, name, Selection())
    with pytest.raises(NoData, match="no runs"):
        tables.testing_table(s, Selection(env="ant"))


def test_single_seed_has_no_cov_and_no_band(db_url):
    s = ResultStore(db_url)
    rid = s.create_run(config_hash="one", algo="dr", env="hopper", seed=0, steps=200, config={},
                       params={"steps": 1}, provenance={})
    s.record(rid, [MetricRow("eval/test_return", st, 10.0, 0.0) for st in (100, 200)])
    s.finish_run(rid, "COMPLETED")
    c = cell(tables.testing_table(s), "dr", "hopper")
    assert c.n == 1 and math.isnan(c["cov"])
    assert "10.00 (n=1)" in fm.to_markdown(fm.results_grid(tables.testing_table(s), "test"))
    assert figures.curve_bands(s, "test").lo.isna().all()




def test_seeds_note_is_one_number_when_every_cell_agrees_else_per_column():
    """A table's note says how many seeds its cells rest on; with tasks at different counts (5 on CartPole,
    3 on Hopper, 2-3 on Walker2d while a sweep runs) one pooled list could not say which column has
    fewer, so the note goes per column, in the table's column order."""
    def table(ns: dict[str, list[int]]) -> pd.DataFrame:
        return pd.DataFrame([{"env": e, "algo": f"a{i}", "n": n} for e, col in ns.items()
                             for i, n in enumerate(col)])

    assert fm.seeds_note(table({"cartpole": [3, 3], "hopper": [3, 0]}), ["cartpole", "hopper"]) == "3"
    assert fm.seeds_note(table({"cartpole": [0]}), ["cartpole"]) == "none"
    t = table({"cartpole": [5, 5, 0], "hopper": [3, 3, 3], "walker2d": [2, 3, 0]})
    assert fm.seeds_note(t, ["cartpole", "hopper", "walker2d"]) == "CartPole 5, Hopper 3, Walker 2–3"
    assert fm.seeds_note(t, ["walker2d", "cartpole"]) == "Walker 2–3, CartPole 5"


@pytest.fixture(scope="module")
def example_grids():
    """Every table `bcpo report` prints, computed once from results.db.example."""
    from bcpo_cli.reports import bundle
    from bcpo_cli.reports.data import NoData, Selection
    from bcpo_cli.store import ResultStore

    store = ResultStore(f"sqlite:///{Path(__file__).resolve().parents[1] / 'results.db.example'}",
                        migrate=False)
    grids = {}
    for name in (*bundle.TABLES, *bundle.DIAGNOSTIC_TABLES):
        try:
            grids[name] = bundle.table_grids(store, name, Selection(), 5)[0]
        except NoData:
            continue
    grids["rliable"] = bundle.stats_grids(store, "testing", Selection(), 5)[0]
    store.close()
    return grids


BOX = str.maketrans("", "", "│┃┏┓┗┛━─┡┩╇╋┳┻╈┼╍╌┯┷┠┨└┘┌┐├┤┬┴")


@pytest.mark.parametrize("width", [80, 120, 160])
def test_every_table_of_the_example_is_whole_at_80_120_and_160_columns(example_grids, width):
    """No cell is cut ("…") or dropped (a zero-width column prints nothing): every word of every cell
    and label appears, and no line is wider than the terminal."""
    from rich.console import Console

    assert {"summary", "testing", "claims", "cost"} <= set(example_grids)
    for name, grids in example_grids.items():
        c = Console(width=width, record=True, file=io.StringIO())
        for g in grids:
            c.print(fm.to_rich(g))
        text = c.export_text()
        assert "…" not in text, (name, width, [ln for ln in text.splitlines() if "…" in ln][:3])
        assert max(map(len, text.splitlines())) <= width, name
        words = set(text.translate(BOX).split())
        for g in grids:
            for lab, cells in g.rows:
                # an empty cell (N/A) may be left out with its row in a part that has nothing else
                shown = [fm._marked(g, cell) if g.ranked and cell.rank else cell.text for cell in cells
                         if cell.text not in fm.EMPTY]
                for w in (lab + " " + " ".join(shown)).split():
                    assert w in words, (name, width, lab, w)


def test_a_title_wider_than_its_cells_takes_two_lines_when_that_makes_the_table_fit(example_grids):
    """The cost table is 85 columns with one-line titles: at 80 its "Hours per run" and "Hours, all"
    take two lines and it prints as one table (it sent "Hours, all" to a second table of 15 rows)."""
    from rich.console import Console

    assert fm.two_line_header("Hours per run", 9) == "Hours\nper run"
    assert fm.two_line_header("Hours, all", 4) == "Hours,\nall"
    assert fm.two_line_header("Runs", 2) == "Runs" and fm.two_line_header("Steps", 6) == "Steps"
    per_task = example_grids["cost"][0]
    assert fm.to_rich(per_task).layout(80) == ([list(range(len(per_task.header) - 1))], True)
    assert fm.to_rich(per_task).layout(160)[1] is False  # a table that fits keeps one-line titles
    c = Console(width=80, record=True, file=io.StringIO())
    c.print(fm.to_rich(per_task))
    assert "part 1" not in c.export_text()


def test_the_per_run_cost_table_is_sorted_by_task_method_and_seed(example_grids):
    """Per run, the cost table groups each task's runs by method and seed (sorted by run id, the tasks
    of the example interleaved: CartPole, Hopper, CartPole, ...)."""
    per_run = example_grids["cost"][1]
    labels = [lab for lab, _ in per_run.rows]
    seen: list[str] = []
    for lab in labels:  # each (task, method) label forms one block
        if not seen or seen[-1] != lab:
            assert lab not in seen, f"{lab} appears in two places"
            seen.append(lab)
    tasks = [lab.split(",")[0] for lab in seen]
    assert tasks == sorted(tasks, key=[fm.env_label(e) for e in fm.PAPER_ENVS].index)
    for lab in seen:
        seeds = [int(cells[1].text) for label, cells in per_run.rows if label == lab]
        assert seeds == sorted(seeds), lab


def test_rliable_grid_orders_by_iqm_and_marks_the_pois_that_exclude_one_half():
    iqm = pd.DataFrame({"algo": ["dr", "bcpo", "rr"], "iqm": [0.4, 0.6, 0.5], "lo": 0.1, "hi": 0.9,
                        "runs": 3, "tasks": 1})
    ci = {("bcpo", "dr"): (0.8, 0.6, 0.95), ("dr", "bcpo"): (0.2, 0.05, 0.4),  # sure, both ways
          ("bcpo", "rr"): (0.6, 0.4, 0.8), ("rr", "bcpo"): (0.4, 0.2, 0.6),    # straddles 0.5
          ("rr", "dr"): (0.5, 0.5, 0.7), ("dr", "rr"): (0.5, 0.3, 0.5)}        # touches it: not sure
    poi = pd.DataFrame([{"x": x, "y": y, "poi": v, "lo": lo, "hi": hi} for (x, y), (v, lo, hi) in ci.items()])
    g_iqm, g_poi = fm.rliable_grids(iqm, poi, ["cartpole"], "test")
    assert [lab for lab, _ in g_iqm.rows] == ["BCPO (ours)", "RR", "DR"]
    assert g_poi.header[1:] == ["BCPO (ours)", "RR", "DR"]
    cell = {(lab, h): c.text for lab, cs in g_poi.rows for h, c in zip(g_poi.header[1:], cs, strict=True)}
    assert cell[("BCPO (ours)", "DR")] == "0.80 [0.60, 0.95]*" and cell[("DR", "BCPO (ours)")].endswith("]*")
    assert not cell[("BCPO (ours)", "RR")].endswith("*") and not cell[("RR", "DR")].endswith("*")
    assert not cell[("DR", "RR")].endswith("*")


@pytest.mark.parametrize("width", [80, 100, 120, 160])
def test_table_6_keeps_its_training_context_columns_together(example_grids, width):
    g = example_grids["training"][0]
    cont, disc = g.header.index("Cont.") - 1, g.header.index("Disc.") - 1
    parts = fm.to_rich(g).parts(width)
    assert any(cont in p and disc in p for p in parts), parts
    assert sorted(i for p in parts for i in p) == list(range(len(g.header) - 1))  # every column once


def test_a_cell_never_mixes_precisions(db_url):
    """A medium-precision run of DR on CartPole beside the fp32 ones: the default tables read the fp32
    runs alone, ``--precision medium`` the medium run alone, and the page's command names the mode."""
    from reportdb import STEPS, _run

    s = build(db_url)
    rid = _run(s, "dr", "cartpole", 7, extra={"precision": "medium"})
    s.record(rid, _curve(9999.0, 0.0, "test"), steps_done=STEPS)
    s.finish_run(rid, "COMPLETED")
    plain = cell(tables.testing_table(s), "dr", "cartpole")
    assert plain.n == 3 and plain["mean"] == pytest.approx(400.0)  # the fp32 seeds 0-2 only
    medium = tables.testing_table(s, Selection(precision="medium"))
    assert list(medium.algo.unique()) == ["dr"] and cell(medium, "dr", "cartpole").n == 1
    assert cell(medium, "dr", "cartpole")["mean"] == pytest.approx(0.8 * 9999.0)
    assert "--precision medium" in bundle.command(["--table", "testing"], "sqlite:///x.db",
                                                  Selection(precision="medium"))
    assert "--precision" not in bundle.command(["--table", "testing"], "sqlite:///x.db", Selection())
    s.close()
