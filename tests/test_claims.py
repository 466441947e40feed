"""``bcpo report --table claims`` / ``vs-paper``: the paper's numbers as data, each claim's statistic on known
answers, and the verdict rule."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from bcpo_cli.reports import claims as C
from bcpo_cli.reports import paper
from bcpo_cli.store import EvalRow, MetricRow, ResultStore
from reportdb import TEST_A, build

pytestmark = pytest.mark.usefixtures("quick_bootstrap")


@pytest.fixture()
def store(db_url):
    s = build(db_url)
    yield s
    s.close()


def test_paper_tables_are_the_papers_numbers():
    assert paper.TABLE2["bcpo", "cartpole"] == (365.18, 0.11)
    assert paper.TABLE2["mse", "ant"] == (-3.96, 43.07)
    assert paper.TABLE2["obsaug", "hopper"] == (1477.30, 0.11)
    assert paper.TABLE6["spdrl", "halfcheetah"] == (3251.23, 0.18)
    assert paper.TABLE6["obsaug", "ant"] == (7.93, 6.18)
    assert len(paper.TABLE2) == len(paper.TABLE6) == 8 * 6
    assert paper.BCPO_80_STEPS == {"cartpole": 30_000, "hopper": 60_000, "walker2d": 90_000,
                                   "halfcheetah": 70_000, "ant": 110_000, "humanoid": 140_000}
    # ranks as the paper shades them: CartPole ObsAug > DR > BCPO; Humanoid BCPO first
    assert [paper.paper_rank("test", a, "cartpole") for a in ("obsaug", "dr", "bcpo")] == [1, 2, 3]
    assert paper.paper_rank("test", "bcpo", "humanoid") == 1
    assert paper.paper_rank("test", "sac", "ant") is None


def test_verdict_rule():
    assert C.verdict(0.6, 0.9, 0.5) == "holds"
    assert C.verdict(0.1, 0.4, 0.5) == "does not hold"
    assert C.verdict(0.4, 0.6, 0.5) == "not resolved"
    assert C.verdict(0.5, 0.6, 0.5) == "not resolved"  # touching the threshold is not beyond it
    assert C.verdict(0.1, 0.2, 0.5, above=False) == "holds"
    assert C.verdict(np.nan, 0.2, 0.5) == "no data"
    # fewer than 3 runs on a side: no verdict, however narrow the bootstrap CI
    assert C.gated("holds", "2/3") == C.gated("does not hold", 2) == "not resolved"
    assert C.gated("holds", "3/3") == "holds" and C.gated("does not hold", 5) == "does not hold"
    assert C.gated("no data", "1/1") == "no data"


def test_two_runs_beating_three_are_not_a_verdict(db_url):
    """The review's case (Hopper's first ObsAug runs): 2 runs, each above all 3 of DR's, give P = 1 with a
    bootstrap CI of [1, 1]; with fewer than 3 runs a side that is "not resolved", and a third run of
    the same kind makes it "holds"."""
    s = ResultStore(db_url)
    for i, (algo, seed, ret) in enumerate([("dr", 0, 300.0), ("dr", 1, 350.0), ("dr", 2, 400.0),
                                           ("obsaug", 0, 900.0), ("obsaug", 1, 1000.0)]):
        _completed_run(s, f"h{i}", algo, "hopper", seed, ret)
    row = C.claims(s).set_index(["claim", "env"]).loc[("obsaug-strong", "hopper")]
    assert (row.value, row.lo, row.hi, row.n) == (1.0, 1.0, 1.0, "2/3") and row.verdict == "not resolved"
    _completed_run(s, "h5", "obsaug", "hopper", 2, 950.0)
    row = C.claims(s).set_index(["claim", "env"]).loc[("obsaug-strong", "hopper")]
    assert row.n == "3/3" and row.verdict == "holds"
    s.close()


def test_an_arms_claims_leave_out_the_tasks_it_has_no_run_on(db_url):
    """``--arm``: the arm's BCPO replaces the main BCPO where it has runs (CartPole: all three above DR's,
    P = 1, where the main runs give 0); on Hopper, which it does not cover, the rows would be the main
    runs' shown as the arm's, so Hopper is left out and the table's note names it."""
    from bcpo_cli.reports import formats
    from bcpo_cli.reports.data import Selection

    s = ResultStore(db_url)
    i = 0
    for env in ("cartpole", "hopper"):
        for seed in range(3):
            for algo, ret, tags in [("dr", 300.0 + seed, {}), ("bcpo", 200.0 + seed, {}),
                                    ("bcpo", 400.0 + seed, {"arm": "fast"})]:
                if tags and env == "hopper":
                    continue
                _completed_run(s, f"h{i}", algo, env, seed, ret)
                s.set_tags(s.find_run(f"h{i}").id, tags)
                i += 1
    main = C.claims(s)
    assert main.set_index(["claim", "env"]).loc[("bcpo-ahead-of-dr", "cartpole"), "value"] == 0.0
    assert set(main.env) == {"cartpole", "hopper"} and main.attrs["arm_left_out"] == []
    armed = C.claims(s, Selection(arm="fast"))
    assert set(armed.env) == {"cartpole"} and armed.attrs["arm_left_out"] == ["hopper"]
    assert armed.set_index(["claim", "env"]).loc[("bcpo-ahead-of-dr", "cartpole"), "value"] == 1.0
    assert formats.claims_grid(armed).notes[-1].endswith("left out (their rows would be the main runs'): "
                                                          "Hopper.")
    assert not any("left out" in n for n in formats.claims_grid(main).notes)
    s.close()


def _completed_run(s: ResultStore, h: str, algo: str, env: str, seed: int, ret: float) -> None:
    rid = s.create_run(config_hash=h, algo=algo, env=env, seed=seed, steps=100, config={},
                       params={"algo": algo, "env": env, "seed": seed}, provenance={})
    s.record(rid, [MetricRow("eval/test_return", 100, ret, 0.0),
                   MetricRow("eval/train_return", 100, ret, 0.0)],
             [EvalRow(100, "test", 0, 1.0, [1.0], ret, 10)], steps_done=100)
    s.finish_run(rid, "COMPLETED")


def test_vs_paper_known_answers(store):
    v = C.vs_paper(store, "test").set_index(["algo", "env"])
    b = v.loc["bcpo", "cartpole"]
    assert b["mean"] == pytest.approx(0.8 * TEST_A["bcpo", "cartpole"])
    assert b.paper_mean == 365.18 and b.ratio == pytest.approx(0.8 * 400 / 365.18)
    assert b["rank"] == 2 and b.paper_rank == 3  # ours: DR 400 > BCPO 320 > RR 240 > MSE 80
    assert "sac" not in v.index.get_level_values("algo")  # SAC has no cell in the paper's tables
    from bcpo_cli.reports import formats

    k3 = formats.vs_paper_grid(C.vs_paper(store, "test", k=3), "test", 3)
    assert "last 3 evaluations" in k3.notes[0]  # the note says the window the numbers used
    e = C.efficiency_vs_paper(store).set_index("env")
    assert e.loc["hopper", "paper_bcpo_step"] == 60_000
    # BCPO Hopper: target 0.8 * 800 = 640 on the curve 1000 s / 1000 (seed mean): first reached at 700;
    # DR's curve 900 s / 1000 reaches 640 at ~711, first evaluation at or past it 800: 8/7 of BCPO's
    assert e.loc["hopper", "bcpo_step"] == 700 and e.loc["hopper", "dr_multiple"] == pytest.approx(800 / 700)


def test_retention_and_boundary_known_answers():
    test = pd.DataFrame({"run_id": [1, 2, 3], "algo": "x", "env": "e", "seed": [0, 1, 2],
                         "score": [50.0, 80.0, 10.0]})
    train = test.assign(score=[100.0, 80.0, -5.0])
    r = C.retention(test, train).set_index("run_id").retention
    assert r.to_dict() == {1: 0.5, 2: 1.0}  # run 3's train return is negative: no ratio
    kap = np.round(np.arange(0.1, 5.01, 0.1), 6)
    ret = np.where((kap >= 0.75) & (kap <= 2.0), 100.0, 40.0)  # a cliff at the boundary
    s = pd.DataFrame({"run_id": 1, "algo": "bcpo", "env": "e", "seed": 0, "kappa": kap,
                      "episode_return": ret})
    assert C.boundary_retention(s).value.iloc[0] == pytest.approx(0.4)
    smooth = s.assign(episode_return=100.0)
    assert C.boundary_retention(smooth).value.iloc[0] == pytest.approx(1.0)
    # each end weighs alike: this grid has 3 kappa outside the low end (0.5-0.7), 2 outside the high
    # end (2.1, 2.2); a collapse below the interval only keeps half, not 2/5
    low_cliff = s.assign(episode_return=np.where(kap < 0.75, 0.0, 100.0))
    assert C.boundary_retention(low_cliff).value.iloc[0] == pytest.approx(0.5)


def test_disjoint_share_known_answers():
    eye = np.eye(2)
    frame = pd.DataFrame({"mean": [np.array([0.0, 0.0]), np.array([10.0, 0.0]), np.array([0.0, 4.0])],
                          "cov": [eye, eye, eye]})
    # pairs: (0,1) distance 10 > 2.448 * 2 -> disjoint; (0,2) distance 4 < 4.9 -> overlap;
    # (1,2) distance sqrt(116) = 10.8 -> disjoint
    assert C.disjoint_share(frame) == pytest.approx(2 / 3)
    # the spread that counts is along the line between the centres: wide across it does not matter
    wide = np.diag([1.0, 100.0])
    pair = pd.DataFrame({"mean": [np.zeros(2), np.array([5.0, 0.0])], "cov": [wide, wide]})
    assert C.disjoint_share(pair) == 1.0
    assert C.disjoint_share(pair.assign(cov=[np.diag([100.0, 1.0])] * 2)) == 0.0


def test_claims_on_the_synthetic_store(store):
    t = C.claims(store).set_index(["claim", "env"])
    # every seed of BCPO below DR on CartPole (320 +- 10 vs 400 +- 10), above on Hopper (800 vs 720)
    assert t.loc[("bcpo-ahead-of-dr", "cartpole"), "value"] == 0.0
    assert t.loc[("bcpo-ahead-of-dr", "cartpole"), "verdict"] == "does not hold"
    assert t.loc[("bcpo-ahead-of-dr", "hopper"), "value"] == 1.0
    assert t.loc[("bcpo-ahead-of-dr", "hopper"), "verdict"] == "holds"
    assert t.loc[("obsaug-strong", "cartpole"), "verdict"] == "no data"  # no ObsAug runs stored
    # stress rows a (1 - |k - 1.4| / 4) + offset: no cliff at the boundary
    g = t.loc[("bcpo-graceful-stress", "cartpole")]
    assert g.verdict == "holds" and 0.8 < g.value < 1.0
    # latent snapshots separate as training goes (reportdb._latent): none at the first, most at the last
    lc = t.loc[("latent-clusters", "cartpole")]
    assert lc.value > 0.5 and "at the first snapshot after the warm-up 0 [0, 0]" in lc.detail
    assert t.loc[("nce-approaches-log-n", "cartpole"), "verdict"] == "no data"


def test_nce_and_probe_claim(db_url):
    """The running Î_NCE / log N and the whole-buffer probe accuracy at each run's *last* diagnostic (both
    must clear 0.9); the whole-buffer Î_NCE is reported beside them."""
    s = ResultStore(db_url)
    log_n = float(np.log(8))
    for seed, (nce_end, acc_end) in enumerate([(0.95, 0.99), (0.97, 0.98), (0.96, 0.97)]):
        rid = s.create_run(config_hash=f"n{seed}", algo="bcpo", env="cartpole", seed=seed, steps=100,
                           config={}, params={"algo": "bcpo"}, provenance={})
        rows = [MetricRow("eval/test_return", 100, 1.0, 0.0)]
        for step, nce, acc in ((50, 0.3 * log_n, 0.5), (100, nce_end * log_n, acc_end)):
            rows += [MetricRow("ib/nce_running", step, nce, 0.0), MetricRow("ib/log_n", step, log_n, 0.0),
                     MetricRow("ib/probe_acc", step, acc, 0.0), MetricRow("ib/nce_eval", step, -nce, 0.0)]
        s.record(rid, rows, [EvalRow(100, "test", 0, 1.0, [1.0], 1.0, 10)], steps_done=100)
        s.finish_run(rid, "COMPLETED")
    r = C.claims(s).set_index(["claim", "env"]).loc[("nce-approaches-log-n", "cartpole")]
    assert r.value == pytest.approx(0.96) and r.verdict == "holds"  # IQM of (0.95, 0.97, 0.96)
    assert "first diagnostic 0.3 [0.3, 0.3]" in r.detail and "whole-buffer Î_NCE / log N -0.96" in r.detail
    s2 = ResultStore(db_url)
    with s2.engine.begin() as c:  # the probe falls to 0.5 at the end: the weaker half decides
        c.exec_driver_sql("UPDATE metrics SET value = 0.5 WHERE key = 'ib/probe_acc' AND step = 100")
    r = C.claims(s2).set_index(["claim", "env"]).loc[("nce-approaches-log-n", "cartpole")]
    assert r.value == pytest.approx(0.96) and r.verdict == "does not hold"
    s2.close()
    s.close()


def test_metric_reads_are_limited_to_the_listed_keys(store):
    from bcpo_cli.reports.data import completed, evaluation_rows, load_runs, metric_frame

    runs = completed(load_runs(store))
    with pytest.raises(ValueError, match="REPORT_METRICS"):
        metric_frame(store, runs, "loss/critic")
    with pytest.raises(ValueError, match="REPORT_SPLITS"):
        evaluation_rows(store, runs, "test")
    assert not metric_frame(store, runs, "eval/test_return").empty


def test_paper_says_reads_the_papers_own_cells():
    """The claims table's "the paper, this task" column from Tables 2 and 6 (issue 21: Table 2 has DR
    ahead of BCPO on CartPole and Hopper, which the claim's wording hides)."""
    from bcpo_cli.reports.claims import paper_says

    assert paper_says("bcpo-ahead-of-dr", "cartpole") == "Table 2: BCPO 365.2, DR 383.6 (DR ahead)"
    assert paper_says("bcpo-ahead-of-dr", "halfcheetah") == "Table 2: BCPO 3129.1, DR 2449.7 (BCPO ahead)"
    # 31.11 / 1167.83 and 1266.34 / 1331.84
    assert paper_says("mse-degrades-ood", "hopper") == "Tables 2/6: test / train return MSE 0.03, DR 0.95"
    # a user's own task is not the paper's: nothing it says, in words or cells
    assert {paper_says(c, "pendulum") for c in ("bcpo-graceful-stress", "nce-approaches-log-n",
                                               "latent-clusters", "bcpo-ahead-of-dr")} == {"—"}
    assert paper_says("obsaug-strong", "cartpole") == "Table 2: ObsAug 418.8, rank 1 of 8"
    assert paper_says("latent-clusters", "hopper").startswith("— (Fig. 7 shows CartPole only)")
    assert paper_says("bcpo-ahead-of-dr", "pendulum") == "—"


def _coded_runs(db_url, own, shuffled, prior=None):
    """BCPO runs on Hopper with final test return ``own[i]`` and a latent-use evaluation ``shuffled[i]``
    at the final step (and an earlier step's row, which must be ignored)."""
    s = ResultStore(db_url)
    for seed, (o, sh) in enumerate(zip(own, shuffled, strict=True)):
        rid = s.create_run(config_hash=f"l{seed}", algo="bcpo", env="hopper", seed=seed, steps=100,
                           config={}, params={"algo": "bcpo"}, provenance={})
        rows = [MetricRow("eval/test_return", 50, 1.0, 0.0), MetricRow("eval/test_return", 100, o, 0.0),
                MetricRow("eval/test@shuffle_return", 50, 0.0, 0.0),
                MetricRow("eval/test@shuffle_return", 100, sh, 0.0)]
        if prior is not None:
            rows.append(MetricRow("eval/test@prior_return", 100, prior[seed], 0.0))
        s.record(rid, rows, [], steps_done=100)
        s.finish_run(rid, "COMPLETED")
    return s


@pytest.mark.parametrize("own, shuffled, value, verdict", [
    ((100, 200, 400), (50, 100, 200), 0.5, "holds"),            # every run loses half its return
    ((100, 200, 400), (101, 198, 402), None, "does not hold"),  # within ±5 % of its own return
    ((100, 200, 400), (60, 230, 380), None, "not resolved"),    # a drop, a gain: the CI spans 0 widely
    ((100, 200), (50, 100), 0.5, "not resolved"),               # 2 runs: no verdict (MIN_RUNS)
])
def test_latent_use_claim_known_answers(db_url, own, shuffled, value, verdict):
    s = _coded_runs(db_url, own, shuffled, prior=(0.0, 0.0, 0.0))
    r = C.claims(s).set_index(["claim", "env"]).loc[("latent-use", "hopper")]
    assert r.verdict == verdict and r.n == str(len(own))
    if value is not None:
        assert r.value == pytest.approx(value) and r.lo == pytest.approx(value)
    assert "prior 1 [1, 1]" in r.detail  # a zero return under z ~ N(0, I): all of it lost
    d = C.latent_drops(s, C.completed(C.load_runs(s)))
    assert set(d["mode"]) == {"shuffle", "prior"} and (d.step == 100).all()
    s.close()


def test_efficiency_multiple_known_answers():
    """DR's steps over BCPO's to 80 % of BCPO's final score, with the first-evaluation and never rules."""
    steps = np.array([5000.0, 10000, 15000, 20000])
    bcpo = np.array([[0, 90, 100, 100], [0, 85, 100, 100], [0, 95, 100, 100]], float)  # 80 reached at 10k
    asym = np.array([100.0, 100, 100])
    dr = np.array([[0, 10, 50, 90], [0, 20, 60, 85]], float)  # 80 at 20k
    point, boot = C.efficiency_multiple(bcpo, dr, steps, steps, asym, reps=200)
    assert point == 2.0 and np.all(boot == 2.0)  # every resample: BCPO at 10k, DR at 20k
    never = np.array([[0, 10, 50, 60]], float)
    assert C.efficiency_multiple(bcpo, never, steps, steps, asym, reps=10)[0] == np.inf
    early = bcpo.copy()
    early[:, 0] = 90  # BCPO above the target at its first evaluation: only a bound, no multiple
    assert np.isnan(C.efficiency_multiple(early, dr, steps, steps, asym, reps=10)[0])
    dr_early = dr.copy()
    dr_early[:, 0] = 85
    assert np.isnan(C.efficiency_multiple(bcpo, dr_early, steps, steps, asym, reps=10)[0])
    # the target is 80 % of BCPO's final score: at 60, 48, which DR's mean (55 at 15k) reaches at 15k
    point, _ = C.efficiency_multiple(bcpo, dr, steps, steps, np.array([60.0, 60, 60]), reps=10)
    assert point == 1.5
