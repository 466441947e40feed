"""``scripts/mutation_summary.py`` (docs/testing.md's mutation summary): the score, the module of a
mutant, the equivalent-mutant table it reads and the stale listings it reports (known answers)."""

from __future__ import annotations

import importlib.util
from collections import Counter
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("mutation_summary", ROOT / "scripts" / "mutation_summary.py")
ms = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ms)
CORE = ["sac", "fastsac", "ib", "fastib", "encoders", "buffer", "training", "algos", "envs.mujoco_mass"]


def test_a_mutant_belongs_to_its_module_and_the_longest_name_wins():
    assert ms.module_of("bcpo_cli.fastsac.x__pairs__mutmut_4", CORE) == "fastsac"
    assert ms.module_of("bcpo_cli.sac.xǁSACǁupdate__mutmut_15", CORE) == "sac"
    assert ms.module_of("bcpo_cli.algos.bcpo.xǁBCPOAgentǁact__mutmut_3", CORE) == "algos"
    assert ms.module_of("bcpo_cli.envs.mujoco_mass.x_f__mutmut_1", CORE) == "envs.mujoco_mass"
    assert ms.module_of("bcpo_cli.evaluation.x_f__mutmut_1", CORE) is None


def test_the_score_counts_timeouts_and_crashes_as_caught_and_untested_mutants_as_missed():
    c = Counter(killed=80, timeout=5, crashed=2, survived=10, **{"no tests": 5}, equivalent=7, generated=109)
    row = ms._row("buffer", c, ["generated", "killed", "survived", "timeout", "crashed", "no tests",
                                "equivalent", "not checked"], 3600)
    # (80 + 5 + 2) / (80 + 10 + 5 + 2 + 5); equivalents left out
    assert row.split()[-3:] == ["85.3%", "1.0", "h"]


def test_a_segfaulting_mutant_is_counted_as_crashed(monkeypatch, capsys):
    monkeypatch.setattr(ms, "results", lambda: [("bcpo_cli.ib.x_a__mutmut_1", "segfault"),
                                                ("bcpo_cli.ib.x_a__mutmut_2", "survived")])
    monkeypatch.setattr(ms, "equivalent", lambda: set())
    monkeypatch.setattr(ms, "times", lambda: Counter())
    ms.main(["ib"])
    ib = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("ib "))
    assert ib.split()[1:7] == ["2", "0", "1", "0", "1", "0"] and "50.0%" in ib


def test_stale_listings_are_the_listed_mutants_a_test_now_kills():
    rows = [("bcpo_cli.ib.x_a__mutmut_1", "killed"), ("bcpo_cli.ib.x_a__mutmut_2", "survived"),
            ("bcpo_cli.ib.x_a__mutmut_3", "killed")]
    eq = {"bcpo_cli.ib.x_a__mutmut_2", "bcpo_cli.ib.x_a__mutmut_3"}
    assert ms.stale(rows, eq) == ["bcpo_cli.ib.x_a__mutmut_3"]


def test_every_listed_equivalent_mutant_is_of_the_core_and_gives_a_reason():
    text = (ROOT / "docs" / "testing.md").read_text(encoding="utf-8")
    names = ms.equivalent()
    rows = [line for line in text.splitlines() if line.startswith("| `bcpo_cli.")]
    assert len(names) == len(rows) > 100  # each listed once
    for line in rows:
        name, reason = line.split("|")[1].strip(" `"), line.split("|")[2].strip()
        assert ms.module_of(name, CORE) is not None, name
        assert reason, name


def test_a_module_run_tests_only_the_mutants_without_a_verdict(monkeypatch):
    """``scripts/mutmut_unchecked.py``: ``mutmut run PATTERN`` gets the pattern's mutants less those with
    a verdict (mutmut alone re-tests them all), and stops when none is left."""
    mm = pytest.importorskip("mutmut.__main__", reason="mutmut is not installed")
    spec = importlib.util.spec_from_file_location("unchecked", ROOT / "scripts" / "mutmut_unchecked.py")
    mu = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mu)
    mutants = [("m", "bcpo_cli.buffer.x_a__mutmut_1", 1), ("m", "bcpo_cli.buffer.x_a__mutmut_2", None),
               ("m", "bcpo_cli.buffer.x_a__mutmut_3", 0), ("m", "bcpo_cli.buffer.x_b__mutmut_1", None)]
    seen = {}

    def cli(args, standalone_mode):
        seen["args"] = args
        seen["left"] = mm.collect_source_file_mutation_data(mutant_names=("bcpo_cli.buffer*",))[0]

    monkeypatch.setattr(mm, "cli", cli)
    monkeypatch.setattr(mm, "collect_source_file_mutation_data", lambda *, mutant_names: (mutants, {}))
    assert mu.main(["--max-children", "1", "bcpo_cli.buffer*"]) == 0
    assert seen["args"] == ["run", "--max-children", "1", "bcpo_cli.buffer*"]
    assert [name for _, name, _ in seen["left"]] == ["bcpo_cli.buffer.x_a__mutmut_2",
                                                       "bcpo_cli.buffer.x_b__mutmut_1"]
    decided = [(m, n, 1) for m, n, _ in mutants]
    monkeypatch.setattr(mm, "collect_source_file_mutation_data", lambda *, mutant_names: (decided, {}))
    with pytest.raises(SystemExit) as stop:
        mu.main(["bcpo_cli.buffer*"])
    assert stop.value.code == 0
