"""A smaller copy of a result store that keeps what a reader needs (``bcpo runs prune``).

The copy is a new SQLite file at the current schema (every migration applied), never the source itself:
pruning cannot lose anything.  It keeps the COMPLETED runs with their ``params`` and ``tags``, the metric
rows whose key matches one of the given SQL LIKE patterns, and the evaluation rows of the given splits;
runs carrying one of the ``exclude`` tags (``key=value``, e.g. a superseded comparison arm) are left out.
It drops ``artifacts`` rows (their paths point at files on the source machine) and the rows of runs that
never finished.  Run ids are kept, so ``bcpo runs show ID`` names the same run in both files.  The caller
chooses the patterns (the CLI passes the report's, ``reports.data.REPORT_METRICS``): the store knows nothing
of reports.  The copy is built under a temporary name beside ``dst`` and renamed into place
(``bcpo_cli.outputs``): an interrupted prune leaves nothing, and a link at ``dst`` is replaced, never
written through.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path
from typing import NamedTuple

from sqlalchemy import func, insert, inspect, or_, select

from .. import outputs
from .models import Evaluation, Metric, Param, Run, Tag
from .store import ResultStore

CHUNK = 20_000
"""Rows copied per INSERT batch."""


class PruneStats(NamedTuple):
    runs: int
    metrics: int
    evaluations: int
    dropped_runs: int
    """Runs not copied: the unfinished ones and the ``excluded``."""
    dropped_metrics: int
    dropped_evaluations: int
    bytes: int
    excluded: int = 0
    """COMPLETED runs left out for an ``exclude`` tag."""


def prune_copy(src: ResultStore, dst: Path, metric_patterns: tuple[str, ...],
               splits: tuple[str, ...], replace: bool = False,
               exclude: tuple[tuple[str, str], ...] = ()) -> PruneStats:
    """Write the pruned copy of ``src`` to the new SQLite file ``dst`` (which must not exist, or be a
    file or link to replace when ``replace``), without the runs tagged with any (key, value) of
    ``exclude``."""
    if not replace and (dst.exists() or dst.is_symlink()):
        raise FileExistsError(dst)
    with outputs.replacing(dst) as tmp:
        try:
            stats = _prune_into(src, tmp, metric_patterns, splits, exclude)
        except BaseException:
            for side in ("-wal", "-shm", "-journal"):
                tmp.with_name(tmp.name + side).unlink(missing_ok=True)
            raise
    return stats._replace(bytes=dst.stat().st_size)


def _prune_into(src: ResultStore, dst: Path, metric_patterns: tuple[str, ...],
                splits: tuple[str, ...], exclude: tuple[tuple[str, str], ...] = ()) -> PruneStats:
    out = ResultStore(f"sqlite:///{dst.resolve()}")
    try:
        have = {t: {c["name"] for c in inspect(src.engine).get_columns(t)}
                for t in inspect(src.engine).get_table_names()}

        def cols(model):  # type: ignore[no-untyped-def]
            """The model's columns the source has (an older schema lacks later ones: they get defaults)."""
            return [c for c in model.__table__.c if c.name in have.get(model.__tablename__, ())]

        with src.engine.connect() as s, out.engine.begin() as d:
            ids = [r for (r,) in s.execute(select(Run.id).where(Run.status == "COMPLETED").order_by(Run.id))]
            out_ids: set[int] = set()
            if exclude and Tag.__tablename__ in have:
                tagged = or_(*[(Tag.key == k) & (Tag.value == v) for k, v in exclude])
                out_ids = {r for (r,) in s.execute(select(Tag.run_id).where(tagged))}
            excluded = sum(i in out_ids for i in ids)
            ids = [i for i in ids if i not in out_ids]
            n_runs = s.execute(select(func.count()).select_from(Run)).scalar_one()
            n_met = s.execute(select(func.count()).select_from(Metric)).scalar_one()
            n_ev = s.execute(select(func.count()).select_from(Evaluation)).scalar_one()
            kept = {"metrics": 0, "evaluations": 0}
            keep_metric = or_(*[Metric.key.like(p) for p in metric_patterns]) if metric_patterns else None
            for lo in range(0, len(ids), 200):
                chunk = ids[lo:lo + 200]
                _copy(s, d, select(*cols(Run)).where(Run.id.in_(chunk)), Run)
                _copy(s, d, select(*cols(Param)).where(Param.run_id.in_(chunk)), Param)
                if Tag.__tablename__ in have:
                    _copy(s, d, select(*cols(Tag)).where(Tag.run_id.in_(chunk)), Tag)
                if keep_metric is not None:
                    q = select(*cols(Metric)).where(Metric.run_id.in_(chunk), keep_metric)
                    kept["metrics"] += _copy(s, d, q, Metric)
                if splits:
                    q = select(*cols(Evaluation)).where(Evaluation.run_id.in_(chunk),
                                                             Evaluation.split.in_(splits))
                    kept["evaluations"] += _copy(s, d, q, Evaluation)
    finally:
        out.close()
    # Outside SQLAlchemy: the store's connections always BEGIN, and VACUUM cannot run in a transaction.
    con = sqlite3.connect(dst, isolation_level=None)
    try:
        con.execute("VACUUM")
        # one self-contained file (no -wal beside it) to copy or commit; a store sets WAL again on open
        con.execute("PRAGMA journal_mode=DELETE")
    finally:
        con.close()
    return PruneStats(len(ids), kept["metrics"], kept["evaluations"], n_runs - len(ids),
                      n_met - kept["metrics"], n_ev - kept["evaluations"], dst.stat().st_size, excluded)


def _copy(src, dst, query, model) -> int:  # type: ignore[no-untyped-def]
    n = 0
    result = src.execute(query)
    while rows := result.fetchmany(CHUNK):
        dst.execute(insert(model.__table__), [dict(r._mapping) for r in rows])
        n += len(rows)
    return n
