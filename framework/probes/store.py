"""Writing and reading probe results (tables ``probe_runs``, ``probe_results``,
``probe_artifacts`` of :mod:`callosum.framework.store.db`).

A probe run is keyed by (run key, probe key): the same probe config on the same trained
run is done once, whichever study (or ``callosum probe``) asked for it. Results go in
with one bulk insert inside the probe's own transaction, so a failing probe never
touches the run's rows, and a failed probe row is replaced when it is retried.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Mapping
from datetime import datetime
from pathlib import Path
from typing import Any, cast

import numpy as np
import pandas as pd
from sqlalchemy import Engine, Table, insert, select
from sqlalchemy.orm import Session

from callosum.framework.store.db import (
    Base,
    ProbeArtifactRow,
    ProbeResultRow,
    ProbeRunRow,
    artifact_root,
    path_resolver,
    stored_path,
)
from callosum.framework.store.probe_results import RESULT_COLUMNS as RESULT_COLUMNS  # the columns of frame()
from callosum.framework.store.probe_results import has_probe_tables, probe_frame

# a declarative class's __table__ is its Table (SQLAlchemy types it as the wider FromClause)
_TABLES = cast("list[Table]", [ProbeRunRow.__table__, ProbeResultRow.__table__, ProbeArtifactRow.__table__])


def ensure_tables(engine: Engine) -> None:
    """Create the probe tables on a database written before they existed (writers only)."""
    Base.metadata.create_all(engine, tables=_TABLES)


def _readable(engine: Engine) -> bool:
    """Whether the probe tables exist: readers never create them (a database may be
    read-only, or older than they are), they just find no probe results."""
    return has_probe_tables(engine)


def finished(engine: Engine, run_keys: Iterable[str]) -> set[tuple[str, str]]:
    """(run key, probe key) of the finished probe runs on these runs."""
    keys = list(run_keys)
    if not keys or not _readable(engine):
        return set()
    query = select(ProbeRunRow.run_key, ProbeRunRow.key).where(
        ProbeRunRow.run_key.in_(keys), ProbeRunRow.status == "finished"
    )
    with Session(engine) as session:
        return {(r, k) for r, k in session.execute(query)}


def record_probe(
    engine: Engine,
    run_key: str,
    probe: str,
    key: str,
    params: Mapping[str, Any],
    *,
    columns: Mapping[str, np.ndarray] | None,
    artifacts: list[tuple[str, Path]],
    error: str | None,
    started_at: datetime,
    finished_at: datetime,
) -> int:
    """Write one probe run (failed when ``error`` is set) and its rows in one
    transaction; a finished one is never replaced (:class:`ValueError`)."""
    ensure_tables(engine)
    root = artifact_root(engine)  # paths stored relative to a SQLite database's folder, else absolute
    files = [(name, stored_path(path, root), *_checksum(Path(path))) for name, path in artifacts]
    with Session(engine) as session, session.begin():
        old = session.scalar(select(ProbeRunRow).where(ProbeRunRow.run_key == run_key, ProbeRunRow.key == key))
        if old is not None:
            if old.status == "finished":
                raise ValueError(f"probe {probe} {key} on run {run_key} is already finished")
            session.delete(old)
            session.flush()
        row = ProbeRunRow(
            run_key=run_key,
            probe=probe,
            key=key,
            config=json.dumps(dict(params)),
            status="failed" if error is not None else "finished",
            error=error,
            started_at=started_at,
            finished_at=finished_at,
            duration_s=(finished_at - started_at).total_seconds(),
            artifacts=[ProbeArtifactRow(name=n, path=p, sha256=sha, bytes=size) for n, p, sha, size in files],
        )
        session.add(row)
        session.flush()
        if columns is not None and len(columns["value"]):
            session.execute(insert(ProbeResultRow), _records(row.id, run_key, probe, key, columns))
        return row.id


def _records(run_id: int, run_key: str, probe: str, key: str, columns: Mapping[str, np.ndarray]) -> list[dict]:
    """Plain Python values per row (NaN becomes NULL through the value column's type)."""
    names = ("unit", "layer", "side", "condition", "step", "name", "value")
    casts = (int, str, str, str, int, str, float)
    lists = [list(map(cast, np.asarray(columns[c]).tolist())) for c, cast in zip(names, casts)]
    fixed = {"probe_run_id": run_id, "run_key": run_key, "probe": probe, "probe_key": key}
    return [fixed | dict(zip(names, values)) for values in zip(*lists)]


def frame(engine: Engine, run_keys: Iterable[str], probe: str | None = None) -> pd.DataFrame:
    """Tidy rows of the finished probe runs on these runs (columns :data:`RESULT_COLUMNS`;
    the store reads them: :func:`callosum.framework.store.probe_results.probe_frame`)."""
    return probe_frame(engine, run_keys, probe)


def probe_runs(engine: Engine, run_keys: Iterable[str]) -> pd.DataFrame:
    """One row per probe run on these runs: run, probe, key, status, duration, error, config."""
    columns = ["run", "probe", "probe_key", "status", "duration_s", "error", "config"]
    if not _readable(engine):
        return pd.DataFrame(columns=columns)
    query = select(ProbeRunRow).where(ProbeRunRow.run_key.in_(list(run_keys))).order_by(ProbeRunRow.id)
    with Session(engine) as session:
        rows = [(r.run_key, r.probe, r.key, r.status, r.duration_s, r.error, r.config) for r in session.scalars(query)]
    return pd.DataFrame(rows, columns=columns)


def describe_probes(engine: Engine, run_key: str) -> list[str]:
    """``callosum show``'s probe lines: each probe config run on the run, its key, status,
    duration and rows (a failed one's last error line)."""
    done = probe_runs(engine, [run_key])
    if done.empty:
        return []
    counts = frame(engine, [run_key]).groupby("probe_key").size()
    lines = ["", "probes (callosum.probe_results(study) reads their rows):"]
    for r in done.itertuples():
        took = f"{r.duration_s:.1f} s" if r.duration_s is not None else ""
        rows = f"{int(counts.get(r.probe_key, 0))} rows" if r.status == "finished" else ""
        lines.append(f"  {r.probe}  {r.probe_key[:8]}  {r.status}  {took}  {rows}".rstrip())
        if r.error:
            lines.append(f"    {r.error.rstrip().splitlines()[-1]}")
    return lines


def artifacts(engine: Engine, run_key: str, key: str) -> list[tuple[str, Path, str]]:
    """(name, path, sha256) of one probe run's artifacts (absolute paths)."""
    if not _readable(engine):
        return []
    resolve = path_resolver(engine)
    query = (
        select(ProbeArtifactRow.name, ProbeArtifactRow.path, ProbeArtifactRow.sha256)
        .join(ProbeRunRow)
        .where(ProbeRunRow.run_key == run_key, ProbeRunRow.key == key)
    )
    with Session(engine) as session:
        return [(n, resolve(p), s) for n, p, s in session.execute(query)]


def _checksum(path: Path) -> tuple[str, int]:
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest(), path.stat().st_size
