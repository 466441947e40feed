"""Cost estimates (bcpo_cli.cost): known answers of the per-run model and the wall-time schedule, the shipped
rates file, and the two places the CLI shows them (``bcpo train``'s line, ``bcpo sweep show --estimate``)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from bcpo_cli import cost, executor
from bcpo_cli.cli import app
from bcpo_cli.cost import Rate, estimate, estimate_line, run_cpu_seconds, wall_hours
from bcpo_cli.envs import PAPER_TASKS
from bcpo_cli.experiment import make_run_config

ROOT = Path(__file__).resolve().parents[1]
R = Rate("bcpo", "hopper", warmup_step=0.001, update_step=0.01, eval_env_step=1e-4, encoder_step=0.002,
         diagnostic=0.5)


def test_a_bcpo_run_costs_its_parts():
    """500k steps, Table 4 (3,000 warm-up, evaluation every 5,000: 100 of 2 x 50 rollouts of 500 steps),
    enc_ratio 20, n_pretrain 2,000, a diagnostic per evaluation interval:
      warm-up 3,000 x 0.001 = 3; training 497,000 x 0.01 = 4,970; encoder (497,000 x 20 + 2,000) x 0.002
      = 19,884; diagnostics 100 x 0.5 = 50; evaluations 100 x 100 x 500 x 1e-4 = 500: 25,407 s."""
    cfg = make_run_config("bcpo", "hopper", 0, 500_000, {"algo": {"enc_ratio": 20.0}})
    assert run_cpu_seconds(cfg, R) == pytest.approx(25_407)


def test_the_estimate_follows_the_configs_enc_ratio():
    """enc_ratio 5: encoder (497,000 x 5 + 2,000) x 0.002 = 4,974, so 10,497 s; the DR-like rate (no
    encoder step) ignores it."""
    cfg = make_run_config("bcpo", "hopper", 0, 500_000, {"algo": {"enc_ratio": 5.0}})
    assert run_cpu_seconds(cfg, R) == pytest.approx(10_497)
    dr = make_run_config("dr", "hopper", 0, 500_000)
    plain = Rate("dr", "hopper", 0.001, 0.01, 1e-4)
    assert run_cpu_seconds(dr, plain) == pytest.approx(3 + 4970 + 500)


def test_a_resumed_run_costs_what_is_left():
    """From its checkpoint at step 250,000 the run of test_a_bcpo_run_costs_its_parts has no warm-up and no
    pre-training left: training 250,000 x 0.01 = 2,500; encoder 250,000 x 20 x 0.002 = 10,000; 50
    diagnostics x 0.5 = 25; 50 evaluations x 100 x 500 x 1e-4 = 250: 12,775 s.  From step 1,000 (inside
    the warm-up) only 1,000 warm-up steps are gone (25,406 s); from step 5,000 the first evaluation is too:
    4,950 + 19,800 + 49.5 + 495 = 25,294.5 s."""
    cfg = make_run_config("bcpo", "hopper", 0, 500_000, {"algo": {"enc_ratio": 20.0}})
    assert run_cpu_seconds(cfg, R, 250_000) == pytest.approx(12_775)
    assert run_cpu_seconds(cfg, R, 1_000) == pytest.approx(25_406)
    assert run_cpu_seconds(cfg, R, 5_000) == pytest.approx(25_294.5)
    assert run_cpu_seconds(cfg, R, 500_000) == 0
    assert run_cpu_seconds(cfg, R, 0) == run_cpu_seconds(cfg, R)
    # a finished run whose length is not a multiple of the evaluation interval has no evaluation left
    odd = make_run_config("bcpo", "hopper", 0, 502_500, {"algo": {"enc_ratio": 20.0}})
    assert run_cpu_seconds(odd, R, 502_500) == 0


def test_updates_per_step_scale_the_update_part_only():
    cfg = make_run_config("dr", "hopper", 0, 500_000, {"sac": {"updates_per_step": 2}})
    plain = Rate("dr", "hopper", 0.001, 0.01, 1e-4)
    assert run_cpu_seconds(cfg, plain) == pytest.approx(3 + 497_000 * (0.001 + 2 * 0.009) + 500)


@pytest.mark.parametrize("n, workers, cores", [(5, 3, 2), (5, 2, 2), (1, 1, 2), (4, 4, 2), (7, 4, 4),
                                               (3, 3, 8)])
def test_wall_hours_of_equal_runs_is_the_executors_makespan(n, workers, cores):
    assert wall_hours([1.0] * n, cores, workers) == pytest.approx(executor.makespan(n, workers, cores))
    assert cost.TWO_THREAD_SPEEDUP == executor.TWO_THREAD_SPEEDUP


def test_wall_hours_known_answers():
    assert wall_hours([10.0] * 5, 2, 3) == pytest.approx(25.0)  # rounds of 3 (1.5 lengths) and 2 (1)
    assert wall_hours([10.0] * 5, 2, 2, spare_threads=False) == pytest.approx(30.0)  # Ray: 2 + 2 + 1
    assert wall_hours([10.0], 2, 1) == pytest.approx(10 / 1.3)  # a lone run gets the spare thread
    # unequal runs on 2 cores, 2 at a time, in order: 4 and 1 start; 1 ends at 1, 3 starts; 4 ends at 4
    assert wall_hours([4.0, 1.0, 3.0], 2, 2, spare_threads=False) == pytest.approx(4.0)


def test_the_train_line():
    rates = {("bcpo", "walker2d"): Rate("bcpo", "walker2d", 0.001, 0.01, 1e-4, 0.002, 0.5,
                                        {"date": "2026-12-18", "machine": cost.cpu_model(),
                                         "loadavg_before": [2.0, 2.0, 2.0]})}
    cfgs = [make_run_config("bcpo", "walker2d", s, 500_000) for s in range(5)]
    one = run_cpu_seconds(cfgs[0], rates["bcpo", "walker2d"]) / 3600  # 2.92 h at the default enc_ratio 5
    line = estimate_line(cfgs, 2, rates=rates)
    h = cost._hours
    assert line is not None and line.startswith(
        f"estimate: 5 runs × 500k steps ≈ {h(5 * one)} core-hours here, {h(2.5 * one)} hours on 2 cores "
        "(3 workers)"), line
    assert "rates measured on" in line and "1-min load 2.0" in line
    ray = estimate_line(cfgs, 2, ray=True, rates=rates)
    assert ray is not None and f"at least {one:.2g} hours on a Ray cluster with >= 5 free CPUs" in ray, ray
    assert estimate_line([make_run_config("dr", "walker2d", 0, 1000)], 2, rates=rates) is None


def test_the_train_line_of_resuming_runs_and_one_thread():
    """Two of 3 runs resume (from 250k and 400k): 1.5M - 650k = 850k steps left, each run costs what is left
    of it; --threads 1 gives a lone run no spare thread (wall = its one-thread hours, not / 1.3)."""
    rates = {("bcpo", "hopper"): R}
    cfgs = [make_run_config("bcpo", "hopper", s, 500_000, {"algo": {"enc_ratio": 20.0}}) for s in range(3)]
    start = {cfgs[0].config_hash(): 250_000, cfgs[1].config_hash(): 400_000}
    left = (12_775 + run_cpu_seconds(cfgs[1], R, 400_000) + 25_407) / 3600
    line = estimate_line(cfgs, 2, 3, rates=rates, start=start)
    assert line is not None and line.startswith(
        f"estimate: 3 runs × 500k steps (2 resuming, 850k steps left) ≈ {left:.2g} core-hours"), line
    one = cfgs[0]
    assert estimate([one], 2, 1, rates=rates).wall_hours == pytest.approx(25_407 / 3600 / 1.3)
    assert estimate([one], 2, 1, rates=rates, spare_threads=False).wall_hours == pytest.approx(25_407 / 3600)
    lone = estimate_line([one], 2, 1, rates=rates, spare_threads=False)
    assert lone is not None and lone.startswith("estimate: 1 run × 500k steps ≈ "), lone
    assert f"{cost._hours(25_407 / 3600)} hours on 2 cores (1 worker) (" in lone, lone


def test_train_estimates_from_the_recorded_checkpoint(tmp_path, monkeypatch):
    """A KILLED run whose store records a checkpoint at step 250,000: `train --dry-run` says it resumes from
    there and the estimate counts only what is left (no training needed: the record is written directly)."""
    from bcpo_cli.store import ResultStore
    from bcpo_cli.training import register, resolve_artifacts

    monkeypatch.chdir(tmp_path)
    url = f"sqlite:///{tmp_path / 'r.db'}"
    cfgs = [make_run_config("bcpo", "walker2d", s, 500_000) for s in range(2)]
    store = ResultStore(url)
    rid, _ = register(cfgs[0], store, "cpu")
    # the file where the trainer looks for it: <artifacts root>/<config hash>/state-<step>.pt
    ckpt = resolve_artifacts(None, tmp_path / "r.db") / cfgs[0].config_hash() / "state-250000.pt"
    ckpt.parent.mkdir(parents=True)
    ckpt.write_bytes(b"")
    store.set_artifact(rid, "checkpoint", str(ckpt), 250_000)
    store.finish_run(rid, "KILLED")
    store.close()

    # a machine at half the measuring one's speed (pinned): the CLI's estimate is twice the shipped rates'
    rate = cost.load_rates()["bcpo", "walker2d"]
    half = rate.measured["gemm_gflops"] / 2

    def dry():
        return CliRunner().invoke(app, ["train", "--algo", "bcpo", "--env", "walker2d", "--seeds", "2",
                                        "--dry-run", "--db", url],
                                  env={"COLUMNS": "200", cost.GFLOPS_ENV: str(half)})

    r = dry()
    assert r.exit_code == 0, r.output
    assert "resume from step 250,000" in r.stdout, r.stdout
    assert "estimate: 2 runs × 500k steps (1 resuming, 750k steps left) ≈ " in r.stderr, r.stderr
    assert "scaled x2 to this machine" in r.stderr, r.stderr
    want = 2 * (run_cpu_seconds(cfgs[0], rate, 250_000) + run_cpu_seconds(cfgs[1], rate)) / 3600
    assert f"≈ {cost._hours(want)} core-hours" in r.stderr, (want, r.stderr)
    # its file gone, the trainer starts over (training.recorded_checkpoint), and so does the estimate
    ckpt.unlink()
    r = dry()
    assert r.exit_code == 0 and "resume from" not in r.stdout, r.stdout
    assert "estimate: 2 runs × 500k steps ≈ " in r.stderr, r.stderr


def test_rates_scale_to_this_machine_by_its_matrix_product_speed():
    """Measured at 80 GFLOP/s, estimated on a 40 GFLOP/s machine: every per-step cost doubles, so the run of
    test_a_bcpo_run_costs_its_parts costs 2 x 25,407 s; an entry that recorded no speed is left as it is and
    the note says how many were scaled."""
    cfg = make_run_config("bcpo", "hopper", 0, 500_000, {"algo": {"enc_ratio": 20.0}})
    measured = Rate("bcpo", "hopper", 0.001, 0.01, 1e-4, 0.002, 0.5, {"machine": "X", "gemm_gflops": 80.0})
    bare = Rate("dr", "hopper", 0.001, 0.01, 1e-4)
    out = cost.scale_to_machine({("bcpo", "hopper"): measured, ("dr", "hopper"): bare}, 40.0)
    assert run_cpu_seconds(cfg, out["bcpo", "hopper"]) == pytest.approx(2 * 25_407)
    assert out["dr", "hopper"] == bare and "scaled" not in out["dr", "hopper"].measured
    assert out["bcpo", "hopper"].measured["scaled"] == 2.0
    note = cost.measured_note(out)
    assert "scaled x2 to this machine (1 of 2 entries): one-thread GEMM 40 GFLOP/s here, 80 there" in note
    faster = cost.scale_to_machine({("bcpo", "hopper"): measured}, 160.0)
    assert run_cpu_seconds(cfg, faster["bcpo", "hopper"]) == pytest.approx(25_407 / 2)
    line = estimate_line([cfg], 2, rates=faster)
    assert line is not None and " core-hours here, " in line and "scaled x0.5 to this machine:" in line


def test_the_machine_speed_is_measured_or_pinned(monkeypatch):
    """gemm_gflops times real products (and leaves torch's thread count as it found it); a pinned
    $BCPO_MACHINE_GFLOPS replaces the measurement, and one that is no positive number is refused."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        for cpu_time in (False, True):
            g = cost.gemm_gflops(reps=3, products=5, cpu_time=cpu_time)
            assert 0.1 < g < 1e5, g
            assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
    monkeypatch.setenv(cost.GFLOPS_ENV, "40")
    assert cost.machine_gflops() == 40.0
    r = cost.machine_rates()["bcpo", "walker2d"]
    assert r.measured["scaled"] == pytest.approx(r.measured["gemm_gflops"] / 40)
    assert r.update_step == pytest.approx(cost.load_rates()["bcpo", "walker2d"].update_step
                                          * r.measured["gemm_gflops"] / 40)
    for bad in ("fast", "0", "-3", "nan", "inf"):
        monkeypatch.setenv(cost.GFLOPS_ENV, bad)
        with pytest.raises(ValueError, match="BCPO_MACHINE_GFLOPS must be a positive number"):
            cost.machine_gflops()
    monkeypatch.setenv(cost.GFLOPS_ENV, "")
    assert cost.pinned_gflops() is None


@pytest.mark.parametrize("argv", [["sweep", "show", str(ROOT / "sweeps" / "paper.toml"), "--estimate"],
                                  ["train", "--algo", "dr", "--env", "cartpole", "--steps", "500"]])
def test_a_bad_machine_speed_is_bad_input_and_writes_nothing(tmp_path, monkeypatch, argv):
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(app, argv, env={cost.GFLOPS_ENV: "fast"})
    assert r.exit_code == 2, r.output
    assert "BCPO_MACHINE_GFLOPS must be a positive number" in r.output
    assert list(tmp_path.iterdir()) == []


def test_the_shipped_rates_cover_the_paper_grid():
    rates = cost.load_rates()
    for env in PAPER_TASKS:
        for algo in ("bcpo", "dr"):
            r = rates[algo, env]
            assert 0 < r.warmup_step < r.update_step and r.eval_env_step > 0, r
            m = r.measured
            assert m["torch_threads"] == 1 and m["date"] and m["machine"] and len(m["loadavg_before"]) == 3
            assert m["gemm_gflops"] > 0  # the speed cost.scale_to_machine scales from
        assert rates["bcpo", env].encoder_step > 0 and rates["bcpo", env].diagnostic > 0
    paper = [make_run_config(a, e, 0, 500_000) for a in ("bcpo", "dr") for e in PAPER_TASKS]
    assert estimate(paper, 2).missing == ()


def test_train_prints_the_estimate_before_a_long_batch_only(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    runner = CliRunner()
    long = runner.invoke(app, ["train", "--algo", "bcpo", "--env", "walker2d", "--seeds", "5", "--dry-run"])
    assert long.exit_code == 0, long.output
    assert "estimate: 5 runs × 500k steps ≈ " in long.stderr and "hours on" in long.stderr
    assert "estimate:" not in long.stdout
    short = runner.invoke(app, ["train", "--algo", "dr", "--env", "cartpole", "--steps", "500", "--dry-run"])
    assert short.exit_code == 0 and "estimate:" not in short.output
    assert list(tmp_path.iterdir()) == []  # a dry run writes nothing


def test_sweep_show_estimate_per_task_and_algorithm():
    """The paper grid on a 64-CPU Ray cluster: 9 algorithms x 6 tasks, 270 runs, no database needed."""
    r = CliRunner().invoke(app, ["sweep", "show", str(ROOT / "sweeps" / "paper.toml"), "--estimate",
                                 "--cores", "64", "--executor", "ray", "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert d["cores"] == 64 and len(d["groups"]) == 54 and d["total"]["runs"] == 270
    g = {(x["env"], x["algo"]): x for x in d["groups"]}
    ant = g["ant", "bcpo"]
    assert ant["runs"] == 5 and ant["core_hours"] == pytest.approx(5 * ant["core_hours_per_run"])
    assert ant["wall_hours"] == pytest.approx(ant["core_hours_per_run"])  # 5 runs on 64 CPUs: at once
    total = sum(x["core_hours"] for x in d["groups"])
    assert d["total"]["core_hours"] == pytest.approx(total)
    assert d["total"]["wall_hours"] >= total / 64
    table = CliRunner().invoke(app, ["sweep", "show", str(ROOT / "sweeps" / "paper.toml"), "--estimate"],
                               env={"COLUMNS": "200"})
    assert table.exit_code == 0 and "humanoid" in table.stdout and "rates measured on" in table.stdout
    # on a machine at half the measuring one's speed every group costs twice as much
    half = d["groups"][0]
    ref = cost.load_rates()[half["algo"], half["env"]].measured["gemm_gflops"]
    slow = CliRunner().invoke(app, ["sweep", "show", str(ROOT / "sweeps" / "paper.toml"), "--estimate",
                                    "--cores", "64", "--executor", "ray", "--json"],
                              env={cost.GFLOPS_ENV: str(ref / 2), "COLUMNS": "200"})
    s = json.loads(slow.stdout)
    assert s["machine_gflops"] == ref / 2 and "scaled x2 to this machine" in s["rates"]
    pinned = CliRunner().invoke(app, ["sweep", "show", str(ROOT / "sweeps" / "paper.toml"), "--estimate",
                                      "--cores", "64", "--executor", "ray", "--json"],
                                env={cost.GFLOPS_ENV: str(ref)})
    at_ref = {(x["env"], x["algo"]): x["core_hours"] for x in json.loads(pinned.stdout)["groups"]}
    for x in s["groups"]:
        assert x["core_hours"] == pytest.approx(2 * at_ref[x["env"], x["algo"]])
    bad = CliRunner().invoke(app, ["sweep", "show", str(ROOT / "sweeps" / "paper.toml"), "--estimate",
                                   "--cores", "0"])
    assert bad.exit_code == 2 and "--cores must be >= 1" in bad.output


def test_the_readmes_cost_numbers_come_from_the_rates_file():
    """README's and docs/operations.md's "What it costs" quote the estimate of
    `bcpo train --algo bcpo --env walker2d --seeds 5` and
    of the paper grid; re-measuring the rates must update it."""
    front = (ROOT / "README.md").read_text()
    readme = (ROOT / "docs" / "operations.md").read_text()  # the cost section in full
    cfgs = [make_run_config("bcpo", "walker2d", s, 500_000) for s in range(5)]
    e = estimate(cfgs, 2)
    assert e.workers == 3
    for text in (front, readme):  # the README's first screen quotes the same line
        assert f"5 runs × 500k steps ≈ {e.core_hours:.0f} core-hours here, {e.wall_hours:.0f} hours on 2 " \
               "cores (3 workers)" in text
    one = estimate(cfgs[:1], 1)
    assert f"about {one.core_hours:.0f} hours, for the same {e.core_hours:.0f} core-hours" in readme
    # the README quotes the measuring machine's numbers: its speed pinned, the CLI scales by 1
    ref = {r.measured["gemm_gflops"] for r in cost.load_rates().values()}
    assert len(ref) == 1, ref
    g = ref.copy().pop()
    slow = cost.measured_note(cost.scale_to_machine(cost.load_rates(), 16.0))
    assert f"measuring machine's speed ({g:.0f} GFLOP/s)" in " ".join(readme.split())
    assert f"reads it {g / 16:.2g} times as long (`{slow.split('; ')[-1]}`)" in " ".join(readme.split())
    paper = CliRunner().invoke(app, ["sweep", "show", str(ROOT / "sweeps" / "paper.toml"), "--estimate",
                                     "--cores", "64", "--executor", "ray", "--json"],
                               env={cost.GFLOPS_ENV: str(ref.pop())})
    total = json.loads(paper.stdout)["total"]
    assert f"is {total['core_hours']:,.0f} core-hours" in readme
    assert f"on 64 CPUs at least {total['wall_hours']:.0f} hours" in readme
    groups = json.loads(paper.stdout)["groups"]
    bcpo = {g["env"]: g["core_hours"] for g in groups if g["algo"] == "bcpo"}
    assert f"{sum(bcpo.values()):,.0f} of them BCPO's" in readme
    names = {"cartpole": "CartPole", "hopper": "Hopper", "walker2d": "Walker2d", "halfcheetah": "HalfCheetah",
             "ant": "Ant", "humanoid": "Humanoid"}
    per_task = ", ".join(f"{names[e]} {h:,.0f}" for e, h in bcpo.items())
    assert f"(per task: {per_task})" in " ".join(readme.split()), per_task


def _entry(algo: str, env: str, update: float, precision: str | None = None) -> dict:
    e = {"algo": algo, "env": env, "cpu_s_per_warmup_step": 0.001, "cpu_s_per_update_step": update,
         "cpu_s_per_eval_env_step": 1e-4, "measured": {"machine": "X", "date": "2026-12-24"}}
    if precision:
        e["precision"] = precision
    return e


def test_rates_per_precision_and_fp32_standing_in(tmp_path):
    """A medium entry is medium's rate; an (algo, env) measured at fp32 only stands in for medium with
    fp32's rate, marked as such; the fp32 rates never read a medium entry, whatever the file's order."""
    f = tmp_path / "rates.json"
    entries = [_entry("dr", "hopper", 0.004, "medium"), _entry("dr", "hopper", 0.01),
               _entry("bcpo", "hopper", 0.02)]
    f.write_text(json.dumps({"rates": entries}))
    fp32 = cost.load_rates(f)
    med = cost.load_rates(f, precision="medium")
    assert fp32["dr", "hopper"].update_step == 0.01 and fp32["dr", "hopper"].precision == "fp32"
    assert med["dr", "hopper"].update_step == 0.004 and med["dr", "hopper"].precision == "medium"
    assert "fallback" not in med["dr", "hopper"].measured
    stand_in = med["bcpo", "hopper"]
    assert stand_in.update_step == 0.02 and stand_in.measured["fallback"] == "medium"
    cfgs = [make_run_config(a, "hopper", 0, 60_000, {"run": {"precision": "medium"}}) for a in ("dr", "bcpo")]
    assert cost.batch_precision(cfgs) == "medium"
    line = estimate_line(cfgs, 2, rates=med)
    assert "medium not measured for bcpo/hopper: fp32's rate stands in" in line and "at medium" in line
    # the medium DR run costs its own rate: 57,000 training steps x 0.004 + warm-up + evaluations
    dr = estimate(cfgs[:1], 2, rates=med).core_hours * 3600
    assert dr == pytest.approx(3_000 * 0.001 + 57_000 * 0.004 + 12 * 100 * 500 * 1e-4)
    assert "not measured" not in estimate_line(cfgs[:1], 2, rates=med)


def test_the_machine_speed_is_timed_at_full_precision_whatever_the_run_mode(monkeypatch):
    """A process training at ``medium`` (bf16 GEMMs) must still time the fp32 products every mode's rates
    are scaled by, and leave its own mode as it was."""
    import torch

    seen = []
    real = torch.mm

    def mm(*a, **k):
        seen.append(torch.get_float32_matmul_precision())
        return real(*a, **k)

    torch.set_float32_matmul_precision("medium")
    try:
        monkeypatch.setattr(torch, "mm", mm)
        cost.gemm_gflops(reps=2, products=2)
        assert seen and set(seen) == {"highest"}
        assert torch.get_float32_matmul_precision() == "medium"
    finally:
        torch.set_float32_matmul_precision("highest")
