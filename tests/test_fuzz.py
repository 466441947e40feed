"""Property-based fuzzing of what users type (docs/bad-input.md's invariants): generated config, task and
sweep files, database URLs and command-line options must end in a clean result or a one-line input error,
never a raw exception (invariant 1), never print a password (3), and never start work beyond the stated
limits (7).  A few hundred examples run by default; ``-m slow`` runs thousands.  Failing examples that
Hypothesis found are kept below as ``@example`` regression cases."""

from __future__ import annotations

import dataclasses
import string
from pathlib import Path

import pytest
import tomllib
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from bcpo_cli.algos import ALGOS
from bcpo_cli.cli import app
from bcpo_cli.config import ConfigError, EnvConfig, EvalConfig, SACConfig
from bcpo_cli.envs import TaskError
from bcpo_cli.envs.tasks import load_task_file
from bcpo_cli.experiment import load_sweep, make_run_config
from bcpo_cli.store import StoreURLError, redact, scrub, validate_url

FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                        HealthCheck.function_scoped_fixture])
SLOW = settings(max_examples=1_250, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                          HealthCheck.function_scoped_fixture])

# -- values a user might type ----------------------------------------------------------------------------
MARKUP = st.sampled_from(["[/x]", "[v2]", "[bold]b[/bold]", ":smile:", "%", "_", "*", "@", "\x00"])
TEXT = st.one_of(st.text(max_size=12), MARKUP, st.text(alphabet=string.printable, max_size=40))
NUMBER = st.one_of(
    st.integers(min_value=-(10**30), max_value=10**30), st.integers(min_value=-3, max_value=600),
    # no subnormals: training sets flush-to-zero for the process (torch.set_flush_denormal), and then
    # Hypothesis refuses to generate them
    st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=False),
    st.sampled_from([0, 1, -1, 2**31, 2**63, 10**400]),
)
SCALAR = st.one_of(NUMBER, st.booleans(), TEXT)
VALUE = st.one_of(SCALAR, st.lists(SCALAR, max_size=4))


def _fields(cls) -> list[str]:
    return [f.name for f in dataclasses.fields(cls)]


ALGO_KEYS = sorted({f for a in ALGOS.values() if a.config_cls for f in _fields(a.config_cls)})
SECTIONS = {"sac": _fields(SACConfig), "eval": _fields(EvalConfig), "env": _fields(EnvConfig),
            "algo": ALGO_KEYS}


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if v != v else ("inf" if v > 0 else "-inf") if v in (float("inf"), float("-inf")) \
            else repr(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return '"' + str(v).replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") \
        .replace("\x00", "\\u0000") + '"'


def sections(keys: dict[str, list[str]]):
    """A TOML document of tables whose keys are mostly real ones (and sometimes not), with any value."""
    key = lambda names: st.one_of(st.sampled_from(names), st.text(string.ascii_lowercase + "_", min_size=1,  # noqa: E731
                                                                      max_size=8))
    table = lambda names: st.dictionaries(key(names), VALUE, max_size=4)  # noqa: E731
    return st.fixed_dictionaries({}, optional={s: table(names) for s, names in keys.items()})


def render(doc: dict) -> str:
    lines = []
    for k, v in doc.items():
        if not isinstance(v, dict):
            lines.append(f"{k} = {_toml_value(v)}")
    for k, v in doc.items():
        if isinstance(v, dict):
            lines.append(f"[{k}]")
            lines += [f'"{kk}" = {_toml_value(vv)}' for kk, vv in v.items()]
    return "\n".join(lines) + "\n"


def _parses(text: str) -> bool:
    try:
        tomllib.loads(text)
        return True
    except tomllib.TOMLDecodeError:
        return False


def _one_line(e: Exception) -> None:
    msg = str(e)
    assert msg and "\n" not in msg.strip() and "Traceback" not in msg, msg


# -- the parsers -----------------------------------------------------------------------------------------
def check_config(doc: dict, algo: str, tmp: Path) -> None:
    """A config file: ConfigError (one line) or a valid run config within the stated limits."""
    from bcpo_cli.config import load_overrides

    p = tmp / "c.toml"
    p.write_text(render(doc))
    try:
        ov = load_overrides(p)
        cfg = make_run_config(algo, "cartpole", 0, 1000, ov)
    except (ConfigError, TaskError) as e:
        _one_line(e)
        return
    assert 1 <= cfg.eval.episodes <= 10_000 and 1 <= cfg.sac.batch_size <= 65_536
    assert all(0 < h <= 65_536 for h in cfg.sac.hidden)


def check_task(doc: dict, tmp: Path) -> None:
    p = tmp / "t.toml"
    p.write_text(render(doc))
    try:
        spec = load_task_file(p)
    except TaskError as e:
        _one_line(e)
        return
    assert spec.name and len(spec.name) <= 32 and ":" not in (spec.gym_id or "")


def check_sweep(doc: dict, tmp: Path) -> None:
    p = tmp / "s.toml"
    p.write_text(render(doc))
    try:
        sweep = load_sweep(p)
    except (ConfigError, TaskError) as e:
        _one_line(e)
        return
    assert len(sweep.configs()) <= 10_000


TASK_DOC = st.fixed_dictionaries(
    {"name": st.one_of(st.sampled_from(["t", "my-task", "hopper", "x" * 40]), TEXT),
     "gym_id": st.one_of(st.sampled_from(["Hopper-v5", "evilmod:Hopper-v5", "Nope-v5", ""]), TEXT)},
    optional={"max_episode_steps": NUMBER,
              "contexts": st.dictionaries(st.sampled_from(["train", "discrete", "test", "stress", "x"]),
                                          st.lists(NUMBER, max_size=4), max_size=4)},
)
SWEEP_DOC = st.fixed_dictionaries(
    {"algos": st.one_of(st.lists(st.sampled_from([*ALGOS, "nope", ""]), max_size=3), VALUE),
     "envs": st.one_of(st.lists(st.sampled_from(["cartpole", "mars", "t.toml", ""]), max_size=2), VALUE)},
    optional={"seeds": NUMBER, "steps": NUMBER, "seed_start": NUMBER, "sac": st.dictionaries(
        st.sampled_from(_fields(SACConfig)), VALUE, max_size=3)},
)


@FAST
@given(doc=sections(SECTIONS), algo=st.sampled_from(sorted(ALGOS)))
@example(doc={"sac": {"lr": float("inf")}}, algo="dr")
@example(doc={"sac": {"batch_size": 10**40}}, algo="dr")
@example(doc={"algo": {"snapshots": [0.5, 0.5]}}, algo="bcpo")
@example(doc={"sac": {"buffer_size": float("inf")}}, algo="bcpo")  # found: a raw OverflowError
@example(doc={"sac": {"gamma": 10**400}}, algo="bcpo")  # found: int too large to convert to float
def test_config_files(tmp_path, doc, algo):
    check_config(doc, algo, tmp_path)


@FAST
@given(doc=TASK_DOC)
@example(doc={"name": "x" * 40, "gym_id": "Hopper-v5"})
@example(doc={"name": "t", "gym_id": "evilmod:Hopper-v5"})
def test_task_files(tmp_path, doc):
    check_task(doc, tmp_path)


@FAST
@given(doc=SWEEP_DOC)
@example(doc={"algos": ["dr"], "envs": ["cartpole"], "steps": 10**400})
@example(doc={"algos": ["dr"], "envs": ["cartpole"], "seeds": float("nan")})
def test_sweep_files(tmp_path, doc):
    check_sweep(doc, tmp_path)


# -- URLs: never a password shown ------------------------------------------------------------------------
# Every password carries "Z7q", so a hit in a message is the password, not a word that contains it ("data"
# in "database"); around it any character a password may hold, URL-reserved ones included.
PASSWORD = st.builds(lambda a, b: a + "Z7q" + b, *[st.text(
    alphabet=string.ascii_letters + string.digits + "@:/?#%&=[]!$'()*+,;~.-_", max_size=8)] * 2)
URL_FORM = st.sampled_from([
    "postgresql+psycopg://me:{pw}@h/db", "postgresql+psycopg://me:{pw}@h:{port}/db",
    "postgresql+psycopg://h/db?user=me&password={pw}", "postgresql+psycopg://h:{port}/db?password={pw}",
    "sqlite://me:{pw}@/", "mysql://me:{pw}@[::1/db", "postgresql+psycopg://me:{pw}@x@h/db",
])


def check_url(form: str, pw: str, port: str) -> None:
    """However the password is written, ``redact`` never shows it; where the URL is well formed (the
    driver would get exactly that password), a message quoting the URL and the password is scrubbed of
    it; an ill-formed one is refused (exit 2) without showing it."""
    from sqlalchemy.engine import make_url

    url = form.format(pw=pw, port=port)
    shown = redact(url)
    assert pw not in shown, shown
    try:
        u = make_url(url)
        given = u.password if u.password is not None else u.query.get("password")
    except (ValueError, Exception):
        given = None
    if given == pw:
        assert pw not in scrub(f"error at {url}: login {pw} refused", url)
    try:
        validate_url(url)
    except StoreURLError as e:
        _one_line(e)
        assert pw not in str(e), str(e)


@FAST
@given(form=URL_FORM, pw=PASSWORD, port=st.one_of(st.sampled_from(["5432", "99999", "x", ""]), TEXT))
@example(form="postgresql+psycopg://h:{port}/db?password={pw}", pw="hunter2", port="notaport")
@example(form="postgresql+psycopg://me:{pw}@x@h/db", pw="s3cret", port="")
@example(form="postgresql+psycopg://h:{port}/db?password={pw}", pw="@000", port="5432")  # found: shown
@example(form="postgresql+psycopg://h/db?user=me&password={pw}", pw="&000", port="5432")
def test_urls(form, pw, port):
    check_url(form, pw, port)


# -- the CLI's options (through the real command, --dry-run: nothing may be written) ----------------------
OPTION_INT = st.one_of(st.integers(min_value=-5, max_value=5), st.sampled_from(
    ["0", "-1", "1e3", "nan", "99999999999999999999999", "1_000", "٣", ""]), st.integers().map(str))


def check_cli(steps, seeds, seed_start, tag, tmp: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp)
    monkeypatch.delenv("BCPO_DB", raising=False)
    args = ["train", "--algo", "dr", "--env", "cartpole", "--dry-run", "--steps", str(steps),
            "--seeds", str(seeds), "--seed-start", str(seed_start), "--tag", tag]
    r = CliRunner().invoke(app, args)
    assert r.exit_code in (0, 2), (args, r.output)
    assert r.exception is None or isinstance(r.exception, SystemExit), (args, repr(r.exception))
    assert not (tmp / "results.db").exists() or r.exit_code == 0
    if r.exit_code == 2:
        assert "Traceback" not in r.output


@FAST
@given(steps=OPTION_INT, seeds=OPTION_INT, seed_start=OPTION_INT,
       tag=st.one_of(st.just("a=b"), st.builds(lambda k, v: f"{k}={v}", TEXT, TEXT), TEXT))
@example(steps="1000", seeds="1", seed_start="99999999999999999999999", tag="a=b")
@example(steps="1000", seeds="1", seed_start="0", tag="code_history=x")
@example(steps="1000", seeds="1", seed_start="0", tag="k=[/x]")
def test_train_options(tmp_path, monkeypatch, steps, seeds, seed_start, tag):
    check_cli(steps, seeds, seed_start, tag, tmp_path, monkeypatch)


# -- thousands behind `slow` ------------------------------------------------------------------------------
@pytest.mark.slow
@SLOW
@given(doc=sections(SECTIONS), algo=st.sampled_from(sorted(ALGOS)))
def test_config_files_many(tmp_path, doc, algo):
    check_config(doc, algo, tmp_path)


@pytest.mark.slow
@SLOW
@given(doc=TASK_DOC)
def test_task_files_many(tmp_path, doc):
    check_task(doc, tmp_path)


@pytest.mark.slow
@SLOW
@given(doc=SWEEP_DOC)
def test_sweep_files_many(tmp_path, doc):
    check_sweep(doc, tmp_path)


@pytest.mark.slow
@SLOW
@given(form=URL_FORM, pw=PASSWORD, port=st.one_of(st.sampled_from(["5432", "99999", "x", ""]), TEXT))
def test_urls_many(form, pw, port):
    check_url(form, pw, port)


@pytest.mark.slow
@settings(SLOW, max_examples=300)
@given(steps=OPTION_INT, seeds=OPTION_INT, seed_start=OPTION_INT,
       tag=st.one_of(st.just("a=b"), st.builds(lambda k, v: f"{k}={v}", TEXT, TEXT), TEXT))
def test_train_options_many(tmp_path, monkeypatch, steps, seeds, seed_start, tag):
    check_cli(steps, seeds, seed_start, tag, tmp_path, monkeypatch)
