"""Reading the result store into tidy DataFrames (the only place reports touch SQL).

Reports read only the store (docs/schema.md), so a database copied from another machine renders the same.
They never write to it: the store is opened without migrating, and a store that predates the ``tags``
table (migration 0002) simply has no tags.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

import pandas as pd
from sqlalchemy import inspect, select

from ..ablation import ARM_KEY, TAG_KEY, is_main_run
from ..store import ResultStore
from ..store.models import Evaluation, Metric, Param, Run, Tag

PAPER_ALGOS: tuple[str, ...] = ("bcpo", "dr", "rr", "space", "spdrl", "mse", "obsaug", "pearl", "sac")
"""Row order of Tables 2 and 6 (BCPO first, then the seven baselines as in Sec. 7.1), SAC last."""
ALGO_LABELS: dict[str, str] = {
    "bcpo": "BCPO (ours)", "dr": "DR", "rr": "RR", "space": "SPaCE", "spdrl": "SPDRL", "mse": "MSE",
    "obsaug": "ObsAug", "pearl": "PEARL", "sac": "SAC (κ=1)",
}
PAPER_ENVS: tuple[str, ...] = ("cartpole", "hopper", "walker2d", "halfcheetah", "ant", "humanoid")
ENV_LABELS: dict[str, str] = {
    "cartpole": "CartPole", "hopper": "Hopper", "walker2d": "Walker", "halfcheetah": "Cheetah",
    "ant": "Ant", "humanoid": "Humanoid", "pendulum": "Pendulum",
}


REPORT_METRICS: tuple[str, ...] = (
    "eval/train_return", "eval/test_return",  # Tables 2/6, sample efficiency, Figs. 3/4/6/8, claims
    "eval/test@shuffle_return", "eval/test@prior_return", "eval/test@zero_return",  # the latent-use claim
    "ib/beta",  # Fig. 6a
    "ib/nce_running", "ib/nce_eval", "ib/log_n",  # the Î_NCE / probe claim
    "ib/probe_acc%",  # the probe claim; diagnostics.replay_gap (by age fifth and by context)
    "ib/recent_share_%", "time/encoder_share",  # diagnostics: replay gap, encoder-ratio study
    "time/sps",  # diagnostics.run_costs: measured training rate and hours
    "train/episode_return",  # the warm-up's uniform-random episodes: docs/results.md's "no learning" floor
    "curriculum/%",  # diagnostics.spdrl_alpha, and every curriculum trace for readers to check
    "latent/%",  # Fig. 7, the cluster claim
)
"""Every metric key a report reads (SQL LIKE patterns).  ``metric_frame`` refuses any other key, so a
report that starts reading a new key must add it here, and ``bcpo runs prune`` (which keeps only these)
stays in step with the reports."""
REPORT_SPLITS: tuple[str, ...] = ("stress", "stress2d")
"""The evaluation-row splits a report reads (Fig. 5, the stress claim, and the 2-D stress grid of a task
with dims); the others are summarised by the ``eval/{split}_return`` metrics."""


def _reported(key: str, like: bool) -> bool:
    """Whether ``key`` (a LIKE pattern when ``like``) is covered by REPORT_METRICS."""
    import fnmatch

    glob = key.replace("%", "*").replace("_", "?") if like else key
    pats = [p.replace("%", "*").replace("_", "?") for p in REPORT_METRICS]
    return any(fnmatch.fnmatchcase(glob, p) or glob == p for p in pats)


class NoData(LookupError):
    """The store holds nothing a report can be made of (message says what is missing and how to get it)."""


@dataclass(frozen=True)
class Selection:
    """The report filters: ``--algo``, ``--env``, ``--tag``, ``--arm``, ``--precision``.

    Without ``tag`` only main runs count (``ablation.is_main_run``: β-ablation variants other than the
    default schedule and comparison arms are left out); with a tag, exactly the runs carrying it.
    ``arm`` (``--arm``): the runs tagged ``arm=<arm>`` replace the main runs of each (algorithm, task)
    they cover, every other main run stays: an arm compared against the same baselines."""

    algo: str | None = None
    env: str | None = None
    tag: str | None = None
    arm: str | None = None
    precision: str = "fp32"
    """``--precision``: only runs of this precision (``config.PRECISIONS``; a run stored before the
    setting is fp32), so that no cell mixes runs that computed differently."""


def algo_label(algo: str) -> str:
    return ALGO_LABELS.get(algo, algo)


def env_label(env: str) -> str:
    return ENV_LABELS.get(env, env)


def order_algos(algos: Any) -> list[str]:
    """Paper order first, then any other algorithm alphabetically."""
    s = set(algos)
    return [a for a in PAPER_ALGOS if a in s] + sorted(s - set(PAPER_ALGOS))


def order_envs(envs: Any) -> list[str]:
    s = set(envs)
    return [e for e in PAPER_ENVS if e in s] + sorted(s - set(PAPER_ENVS))


def _has_tags(store: ResultStore) -> bool:
    return inspect(store.engine).has_table(Tag.__tablename__)


def load_runs(store: ResultStore, sel: Selection = Selection(), *,
              main_only: bool | None = None) -> pd.DataFrame:
    """One row per run: ``run_id, algo, env, seed, status, steps, steps_done, tags, ablation, params``.

    ``main_only`` defaults to ``sel.tag is None``. ``params`` is the run's flattened config (dict)."""
    q = select(Run.id.label("run_id"), Run.algo, Run.env, Run.seed, Run.status, Run.steps,
               Run.steps_done).order_by(Run.id)
    if sel.algo:
        q = q.where(Run.algo == sel.algo)
    if sel.env:
        q = q.where(Run.env == sel.env)
    has_tags = _has_tags(store)
    if sel.tag:
        if not has_tags:
            return _empty_runs()
        ids = [r.id for r in store.list_runs(tag=sel.tag)]
        q = q.where(Run.id.in_(ids))
    with store.engine.connect() as c:
        runs = pd.read_sql(q, c)
        if runs.empty:
            return _empty_runs()
        ids = [int(i) for i in runs.run_id]
        tags = pd.read_sql(select(Tag.run_id, Tag.key, Tag.value).where(Tag.run_id.in_(ids)), c) \
            if has_tags else pd.DataFrame(columns=["run_id", "key", "value"])
        params = pd.read_sql(select(Param.run_id, Param.key, Param.value).where(Param.run_id.in_(ids)), c)
    tag_d: dict[int, dict[str, str]] = {i: {} for i in ids}
    for rid, k, v in tags.itertuples(index=False):
        tag_d[int(rid)][k] = v
    par_d: dict[int, dict[str, Any]] = {i: {} for i in ids}
    for rid, k, v in params.itertuples(index=False):
        par_d[int(rid)][k] = json.loads(v)
    runs["tags"] = [tag_d[int(i)] for i in runs.run_id]
    runs["ablation"] = [t.get(TAG_KEY) for t in runs.tags]
    runs["params"] = [par_d[int(i)] for i in runs.run_id]
    runs = runs[[p.get("precision", "fp32") == sel.precision for p in runs.params]]
    if runs.empty:
        return _empty_runs()
    if main_only if main_only is not None else sel.tag is None:
        runs = runs[_main_or_arm(runs, sel.arm)]
    return runs.reset_index(drop=True)


def _main_or_arm(runs: pd.DataFrame, arm: str | None) -> list[bool]:
    """Main runs; with ``arm``, that arm's runs in place of the main runs of the (algo, env) it covers."""
    main = [is_main_run(t) for t in runs.tags]
    if arm is None:
        return main
    armed = [t.get(ARM_KEY) == arm for t in runs.tags]
    covered = {(a, e) for a, e, x in zip(runs.algo, runs.env, armed, strict=True) if x}
    return [x or (m and (a, e) not in covered)
            for a, e, m, x in zip(runs.algo, runs.env, main, armed, strict=True)]


def _empty_runs() -> pd.DataFrame:
    return pd.DataFrame(columns=["run_id", "algo", "env", "seed", "status", "steps", "steps_done", "tags",
                                 "ablation", "params"])


def completed(runs: pd.DataFrame) -> pd.DataFrame:
    return runs[runs.status == "COMPLETED"].reset_index(drop=True)


def metric_frame(store: ResultStore, runs: pd.DataFrame, keys: list[str] | str, *,
                 like: bool = False) -> pd.DataFrame:
    """Metric rows ``run_id, algo, env, seed, key, step, value`` of ``runs`` for ``keys`` (SQL LIKE
    patterns when ``like``), NULL (non-finite) values dropped."""
    cols = ["run_id", "algo", "env", "seed", "key", "step", "value"]
    keys = [keys] if isinstance(keys, str) else keys
    unlisted = [k for k in keys if not _reported(k, like)]
    if unlisted:
        raise ValueError(f"metric keys {unlisted} are not in REPORT_METRICS; add them there")
    if runs.empty:
        return pd.DataFrame(columns=cols)
    cond = Metric.key.like(keys[0]) if like else Metric.key.in_(keys)
    for k in keys[1:] if like else []:
        cond = cond | Metric.key.like(k)
    q = select(Metric.run_id, Metric.key, Metric.step, Metric.value).where(
        Metric.run_id.in_([int(i) for i in runs.run_id]), cond)
    with store.engine.connect() as c:
        m = pd.read_sql(q, c)
    m = m.dropna(subset=["value"])
    m = m.merge(runs[["run_id", "algo", "env", "seed"]], on="run_id")
    return m[cols].sort_values(["run_id", "key", "step"]).reset_index(drop=True)


def curves(store: ResultStore, runs: pd.DataFrame, split: str) -> pd.DataFrame:
    """Evaluation curves ``run_id, algo, env, seed, step, value`` of metric ``eval/{split}_return``
    (the mean over that evaluation's rollouts, rewritten by ``bcpo eval`` at the final step)."""
    m = metric_frame(store, runs, f"eval/{split}_return")
    return m.drop(columns="key")


def evaluation_rows(store: ResultStore, runs: pd.DataFrame, split: str,
                    context: bool = False) -> pd.DataFrame:
    """Every rollout of ``split`` at each run's last step of that split:
    ``run_id, algo, env, seed, step, kappa, episode_return`` (and, with ``context``, the stored context
    vector as a list: a task with dims stores the point, one scale per dim)."""
    cols = ["run_id", "algo", "env", "seed", "step", "kappa", "episode_return"] + (["context"] * context)
    if split not in REPORT_SPLITS:
        raise ValueError(f"evaluation split {split!r} is not in REPORT_SPLITS; add it there")
    if runs.empty:
        return pd.DataFrame(columns=cols)
    fields = [Evaluation.run_id, Evaluation.step, Evaluation.kappa, Evaluation.episode_return]
    q = select(*fields, *([Evaluation.context] if context else [])).where(
        Evaluation.run_id.in_([int(i) for i in runs.run_id]), Evaluation.split == split)
    with store.engine.connect() as c:
        e = pd.read_sql(q, c)
    if e.empty:
        return pd.DataFrame(columns=cols)
    if context:
        e["context"] = [json.loads(v) for v in e.context]
    last = e.groupby("run_id").step.transform("max")
    e = e[e.step == last].merge(runs[["run_id", "algo", "env", "seed"]], on="run_id")
    return e[cols].reset_index(drop=True)


def task_dims(runs: pd.DataFrame) -> dict[str, list[dict[str, Any]]]:
    """Per task with dims (a task file's ``[[dims]]``, stored in its runs' ``spec``): its dims as stored
    (``name``, ``train``, ``stress``, ...), in file order; tasks with one kappa are absent."""
    out: dict[str, list[dict[str, Any]]] = {}
    for env, g in runs.groupby("env"):
        dims = g.params.iloc[0].get("spec.dims")
        if dims:
            out[str(env)] = list(dims)
    return out


def task_pair(runs: pd.DataFrame) -> dict[str, tuple[str, str]]:
    """Per task with a 2-D stress grid: the pair of dims it names (``spec.stress_pair``)."""
    out: dict[str, tuple[str, str]] = {}
    for env, g in runs.groupby("env"):
        pair = g.params.iloc[0].get("spec.stress_pair")
        if pair:
            out[str(env)] = (pair[0], pair[1])
    return out
