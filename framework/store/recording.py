"""Recording runs: a study registered before it runs (:func:`register_study`), each run
written in one transaction (:func:`record_run`), its artifacts moved into place inside
it. A run that did not finish is replaced when it is recorded again; a locked database
is waited out and a full one retried (:mod:`callosum.framework.store.retry`), with
nothing half-recorded."""

from __future__ import annotations

import json
import os
import uuid
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, select
from sqlalchemy.orm import Session

from callosum.framework.provenance import environment
from callosum.framework.store.errors import ClaimLost
from callosum.framework.store.metric import Metric
from callosum.framework.store.paths import artifact_root, file_sha256, stored_path
from callosum.framework.store.retry import lock_watch, retrying
from callosum.framework.store.schema import (
    ArtifactRow,
    ClaimRow,
    CurrentRunRow,
    MetricRow,
    ParamRow,
    RunRow,
    StudyRow,
    flatten,
    param_text,
)
from callosum.framework.study.spec import RunSpec, Study


@dataclass
class RunResult:
    """What a worker returns: metrics as (name, step, value), artifacts as (name, path)."""

    metrics: list[Metric] = field(default_factory=list)
    artifacts: list[tuple[str, Path]] = field(default_factory=list)


def record_run(
    engine: Engine,
    study: Study,
    spec: RunSpec,
    *,
    result: RunResult | None,
    error: str | None,
    started_at: datetime | None,
    finished_at: datetime | None,
    owner: str | None = None,
    place: Path | None = None,
    replace: bool = False,
    deadline_s: float | None = None,
) -> int:
    """Write one run (finished, or failed when ``error`` is set) in one transaction and
    return its id. An earlier unfinished row of the same key is replaced with its params,
    metrics and artifacts; a finished one is never touched (:class:`ValueError`), but
    with ``replace`` (a rebuild) by a finished result, in the same transaction: the old
    row goes only when the new one commits. A failed run keeps whatever partial
    ``result`` it has.

    With ``owner``, the run must still be claimed by that driver (else
    :class:`ClaimLost`), and the claim ends with the transaction. With ``place``, the
    artifacts (an attempt's files) are moved into that folder, under their own names,
    inside the transaction: only the committing driver replaces files there; a
    transaction that fails (a full disk) puts them back, and the files they replaced, so
    that no file is in place without its row. A locked database is waited out, a full
    one retried (:func:`retrying`, ``deadline_s``); the moves are safe to repeat."""
    if result is None and error is None:
        raise ValueError("record_run needs a result or an error")
    result = result or RunResult()
    moves = [(Path(path), Path(place) / Path(path).name if place else Path(path)) for _, path in result.artifacts]
    root = artifact_root(engine)
    artifacts = [
        (name, _checksum(src if src.exists() else dst), dst) for (name, _), (src, dst) in zip(result.artifacts, moves)
    ]
    duration = (finished_at - started_at).total_seconds() if started_at and finished_at else None

    def write() -> int:
        moved: list[tuple[Path, Path, Path | None]] = []  # (from, to, what "to" was, moved aside)
        try:
            run_id = transaction(moved)
        except BaseException:
            _put_back(moved)
            raise
        for _, _, kept in moved:
            if kept is not None:
                kept.unlink(missing_ok=True)
        return run_id

    def transaction(moved: list[tuple[Path, Path, Path | None]]) -> int:
        with Session(engine) as session, session.begin():
            study_row = _upsert_study(session, study)
            old = session.scalar(
                select(RunRow).where(RunRow.study_id == study_row.id, RunRow.key == spec.key).with_for_update()
            )
            claim = session.get(ClaimRow, (study_row.id, spec.key), with_for_update=True) if owner else None
            if old is not None and old.status == "finished" and not (replace and error is None):
                if owner is not None and (claim is None or claim.owner != owner):
                    raise ClaimLost(f"run {spec.key} was recorded meanwhile by another driver")
                raise ValueError(f"run {spec.key} of study {study.name!r} is already finished")
            if owner is not None:
                if claim is None or claim.owner != owner:
                    raise ClaimLost(f"run {spec.key} was taken over by {claim.owner if claim else 'another driver'}")
                session.delete(claim)
            for src, dst in moves:
                if src != dst and src.exists():
                    dst.parent.mkdir(parents=True, exist_ok=True)
                    kept = dst.with_name(f".{dst.name}.{uuid.uuid4().hex[:8]}.kept") if dst.exists() else None
                    if kept is not None:
                        os.replace(dst, kept)
                    moved.append((src, dst, kept))
                    os.replace(src, dst)
            if old is not None:
                session.delete(old)
                session.flush()
            run = run_row(
                study_row.id, spec, status="failed" if error is not None else "finished", started_at=started_at
            )
            run.finished_at, run.duration_s, run.error = finished_at, duration, error
            run.metrics = [MetricRow(name=n, step=int(s), value=float(v)) for n, s, v in result.metrics]
            run.artifacts = [
                ArtifactRow(name=name, path=stored_path(dst, root), sha256=sha, bytes=size)
                for name, (sha, size), dst in artifacts
            ]
            session.add(run)
            session.flush()
            run_id = run.id
        return run_id  # committed

    with lock_watch(engine).write():
        return retrying(write, deadline_s=deadline_s)


def _put_back(moved: list[tuple[Path, Path, Path | None]]) -> None:
    """Undo :func:`record_run`'s moves after its transaction failed: each file goes back
    to its attempt's folder, and what it replaced back in place."""
    for src, dst, kept in reversed(moved):
        if dst.exists() and not src.exists():
            os.replace(dst, src)
        if kept is not None and kept.exists():
            os.replace(kept, dst)


def _recipe(spec: RunSpec) -> dict[str, Any]:
    """The tune trial a run cites as its recipe's source (``recipe = { tune, trial }``), for its provenance."""
    return {} if spec.recipe is None else {"recipe": spec.recipe.model_dump()}


def run_row(study_id: int, spec: RunSpec, *, status: str, started_at: datetime | None) -> RunRow:
    """A new row of run ``spec`` (a claim's ``running`` one, or a recorded one) with its
    config, params and provenance."""
    config = spec.resolved()
    return RunRow(
        study_id=study_id,
        key=spec.key,
        label=spec.label,
        status=status,
        seed=spec.seed,
        config=json.dumps(config),  # field order, for readable param columns
        started_at=started_at,
        provenance=json.dumps({"code": spec.code, **environment(spec.code), **_recipe(spec)}),
        params=[ParamRow(key=k, value=param_text(v)) for k, v in flatten(config).items()],
    )


def register_study(engine: Engine, study: Study) -> None:
    """Record the study (description, references, its current run keys) before running:
    a re-run that only skips finished runs still retires the ones edited out."""

    def register() -> None:
        with Session(engine) as session, session.begin():
            _upsert_study(session, study)

    retrying(register)


def _upsert_study(session: Session, study: Study) -> StudyRow:
    row = session.scalar(select(StudyRow).where(StudyRow.name == study.name))
    if row is None:
        row = StudyRow(name=study.name, created_at=datetime.now(timezone.utc))
        session.add(row)
    row.description = study.description
    row.path = str(study.path)
    row.reference = json.dumps(study.reference)
    keys = list(dict.fromkeys(spec.key for spec in study.runs))
    if [c.key for c in sorted(row.current, key=lambda c: c.position)] != keys:
        row.current = [CurrentRunRow(key=k, position=i) for i, k in enumerate(keys)]
    return row


def _checksum(path: Path) -> tuple[str, int]:
    """The file's sha256 and size."""
    return file_sha256(path), path.stat().st_size
