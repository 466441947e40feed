"""``bcpo eval`` and ``bcpo stress``: evaluate the final policies of finished runs (``bcpo_cli.posthoc``)."""

from __future__ import annotations

import dataclasses

import torch
import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from ..algos import ALGOS
from ..algos.base import has_code
from ..config import ConfigError
from ..envs import TASKS, TaskSpec
from ..limits import MAX_ROLLOUTS
from ..policy import PolicyError, run_config
from ..posthoc import (
    CONTEXTS,
    PAIR_SPLIT,
    STRESS_PER_KAPPA,
    STRESS_POINTS,
    STRESS_SPLIT,
    EvalPlan,
    EvalResult,
    KappaGrid,
    already_evaluated,
    evaluate_run,
    load_run_policy,
    stored_split,
)
from ..store import ResultStore, RunRecord
from .common import (
    ArtifactsOption,
    DBOption,
    algo_filter,
    bad_input,
    console,
    open_existing_store,
    out,
    resolve_artifacts_dir,
    resolve_db,
    tag_filter,
    task_filter,
)
from .launch import check_device

CODED = ("bcpo", "mse", "pearl")
"""The algorithms whose policy acts on a learned code (``algos.base.CodedAgent``)."""
RunOption = typer.Option(None, "--run", help="Run id or config-hash prefix (repeatable).")
AlgoOption = typer.Option(None, "--algo", help=f"Only this algorithm: {', '.join(ALGOS)}.")
EnvOption = typer.Option(None, "--env", help=f"Only this task: {', '.join(TASKS)}, a stored task's name "
                         "or a task file.")
TagOption = typer.Option(None, "--tag", help="Only runs tagged key, key=value or key=prefix*.")
DeviceOption = typer.Option("cpu", "--device", help="Torch device: cpu or cuda.")
LatentOption = typer.Option(
    None, "--latent", help=f"Latent-use test (coded agents: {', '.join(sorted(CODED))}): roll out with the "
    "code replaced: shuffle (another context's window's code), prior (z ~ N(0, I) per episode) or zero; "
    "stored as <label>@<mode>, the same rollouts as the plain evaluation otherwise.")
ForceOption = typer.Option(
    False, "--force", help="Evaluate again runs that already hold this evaluation, replacing its post-hoc "
    "rows (default: skip them; rollouts are deterministic, so the rows would be the same).")


def eval_cmd(
    run: list[str] | None = RunOption,
    algo: str | None = AlgoOption,
    env: str | None = EnvOption,
    tag: str | None = TagOption,
    contexts: str | None = typer.Option(
        None, "--contexts", help=f"Contexts: {', '.join(CONTEXTS)} (default test), stratified as in training."
    ),
    kappa: str | None = typer.Option(
        None, "--kappa", help="Instead of --contexts: a grid A:B[:N] of N evenly spaced kappa (default N 50)."
    ),
    episodes: int | None = typer.Option(
        None, "--episodes",
        help="Rollouts: in total for --contexts (default 50, Table 4), per kappa for --kappa (default 5).",
    ),
    label: str | None = typer.Option(
        None, "--label", help="Split label to store under (default: the --contexts name, or 'grid')."
    ),
    latent: str | None = LatentOption,
    db: str | None = DBOption,
    device: str = DeviceOption,
    artifacts: str | None = ArtifactsOption,
    force: bool = ForceOption,
) -> None:
    """Evaluate final policies of COMPLETED runs and store the rollouts at each run's final step.

    A label the run evaluated during training (train, test) is stored as <label>@posthoc: training-time
    rows are never replaced.  Runs that already hold the same evaluation are skipped (so an interrupted one
    resumes); --force evaluates them again, replacing their post-hoc rows."""
    try:
        if kappa is not None:
            if contexts is not None:
                raise ConfigError("give either --contexts or --kappa, not both")
            plan = EvalPlan(label or "grid", grid=KappaGrid.parse(kappa),
                            episodes=STRESS_PER_KAPPA if episodes is None else episodes, latent=latent)
        else:
            ctx = contexts or "test"
            plan = EvalPlan(label or ctx, contexts=ctx, episodes=50 if episodes is None else episodes,
                            latent=latent)
    except ConfigError as e:
        bad_input(str(e))
    _run_plan(plan, run, algo, env, tag, db, device, artifacts, force)


def stress_cmd(
    kappa: str | None = typer.Option(
        None, "--kappa", help=f"kappa grid A:B[:N], N evenly spaced values (default 0.1:5.0:{STRESS_POINTS}; "
        "a task with dims: each dim's own stress range, N values each)."
    ),
    episodes: int = typer.Option(
        STRESS_PER_KAPPA, "--episodes", help="Rollouts per kappa (default: 5, see docs)."
    ),
    run: list[str] | None = RunOption,
    algo: str | None = AlgoOption,
    env: str | None = EnvOption,
    tag: str | None = TagOption,
    latent: str | None = LatentOption,
    db: str | None = DBOption,
    device: str = DeviceOption,
    artifacts: str | None = ArtifactsOption,
    force: bool = ForceOption,
) -> None:
    """The stress test of Fig. 5: every finished run (or those matching the filters) on a kappa grid far
    beyond training, stored as split 'stress' ('stress@<mode>' with --latent); runs that already hold it
    are skipped (--force: again).

    A run on a task with dims is rolled out along each dim (the others nominal) and, if its task names a
    stress_pair, on that pair's 2-D grid too (split 'stress2d')."""
    try:
        grid = KappaGrid.parse(kappa or "0.1:5.0")
        plan = EvalPlan(STRESS_SPLIT, grid=grid, episodes=episodes, latent=latent, stress=True,
                        own_ranges=kappa is None)
        pair = dataclasses.replace(plan, label=PAIR_SPLIT, pair=True)
    except ConfigError as e:
        bad_input(str(e))
    _run_plan(plan, run, algo, env, tag, db, device, artifacts, force)
    _run_plan(pair, run, algo, env, tag, db, device, artifacts, force)


def select_runs(
    store: ResultStore, refs: list[str] | None, algo: str | None, env: str | None, tag: str | None,
) -> list[RunRecord]:
    """COMPLETED runs matching the filters; a named run that is missing or unfinished is an input error."""
    algo, env, tag = algo_filter(algo), task_filter(env, store), tag_filter(tag)
    if refs:
        recs = []
        for ref in refs:
            rec = store.get_run(ref)
            if rec is None:
                bad_input(f"no run {ref!r}; see `bcpo runs list` for ids and hashes")
            if rec.status != "COMPLETED":
                bad_input(f"run {rec.id} is {rec.status}; only COMPLETED runs have a final policy")
            recs.append(rec)
        keep = {r.id for r in store.list_runs(algo=algo, env=env, tag=tag)}
        return [r for r in recs if r.id in keep]
    return store.list_runs(algo=algo, env=env, tag=tag, status="COMPLETED")


def _holds_grid(store: ResultStore, rec: RunRecord, plan: EvalPlan) -> bool:
    """Whether ``rec`` already holds ``plan``'s kappa grid under the split the plan stores it as (its
    config read from the store: the run's policy may be gone)."""
    try:
        cfg = run_config(rec.config_json)
    except ConfigError:
        return False
    return already_evaluated(store, rec, stored_split(plan.label, cfg, plan.latent, plan.stress),
                             plan.kappas(None, cfg.taskspec))


def _spec(rec: RunRecord) -> TaskSpec | None:
    try:
        return run_config(rec.config_json).taskspec
    except ConfigError:
        return None


def _stress_pair(rec: RunRecord) -> tuple[str, ...] | None:
    """The run's task's stress_pair (None: its task has no dims; () dims without a pair)."""
    spec = _spec(rec)
    return None if spec is None or not spec.dims else spec.stress_pair


def _run_plan(
    plan: EvalPlan, refs: list[str] | None, algo: str | None, env: str | None, tag: str | None,
    db: str | None, device: str, artifacts: str | None, force: bool = False,
) -> None:
    dev = torch.device(check_device(device))
    root = resolve_artifacts_dir(artifacts, resolve_db(db))  # where a policy is looked for if moved
    store = open_existing_store(db)
    try:
        recs = select_runs(store, refs, algo, env, tag)
        if plan.pair:  # the 2-D grids: only runs whose task names a stress_pair have one (quiet if none)
            recs = [r for r in recs if _stress_pair(r)]
            if not recs:
                return
        if not recs:
            console.print("no COMPLETED run matches; nothing to evaluate")
            return
        todo, splits = [], set()
        for rec in recs:  # every policy must load before anything is written
            try:
                cfg, agent = load_run_policy(store, rec, root, dev)
            except PolicyError as e:
                # a run that already holds this grid needs no policy (an old run kept none): skip it
                if not force and plan.grid is not None and _holds_grid(store, rec, plan):
                    continue
                bad_input(str(e))
            if plan.latent is not None and not has_code(agent):
                bad_input(f"run {rec.id} is {rec.algo}, which has no code to replace; --latent is for "
                          f"{', '.join(sorted(CODED))} runs (select them with --algo)")
            # never the training-time rows: a label the run trained with is stored as <label>@posthoc
            split = stored_split(plan.label, cfg, plan.latent, plan.stress)
            if plan.n_rollouts(cfg.taskspec) > MAX_ROLLOUTS:
                bad_input(f"run {rec.id}: {plan.n_rollouts(cfg.taskspec):,} rollouts on its task's "
                          f"{cfg.taskspec.ndim} dims; valid: at most {MAX_ROLLOUTS:,} (fewer --episodes "
                          "or grid points)")
            if force or not already_evaluated(store, rec, split, plan.kappas(agent.train_set, cfg.taskspec)):
                todo.append(rec)
                splits.add(split)
        if len(todo) < len(recs):
            console.print(f"skipping {len(recs) - len(todo)} run(s) that already hold this evaluation "
                          "(--force evaluates them again)")
        recs = todo
        if not recs:
            return
        results: list[EvalResult] = []
        what = f"kappa {plan.grid}" if plan.grid else f"{plan.contexts} contexts"
        if plan.pair:
            what = "the 2-D grid of each task's stress_pair"
        elif plan.grid and plan.own_ranges and any(_stress_pair(r) is not None for r in recs):
            what += " (a task with dims: along each dim's own stress range)"
        n_each = sorted({plan.n_rollouts(_spec(r)) for r in recs})
        console.print(f"evaluating {len(recs)} run(s) on {what}: {'/'.join(map(str, n_each))} rollouts each, "
                      f"stored as split {' / '.join(map(repr, sorted(splits)))}")
        with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                      TimeElapsedColumn(), console=console) as bar:
            for rec in recs:
                tid = bar.add_task(f"run {rec.id} {rec.algo}/{rec.env} s{rec.seed}",
                                   total=plan.n_rollouts(_spec(rec)))
                try:
                    res = evaluate_run(store, rec, plan, root, dev,
                                       lambda n, t=tid: bar.advance(t, n))
                except PolicyError as e:
                    bad_input(str(e))
                results.append(res)
    finally:
        store.close()
    t = Table(title=f"evaluation '{plan.label}'")
    for c in ("run", "algo", "env", "seed", "step", "split", "rollouts", "mean return", "std"):
        t.add_column(c)
    by_id = {r.id: r for r in recs}
    for res in results:
        r = by_id[res.run_id]
        t.add_row(str(r.id), r.algo, r.env, str(r.seed), str(res.step), res.split, str(res.rollouts),
                  f"{res.mean_return:.2f}", f"{res.std_return:.2f}")
    out.print(t)
