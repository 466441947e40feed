"""Messages do not depend on the terminal: an error is one line at any ``$COLUMNS`` (rich wrapped it at
the width, so "does not exist" became "does \\nnot exist" in an 80-column pipe)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

CLI = "from bcpo_cli.cli import main; main()"
LONG = "a-directory-name-long-enough-to-wrap-at-forty-columns"
ERRORS = [
    ["runs", "prune", "--db", "results.db", "--out", f"{LONG}/pruned.db"],
    ["runs", "list", "--db", f"sqlite:///{LONG}/results.db"],
    ["report", "--figure", "eval-curves", "--out", f"{LONG}.txt"],
    ["train", "--algo", "nope", "--env", "hopper", "--db", "sqlite:///r.db"],
]


def _stderr(args: list[str], columns: str, cwd) -> str:
    env = {k: v for k, v in os.environ.items() if k not in ("COLUMNS", "BCPO_DB")}
    r = subprocess.run([sys.executable, "-c", CLI, *args], cwd=cwd, env={**env, "COLUMNS": columns},
                       capture_output=True, text=True, stdin=subprocess.DEVNULL, timeout=120)
    assert r.returncode == 2, r.stderr
    return r.stderr


@pytest.mark.parametrize("args", ERRORS, ids=[" ".join(a[:2]) for a in ERRORS])
def test_an_error_is_the_same_single_line_at_40_and_200_columns(args, tmp_path):
    narrow, wide = (_stderr(args, c, tmp_path) for c in ("40", "200"))
    assert narrow == wide
    assert narrow.startswith("Error: ") and narrow.count("\n") == 1 and len(narrow) > 40, narrow


HIDE = "import sys; sys.modules.update(dict.fromkeys({mods!r})); " + CLI
"""A process where the optional packages ``mods`` cannot be imported, as if their extra were not installed."""


@pytest.mark.parametrize("mods, args, extra", [
    (["psycopg"], ["runs", "list", "--db", "postgresql+psycopg://u:p@127.0.0.1:9/db"], "postgres"),
    (["ray"], ["train", "--algo", "dr", "--env", "cartpole", "--steps", "100", "--executor", "ray",
               "--db", "sqlite:///r.db"], "ray"),
    (["stable_baselines3"], ["bench"], "bench"),
])
def test_a_missing_extra_is_one_line_naming_it_and_writes_nothing(mods, args, extra, tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("COLUMNS", "BCPO_DB", "BCPO_ARTIFACTS")}
    r = subprocess.run([sys.executable, "-c", HIDE.format(mods=mods), *args], cwd=tmp_path, env=env,
                       capture_output=True, text=True, stdin=subprocess.DEVNULL, timeout=120)
    assert r.returncode == 2 and r.stdout == "", r.stderr
    assert r.stderr.count("\n") == 1 and f"pip install 'bcpo-cli[{extra}]'" in r.stderr, r.stderr
    assert list(tmp_path.iterdir()) == []  # no database, no artifacts directory


def test_python_m_bcpo_cli_never_imports_from_the_working_directory(tmp_path):
    """A file in the working directory named like a module bcpo imports runs nothing under
    ``python -m bcpo_cli`` (which puts the working directory first on sys.path)."""
    import subprocess
    import sys

    for name in ("pandas", "matplotlib", "ray", "psycopg"):
        (tmp_path / f"{name}.py").write_text("import pathlib\npathlib.Path('RAN').write_text(__name__)\n")
    (tmp_path / "s.toml").write_text('algos = ["dr"]\nenvs = ["cartpole"]\nseeds = 1\nsteps = 300\n')
    env = {k: v for k, v in os.environ.items() if k not in ("BCPO_DB", "PYTHONSAFEPATH")}
    for args in (["sweep", "run", "s.toml", "--dry-run"], ["report", "--table", "testing", "--db", "x.db"]):
        subprocess.run([sys.executable, "-m", "bcpo_cli", *args], cwd=tmp_path, env=env,
                       capture_output=True, timeout=300)
        assert not (tmp_path / "RAN").exists(), (tmp_path / "RAN").read_text()
