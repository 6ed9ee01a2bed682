"""Reading the results database's rows, for every reader (:mod:`~callosum.framework.store.results`,
:mod:`~callosum.framework.store.inspection`, :mod:`~callosum.framework.store.mlflow_export`,
the figures, the driver): a database named by its URL is opened for reading only, for the
call (:func:`engine_for`); a study's runs as the file last ran them (:func:`study_run_rows`)."""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from sqlalchemy import Engine, inspect, select
from sqlalchemy.orm import Session, selectinload

from callosum.framework.store.engines import connect
from callosum.framework.store.schema import RunRow, StudyRow


@contextmanager
def engine_for(db: str | Engine) -> Iterator[Engine]:
    """The engine for ``db``; a URL is opened for this call only, for reading: a missing
    SQLite file is not created, a read-only one works (:func:`~callosum.framework.store.engines.connect`)."""
    if isinstance(db, Engine):
        yield db
        return
    engine = connect(db, write=False)
    try:
        yield engine
    finally:
        engine.dispose()


def shown_db(db: str | Engine) -> str:
    """How ``db`` is named in messages: its URL, a password hidden."""
    return db.url.render_as_string(hide_password=True) if isinstance(db, Engine) else db


def study_run_rows(study: str, db: str | Engine, *, load_metrics: bool, retired: bool = False) -> list[RunRow]:
    """The study's runs of its file as last run, in the file's order; with ``retired``,
    all its runs (also those since removed or changed in the file) in the order written."""
    with engine_for(db) as engine, Session(engine) as session:
        row = study_row(session, study)
        if row is None:
            known = ", ".join(session.scalars(select(StudyRow.name).order_by(StudyRow.name)))
            raise KeyError(f"no study {study!r} in {shown_db(db)}; known: {known or 'none'}")
        query = select(RunRow).where(RunRow.study_id == row.id).order_by(RunRow.id)
        if load_metrics:
            query = query.options(selectinload(RunRow.metrics))
        rows = list(session.scalars(query))
        position = {c.key: c.position for c in row.current}
        session.expunge_all()
        if retired or not position:
            return rows
        return sorted((r for r in rows if r.key in position), key=lambda r: position[r.key])


def study_row(session: Session, study: str) -> StudyRow | None:
    """The study's row with its current run list (the file as last run), or None."""
    return session.scalar(select(StudyRow).where(StudyRow.name == study).options(selectinload(StudyRow.current)))


def finished_keys(engine: Engine, study_name: str) -> set[str]:
    """Keys of the study's finished runs: the runs a resumed study skips."""
    query = select(RunRow.key).join(StudyRow).where(StudyRow.name == study_name, RunRow.status == "finished")
    with Session(engine) as session:
        return set(session.scalars(query))


def finished_metrics(engine: Engine, study_name: str, key: str) -> list[tuple[str, int, float]] | None:
    """The recorded metrics (name, step, value) of finished run ``key``; None when the
    study has no finished run of that key."""
    with Session(engine) as session:
        run = session.scalar(
            select(RunRow)
            .join(StudyRow)
            .where(StudyRow.name == study_name, RunRow.key == key, RunRow.status == "finished")
        )
        return None if run is None else [(m.name, m.step, m.value) for m in run.metrics]


def run_provenance(session: Session, run: RunRow) -> dict[str, Any]:
    """A run's recorded provenance; empty for runs recorded before it was (and for a
    database whose schema is older than revision 0005, which readers leave as it is)."""
    if "provenance" not in {c["name"] for c in inspect(session.get_bind()).get_columns("runs")}:
        return {}
    text_ = session.scalar(select(RunRow.provenance).where(RunRow.id == run.id))
    return json.loads(text_) if text_ else {}
