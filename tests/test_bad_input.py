"""Every documented bad input (docs/bad-input.md) through the real CLI: exit code 2, a message naming what is
valid, and the database (an existing one, with a run in it) byte-identical afterwards.

``python tests/test_bad_input.py`` prints the docs table from the actual messages."""

from __future__ import annotations

import hashlib
import os
import shutil
import sqlite3
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from typer.testing import CliRunner

from bcpo_cli.cli import app
from bcpo_cli.store import ResultStore

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "bad-input.md"
SWEEP_OK = 'algos = ["dr"]\nenvs = ["cartpole"]\nseeds = 1\nsteps = 100\n'


@dataclass(frozen=True)
class Case:
    name: str
    args: tuple[str, ...]
    needle: str
    """Part of the message that names what is valid (or what is wrong)."""
    files: dict[str, str] = field(default_factory=dict)
    """Files to create first (name -> text)."""
    db: str = "good"
    """Which database ``{db}`` in ``args`` is: good (a real DB with a run), corrupt, newer, readonly,
    truncated, empty (0 bytes), foreign (another program's SQLite file), older (an older schema)."""
    env: dict[str, str] = field(default_factory=dict)
    links: dict[str, str] = field(default_factory=dict)
    """Symbolic links to create first (name -> target)."""
    hide: tuple[str, ...] = ()
    """Optional dependencies to make unimportable for the command (``sys.modules[name] = None``)."""
    needs: tuple[str, ...] = ()
    """Optional dependencies the case needs (skipped without them: README's [test] install has no Ray)."""


def _cfg(text: str) -> dict[str, str]:
    return {"c.toml": text}


PG_PW = "postgresql+psycopg://me:s3cret@127.0.0.1:9/db"
"""A URL with a password, of a server that is not there (port 9)."""
T = ("train", "--algo", "dr", "--env", "cartpole", "--steps", "100", "--db", "{db}")
HOPPER = 'gym_id = "Hopper-v5"\n'
TORSO = '[[targets]]\nkind = "body_mass"\nnames = ["torso"]\n'
"""Pieces of task files (docs/tasks.md); tables come last, so a top-level key is appended before them."""


def _dim(name: str, kind: str = "body_mass", names: str = '"torso"', extra: str = "") -> str:
    """One [[dims]] table of a task file."""
    return f'[[dims]]\nname = "{name}"\ntargets = [{{kind = "{kind}", names = [{names}]}}]\n{extra}'


MANY_DIMS = "".join(_dim(f"g{i}", "geom_friction", f'"{g}"', "discrete = [0.8, 1.0, 1.2]\n") for i, g in
                    enumerate(["floor", "torso_geom", "thigh_geom", "leg_geom", "foot_geom"])) + "".join(
    _dim(f"j{i}", "joint_damping", f'"{j}"', "discrete = [0.8, 1.0, 1.2]\n")
    for i, j in enumerate(["thigh_joint", "leg_joint"]))
"""Seven dims of three discrete values each: 3^7 = 2,187 points, over the 1,024 a run may hold."""
CASES = [
    Case("unknown precision", (*T, "--precision", "bf16"), "run.precision must be one of fp32, medium"),
    Case("config file: unknown precision", (*T, "--config", "c.toml"),
         "run.precision must be one of fp32, medium", files=_cfg('[run]\nprecision = "half"\n')),
    Case("task check: unknown task", ("task", "check", "mars"), "valid: cartpole, hopper"),
    Case("serve: port out of range", ("serve", "--db", "{db}", "--port", "0"), "valid: 1-65535"),
    Case("serve: short token", ("serve", "--db", "{db}", "--token", "abc"), "at least 8 characters"),
    Case("serve: corrupt database", ("serve", "--db", "{db}"), "corrupt", db="corrupt", needs=("starlette",)),
    Case("serve: without the serve extra", ("serve", "--db", "{db}"), "pip install 'bcpo-cli[serve]'",
         hide=("starlette",)),
    Case("task check: misspelled geom", ("task", "check", "t.toml"), "unknown geoms ['foot_gem']",
         files={"t.toml": HOPPER + '[[targets]]\nkind = "geom_friction"\nnames = ["foot_gem"]\n'}),
    Case("unknown algorithm", ("train", "--algo", "nope", "--env", "hopper", "--db", "{db}"),
         "valid: dr, bcpo"),
    Case("unknown task", ("train", "--algo", "dr", "--env", "mars", "--db", "{db}"),
         "valid: cartpole, hopper"),
    Case("task file: misspelled geom", (*T[:4], "t.toml", *T[5:]),
         "unknown geoms ['foot_gem']; this model has ['floor', 'torso_geom', 'thigh_geom', 'leg_geom', "
         "'foot_geom']", files={"t.toml": HOPPER + '[[targets]]\nkind = "geom_friction"\n'
                               'names = ["foot_gem"]\n'}),
    Case("task file: misspelled body", (*T[:4], "t.toml", *T[5:]),
         "unknown bodies ['torsoo']; this model has ['torso', 'thigh', 'leg', 'foot']",
         files={"t.toml": HOPPER + '[[targets]]\nkind = "body_mass"\nnames = ["torsoo"]\n'}),
    Case("task file: unknown target kind", (*T[:4], "t.toml", *T[5:]),
         "valid: body_mass, geom_friction, gravity, joint_damping, actuator_gear",
         files={"t.toml": HOPPER + '[[targets]]\nkind = "wind"\n'}),
    Case("task file: empty range", (*T[:4], "t.toml", *T[5:]), "must be a range [low, high]",
         files={"t.toml": HOPPER + TORSO + "[contexts]\ntrain = []\n"}),
    Case("task file: range with low > high", (*T[:4], "t.toml", *T[5:]),
         "contexts.test = [2.5, 0.5] is empty or reversed; valid: [low, high] with 0 < low < high",
         files={"t.toml": HOPPER + TORSO + "[contexts]\ntest = [2.5, 0.5]\n"}),
    Case("task file: range with low = high", (*T[:4], "t.toml", *T[5:]), "valid: [low, high] with 0 < low",
         files={"t.toml": HOPPER + TORSO + "[contexts]\ntrain = [1.0, 1.0]\n"}),
    Case("task file: unknown key", (*T[:4], "t.toml", *T[5:]), "valid: name, description, gym_id",
         files={"t.toml": HOPPER + "gravity = 2\n" + TORSO}),
    Case("task file: no model", (*T[:4], "t.toml", *T[5:]), "give exactly one of gym_id",
         files={"t.toml": 'name = "x"\n'}),
    Case("task file: missing", (*T[:4], "nope.toml", *T[5:]), "task file 'nope.toml' does not exist"),
    Case("task file: two dims with one name", (*T[:4], "t.toml", *T[5:]), "dim name 'mass' is used twice",
         files={"t.toml": HOPPER + _dim("mass") + _dim("mass", names='"thigh"')}),
    Case("task file: a dim with an empty range", (*T[:4], "t.toml", *T[5:]),
         "dims[0] (mass).train = [2.0, 0.5] is empty or reversed",
         files={"t.toml": HOPPER + _dim("mass", extra="train = [2.0, 0.5]\n")}),
    Case("task file: a dim without targets", (*T[:4], "t.toml", *T[5:]), "dims[1] (grip) has no targets",
         files={"t.toml": HOPPER + _dim("mass") + '[[dims]]\nname = "grip"\n'}),
    Case("task file: two dims scale one field", (*T[:4], "t.toml", *T[5:]),
         "dims 'mass' and 'heavy' both scale body_mass torso",
         files={"t.toml": HOPPER + _dim("mass") + _dim("heavy")}),
    Case("task file: dims whose discrete set is too large", (*T[:4], "t.toml", *T[5:]),
         "make 2,187 points (their product); valid: at most 1,024", files={"t.toml": HOPPER + MANY_DIMS}),
    Case("task file: too many dims", (*T[:4], "t.toml", *T[5:]), "9 dims; valid: at most 8",
         files={"t.toml": HOPPER + MANY_DIMS + _dim("m1") + _dim("m2", names='"thigh"')}),
    Case("task file: dims with a one-kappa range", (*T[:4], "t.toml", *T[5:]),
         "unknown key(s) ['train']; valid: points, stress_pair, pair_points",
         files={"t.toml": HOPPER + _dim("mass") + "[contexts]\ntrain = [1.0, 2.0]\n"}),
    Case("task file: a stress pair naming no dim", (*T[:4], "t.toml", *T[5:]),
         "contexts.stress_pair must name two different dims",
         files={"t.toml": HOPPER + _dim("mass") + _dim("grip", "geom_friction", '"foot_geom"')
                + '[contexts]\nstress_pair = ["mass", "wind"]\n'}),
    Case("config: a one-kappa range on a task with dims", (*T[:4], "t.toml", *T[5:], "--config", "c.toml"),
         "algo.low sets a one-dimensional training range",
         files={"t.toml": HOPPER + _dim("mass"), "c.toml": "[algo]\nlow = 0.5\n"}),
    Case("task file: a built-in task's name", (*T[:4], "t.toml", *T[5:]), "is a built-in task's",
         files={"t.toml": 'name = "hopper"\n' + HOPPER + TORSO}),
    Case("zero steps", (*T[:6], "0", *T[7:]), "positive"),
    Case("negative steps", (*T[:6], "-5", *T[7:]), "positive"),
    Case("zero seeds", (*T, "--seeds", "0"), "--seeds must be >= 1"),
    Case("negative first seed", (*T, "--seed-start", "-1"), "--seed-start must be >= 0"),
    Case("unknown device", (*T, "--device", "tpu"), "valid: cpu"),
    Case("unknown executor", (*T, "--executor", "slurm"), "valid: local, ray"),
    Case("zero workers", (*T, "--workers", "0"), "--workers must be >= 1"),
    Case("zero threads", (*T, "--threads", "0"), "--threads must be >= 1"),
    Case("a billion seeds (dry run)", (*T, "--seeds", "1000000000", "--dry-run"), "<= 1,000, got 1000000000"),
    Case("seeds beyond a 32-bit integer", (*T, "--seed-start", "2147483647", "--seeds", "2"),
         "the last seed <= 2,147,483,647"),
    Case("steps beyond the ceiling", (*T[:6], "10000000000000", *T[7:]), "positive integer <= 100,000,000"),
    Case("too many workers", (*T, "--workers", "100000"), "--workers must be >= 1 and <= 256"),
    Case("too many threads", (*T, "--threads", "100000"), "--threads must be >= 1 and <= 256"),
    Case("--config with too many evaluation rollouts", (*T, "--config", "c.toml"),
         "eval.episodes must be >= 1 and <= 10,000", files=_cfg("[eval]\nepisodes = 100000000\n")),
    Case("--config with too many updates per step", (*T, "--config", "c.toml"),
         "sac.updates_per_step must be >= 1 and <= 1,000",
         files=_cfg("[sac]\nupdates_per_step = 10000000\n")),
    Case("bench on a task SB3 has no env for", ("bench", "--env", "cartpole"), "valid: hopper"),
    Case("bench steps not a multiple of 1000", ("bench", "--steps", "1500"), "multiple of 1000"),
    Case("URL with an unknown driver", (*T[:-1], "bogus://x"), "SQLAlchemy URL"),
    Case("URL with a password and an unknown driver", (*T[:-1], "postgresql+nope://me:s3cret@h/db"),
         "postgresql+psycopg://user@host/db"),
    Case("SQLite file in a missing directory", (*T[:-1], "sqlite:///no/dir/r.db"), "does not exist"),
    Case("SQLite path that is a directory", (*T[:-1], "sqlite:///adir"), "valid: a path to a SQLite file",
         files={"adir/x": ""}),
    Case("unreachable PostgreSQL server", (*T[:-1], "postgresql+psycopg://me:s3cret@127.0.0.1:9/db"),
         "check that the server is running"),
    Case("corrupt database file", T, "is not a bcpo database or is corrupt", db="corrupt"),
    Case("database written by a newer schema", T, "upgrade bcpo-cli", db="newer"),
    Case("read-only database (train)", T, "is read-only", db="readonly"),
    Case("corrupt database file (runs list)", ("runs", "list", "--db", "{db}"), "is corrupt",
         db="corrupt"),
    Case("newer schema (runs show)", ("runs", "show", "1", "--db", "{db}"), "newer bcpo-cli", db="newer"),
    Case("unknown status filter", ("runs", "list", "--status", "DONE", "--db", "{db}"),
         "valid: QUEUED, RUNNING, COMPLETED"),
    Case("no such run", ("runs", "show", "999", "--db", "{db}"), "see `bcpo runs list`"),
    Case("unknown algorithm filter (runs list)", ("runs", "list", "--algo", "nope", "--db", "{db}"),
         "valid: dr, bcpo"),
    Case("unknown task filter (runs list)", ("runs", "list", "--env", "mars", "--db", "{db}"),
         "valid: cartpole, hopper"),
    Case("tag filter without a key (runs list)", ("runs", "list", "--tag", "=x", "--db", "{db}"),
         "valid: key, key=value or key=prefix*"),
    Case("tag filter without a key (stress)", ("stress", "--tag", "=x", "--db", "{db}"),
         "valid: key, key=value or key=prefix*"),
    Case("tagging a run that is not there (with one that is)",
         ("runs", "tag", "1", "999", "--set", "arm=old", "--db", "{db}"), "no run '999'"),
    Case("tagging with nothing to do", ("runs", "tag", "1", "--db", "{db}"), "give --set KEY=VALUE"),
    Case("tag without a value", ("runs", "tag", "1", "--set", "arm", "--db", "{db}"), "KEY=VALUE"),
    Case("removing a tag given as KEY=VALUE", ("runs", "tag", "1", "--remove", "arm=old", "--db", "{db}"),
         "takes a KEY"),
    Case("setting and removing one tag", ("runs", "tag", "1", "--set", "arm=a", "--remove", "arm",
                                          "--db", "{db}"), "both name arm"),
    Case("a tag value with '*'", ("runs", "tag", "1", "--set", "arm=old*", "--db", "{db}"),
         "cannot hold '*'"),
    Case("rewriting a run's code history", ("runs", "tag", "1", "--set", "code_history=x", "--db", "{db}"),
         "training writes it"),
    Case("mistyped database path (runs tag)", ("runs", "tag", "1", "--set", "arm=a", "--db", "typo.db"),
         "does not exist"),
    Case("run id beyond int64", ("runs", "show", "99999999999999999999", "--db", "{db}"),
         "see `bcpo runs list`"),
    Case("run id in non-ASCII digits", ("runs", "show", "\u0663", "--db", "{db}"), "no run '\u0663'"),
    Case("run id in superscript digits", ("runs", "show", "\u00b2", "--db", "{db}"), "no run '\u00b2'"),
    Case("report on a corrupt database", ("report", "--table", "testing", "--db", "{db}"), "is corrupt",
         db="corrupt"),
    Case("report on a truncated database", ("report", "--table", "testing", "--db", "{db}"), "is corrupt",
         db="truncated"),
    Case("prune of a truncated database", ("runs", "prune", "--out", "o.db", "--db", "{db}"), "is corrupt",
         db="truncated"),
    Case("report on an unreachable server",
         ("report", "--table", "testing", "--db", "postgresql+psycopg://me:s3cret@127.0.0.1:9/db"),
         "check that the server is running"),
    Case("--executor ray with an unreachable --address",
         (*T, "--executor", "ray", "--address", "127.0.0.1:9"), "cannot reach the Ray cluster",
         needs=("ray",)),
    Case("malformed $BCPO_STALE_AFTER", ("runs", "list", "--db", "{db}"), "seconds > 0",
         env={"BCPO_STALE_AFTER": "soon"}),
    Case("missing --config file", (*T, "--config", "missing.toml"), "does not exist"),
    Case("--config that is a directory", (*T, "--config", "cdir"), "is a directory; valid: a TOML file",
         files={"cdir/x.toml": ""}),
    Case("--config that is not TOML", (*T, "--config", "c.toml"), "not valid TOML", files=_cfg("[sac\n")),
    Case("--config with an unknown key", (*T, "--config", "c.toml"), "in [sac]; valid: alpha, batch_size",
         files=_cfg("[sac]\nlearning_rate = 1e-3\n")),
    Case("--config with an unknown section", (*T, "--config", "c.toml"), "valid: sac, eval, env, algo",
         files=_cfg("[optim]\nlr = 1\n")),
    Case("--config value of the wrong type (number)", (*T, "--config", "c.toml"), "sac.lr must be a number",
         files=_cfg('[sac]\nlr = "fast"\n')),
    Case("--config value of the wrong type (list)", (*T, "--config", "c.toml"), "sac.hidden must be a list",
         files=_cfg("[sac]\nhidden = 256\n")),
    Case("--config value of the wrong type (integer)", (*T, "--config", "c.toml"),
         "sac.batch_size must be an integer", files=_cfg("[sac]\nbatch_size = 3.5\n")),
    Case("--config value out of range", (*T, "--config", "c.toml"), "sac.gamma must be in (0, 1]",
         files=_cfg("[sac]\ngamma = 1.5\n")),
    Case("--config with an unknown evaluation split", (*T, "--config", "c.toml"),
         "valid: train, test, stress", files=_cfg('[eval]\nsplits = ["val"]\n')),
    Case("--config listing an evaluation split twice", (*T, "--config", "c.toml"),
         "eval.splits lists ['test'] more than once", files=_cfg('[eval]\nsplits = ["test", "test"]\n')),
    Case("--config with an infinite learning rate", (*T, "--config", "c.toml"),
         "sac.lr must be a finite number, got inf", files=_cfg("[sac]\nlr = inf\n")),
    Case("--config with a NaN algorithm value", (*T, "--config", "c.toml"),
         "algo.high must be a finite number, got nan", files=_cfg("[algo]\nhigh = nan\n")),
    Case("--config scaling bodies of a non-MuJoCo task", (*T, "--config", "c.toml"), "MuJoCo tasks only",
         files=_cfg('[env]\nscaled_bodies = ["torso"]\n')),
    Case("missing sweep file", ("sweep", "run", "none.toml", "--db", "{db}"), "does not exist"),
    Case("sweep with an unknown algorithm", ("sweep", "run", "s.toml", "--db", "{db}"), "valid: dr, bcpo",
         files={"s.toml": SWEEP_OK.replace('"dr"', '"dr", "ppo"')}),
    Case("sweep with an unknown task", ("sweep", "show", "s.toml", "--db", "{db}"), "valid: cartpole",
         files={"s.toml": SWEEP_OK.replace('"cartpole"', '"mars"')}),
    Case("sweep with a duplicate key", ("sweep", "run", "s.toml", "--db", "{db}"), "each key may appear once",
         files={"s.toml": SWEEP_OK + "steps = 200\n"}),
    Case("sweep with negative seeds", ("sweep", "run", "s.toml", "--db", "{db}"), "valid: seeds >= 0",
         files={"s.toml": SWEEP_OK.replace("seeds = 1", "seeds = [-1, 0]")}),
    Case("sweep with a seed count below 1", ("sweep", "run", "s.toml", "--db", "{db}"), "a count >= 1",
         files={"s.toml": SWEEP_OK.replace("seeds = 1", "seeds = -2")}),
    Case("sweep with a billion seeds", ("sweep", "run", "s.toml", "--db", "{db}"),
         "a count >= 1 and <= 1,000",
         files={"s.toml": SWEEP_OK.replace("seeds = 1", "seeds = 1000000000")}),
    Case("sweep with a seed beyond a 32-bit integer", ("sweep", "run", "s.toml", "--db", "{db}"),
         "a list of seeds >= 0 and <= 2,147,483,647",
         files={"s.toml": SWEEP_OK.replace("seeds = 1", "seeds = [4294967296]")}),
    Case("sweep listing a seed twice", ("sweep", "run", "s.toml", "--db", "{db}"), "give each once",
         files={"s.toml": SWEEP_OK.replace("seeds = 1", "seeds = [0, 0]")}),
    Case("sweep with an unknown top-level key", ("sweep", "run", "s.toml", "--db", "{db}"),
         "valid: algos, envs, seeds, steps", files={"s.toml": SWEEP_OK.replace("seeds", "seedz")}),
    Case("sweep without envs", ("sweep", "run", "s.toml", "--db", "{db}"), "missing key(s) ['envs']",
         files={"s.toml": 'algos = ["dr"]\n'}),
    Case("sweep whose algos is not a list", ("sweep", "run", "s.toml", "--db", "{db}"),
         "must be a non-empty list of names", files={"s.toml": SWEEP_OK.replace('["dr"]', '"dr"')}),
    Case("sweep with non-integer steps", ("sweep", "run", "s.toml", "--db", "{db}"),
         "steps must be a positive integer", files={"s.toml": SWEEP_OK.replace("100", '"many"')}),
    Case("sweep with a wrong-typed section value", ("sweep", "run", "s.toml", "--db", "{db}"),
         "eval.episodes must be an integer", files={"s.toml": SWEEP_OK + '[eval]\nepisodes = "all"\n'}),
    Case("kappa range reversed", ("stress", "--kappa", "5.0:0.1", "--db", "{db}"), "need 0 < A < B"),
    Case("kappa range not numbers", ("stress", "--kappa", "a:b", "--db", "{db}"), "expected A:B or A:B:N"),
    Case("kappa grid of 0 points", ("stress", "--kappa", "0.1:5.0:0", "--db", "{db}"), "N = 0 points"),
    Case("kappa grid of 100 million points", ("stress", "--kappa", "0.1:5.0:100000000", "--db", "{db}"),
         "valid: N from 2 to 10,000"),
    Case("a billion rollouts per kappa", ("stress", "--episodes", "1000000000", "--db", "{db}"),
         "--episodes must be >= 1 and <= 10,000"),
    Case("eval of a billion rollouts", ("eval", "--episodes", "1000000000", "--db", "{db}"),
         "--episodes must be >= 1 and <= 10,000"),
    Case("eval grid over the rollout limit", ("eval", "--kappa", "1:2:10000", "--episodes", "1000", "--db",
                                              "{db}"), "valid: at most 100,000"),
    Case("a million stress rollouts", ("stress", "--kappa", "0.1:5.0:10000", "--episodes", "100", "--db",
                                       "{db}"), "valid: at most 100,000"),
    Case("zero rollouts per kappa", ("stress", "--episodes", "0", "--db", "{db}"), "--episodes must be >= 1"),
    Case("unknown evaluation contexts", ("eval", "--contexts", "moon", "--db", "{db}"),
         "valid: train, test, stress"),
    Case("both contexts and a kappa grid", ("eval", "--contexts", "test", "--kappa", "1:2", "--db", "{db}"),
         "not both"),
    Case("eval of a run without a final policy", ("eval", "--run", "1", "--db", "{db}"),
         "only COMPLETED runs have a final policy"),
    Case("eval of an unknown run", ("eval", "--run", "99", "--db", "{db}"), "see `bcpo runs list`"),
    Case("eval of a database that does not exist", ("eval", "--db", "sqlite:///none.db"),
         "pass --db with an existing results database"),
    Case("ablation not chosen", ("ablate", "--db", "{db}"), "valid: --beta"),
    Case("unknown ablation variant", ("ablate", "--beta", "--variant", "huge", "--db", "{db}"),
         "valid: static-0.1"),
    Case("--artifacts inside a file", (*T, "--artifacts", "afile/ckpts"), "valid: a directory path",
         files={"afile": "not a directory"}),
    Case("$BCPO_ARTIFACTS that is a file (sweep run)", ("sweep", "run", "s.toml", "--db", "{db}"),
         "valid: a directory path", files={"s.toml": SWEEP_OK, "afile": "x"},
         env={"BCPO_ARTIFACTS": "afile"}),
    Case("--artifacts that is a file (eval)", ("eval", "--artifacts", "afile", "--db", "{db}"),
         "valid: a directory path", files={"afile": "x"}),
    # -- a missing optional dependency: the extra to install, before anything is written
    Case("PostgreSQL URL without the postgres extra", ("runs", "list", "--db", PG_PW),
         "pip install 'bcpo-cli[postgres]'", hide=("psycopg",)),
    Case("PostgreSQL URL without the postgres extra (train)", (*T[:-1], PG_PW),
         "pip install 'bcpo-cli[postgres]'", hide=("psycopg",)),
    Case("--executor ray without Ray", (*T, "--executor", "ray"), "pip install 'bcpo-cli[ray]'",
         hide=("ray",)),
    Case("bcpo bench without Stable-Baselines3", ("bench",), "pip install 'bcpo-cli[bench]'",
         hide=("stable_baselines3",)),
    # -- outputs: never through a link, never over a file that is not ours (without --force)
    Case("report figure onto a link to the database",
         ("report", "--figure", "eval-curves", "--out", "fig.png", "--db", "{db}"), "pass --force",
         links={"fig.png": "results.db"}),
    Case("report figure over a file that is not a figure",
         ("report", "--figure", "eval-curves", "--out", "fig.png", "--db", "{db}"), "pass --force",
         files={"fig.png": "my notes"}),
    Case("report --all with a linked index.html", ("report", "--all", "--out", "rep", "--db", "{db}"),
         "pass --force", files={"outside.html": "keep"}, links={"rep/index.html": "../outside.html"}),
    Case("report --all over files a report did not write",
         ("report", "--all", "--out", "rep", "--db", "{db}"), "pass --force",
         files={"rep/claims.csv": "mine"}),
    Case("prune --out a dangling link", ("runs", "prune", "--out", "o.db", "--db", "{db}"), "pass --force",
         links={"o.db": "elsewhere/new.db"}, files={"elsewhere/x": ""}),
    Case("prune --out an existing file", ("runs", "prune", "--out", "o.db", "--db", "{db}"), "pass --force",
         files={"o.db": "x"}),
    Case("prune --out the source database with --force",
         ("runs", "prune", "--out", "results.db", "--db", "{db}", "--force"), "is the source database"),
    Case("prune --exclude-tag without a value",
         ("runs", "prune", "--out", "o.db", "--db", "{db}", "--exclude-tag", "arm"), "KEY=VALUE"),
    Case("prune --exclude-tag that no run carries (a typo would keep the arm)",
         ("runs", "prune", "--out", "o.db", "--db", "{db}", "--exclude-tag", "arm=typo"),
         "no run carries it"),
    # -- results that would be lost
    Case("in-memory database for a command that writes", (*T[:-1], "sqlite://"), "in-memory database"),
    Case("in-memory database (eval)", ("eval", "--db", "sqlite://"), "in-memory database"),
    Case("mistyped database path (runs list)", ("runs", "list", "--db", "typo.db"), "does not exist"),
    Case("mistyped database path (runs show)", ("runs", "show", "1", "--db", "typo.db"), "does not exist"),
    Case("mistyped database path (sweep show)", ("sweep", "show", "s.toml", "--db", "typo.db"),
         "does not exist", files={"s.toml": SWEEP_OK}),
    Case("cost estimate on zero cores",
         ("sweep", "show", "s.toml", "--estimate", "--cores", "0", "--db", "{db}"),
         "--cores must be >= 1 and <= 1,000,000", files={"s.toml": SWEEP_OK}),
    Case("cost estimate for an unknown executor",
         ("sweep", "show", "s.toml", "--estimate", "--executor", "slurm", "--db", "{db}"),
         "valid: local, ray", files={"s.toml": SWEEP_OK}),
    Case("sweep with a task file that has a misspelled body", ("sweep", "show", "s.toml", "--db", "{db}"),
         "unknown bodies ['torsoo']", files={"s.toml": SWEEP_OK.replace('"cartpole"', '"t.toml"'),
                                           "t.toml": HOPPER + '[[targets]]\nkind = "body_mass"\n'
                                                     'names = ["torsoo"]\n'}),
    Case("report --env naming no task", ("report", "--table", "testing", "--env", "mars", "--db", "{db}"),
         "valid: cartpole, hopper"),
    Case("mistyped database path (report)", ("report", "--table", "testing", "--db", "typo.db"),
         "no database at"),
    Case("mistyped database path (prune)", ("runs", "prune", "--out", "o.db", "--db", "typo.db"),
         "no database at"),
    # -- the memory and work a run implies, checked before anything is written
    Case("task file whose networks do not fit in memory", (*T[:4], "t.toml", *T[5:]),
         "would need about", files={"t.toml": 'name = "huge"\n' + HOPPER + TORSO
                                    + "[sizes]\nhidden = [65536, 65536]\n"}),
    Case("replay buffer that does not fit in memory (dry run too)",
         ("train", "--algo", "dr", "--env", "humanoid", "--steps", "100000000", "--config", "c.toml",
          "--dry-run", "--db", "{db}"), "replay buffer of 100,000,000",
         files={"c.toml": "[sac]\nbuffer_size = 100000000\n"}),
    Case("a run of a million core-hours", ("train", "--algo", "bcpo", "--env", "hopper", "--steps",
                                           "100000000", "--config", "c.toml", "--db", "{db}"),
         "more than the limit of 1,000,000 a run",
         files={"c.toml": "[sac]\nupdates_per_step = 1000\n[algo]\nenc_ratio = 1000\n"}),
    Case("config number beyond any setting's range", (*T, "--config", "c.toml"),
         "must be a number of magnitude <= 1,000,000", files={"c.toml": "[sac]\nlr = 1e300\n"}),
    # -- a database that is not bcpo's, or not this version's: refused before anything touches it
    *[Case(f"foreign SQLite file ({' '.join(a[:2])}{' --dry-run' * ('--dry-run' in a)})", a,
           "is not a bcpo database", db="foreign")
      for a in (("runs", "list", "--db", "{db}"), ("runs", "tag", "1", "--set", "k=v", "--db", "{db}"),
                ("eval", "--run", "1", "--db", "{db}"), ("train", *T[1:]),
                ("train", *T[1:], "--dry-run"), ("report", "--table", "testing", "--db", "{db}"))],
    *[Case(f"0-byte file ({' '.join(a[:2])})", a, "holds no bcpo results", db="empty")
      for a in (("runs", "list", "--db", "{db}"), ("runs", "show", "1", "--db", "{db}"),
                ("runs", "tag", "1", "--set", "k=v", "--db", "{db}"), ("eval", "--run", "1", "--db", "{db}"),
                ("stress", "--run", "1", "--db", "{db}"), ("runs", "upgrade", "--db", "{db}"))],
    *[Case(f"database of an older schema ({' '.join(a[:2])})", a, "bcpo runs upgrade --db", db="older")
      for a in (("runs", "list", "--db", "{db}"), ("runs", "tag", "1", "--set", "k=v", "--db", "{db}"),
                ("eval", "--run", "1", "--db", "{db}"), ("train", *T[1:]),
                ("runs", "show", "1", "--db", "{db}"))],
    *[Case(f"newer schema ({' '.join(a[:2])})", a, "upgrade bcpo-cli", db="newer")
      for a in (("report", "--table", "testing", "--db", "{db}"), ("eval", "--run", "1", "--db", "{db}"),
                ("runs", "prune", "--out", "o.db", "--db", "{db}"),
                ("runs", "tag", "1", "--set", "k=v", "--db", "{db}"))],
    # -- a password never shown
    Case("password URL of a server that is not running (runs show)", ("runs", "show", "1", "--db", PG_PW),
         "me:***@"),
]


def _make_db(kind: str, path: Path) -> None:
    """A real store with one run in it, then damaged as ``kind`` says."""
    if kind == "corrupt":
        path.write_bytes(b"this is not a database\x00" * 100)
        return
    if kind == "empty":  # `touch results.db`, or a file made by mktemp
        path.write_bytes(b"")
        return
    if kind == "foreign":  # another program's SQLite file
        con = sqlite3.connect(path)
        con.execute("CREATE TABLE notes (id INTEGER PRIMARY KEY, body TEXT)")
        con.execute("INSERT INTO notes (body) VALUES ('mine')")
        con.commit()
        con.close()
        return
    if kind == "older":  # written by a bcpo-cli before 0004_run_attempt
        from sqlalchemy import create_engine, text

        from bcpo_cli.store import migrations

        eng = create_engine(f"sqlite:///{path}")
        with eng.begin() as c:
            migrations.migrate(c, stop_before="0004_run_attempt")
            c.execute(text("INSERT INTO runs (config_hash, algo, env, seed, status, steps, steps_done, "
                           "config_json, created_at) VALUES ('0123456789abcdef', 'dr', 'cartpole', 0, "
                           "'COMPLETED', 100, 100, '{}', '2026-01-01 00:00:00')"))
        eng.dispose()
        return
    store = ResultStore(f"sqlite:///{path}")
    store.create_run(config_hash="0123456789abcdef", algo="dr", env="cartpole", seed=0, steps=100,
                     config={"algo": "dr"}, params={"algo": "dr"}, provenance={"host": "h"})
    store.close()
    if kind == "newer":
        con = sqlite3.connect(path)
        con.execute("INSERT INTO schema_migrations VALUES ('9999_future', '2030-01-01')")
        con.commit()
        con.close()
    if kind == "readonly":
        path.chmod(0o444)
    if kind == "truncated":  # a copy cut short (a full disk, an interrupted transfer): pages missing
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _digest(d: Path) -> dict[str, str]:
    """Every entry under ``d``: a file's bytes, a link's target (dangling ones too), a directory."""
    def one(p: Path) -> str:
        if p.is_symlink():
            return "-> " + os.readlink(p)
        return hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir"
    return {str(p.relative_to(d)): one(p) for p in sorted(d.rglob("*"))
            if not p.name.endswith(("-wal", "-shm"))}


def run_case(case: Case, tmp: Path) -> tuple[int, str, bool]:
    """(exit code, message, whether every file is byte-identical afterwards)."""
    db = tmp / "results.db"
    _make_db(case.db, db)
    for name, text in case.files.items():
        (tmp / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp / name).write_text(text)
    for name, target in case.links.items():
        (tmp / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp / name).symlink_to(target)
    before = _digest(tmp)
    args = [a.replace("{db}", f"sqlite:///{db}") for a in case.args]
    old_cwd, old_env = os.getcwd(), dict(os.environ)
    hidden = {m: sys.modules.get(m) for m in case.hide}
    os.chdir(tmp)
    os.environ.update(case.env)
    sys.modules.update(dict.fromkeys(case.hide))  # None: `import m` raises ImportError, find_spec is None
    try:
        r = CliRunner().invoke(app, args, catch_exceptions=False)
    finally:
        for m, mod in hidden.items():
            if mod is None:
                sys.modules.pop(m, None)
            else:
                sys.modules[m] = mod
        os.chdir(old_cwd)
        os.environ.clear()
        os.environ.update(old_env)
    msg = " ".join(r.output.split()).replace(str(tmp) + "/", "").replace(str(tmp), ".")
    return r.exit_code, msg, _digest(tmp) == before


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_bad_input_exits_2_names_what_is_valid_and_changes_nothing(case, tmp_path, monkeypatch):
    for module in case.needs:
        pytest.importorskip(module, reason=f"needs {module} (an optional extra)")
    monkeypatch.delenv("BCPO_DB", raising=False)
    monkeypatch.delenv("BCPO_ARTIFACTS", raising=False)
    code, msg, same = run_case(case, tmp_path)
    assert code == 2, msg
    assert msg.startswith("Error:") and case.needle in msg, msg
    assert "s3cret" not in msg
    assert same, "a file changed"


def test_at_least_30_cases_all_documented():
    doc = DOC.read_text()
    assert len(CASES) >= 30
    missing = [c.name for c in CASES if f"| {c.name} |" not in doc]
    assert not missing, f"add to docs/bad-input.md (python tests/test_bad_input.py): {missing}"


def _table(tmp_root: Path) -> str:
    rows = ["| case | command | exit | message |", "|---|---|---|---|"]
    for i, c in enumerate(CASES):
        d = tmp_root / str(i)
        d.mkdir()
        code, msg, _ = run_case(c, d)
        cmd = "bcpo " + " ".join(a.replace("{db}", "DB") for a in c.args)
        rows.append(f"| {c.name} | `{cmd}` | {code} | {msg.removeprefix('Error: ').replace('|', '/')} |")
    return "\n".join(rows)


if __name__ == "__main__":
    import tempfile

    with tempfile.TemporaryDirectory() as t:
        sys.stdout.write(_table(Path(t)) + "\n")


@pytest.fixture(scope="module")
def one_run_db(tmp_path_factory):
    """A database holding one COMPLETED DR CartPole run (300 steps), made once for the module's tests."""
    from bcpo_cli import training
    from bcpo_cli.experiment import make_run_config
    from conftest import tiny_overrides

    d = tmp_path_factory.mktemp("one-run")
    url = f"sqlite:///{d / 'results.db'}"
    res = training.run(make_run_config("dr", "cartpole", 0, 300, tiny_overrides()), url,
                       artifacts=d / "artifacts")
    assert res.status == "COMPLETED"
    return d / "results.db"


@pytest.mark.parametrize("args, needle", [
    (["train", "--algo", "dr", "--env", "cartpole", "--tag", "code_history=x"], "cannot be set or removed"),
    (["train", "--algo", "dr", "--env", "cartpole", "--tag", "k" * 65 + "=v"], "at most 64"),
    (["train", "--algo", "dr", "--env", "cartpole", "--tag", "k=" + "v" * 256], "at most 255"),
    (["runs", "tag", "1", "--set", "k" * 100 + "=v"], "at most 64"),
    (["runs", "tag", "1", "--set", "k=" + "v" * 300], "at most 255"),
    (["runs", "tag", "1", "--remove", "code_history"], "cannot be set or removed"),
    (["train", "--algo", "dr", "--env", "long.toml"], "at most 32"),
])
def test_tags_and_names_the_store_cannot_hold_alike_on_every_backend(tmp_path, monkeypatch, one_run_db,
                                                                     args, needle):
    """Limits checked before writing, the same on SQLite (which stores any length) and PostgreSQL (which
    refused with a raw DataError and left a QUEUED run): tag keys 64, values 255, task names 32; tags the
    trainer owns (code_history: a run given one by hand failed with an IndexError) are refused."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("BCPO_DB", raising=False)
    shutil.copy(one_run_db, tmp_path / "results.db")
    url = f"sqlite:///{tmp_path / 'results.db'}"
    (tmp_path / "long.toml").write_text(f'name = "{"n" * 40}"\ngym_id = "Hopper-v5"\n[[targets]]\n'
                                        'kind = "body_mass"\nnames = ["torso"]\n')
    before = (tmp_path / "results.db").read_bytes()
    r = CliRunner().invoke(app, [*args, "--db", url])
    assert r.exit_code == 2 and needle in " ".join(r.output.split()), r.output
    assert (tmp_path / "results.db").read_bytes() == before


@pytest.mark.parametrize("kind", ["fifo", "loop", "huge"])
@pytest.mark.parametrize("where", ["config", "task", "sweep"])
def test_only_regular_files_are_read_as_config_task_or_sweep_files(tmp_path, monkeypatch, kind, where):
    """A FIFO as --config, a task file or a sweep file blocked the read forever; a link loop was a raw
    OSError; a file of any size was read whole.  Each is one line, exit 2, nothing written."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("BCPO_DB", raising=False)
    f = tmp_path / "f.toml"
    if kind == "fifo":
        os.mkfifo(f)
    elif kind == "loop":
        (tmp_path / "g.toml").symlink_to(f)
        f.symlink_to(tmp_path / "g.toml")
    else:
        f.write_text("# " + "x" * (2 << 20) + "\n")
    args = {"config": ["train", "--algo", "dr", "--env", "cartpole", "--config", "f.toml"],
            "task": ["train", "--algo", "dr", "--env", "f.toml"],
            "sweep": ["sweep", "run", "f.toml"]}[where]
    before = sorted(p.name for p in tmp_path.iterdir())
    r = CliRunner().invoke(app, [*args, "--dry-run"])
    text = " ".join(r.output.split())
    want = {"fifo": "not a regular file", "loop": "cannot be read", "huge": "at most 1,048,576"}[kind]
    assert r.exit_code == 2 and want in text, r.output
    assert sorted(p.name for p in tmp_path.iterdir()) == before
