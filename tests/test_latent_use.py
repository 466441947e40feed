"""The latent-use test: ``bcpo eval --latent shuffle|prior|zero`` rolls a coded policy out with its code
replaced (``evaluation.LatentSwap``), on the plain evaluation's own contexts and seeds, stored as
``<label>@<mode>`` beside (never over) the run's rows."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from bcpo_cli import training
from bcpo_cli.cli import app
from bcpo_cli.config import ConfigError
from bcpo_cli.evaluation import EvalEnvs, LatentSwap, evaluate, half_shift_donors
from bcpo_cli.experiment import make_run_config
from bcpo_cli.posthoc import EvalPlan
from bcpo_cli.store import ResultStore
from conftest import tiny_overrides

runner = CliRunner()


def _invoke(*args: str):
    r = runner.invoke(app, list(args), catch_exceptions=False)
    r.text = " ".join(r.output.split())
    return r


def test_half_shift_donors_known_answers():
    assert half_shift_donors(np.array([0.5, 1.0, 1.5, 2.0])).tolist() == [2, 3, 0, 1]
    # unsorted: in kappa order 0.5 (1), 1.0 (3), 1.5 (2), 2.0 (0), each takes the one two places on
    assert half_shift_donors(np.array([2.0, 0.5, 1.5, 1.0])).tolist() == [3, 2, 1, 0]
    assert half_shift_donors(np.array([1.0, 2.0, 3.0])).tolist() == [1, 2, 0]
    k = np.linspace(0.5, 2.5, 50)
    d = half_shift_donors(k)
    assert sorted(d.tolist()) == list(range(50)) and np.all(k[d] != k)
    assert np.allclose(np.abs(k[d] - k)[:25], 25 * (k[1] - k[0]))


class Recorder:
    """A coded agent whose code is its observation's first entry and whose action is 0: it records the
    codes it is handed, one list per step."""

    window = 10
    code_dim = 1

    def __init__(self):
        self.seen: list[torch.Tensor] = []

    def code(self, obs, window):
        return obs[:, :1].clone()

    def act_on_code(self, obs, code, deterministic):
        self.seen.append(code.clone())
        return torch.zeros(len(obs), 1)

    def act(self, obs, window, deterministic):
        return self.act_on_code(obs, self.code(obs, window), deterministic)


@pytest.mark.parametrize("mode", ["shuffle", "prior", "zero", None])
def test_each_mode_hands_the_policy_the_code_it_names(mode):
    kappas = np.array([0.5, 1.0, 1.5, 2.0])
    pool = EvalEnvs("cartpole", None, 20)
    plain, swapped = Recorder(), Recorder()
    a = evaluate(plain, pool, kappas, 3, "test", torch.device("cpu"))
    b = evaluate(swapped, pool, kappas, 3, "test", torch.device("cpu"), latent=mode)
    own = plain.seen[0][:, 0]  # step 0: each rollout's own first observation (same seeds in both)
    first = swapped.seen[0][:, 0]
    if mode is None:
        assert torch.equal(first, own)
    elif mode == "shuffle":
        assert torch.equal(first, own[torch.as_tensor(half_shift_donors(kappas))])
    elif mode == "zero":
        assert torch.equal(first, torch.zeros(4))
    else:
        swap = LatentSwap("prior", kappas, 1, 3, "test", torch.device("cpu"))
        assert torch.equal(first, swap.prior[:, 0]) and torch.equal(swapped.seen[5][:, 0], first)
    assert [r.kappa for r in a] == [r.kappa for r in b] == kappas.tolist()


def test_prior_draws_depend_on_seed_and_split_only():
    k = np.linspace(0.5, 2.5, 6)
    p = lambda seed, split: LatentSwap("prior", k, 3, seed, split, torch.device("cpu")).prior  # noqa: E731
    assert torch.equal(p(0, "test"), p(0, "test"))
    assert not torch.equal(p(0, "test"), p(1, "test")) and not torch.equal(p(0, "test"), p(0, "train"))


@pytest.mark.parametrize("kw, needle", [
    ({"latent": "moon"}, "valid: shuffle, prior, zero"),
    ({"latent": "shuffle", "episodes": 1}, "at least 2 rollouts"),
    ({"latent": "shuffle", "label": "abcdefghijkl"}, "over 16 characters"),
])
def test_bad_latent_plans_are_refused(kw, needle):
    args = {"label": "test", "contexts": "test", **kw}
    with pytest.raises(ConfigError, match=needle):
        EvalPlan(**args)


@pytest.fixture()
def bcpo_run(db_url):
    over = {**tiny_overrides(), "algo": {"enc_ratio": 2.0, "n_pretrain": 50}}
    cfg = make_run_config("bcpo", "cartpole", 0, 300, over)
    res = training.run(cfg, db_url)
    assert res.status == "COMPLETED"
    return cfg, res.run_id


def test_eval_latent_stores_beside_the_runs_rows_on_the_same_contexts(db_url, bcpo_run):
    cfg, rid = bcpo_run
    store = ResultStore(db_url)
    own = [e for e in store.evaluations(rid)]
    for mode in ("shuffle", "prior", "zero"):
        r = _invoke("eval", "--db", db_url, "--contexts", "test", "--episodes", "2", "--latent", mode)
        assert r.exit_code == 0, r.output
        assert f"test@{mode}" in r.text
    rows = store.evaluations(rid)
    assert [e for e in rows if "@" not in e["split"]] == own  # the run's own rows untouched
    test_k = [e["kappa"] for e in own if e["split"] == "test" and e["step"] == cfg.steps]
    for mode in ("shuffle", "prior", "zero"):
        got = [e for e in rows if e["split"] == f"test@{mode}"]
        assert [e["kappa"] for e in got] == test_k and {e["step"] for e in got} == {cfg.steps}
        assert [s for s, _ in store.metric_series(rid, f"eval/test@{mode}_return")] == [cfg.steps]
    r = _invoke("eval", "--db", db_url, "--contexts", "test", "--episodes", "2", "--latent", "zero")
    assert "skipping 1 run(s)" in r.output  # resumable like any post-hoc evaluation
    r = _invoke("stress", "--db", db_url, "--kappa", "0.5:2.5:3", "--episodes", "1", "--latent", "shuffle")
    assert r.exit_code == 0, r.output
    assert len([e for e in store.evaluations(rid) if e["split"] == "stress@shuffle"]) == 3


def test_eval_latent_on_an_algorithm_without_a_code_exits_2(db_url):
    cfg = make_run_config("dr", "cartpole", 0, 300, tiny_overrides())
    assert training.run(cfg, db_url).status == "COMPLETED"
    before = ResultStore(db_url).evaluations(1)
    r = _invoke("eval", "--db", db_url, "--latent", "shuffle")
    assert r.exit_code == 2 and "no code to replace" in r.text and "bcpo, mse, pearl" in r.text
    assert ResultStore(db_url).evaluations(1) == before


def test_the_reports_latent_modes_are_the_evaluations():
    """reports.claims keeps its own copy of the modes (reports import no torch/gym code): kept equal."""
    from bcpo_cli.evaluation import LATENT_MODES
    from bcpo_cli.reports import claims

    assert claims.LATENT_MODES == LATENT_MODES
