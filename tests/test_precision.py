"""A run's precision (``[run] precision``, ``--precision``; config.PRECISIONS): part of its identity
without changing any stored run's, applied per run, and what each mode promises, tested per mode:

| promise | fp32 | medium |
|---|---|---|
| resumed run identical to an uninterrupted one | yes | yes |
| results independent of the torch thread count (CartPole, Table 4 sizes) | yes | yes |
| a batched evaluation equals one rollout at a time | yes | yes (evaluation runs at fp32) |
| numbers equal fp32's | — | no, where the hardware has reduced-precision units; bitwise, where not |
"""

from __future__ import annotations

import json
import re
import sqlite3
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from bcpo_cli import precision, training
from bcpo_cli.cli import app
from bcpo_cli.config import PRECISIONS, ConfigError
from bcpo_cli.experiment import config_from_dict, make_run_config
from bcpo_cli.store import ResultStore
from conftest import interrupted_and_resumed, tiny_overrides
from test_training import _metric_rows

EXAMPLE = Path(__file__).resolve().parents[1] / "results.db.example"


def _cpu_has_bf16() -> bool:
    """The kernel's own word (/proc/cpuinfo), independent of ``precision.units``, which reads torch's."""
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    return "avx512_bf16" in flags or "amx_bf16" in flags


@pytest.mark.parametrize("flags, label", [
    ({"amx_bf16": True, "avx512_bf16": True}, "cpu-amx-bf16"),
    ({"amx_bf16": False, "avx512_bf16": True}, "cpu-avx512-bf16"),
    ({"avx2": True}, None),
])
def test_units_name_the_cpus_matrix_hardware(monkeypatch, flags, label):
    monkeypatch.setattr(precision, "cpu_flags", lambda: flags)
    got = precision.units("cpu")
    if label is None:  # torch's vector capability, which never names a bf16 unit
        assert got == "cpu-" + torch.backends.cpu.get_cpu_capability().lower()
        assert not precision.takes_effect("medium")
    else:
        assert got == label and precision.takes_effect("medium")
    assert precision.takes_effect("fp32")


def test_units_agree_with_the_kernels_flags(monkeypatch):
    assert precision.takes_effect("medium", "cpu") == _cpu_has_bf16()
    # a torch without the flag probe reads the kernel's flags instead
    monkeypatch.delattr(torch._C._cpu, "_get_cpu_capability", raising=False)
    assert precision.takes_effect("medium", "cpu") == _cpu_has_bf16()
    if Path("/proc/cpuinfo").exists():
        assert precision.cpu_flags().get("avx2", False) == (" avx2" in Path("/proc/cpuinfo").read_text())


def _gemm(mode: str) -> torch.Tensor:
    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(256, 512, generator=g), torch.randn(512, 512, generator=g)
    precision.apply(mode)
    try:
        return a @ b
    finally:
        precision.apply("fp32")


@pytest.mark.skipif(_cpu_has_bf16(), reason="this CPU has bf16 units: medium computes differently")
def test_without_bf16_units_medium_computes_exactly_as_fp32():
    """What ``precision_notice`` tells a user on such a machine, checked on the GEMM itself."""
    assert torch.equal(_gemm("medium"), _gemm("fp32"))


@pytest.mark.skipif(not _cpu_has_bf16(), reason="this CPU has no bf16 units: medium computes as fp32")
def test_with_bf16_units_medium_gemms_differ_from_fp32():
    assert not torch.equal(_gemm("medium"), _gemm("fp32"))


@pytest.mark.parametrize("units, noted", [("cpu-avx2", True), ("cpu-avx512-bf16", False)])
def test_train_says_when_medium_would_compute_as_fp32(tmp_path, monkeypatch, units, noted):
    monkeypatch.setattr(precision, "units", lambda device="cpu": units)
    base = ["train", "--algo", "dr", "--env", "cartpole", "--steps", "100", "--db"]
    args = [*base, str(tmp_path / "r.db")]
    medium = CliRunner().invoke(app, [*args, "--precision", "medium"])
    assert medium.exit_code == 0, medium.output
    assert ("medium computes exactly as fp32 here (cpu-avx2" in medium.output) is noted
    plain = CliRunner().invoke(app, args)
    assert plain.exit_code == 0 and "computes exactly as fp32" not in plain.output
    dry = CliRunner().invoke(app, [*base, str(tmp_path / "d.db"), "--precision", "medium", "--dry-run"])
    assert dry.exit_code == 0 and ("medium computes exactly as fp32 here" in dry.output) is noted


def test_a_run_records_what_computed_each_stretch_of_its_steps(db_url, monkeypatch):
    """``gemm_history``: the hardware of each process that trained the run, from the step it resumed at
    (a run killed on an AVX2 machine and resumed on a bf16 one has two entries)."""
    monkeypatch.setattr(training, "LOG_INTERVAL", 50)
    cfg = _cfg("medium", steps=450)
    monkeypatch.setattr(precision, "units", lambda device="cpu": "cpu-avx2")

    def stop(info):
        if info["step"] >= 400:
            raise KeyboardInterrupt

    assert training.run(cfg, db_url, progress=stop).status == "KILLED"
    store = ResultStore(db_url)
    rid = store.find_run(cfg.config_hash()).id
    assert store.tags(rid)[training.GEMM_TAG] == "cpu-avx2@0"
    at = store.artifact(rid, "checkpoint")[1]
    monkeypatch.setattr(precision, "units", lambda device="cpu": "cpu-avx512-bf16")
    assert training.run(cfg, db_url).status == "COMPLETED"
    assert store.tags(rid)[training.GEMM_TAG] == f"cpu-avx2@0 cpu-avx512-bf16@{at}"
    assert 0 < at < 400
    store.close()


def _cfg(mode: str, algo: str = "dr", steps: int = 400):
    return make_run_config(algo, "cartpole", 0, steps, {**tiny_overrides(), "run": {"precision": mode}})


def test_fp32_keeps_every_hash_and_medium_is_a_new_run():
    plain = make_run_config("dr", "hopper", 0, 1000)
    assert plain.precision == "fp32" and "precision" not in json.loads(plain.canonical_json())
    assert make_run_config("dr", "hopper", 0, 1000, {"run": {"precision": "fp32"}}).config_hash() == \
        plain.config_hash()
    medium = make_run_config("dr", "hopper", 0, 1000, {"run": {"precision": "medium"}})
    assert medium.config_hash() != plain.config_hash()
    assert config_from_dict(medium.to_dict()).config_hash() == medium.config_hash()  # stored and back


def test_every_run_of_the_example_keeps_its_hash():
    """Runs stored before the setting existed have no ``precision`` in their config: read back they are
    fp32 and hash as they did."""
    con = sqlite3.connect(f"file:{EXAMPLE}?mode=ro", uri=True)
    rows = con.execute("SELECT config_hash, config_json FROM runs").fetchall()
    con.close()
    assert len(rows) > 100
    for h, cfg in rows:
        d = json.loads(cfg)
        assert "precision" not in d
        c = config_from_dict(d)
        assert c.precision == "fp32" and c.config_hash() == h


def test_the_run_section_is_strict():
    with pytest.raises(ConfigError, match="precision"):
        make_run_config("dr", "hopper", 0, 1000, {"run": {"precison": "medium"}})
    with pytest.raises(ConfigError, match=re.escape("run.precision must be one of fp32, medium, got 'bf16'")):
        make_run_config("dr", "hopper", 0, 1000, {"run": {"precision": "bf16"}})
    assert PRECISIONS[0] == "fp32"


def test_train_precision_option_refuses_a_bad_mode_and_wins_over_the_file(tmp_path):
    db = tmp_path / "r.db"
    r = CliRunner().invoke(app, ["train", "--algo", "dr", "--env", "cartpole", "--steps", "100",
                                 "--precision", "bf16", "--db", str(db)])
    assert r.exit_code == 2 and "one of fp32, medium" in r.output
    assert not db.exists()
    cfg = tmp_path / "c.toml"
    cfg.write_text('[run]\nprecision = "medium"\n')
    hashes = {}
    for extra in ([], ["--precision", "fp32"]):
        r = CliRunner().invoke(app, ["train", "--algo", "dr", "--env", "cartpole", "--steps", "100",
                                     "--config", str(cfg), "--dry-run", "--db", str(db), *extra])
        assert r.exit_code == 0, r.output
        hashes[bool(extra)] = r.output
    medium = make_run_config("dr", "cartpole", 0, 100, {"run": {"precision": "medium"}}).config_hash()
    plain = make_run_config("dr", "cartpole", 0, 100).config_hash()
    assert medium in hashes[False] and plain in hashes[True]


@pytest.mark.parametrize("mode", PRECISIONS)
def test_resume_is_exact_in_every_mode(db_url, mode, monkeypatch):
    monkeypatch.setattr(training, "LOG_INTERVAL", 50)
    ref_url, ref_id, run_id = interrupted_and_resumed(_cfg(mode, steps=600), db_url)
    assert _metric_rows(db_url, run_id) == _metric_rows(ref_url, ref_id)
    assert ResultStore(db_url).evaluations(run_id) == ResultStore(ref_url).evaluations(ref_id)


@pytest.mark.parametrize("mode", PRECISIONS)
def test_results_do_not_depend_on_threads_in_every_mode(tmp_path, mode):
    rows = []
    for t in (1, 2):
        url = f"sqlite:///{tmp_path}/t{t}.db"
        r = training.run(_cfg(mode), url, threads=t)
        assert r.status == "COMPLETED"
        rows.append(_metric_rows(url, r.run_id))
    assert rows[0] == rows[1]


@pytest.mark.skipif(not _cpu_has_bf16(), reason="this CPU has no bf16 units: medium computes as fp32")
def test_medium_takes_effect_and_a_run_sets_its_own_mode(tmp_path):
    """A medium run's numbers differ from fp32's (the setting reaches the GEMMs); an fp32 run after it in
    the same process is again exactly fp32 (each run sets its mode; evaluation leaves it as it was)."""
    url = f"sqlite:///{tmp_path}/a.db"
    first = training.run(_cfg("fp32"), url, threads=1)
    fp32 = _metric_rows(url, first.run_id)
    medium = training.run(_cfg("medium"), f"sqlite:///{tmp_path}/b.db", threads=1)
    assert torch.get_float32_matmul_precision() == "medium"
    assert _metric_rows(f"sqlite:///{tmp_path}/b.db", medium.run_id) != fp32
    again = training.run(_cfg("fp32"), f"sqlite:///{tmp_path}/c.db", threads=1)
    assert torch.get_float32_matmul_precision() == "highest"
    assert _metric_rows(f"sqlite:///{tmp_path}/c.db", again.run_id) == fp32


@pytest.mark.parametrize("algo", ["dr", "bcpo", "pearl"])
def test_a_batched_evaluation_equals_one_rollout_at_a_time_at_medium(algo):
    """oneDNN's bf16 kernels round a row by batch size; evaluation runs at fp32 in every mode, so the
    rollouts stay batch-invariant (without precision.full they differ on a bf16 CPU)."""
    from bcpo_cli.bench import eval_speed

    precision.apply("medium")
    try:
        torch.manual_seed(0)
        assert eval_speed(algo, "hopper", "cpu", episodes=12, horizon=60).identical
        assert torch.get_float32_matmul_precision() == "medium"  # left as it was
    finally:
        precision.apply("fp32")


@pytest.mark.parametrize("units, requested, timed, idle", [
    ("cpu-avx2", None, ["fp32"], ["medium"]),
    ("cpu-avx2", ["medium", "fp32", "medium"], ["medium", "fp32"], ["medium"]),
    ("cpu-avx512-bf16", None, ["fp32", "medium"], []),
    ("cpu-avx512-bf16", ["medium"], ["medium"], []),
])
def test_bench_times_by_default_only_the_modes_that_change_anything_here(monkeypatch, units, requested,
                                                                          timed, idle):
    from bcpo_cli.cli import bench as bench_cli

    monkeypatch.setattr(precision, "units", lambda device="cpu": units)
    assert bench_cli.bench_modes(requested, "cpu") == (timed, idle)


def test_gemm_history_is_the_trainers_tag(tmp_path):
    db = tmp_path / "r.db"
    r = CliRunner().invoke(app, ["train", "--algo", "dr", "--env", "cartpole", "--steps", "100",
                                 "--tag", f"{training.GEMM_TAG}=cpu-amx-bf16@0", "--db", str(db)])
    assert r.exit_code == 2 and "cannot be set or removed by hand" in r.output and not db.exists()
