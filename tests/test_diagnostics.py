"""Issue 21's diagnostics (``reports.diagnostics``): the encoder-ratio rule, SPDRL's alpha share and the
replay-gap split, as known answers on stores written through ResultStore."""

from __future__ import annotations

import hashlib
import math

import pandas as pd
import pytest

from bcpo_cli.reports.diagnostics import (
    choose_order,
    choose_ratio,
    choose_recency,
    cost_summary,
    enc_ratio_study,
    ratio_summary,
    replay_gap,
    run_costs,
    spdrl_alpha,
)
from bcpo_cli.store import MetricRow, ResultStore


def _run(store: ResultStore, algo: str, seed: int, params: dict, tags: dict | None = None,
         rows: list[MetricRow] = (), env: str = "cartpole") -> int:
    p = {"algo": algo, "env": env, "seed": seed, "steps": 1000, **params}
    key = f"{algo}-{env}-{seed}-{sorted(params.items())}-{sorted((tags or {}).items())}"
    rid = store.create_run(config_hash=hashlib.sha256(key.encode()).hexdigest(), algo=algo, env=env,
                           seed=seed, steps=1000, config=p, params=p, provenance={})
    if tags:
        store.set_tags(rid, tags)
    store.record(rid, list(rows), steps_done=1000)
    store.finish_run(rid, "COMPLETED")
    return rid


def test_choose_ratio_takes_the_cheapest_ratio_within_two_pooled_se_of_the_best():
    def summ(rows):
        return pd.DataFrame(rows, columns=["ratio", "seeds", "final_test", "final_se"])

    # best = 10 (300 ± 10); 5: 300 - 2 sqrt(10^2 + 10^2) = 271.7 <= 280 -> chosen; 2 is never a candidate
    r, why = choose_ratio(summ([(2, 3, 400, 1), (5, 3, 280, 10), (10, 3, 300, 10), (20, 3, 290, 10)]))
    assert r == 5.0 and "smallest: 5" in why
    # 5 at 260 < 271.7: out; 20 at 290 in; the smallest of {10, 20} is 10
    assert choose_ratio(summ([(5, 3, 260, 10), (10, 3, 300, 10), (20, 3, 290, 10)]))[0] == 10.0
    # a candidate short of seeds: not decided
    r, why = choose_ratio(summ([(5, 3, 280, 10), (10, 2, 300, 10), (20, 3, 290, 10)]))
    assert r is None and "10 (2 of 3)" in why


def test_enc_ratio_study_reads_final_and_mean_test_return_per_ratio(db_url):
    store = ResultStore(db_url)
    for ratio, base in ((5.0, 100.0), (20.0, 200.0)):
        for seed in (0, 1, 2):
            rows = [MetricRow("eval/test_return", s, base + seed * 10 + s / 100, 0.0) for s in (500, 1000)]
            rows += [MetricRow("time/encoder_share", 1000, ratio / 25, 0.0),
                     MetricRow("ib/probe_acc", 1000, 0.9, 0.0), MetricRow("ib/nce_eval", 1000, 1.5, 0.0)]
            _run(store, "bcpo", seed, {"algo_params.enc_ratio": ratio}, {"study": "enc-ratio"}, rows)
    _run(store, "bcpo", 0, {"algo_params.enc_ratio": 2.0}, None,
         [MetricRow("eval/test_return", 1000, 999.0, 0.0)])  # not tagged: not in the study
    study = enc_ratio_study(store)
    assert sorted(study.ratio.unique()) == [5.0, 20.0] and len(study) == 6
    s = ratio_summary(study).set_index("ratio")
    assert s.loc[5.0, "final_test"] == pytest.approx(120.0)  # 100 + mean(0, 10, 20) + 10
    assert s.loc[5.0, "mean_test"] == pytest.approx(117.5)  # mean of (105, 110) + 10
    assert s.loc[5.0, "final_se"] == pytest.approx(10 / math.sqrt(3))
    assert s.loc[20.0, "encoder_share"] == pytest.approx(0.8) and s.loc[20.0, "seeds"] == 3
    store.close()


SPDRL_TRACE = [MetricRow(k, s, v, 0.0) for s, u, a, kl in
               [(100, 0, 0.0, 0.9), (200, 1, 0.0, 0.5), (300, 1, 0.0, 0.5), (400, 2, 3.0, 0.2),
                (500, 2, 0.0, 0.009), (600, 3, 2.0, 0.001)]
               for k, v in (("curriculum/teacher_updates", float(u)), ("curriculum/alpha", a),
                            ("curriculum/kl_target", kl))]
"""An SPDRL run's curriculum rows: iteration ends at 100..600; teacher updates at 200 (alpha 0), 400
(alpha 3) and 600 (alpha 2); none at 100/300/500; KL to the target below 0.01 from step 500, when 2
updates are done."""


def test_spdrl_alpha_counts_updates_with_alpha_on(db_url):
    store = ResultStore(db_url)
    rows = SPDRL_TRACE
    _run(store, "spdrl", 0, {}, None, rows)
    t = spdrl_alpha(store)
    assert t[["updates", "alpha_on"]].iloc[0].tolist() == [3, 2]
    assert t.share.iloc[0] == pytest.approx(2 / 3) and t.first_alpha_step.iloc[0] == 400
    assert t.alpha_zero.iloc[0] == 1 and t.on_target_step.iloc[0] == 500 and t.updates_to_target.iloc[0] == 2
    store.close()


def test_replay_gap_takes_each_runs_last_split(db_url):
    store = ResultStore(db_url)
    rows = [MetricRow(f"ib/probe_acc_age{q}", s, 1.0 - 0.1 * q - (s == 1000) * 0.05, 0.0)
            for s in (500, 1000) for q in range(5)]
    rows += [MetricRow("ib/probe_acc", 1000, 0.7, 0.0), MetricRow("ib/probe_acc_c0", 1000, 0.6, 0.0),
             MetricRow("ib/recent_share_c0", 1000, 0.25, 0.0)]
    _run(store, "bcpo", 0, {}, None, rows)
    _run(store, "bcpo", 1, {}, None, [MetricRow("ib/probe_acc", 1000, 0.5, 0.0)])  # pre-issue-21: no split
    g = replay_gap(store)
    assert len(g) == 1 and g.age0.iloc[0] == pytest.approx(0.95) and g.age4.iloc[0] == pytest.approx(0.55)
    assert g.c0.iloc[0] == 0.6 and g.share0.iloc[0] == 0.25 and g.probe_acc.iloc[0] == 0.7
    store.close()


def _report(db_url: str, table: str, *extra: str):
    from typer.testing import CliRunner

    from bcpo_cli.cli import app

    fmt = [] if "--format" in extra else ["--format", "markdown"]  # an option given twice is refused
    args = ["report", "--table", table, *fmt, "--db", db_url, *extra]
    return CliRunner().invoke(app, args, env={"COLUMNS": "200"})


def test_report_table_enc_ratio_renders_the_rule_and_its_decision(db_url):
    """`bcpo report --table enc-ratio`: per ratio mean ± SE, per run, and the rule's decision (ratio 5 at
    120 ± 5.8 against 20 at 220 ± 5.8 is out: 220 - 2 sqrt(2) 5.8 = 203.7 > 120, so 20)."""
    store = ResultStore(db_url)
    for ratio, base in ((5.0, 100.0), (20.0, 200.0)):
        for seed in (0, 1, 2):
            rows = [MetricRow("eval/test_return", s, base + seed * 10 + s / 100, 0.0) for s in (500, 1000)]
            _run(store, "bcpo", seed, {"algo_params.enc_ratio": ratio}, {"study": "enc-ratio"}, rows)
    store.close()
    r = _report(db_url, "enc-ratio")
    assert r.exit_code == 0, r.output
    assert "| 5 | 3 | 120.0 ± 5.8 | 117.5 |" in r.stdout, r.stdout
    assert "| 20 | 3 | 220.0 ± 5.8 |" in r.stdout
    want = "Decision: enc_ratio = 20 (best R = 220.0 ± 5.8 at ratio 20; within 2 pooled SE: 20; smallest: 20)"
    assert want in r.stdout
    assert "Encoder-ratio study: per run" in r.stdout and "Rule (fixed before the runs)" in r.stdout


def test_report_tables_spdrl_alpha_and_replay_gap(db_url):
    store = ResultStore(db_url)
    rows = SPDRL_TRACE
    _run(store, "spdrl", 0, {}, None, rows)
    _run(store, "spdrl", 1, {}, None, rows[:12])  # updates at 200 (alpha 0) and 400 (alpha 3): share 1/2
    _run(store, "spdrl", 2, {}, None, rows[:6])  # one update, alpha 0: fails the check
    for seed, acc in ((0, 0.8), (1, 0.4)):
        ages = [MetricRow(f"ib/probe_acc_age{q}", 1000, acc - 0.1 * q, 0.0) for q in range(5)]
        _run(store, "bcpo", seed, {}, None, [*ages, MetricRow("ib/probe_acc", 1000, acc, 0.0),
                                             MetricRow("ib/probe_acc_c0", 1000, acc, 0.0),
                                             MetricRow("ib/recent_share_c0", 1000, 0.5, 0.0)])
    store.close()
    r = _report(db_url, "spdrl-alpha")
    assert r.exit_code == 0, r.output
    assert "| 1 | CartPole | 0 | 3 | 2 | 0.67 | 400 |" in r.stdout, r.stdout
    assert "2 of 3 runs have curriculum/alpha > 0 at ≥ 50% of their teacher updates" in r.stdout
    g = _report(db_url, "replay-gap")
    assert g.exit_code == 0, g.output
    assert "| CartPole mean (n=2) | 0.60 | 0.60 | 0.50 | 0.40 | 0.30 | 0.20 |" in g.stdout, g.stdout
    assert "| CartPole mean (n=2) | 0.60 (0.50) |" in g.stdout
    bad = _report(db_url, "enc-ratio")  # no study runs here
    assert bad.exit_code == 1 and "no COMPLETED run tagged study=enc-ratio" in bad.output
    for extra in (["--env", "hopper"], ["--algo", "bcpo"], ["--arm", "x"]):
        refused = _report(db_url, "enc-ratio", *extra)  # a filter the study table cannot honour: refused
        assert refused.exit_code == 2 and f"{extra[0]} does not apply" in refused.output, refused.output
    wrong = _report(db_url, "enc_ratio")
    assert wrong.exit_code == 2 and "enc-ratio, space-order, spdrl-alpha, replay-gap" in wrong.output


def test_choose_order_follows_the_study_rule():
    def summ(a, i):
        return pd.DataFrame([("absolute", 3, *a), ("improvement", 3, *i)],
                            columns=["order", "seeds", "final_test", "final_se"])

    # gap 30, noise 2 sqrt(10^2 + 10^2) = 28.3: absolute; the same gap the other way: improvement
    assert choose_order(summ((330, 10), (300, 10)))[0] == "absolute"
    assert choose_order(summ((300, 10), (330, 10)))[0] == "improvement"
    # gap 20 within 28.3: not told apart -> improvement, even though absolute is ahead
    order, why = choose_order(summ((320, 10), (300, 10)))
    assert order == "improvement" and "within the noise 28.3" in why
    short = pd.DataFrame([("improvement", 3, 300, 10)], columns=["order", "seeds", "final_test", "final_se"])
    assert choose_order(short) == (None, "not decided: arms short of 3 seeds: absolute (0 of 3)")


def test_choose_recency_follows_the_ablation_reading():
    def summ(default, whole):
        cols = ["recency", "seeds", "probe_acc", "probe_se", "age4", "age4_se"]
        return pd.DataFrame([(0.2, 3, *default), (1.0, 3, *whole)], columns=cols)

    # probe +0.15 against 2 sqrt(0.02^2 + 0.02^2) = 0.057, oldest fifth +0.30 against 0.085: data age
    verdict, why = choose_recency(summ((0.60, 0.02, 0.30, 0.03), (0.75, 0.02, 0.60, 0.03)))
    assert verdict == "data age explains the gap", why
    assert "= +0.15 against the noise 0.06; oldest fifth +0.30 against 0.08" in why
    # probe +0.04 within 0.057: data age alone does not explain it (whatever the oldest fifth does)
    assert choose_recency(summ((0.60, 0.02, 0.30, 0.03), (0.64, 0.02, 0.60, 0.03)))[0] == \
        "data age alone does not explain the gap"
    # probe beyond the noise, oldest fifth +0.05 within its 0.085: only part
    assert choose_recency(summ((0.60, 0.02, 0.30, 0.03), (0.75, 0.02, 0.35, 0.03)))[0] == \
        "data age explains part of the gap"
    # the whole buffer codes worse beyond the noise
    assert choose_recency(summ((0.60, 0.02, 0.30, 0.03), (0.45, 0.02, 0.30, 0.03)))[0] == \
        "data age does not explain the gap"
    short = summ((0.6, 0.02, 0.3, 0.03), (0.7, 0.02, 0.5, 0.03)).assign(seeds=[5, 2])
    assert choose_recency(short) == (None, "not decided: each arm needs 3 runs; have recency 0.2 (5), "
                                           "recency 1 (2)")
    # two tasks are read apart, never pooled
    two = pd.concat([summ((0.60, 0.02, 0.30, 0.03), (0.75, 0.02, 0.60, 0.03)).assign(env="cartpole"),
                     summ((0.60, 0.02, 0.30, 0.03), (0.61, 0.02, 0.30, 0.03)).assign(env="hopper")])
    verdict, why = choose_recency(two)
    assert verdict == ("CartPole: data age explains the gap; Hopper: data age alone does not explain the "
                       "gap"), verdict
    assert why.startswith("CartPole: probe P(recency 1) − P(recency 0.2) = +0.15") and "Hopper: probe" in why


def _probe_rows(probe: float, old: float) -> list[MetricRow]:
    ages = [MetricRow(f"ib/probe_acc_age{q}", 1000, 0.9 - (0.9 - old) * q / 4, 0.0) for q in range(5)]
    return [*ages, MetricRow("ib/probe_acc", 1000, probe, 0.0), MetricRow("ib/nce_eval", 1000, 1.0, 0.0),
            MetricRow("eval/test_return", 1000, 100.0 + 100 * probe, 0.0)]


def test_report_table_replay_ablation(db_url):
    """The ablation's tagged runs beside the main BCPO runs of the same task at the same encoder ratio
    and beta horizon (a main run at another ratio, on another task, or a study arm stays out)."""
    store = ResultStore(db_url)
    same = {"algo_params.enc_ratio": 5.0, "algo_params.beta_horizon": 500000}
    for seed, (p, old) in enumerate(((0.60, 0.30), (0.62, 0.32), (0.58, 0.28))):
        _run(store, "bcpo", seed, {**same, "algo_params.recency": 0.2}, None, _probe_rows(p, old))
    for seed, (p, old) in enumerate(((0.80, 0.70), (0.82, 0.72), (0.78, 0.68))):
        _run(store, "bcpo", seed, {**same, "algo_params.recency": 1.0},
             {"study": "replay-gap", "arm": "replay-gap-recency-1"}, _probe_rows(p, old))
    _run(store, "bcpo", 7, {"algo_params.enc_ratio": 20.0, "algo_params.beta_horizon": 500000,
                            "algo_params.recency": 0.2}, None, _probe_rows(0.1, 0.1))
    _run(store, "bcpo", 6, {**same, "algo_params.recency": 0.2, "steps": 500000}, None,
         _probe_rows(0.1, 0.1))  # the same settings at another budget: not the comparison
    _run(store, "bcpo", 8, {**same, "algo_params.recency": 0.2}, None, _probe_rows(0.1, 0.1), env="hopper")
    _run(store, "bcpo", 9, {**same, "algo_params.recency": 0.2}, {"arm": "other"}, _probe_rows(0.1, 0.1))
    store.close()
    r = _report(db_url, "replay-ablation")
    assert r.exit_code == 0, r.output
    assert "| 0.2 | CartPole | 3 | 0.60 ± 0.01 | 0.90 | 0.30 ± 0.01 | 1.00 | 160.0 ± 1.2 |" in r.stdout
    assert "| 1 | CartPole | 3 | 0.80 ± 0.01 | 0.90 | 0.70 ± 0.01 | 1.00 | 180.0 ± 1.2 |" in r.stdout
    assert "Reading: data age explains the gap (probe P(recency 1) − P(recency 0.2) = +0.20" in r.stdout
    assert r.stdout.count("CartPole s") == 6  # the per-run grid: the six compared runs only
    refused = _report(db_url, "replay-ablation", "--env", "cartpole")
    assert refused.exit_code == 2 and "--env does not apply" in refused.output


def test_report_table_space_order(db_url):
    """Per arm mean ± SE from the study's tagged SPaCE runs (the order read from each run's params)."""
    store = ResultStore(db_url)
    for order, base in (("absolute", 300.0), ("improvement", 200.0)):
        for seed in (0, 1, 2):
            rows = [MetricRow("eval/test_return", 1000, base + 10 * seed, 0.0)]
            _run(store, "space", seed, {"algo_params.order": order}, {"study": "space-order"}, rows)
    store.close()
    r = _report(db_url, "space-order")
    assert r.exit_code == 0, r.output
    assert "| absolute | 3 | 310.0 ± 5.8 | 310.0 |" in r.stdout
    assert "| improvement | 3 | 210.0 ± 5.8 |" in r.stdout
    want = "Decision: order = absolute (gap R(absolute) - R(improvement) = 100.0 beyond the noise 16.3"
    assert want in r.stdout


def test_diagnostic_tables_in_latex_are_plain_ascii(db_url):
    """Every diagnostic table escapes all its Unicode for pdflatex (alpha, sqrt, >>, superscripts: a
    character missing from formats.LATEX_CHARS reaches the .tex as itself and [T1]fontenc cannot set it)."""
    store = ResultStore(db_url)
    for ratio, base in ((5.0, 100.0), (20.0, 200.0)):
        for seed in (0, 1, 2):
            rows = [MetricRow("eval/test_return", 1000, base + seed, 0.0),
                    MetricRow("time/encoder_share", 1000, ratio / 25, 0.0)]
            _run(store, "bcpo", seed, {"algo_params.enc_ratio": ratio}, {"study": "enc-ratio"}, rows)
    for order in ("absolute", "improvement"):
        for seed in (0, 1, 2):
            _run(store, "space", seed, {"algo_params.order": order}, {"study": "space-order"},
                 [MetricRow("eval/test_return", 1000, 100.0 + seed, 0.0)])
    _run(store, "spdrl", 0, {}, None, SPDRL_TRACE)
    ages = [MetricRow(f"ib/probe_acc_age{q}", 1000, 0.8 - 0.1 * q, 0.0) for q in range(5)]
    _run(store, "bcpo", 9, {"algo_params.recency": 0.2}, None,
         [*ages, MetricRow("ib/probe_acc", 1000, 0.7, 0.0), MetricRow("ib/probe_acc_c0", 1000, 0.7, 0.0),
          MetricRow("ib/recent_share_c0", 1000, 0.5, 0.0)])
    _run(store, "bcpo", 10, {"algo_params.recency": 1.0}, {"study": "replay-gap"},
         [*ages, MetricRow("ib/probe_acc", 1000, 0.7, 0.0), MetricRow("eval/test_return", 1000, 1.0, 0.0)])
    _run(store, "dr", 0, {"sac.warmup_steps": 1000}, None, _sps([(1000, 900.0), (2000, 50.0), (2500, 40.0)]))
    _run(store, "dr", 1, {"sac.warmup_steps": 1000}, None, _sps([(1000, 900.0), (2000, 50.0), (3000, 60.0)]))
    store.close()
    for table in ("enc-ratio", "space-order", "spdrl-alpha", "replay-gap", "replay-ablation", "cost"):
        r = _report(db_url, table, "--format", "latex")
        assert r.exit_code == 0, r.output
        bad = sorted({ch for ch in r.stdout if not ch.isascii()})
        assert not bad, (table, bad)


def _sps(pairs) -> list[MetricRow]:
    return [MetricRow("time/sps", s, v, 0.0) for s, v in pairs]


def test_run_costs_sum_each_rows_seconds_and_rate_the_training_phase_alone(db_url):
    """Each time/sps row covers the steps since the row before: hours add (s - s_prev) / sps; the rate
    counts only rows that start after the warm-up (2,000 here, not the default), so the first update's
    row (BCPO's pre-training) and the random steps stay out of it; the last row may be short."""
    store = ResultStore(db_url)
    warm = {"sac.warmup_steps": 2000}
    a = _run(store, "dr", 0, warm, env="walker2d",
             rows=_sps([(1000, 1000.0), (2000, 1000.0), (3000, 10.0), (4000, 20.0), (5000, 20.0),
                        (5500, 5.0)]))
    b = _run(store, "dr", 1, warm, env="walker2d", rows=_sps([(s, 50.0) for s in range(1000, 5001, 1000)]))
    _run(store, "dr", 2, warm, env="walker2d")  # no time/sps rows (pruned before they were kept): left out
    rid = store.create_run(config_hash="f" * 64, algo="dr", env="walker2d", seed=3, steps=1000,
                           config={}, params={}, provenance={})
    store.record(rid, _sps([(1000, 1.0)]), steps_done=1000)  # not COMPLETED: left out
    c = run_costs(store).set_index("run_id")
    assert list(c.index) == [a, b]
    # a: 1 + 1 + 100 + 50 + 50 + 100 s; training rows 4000, 5000, 5500: 2,500 steps in 200 s
    assert c.loc[a, "hours"] == pytest.approx(302 / 3600) and c.loc[a, "train_sps"] == pytest.approx(12.5)
    assert c.loc[a, "steps"] == 5500
    assert c.loc[b, "hours"] == pytest.approx(100 / 3600) and c.loc[b, "train_sps"] == pytest.approx(50.0)
    s = cost_summary(run_costs(store)).iloc[0]
    assert (s.env, s.algo, s.runs, s.steps) == ("walker2d", "dr", 2, "5,000–5,500")
    assert (s.sps_lo, s.sps_hi) == pytest.approx((12.5, 50.0))
    assert s.total_hours == pytest.approx(402 / 3600)


def test_report_table_cost_renders_per_cell_and_per_run(db_url):
    from typer.testing import CliRunner

    from bcpo_cli.cli import app

    store = ResultStore(db_url)
    _run(store, "bcpo", 0, {"sac.warmup_steps": 1000}, env="walker2d",
         rows=_sps([(1000, 500.0), (2000, 4.0), (3000, 10.0), (4000, 5.0)]))
    _run(store, "dr", 0, {"sac.warmup_steps": 1000}, env="walker2d", rows=_sps([(1000, 500.0), (2000, 50.0)]))
    store.close()
    r = CliRunner().invoke(app, ["report", "--table", "cost", "--format", "markdown", "--db", db_url])
    assert r.exit_code == 0, r.output
    # BCPO: training rows 3000, 4000: 2,000 steps in 300 s = 6.7/s; 2 + 250 + 100 + 200 s = 0.153 h
    assert "| Walker, BCPO (ours) | 1 | 4,000 | 6.7 | 0.15 | 0.15 |" in r.stdout
    assert "| Walker, DR | 1 | 2,000 | — | 0.01 | 0.01 |" in r.stdout  # no training row after the warm-up
    empty = CliRunner().invoke(app, ["report", "--table", "cost", "--algo", "sac", "--db", db_url])
    assert empty.exit_code == 1 and "no COMPLETED run with time/sps rows" in empty.output
