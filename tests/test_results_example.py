"""``results.db.example`` (the reduced-budget reproduction, issue 12) and ``docs/results.md``, generated from
it: the database opens at the current schema, every table and figure renders from it, and every generated
block of the page is what its command prints today."""

from __future__ import annotations

import importlib.util
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from bcpo_cli.cli import app
from bcpo_cli.reports import bundle
from bcpo_cli.store import ResultStore
from bcpo_cli.store import migrations as M

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "results.db.example"
PAGE = ROOT / "docs" / "results.md"


def test_example_opens_at_the_current_schema(tmp_path):
    db = tmp_path / "example.db"
    shutil.copy(EXAMPLE, db)
    store = ResultStore(f"sqlite:///{db}", migrate=False)
    with store.engine.connect() as c:
        assert M.pending(c) == []
    # pruned: only what the reports read (bcpo runs prune), and only finished runs
    with store.engine.connect() as c:
        assert c.exec_driver_sql("SELECT count(*) FROM artifacts").scalar() == 0
        assert {s for (s,) in c.exec_driver_sql("SELECT DISTINCT status FROM runs")} == {"COMPLETED"}
    store.close()
    assert EXAMPLE.stat().st_size < 20 * 2**20
    # rollback-journal mode, as prune leaves it: one self-contained file that opens read-only (header
    # bytes 18-19 are 2 in WAL mode, which a write-mode open of the committed file would leave behind)
    assert EXAMPLE.read_bytes()[18:20] == b"\x01\x01"


def test_every_table_and_figure_renders_from_the_example(tmp_path):
    db = tmp_path / "example.db"
    shutil.copy(EXAMPLE, db)
    before = db.read_bytes()
    out = tmp_path / "report"
    r = CliRunner().invoke(app, ["report", "--all", "--out", str(out), "--db", str(db)])
    assert r.exit_code == 0, r.output
    page = (out / "index.html").read_text(encoding="utf-8")
    assert "Not produced" not in page and "skipped" not in r.output, r.output
    for name in bundle.TABLES:
        assert (out / f"{name}.md").is_file()
    for name in ("eval-curves", "train-curves", "stress", "beta", "embedding", "sac-baseline"):
        assert (out / f"{name}.png").stat().st_size > 10_000
    assert db.read_bytes() == before  # a report changes nothing, not even the journal mode


def _page_script(monkeypatch):
    """scripts/results_page.py as a module, run from the repository root as its markers expect."""
    spec = importlib.util.spec_from_file_location("results_page", ROOT / "scripts" / "results_page.py")
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    monkeypatch.chdir(ROOT)
    return mod


def test_results_page_is_what_its_commands_print(monkeypatch):
    mod = _page_script(monkeypatch)
    text = PAGE.read_text(encoding="utf-8")
    blocks = mod.BLOCK.findall(text)
    assert sum("--table" in b[1] for b in blocks) >= 5 and sum("--figure" in b[1] for b in blocks) >= 6
    assert all("--db results.db.example" in b[1] for b in blocks)
    assert len(mod.VALUE.findall(text)) >= 20  # prose numbers regenerated from the database (issue 21)
    assert mod.refresh(PAGE, check=True) == []


def test_results_page_flags_a_stale_inline_number(tmp_path, monkeypatch):
    """An inline number that no longer matches the database is reported by --check (red if the script
    ignored inline values)."""
    mod = _page_script(monkeypatch)
    page = tmp_path / "p.md"
    page.write_text("DR: <!-- = stress-range dr hopper -->370-470<!-- /= -->, "
                    "<!-- = runs dr hopper -->3<!-- /= --> runs\n", encoding="utf-8")
    stale = mod.refresh(page, check=True)
    assert len(stale) == 1 and "370-470" in stale[0] and "366-488" in stale[0]
    mod.refresh(page)
    assert "-->366-488<!--" in page.read_text(encoding="utf-8")


def test_the_readme_counts_the_example_as_it_is():
    """The README's "every run COMPLETED (N runs, S MB)" is the example's (it said 82 runs, 2.5 MB long
    after issue 21's re-runs made it 110 and 5.8)."""
    import re
    import sqlite3

    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    m = re.search(r"every run COMPLETED \((\d+) runs, ([\d.]+) MB\)", readme)
    assert m, "the README no longer states the example's size"
    con = sqlite3.connect(f"file:{EXAMPLE}?mode=ro", uri=True)
    n = con.execute("SELECT count(*) FROM runs WHERE status = 'COMPLETED'").fetchone()[0]
    total = con.execute("SELECT count(*) FROM runs").fetchone()[0]
    con.close()
    assert int(m.group(1)) == n == total
    assert float(m.group(2)) == round(EXAMPLE.stat().st_size / 1e6, 1)


def test_no_prose_line_of_the_page_begins_with_an_inline_value(tmp_path, monkeypatch):
    """A line starting with ``<!--`` opens a CommonMark HTML block: the rest of it leaves its bullet and
    renders raw (seen on the page in headless Chromium).  --check flags such a line; a refresh joins it
    to the line before, never to a heading, table row or block marker."""
    assert not [ln for ln in PAGE.read_text(encoding="utf-8").splitlines()
                if ln.lstrip().startswith("<!-- = ")]
    mod = _page_script(monkeypatch)
    page = tmp_path / "p.md"
    page.write_text("- DR's stress return is\n  <!-- = stress-range dr hopper -->366-488<!-- /= --> here.\n"
                    "## Head\n<!-- = runs dr hopper -->3<!-- /= --> runs\n", encoding="utf-8")
    stale = mod.refresh(page, check=True)
    assert stale == ["prose lines that begin with an inline value (they render outside their paragraph)"]
    mod.refresh(page)
    assert page.read_text(encoding="utf-8") == (
        "- DR's stress return is <!-- = stress-range dr hopper -->366-488<!-- /= --> here.\n"
        "## Head\n<!-- = runs dr hopper -->3<!-- /= --> runs\n")


def test_results_page_inline_claims_are_the_claims_tables(tmp_path, monkeypatch):
    """``claim KEY ENV`` and ``verdict KEY ENV`` regenerate a claim's value [CI] and verdict exactly as
    `bcpo report --table claims` prints them (a wrong number in prose is flagged, then replaced)."""
    mod = _page_script(monkeypatch)
    page = tmp_path / "p.md"
    page.write_text("P = <!-- = claim bcpo-ahead-of-dr hopper -->9 [9, 9]<!-- /= -->, "
                    "<!-- = verdict bcpo-ahead-of-dr hopper -->maybe<!-- /= -->\n", encoding="utf-8")
    assert len(mod.refresh(page, check=True)) == 2
    mod.refresh(page)
    text = page.read_text(encoding="utf-8")
    value = text.split("hopper -->")[1].split("<!--")[0]
    verdict = text.split("hopper -->")[2].split("<!--")[0]
    table = CliRunner().invoke(app, ["report", "--table", "claims", "--format", "markdown", "--db",
                                     str(EXAMPLE)]).stdout
    row = next(ln for ln in table.splitlines() if ln.startswith("| BCPO ahead of DR") and "Hopper" in ln)
    assert f"| {value} |" in row and f"| {verdict} |" in row, (value, verdict, row)


def _ablation_configs():
    from bcpo_cli.ablation import BETA_VARIANTS
    from bcpo_cli.experiment import make_run_config

    # the ablation ran at enc_ratio 20, the default before issue 21's study (and beta over each run)
    return [make_run_config("bcpo", "cartpole", s, 30000, {"algo": {**v.overrides(), "enc_ratio": 20.0}})
            for v in BETA_VARIANTS for s in range(2)]


def _sweep_configs(name: str):
    from bcpo_cli.experiment import load_sweep

    return list(load_sweep(ROOT / "sweeps" / name).configs())


RERUNS_PENDING: dict[str, set[str]] = {"cartpole-small.toml": set(), "hopper-small.toml": set(),
                                       "walker2d-small.toml": set(), "tasks-small.toml": set()}
"""Per sweep, the algorithms whose defaults issue 21 changed (SPDRL's budget-scaled teacher, PEARL's KL
balance; BCPO's encoder ratio 20 -> 5 and the sweeps' beta_horizon = 500000) and whose re-runs are not
all in the example yet (studies/issue21/): their cells are checked by the strict xfail below, which
turns red once they are in; then take the algorithm out here.  BCPO and SPDRL left when their 5 + 3
re-runs landed (2026-12-18), PEARL when its own did (the same day); SPaCE when studies/space-order
returned its default to improvement, the ordering of the example's SPaCE runs.  Empty: every cell of
every sweep is checked above."""


def _missing(cfgs) -> list[str]:
    store = ResultStore(f"sqlite:///{EXAMPLE}", migrate=False)
    missing = []
    for cfg in cfgs:
        rec = store.find_run(cfg.config_hash())
        if rec is None or rec.status != "COMPLETED":
            missing.append(f"{cfg.algo}/{cfg.env}/seed {cfg.seed}: {rec.status if rec else 'absent'}")
        elif not any(e["split"] == "stress" for e in store.evaluations(rec.id)):
            missing.append(f"{cfg.algo}/{cfg.env}/seed {cfg.seed}: no stress test")
    store.close()
    return missing


@pytest.mark.parametrize("part", [
    "cartpole-small.toml",
    "hopper-small.toml",
    "walker2d-small.toml",
    "tasks-small.toml",
    "beta-ablation",
])
def test_every_cell_of_the_reproduction_is_completed_and_stressed(part):
    """Issues 12 and 24's done-when: every cell of the four sweeps (and of the beta ablation) COMPLETED in
    the example, each with its stress test; the sweeps' cells of RERUNS_PENDING's algorithms are checked
    below, the beta ablation's (all BCPO) here in full."""
    if part == "beta-ablation":  # pinned to the settings it ran under: no re-run replaces it
        cfgs = _ablation_configs()
        assert len(cfgs) == 12
    else:
        cfgs = [c for c in _sweep_configs(part) if c.algo not in RERUNS_PENDING[part]]
    assert not _missing(cfgs)


@pytest.mark.xfail(strict=True, reason="issue 21's re-runs of these algorithms are not all in the example "
                   "yet; when they are, take them out of RERUNS_PENDING")
@pytest.mark.parametrize("part", [p for p, algos in RERUNS_PENDING.items() if algos])
def test_the_pending_reruns_are_in_the_example(part):
    assert not _missing([c for c in _sweep_configs(part) if c.algo in RERUNS_PENDING[part]])


def test_results_page_inline_kinds_known_answers(tmp_path, monkeypatch):
    """asym / per-run / curve / last on a store of known rows, and an ARM in place of the main runs: run A
    has test returns 10..60 at steps 1k..6k (last 5: mean 40), run B 100..600 (400); the arm's run C is
    7 throughout.  Breaking the last-5 window, the sort, or the arm selection turns this red."""
    from bcpo_cli.store import MetricRow

    mod = _page_script(monkeypatch)
    url = f"sqlite:///{tmp_path / 'k.db'}"
    store = ResultStore(url)
    for seed, scale, arm in ((0, 10.0, None), (1, 100.0, None), (2, 0.0, "other")):
        rows = [MetricRow("eval/test_return", 1000 * i, 7.0 if arm else scale * i, 0.0) for i in range(1, 7)]
        rows += [MetricRow("time/encoder_share", 6000, 0.25 * (seed + 1), 0.0),
                 MetricRow("time/encoder_share", 3000, 0.9, 0.0)]
        p = {"algo": "bcpo", "env": "cartpole", "seed": seed, "steps": 6000}
        rid = store.create_run(config_hash=f"k{seed}", algo="bcpo", env="cartpole", seed=seed, steps=6000,
                               config=p, params=p, provenance={})
        if arm:
            store.set_tags(rid, {"arm": arm})
        store.record(rid, rows, steps_done=6000)
        store.finish_run(rid, "COMPLETED")
    monkeypatch.setattr(mod, "PAGE_DB", url)
    assert mod.value(store, "asym bcpo cartpole test") == "220.0"  # (40 + 400) / 2
    assert mod.value(store, "asym-se bcpo cartpole test") == "220.0 ± 180.0"  # sd 254.6 / sqrt 2
    assert mod.value(store, "per-run bcpo cartpole test") == "40, 400"
    # one method a column is not ranked (tables.RANK_MIN_METHODS): the page cannot quote a rank
    with pytest.raises(SystemExit, match="has no rank"):
        mod.value(store, "rank bcpo cartpole test")
    assert mod.value(store, "curve bcpo cartpole test 2000") == "110"
    assert mod.value(store, "last bcpo cartpole time/encoder_share") == "0.375"  # (0.25 + 0.5) / 2
    assert mod.value(store, "asym bcpo cartpole test other") == "7.0"
    assert mod.value(store, "runs bcpo cartpole other") == "1"
    # an arm that does not cover bcpo/cartpole would give the main runs' number: refused, naming the arms
    with pytest.raises(SystemExit, match="arm 'othre' has no COMPLETED bcpo/cartpole run; arms there: other"):
        mod.value(store, "asym bcpo cartpole test othre")
    with pytest.raises(SystemExit, match=r"asym takes ALGO ENV SPLIT \[ARM\]"):
        mod.value(store, "asym bcpo cartpole")
    with pytest.raises(SystemExit, match="no train evaluations of bcpo/cartpole"):
        mod.value(store, "asym bcpo cartpole train")
    store.close()


def test_results_page_paper_ratio_known_answer(tmp_path, monkeypatch):
    """``paper-ratio ENV SPLIT``: BCPO's CartPole runs score half of Table 2's 365.18, DR's a quarter of
    its 383.56; MSE's ten times its 9.62, a paper cell under 5 % of the column's top (ObsAug's 418.77),
    so it is left out: "0.25-0.50".  Keeping MSE (10.00), inverting the ratio (2.00-4.00) or reading
    Table 6 turns this red."""
    from bcpo_cli.store import MetricRow

    mod = _page_script(monkeypatch)
    store = ResultStore(f"sqlite:///{tmp_path / 'r.db'}")
    for algo, score in (("bcpo", 365.18 / 2), ("dr", 383.56 / 4), ("mse", 96.2)):
        p = {"algo": algo, "env": "cartpole", "seed": 0, "steps": 5000}
        rid = store.create_run(config_hash=algo, algo=algo, env="cartpole", seed=0, steps=5000, config=p,
                               params=p, provenance={})
        store.record(rid, [MetricRow("eval/test_return", 1000 * i, score, 0.0) for i in range(1, 6)],
                     steps_done=5000)
        store.finish_run(rid, "COMPLETED")
    assert mod.value(store, "paper-ratio cartpole test") == "0.25-0.50"
    with pytest.raises(SystemExit, match="no method with runs on 'hopper'"):
        mod.value(store, "paper-ratio hopper test")
    store.close()


def test_every_spdrl_run_in_the_example_has_its_target_term_on():
    """Issue 21's done-when: every SPDRL run in the example stores curriculum/alpha, > 0 over at least
    half of its teacher updates (the earlier runs, alpha = 0 throughout, are left out of the example)."""
    from bcpo_cli.reports.diagnostics import ALPHA_SHARE, spdrl_alpha

    store = ResultStore(f"sqlite:///{EXAMPLE}", migrate=False)
    ids = {r.id for r in store.list_runs(algo="spdrl")}
    t = spdrl_alpha(store)
    store.close()
    assert ids and set(t.run_id) == ids, "an SPDRL run of the example is not a main run"
    assert (t.updates > 0).all() and (t.share >= ALPHA_SHARE).all(), t.to_string()


def test_the_example_holds_the_encoder_ratio_study():
    """Issue 21's done-when: BCPO CartPole runs at >= 3 encoder ratios with >= 3 seeds each at 30k, the
    study the default ratio cites, and its rule picks the default."""
    from bcpo_cli.algos.bcpo import BCPOConfig
    from bcpo_cli.reports.diagnostics import choose_ratio, enc_ratio_study, ratio_summary

    store = ResultStore(f"sqlite:///{EXAMPLE}", migrate=False)
    study = enc_ratio_study(store)
    store.close()
    seeds = study.groupby("ratio").seed.nunique()
    assert (seeds >= 3).sum() >= 3, seeds
    assert choose_ratio(ratio_summary(study))[0] == BCPOConfig().enc_ratio


def test_an_arms_claims_read_its_own_latent_snapshots():
    """The cluster claim of --arm beta-over-run reads the arm's BCPO runs' snapshots (it read 'no data'
    while embedding_frame looked only among the main runs)."""
    from bcpo_cli.reports.claims import claims
    from bcpo_cli.reports.data import Selection

    store = ResultStore(f"sqlite:///{EXAMPLE}", migrate=False)
    t = claims(store, Selection(arm="beta-over-run"))
    store.close()
    row = t[(t.claim == "latent-clusters") & (t.env == "cartpole")].iloc[0]
    assert row.verdict != "no data" and str(row.n) == "5", row.to_dict()


def test_results_page_warmup_is_the_mean_of_each_runs_random_episodes(tmp_path, monkeypatch):
    """``warmup ENV``: each COMPLETED run's mean return over the episodes that ended within its own
    warm-up (100 and 200 steps here, not the default), then the mean over runs."""
    from bcpo_cli.store import MetricRow

    mod = _page_script(monkeypatch)
    store = ResultStore(f"sqlite:///{tmp_path}/w.db")

    def run(seed: int, warmup: int, episodes: list[tuple[int, float]], status: str = "COMPLETED") -> None:
        p = {"algo": "dr", "env": "walker2d", "seed": seed, "steps": 1000, "sac.warmup_steps": warmup}
        rid = store.create_run(config_hash=f"{seed:064d}", algo="dr", env="walker2d", seed=seed, steps=1000,
                               config=p, params=p, provenance={})
        store.record(rid, [MetricRow("train/episode_return", s, v, 0.0) for s, v in episodes],
                     steps_done=1000)
        store.finish_run(rid, status)

    run(0, 100, [(50, 10.0), (100, 20.0), (150, 1000.0)])  # 15 (the episode ending at 150 learned)
    run(1, 200, [(120, 30.0), (160, 60.0), (200, 90.0), (260, 999.0)])  # 60
    run(2, 100, [(50, -500.0)], status="FAILED")  # not COMPLETED: left out
    assert mod.value(store, "warmup walker2d") == "38"  # (15 + 60) / 2 = 37.5, rounded
    with pytest.raises(SystemExit, match="no warm-up episode"):
        mod.value(store, "warmup hopper")
    store.close()


def test_the_readmes_measured_walker2d_cost_is_the_examples():
    """README "What it costs" quotes the BCPO and DR Walker2d runs' measured rates and hours (issue 24),
    and what 5 × 500k steps two at a time would take at them; each number is recomputed here from the
    example's ``time/sps`` rows (diagnostics.run_costs), so a re-run or a re-prune cannot leave them stale."""
    from bcpo_cli import cost
    from bcpo_cli.experiment import make_run_config
    from bcpo_cli.reports.diagnostics import run_costs

    readme = " ".join((ROOT / "README.md").read_text(encoding="utf-8").split())
    store = ResultStore(f"sqlite:///{EXAMPLE}", migrate=False)
    costs = run_costs(store)
    store.close()
    w = costs[costs.env == "walker2d"]
    bcpo, dr = w[w.algo == "bcpo"], w[w.algo == "dr"]
    assert len(bcpo) == len(dr) == 3 and set(bcpo.steps) == {60_000}
    assert (f"trained at {bcpo.train_sps.min():.1f}-{bcpo.train_sps.max():.1f} env-steps/s and took "
            f"{bcpo.hours.min():.2f}-{bcpo.hours.max():.2f} h each") in readme
    assert (f"(DR: {dr.train_sps.min():.1f}-{dr.train_sps.max():.1f} env-steps/s, "
            f"{dr.hours.min():.2f}-{dr.hours.max():.2f} h)") in readme
    # 5 runs of 500k steps, each at its measured hours per step, two at a time on the 2 cores
    lo, hi = (5 * h * 500_000 / 60_000 / 2 for h in (bcpo.hours.min(), bcpo.hours.max()))
    assert f"that is {lo:.0f}-{hi:.0f} hours on 2 cores" in readme
    # the estimate as the README quotes it: the measuring machine's rates, unscaled
    est = cost.estimate([make_run_config("bcpo", "walker2d", s, 500_000) for s in range(5)], 2)
    assert f"the estimate's {est.wall_hours:.0f} lies inside" in readme and lo <= est.wall_hours <= hi


def test_the_spdrl_baseline_files_pacing_numbers_are_the_examples():
    """baselines/spdrl.toml states how SPDRL's teacher updates are paced against spdl's ≈ 400: every number
    there is recomputed here from the example (diagnostics.spdrl_alpha)."""
    import re

    from bcpo_cli.reports.diagnostics import spdrl_alpha

    text = " ".join((Path(__file__).parents[1] / "baselines" / "spdrl.toml").read_text()
                    .replace("#", " ").split())
    store = ResultStore(f"sqlite:///{EXAMPLE}", migrate=False)
    t = spdrl_alpha(store)
    store.close()
    cp, mj = t[t.env == "cartpole"], t[t.env.isin(["hopper", "walker2d"])]
    assert set(cp.updates) == {11} and set(mj.updates) == {26}
    assert "11 updates in a 30k CartPole run and 26 in a 60k Hopper or Walker2d run" in text
    assert set(cp.alpha_zero) == {0} and set(mj.alpha_zero) == {1}
    assert "0 updates at alpha = 0 on CartPole, 1 on Hopper and Walker2d" in text
    words = "zero one two three four five six seven eight nine".split()
    lo, hi = int(min(t.updates_to_target)), int(max(t.updates_to_target))
    assert f"{words[lo].capitalize()} to {words[hi]} updates carry" in text
    k = lambda v: f"{v / 1000:.1f}k"  # noqa: E731
    assert (f"by step {k(cp.on_target_step.min())}-{k(cp.on_target_step.max())} on CartPole and "
            f"{k(mj.on_target_step.min())}-{k(mj.on_target_step.max())} on Hopper and Walker2d") in text
    held = sorted({int(u - d) for u, d in zip(mj.updates, mj.updates_to_target, strict=True)})
    assert f"{held[0]}-{held[-1]} of a 60k run's 26 updates only hold it there" in text
    assert re.search(r"about 396 teacher updates", text)


def test_results_page_summary_kinds_known_answers(tmp_path, monkeypatch, quick_bootstrap):
    """``verdict-tasks``, ``data-date`` and ``beta-end`` on the synthetic report store (reportdb: BCPO
    below DR on every CartPole seed, above on every Hopper seed; β's last row 0.1)."""
    import datetime as dt

    from reportdb import build

    mod = _page_script(monkeypatch)
    url = f"sqlite:///{tmp_path / 'r.db'}"
    store = build(url)
    with store.engine.begin() as c:
        c.exec_driver_sql("UPDATE runs SET ended_at = '2025-05-05 00:00:00' WHERE id != 2")
        c.exec_driver_sql("UPDATE runs SET ended_at = '2026-01-02 03:04:05' WHERE id = 2")
    monkeypatch.setattr(mod, "PAGE_DB", url)
    mod._CLAIMS.clear()
    assert mod.value(store, 'verdict-tasks bcpo-ahead-of-dr "does not hold"') == "CartPole"
    assert mod.value(store, "verdict-tasks bcpo-ahead-of-dr holds") == "Hopper"
    assert mod.value(store, 'verdict-tasks bcpo-ahead-of-dr "not resolved"') == "none"
    assert mod.value(store, "data-date") == dt.date(2026, 1, 2).isoformat()
    assert mod.value(store, "beta-end") == "0.1"
    mod._CLAIMS.clear()
    store.close()


def test_the_summary_is_the_claims_tables_own(tmp_path, quick_bootstrap):
    """``bcpo report --summary``: one row per task with BCPO runs; P(BCPO > DR) and its verdict are the
    claims table's, the rank is BCPO's among the contextual methods (SAC left out), the best rival is
    the other method with the highest seed mean."""
    from bcpo_cli.reports import claims as C
    from bcpo_cli.reports import formats as fm
    from reportdb import build

    store = build(f"sqlite:///{tmp_path / 's.db'}")
    t = C.summary(store).set_index("env")
    c = C.claims(store).set_index(["claim", "env"])
    for env in ("cartpole", "hopper"):
        assert t.loc[env, "vs_dr"]["value"] == c.loc[("bcpo-ahead-of-dr", env), "value"]
        assert t.loc[env, "vs_dr"]["verdict"] == c.loc[("bcpo-ahead-of-dr", env), "verdict"]
    # CartPole test means (0.8 A): DR 400, BCPO 320, RR 240, MSE 80: BCPO second, DR its best rival
    assert t.loc["cartpole", "rank"] == "2 of 4" and t.loc["cartpole", "rival"] == "dr"
    assert t.loc["hopper", "rank"] == "1 of 3" and t.loc["hopper", "rival"] == "dr"
    assert t.loc["cartpole", "runs"] == "3/3/0" and t.attrs["beta_end"] == pytest.approx(0.1)
    lines = fm.summary_lines(t.reset_index())
    assert any(line.startswith("CartPole (runs BCPO/DR/SAC 3/3/0): BCPO 2 of 4; vs DR 0 [0, 0] ✗")
               for line in lines)
    assert any("Hopper" in line and "vs DR 1 [1, 1] ✓" in line for line in lines)
    store.close()


def test_the_summary_and_claims_in_latex_are_plain_ascii(tmp_path, quick_bootstrap):
    """The summary's marks (✓ ✗ ?) and an unreached multiple (∞) reach pdflatex escaped."""
    from bcpo_cli.reports import bundle
    from bcpo_cli.reports import formats as fm
    from bcpo_cli.reports.data import Selection

    db = tmp_path / "example.db"
    shutil.copy(EXAMPLE, db)
    store = ResultStore(f"sqlite:///{db}", migrate=False)
    for name in ("summary", "claims"):
        grids, _ = bundle.table_grids(store, name, Selection(), 5)
        tex = fm.render(grids, "latex")
        assert tex.isascii(), sorted({c for c in tex if not c.isascii()})
    store.close()
