"""Results database (DESIGN §10): studies, runs, params, metrics and artifacts.

SQLAlchemy 2 ORM on any URL; the default is a SQLite file in WAL mode whose transactions
take the write lock up front (``BEGIN IMMEDIATE``), so that concurrent drivers queue on the
busy timeout instead of failing mid-transaction. The driver writes each run in one
transaction; a run that did not finish is replaced when it is recorded again.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from sqlalchemy import (
    CheckConstraint,
    DateTime,
    Engine,
    Float,
    ForeignKey,
    String,
    Text,
    UniqueConstraint,
    create_engine,
    event,
    select,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, Session, mapped_column, relationship
from sqlalchemy.types import TypeDecorator

from framework.study import RunSpec, Study

DEFAULT_URL = "sqlite:///results.db"
STATUSES = ("running", "finished", "failed")


class NaNFloat(TypeDecorator[float]):
    """A float that keeps NaN: SQLite stores NaN as NULL, so NULL reads back as NaN."""

    impl = Float
    cache_ok = True

    def process_bind_param(self, value: float | None, dialect: Any) -> float | None:
        return None if value is None or math.isnan(value) else float(value)

    def process_result_value(self, value: float | None, dialect: Any) -> float:
        return math.nan if value is None else value


class Base(DeclarativeBase):
    pass


class StudyRow(Base):
    __tablename__ = "studies"

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(200), unique=True)
    description: Mapped[str] = mapped_column(Text, default="")
    path: Mapped[str] = mapped_column(Text)
    reference: Mapped[str] = mapped_column(Text, default="{}")  # JSON: label -> metric -> value
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))

    runs: Mapped[list[RunRow]] = relationship(back_populates="study")
    current: Mapped[list[CurrentRunRow]] = relationship(cascade="all, delete-orphan")


class CurrentRunRow(Base):
    """The run keys of a study file as last run: results show these by default, and runs
    since edited out of the file stay in the database, retired, not deleted. (Its own
    table, so that databases written before it existed gain it without a migration.)"""

    __tablename__ = "study_runs"

    study_id: Mapped[int] = mapped_column(ForeignKey("studies.id"), primary_key=True)
    key: Mapped[str] = mapped_column(String(64), primary_key=True)
    position: Mapped[int]  # the run's place in the file: results list runs in this order


class RunRow(Base):
    __tablename__ = "runs"
    __table_args__ = (
        UniqueConstraint("study_id", "key"),
        CheckConstraint(f"status IN {STATUSES}", name="run_status"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("studies.id"), index=True)
    key: Mapped[str] = mapped_column(String(64))
    label: Mapped[str | None] = mapped_column(String(200))
    status: Mapped[str] = mapped_column(String(16))
    seed: Mapped[int]
    config: Mapped[str] = mapped_column(Text)
    started_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))
    finished_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))
    duration_s: Mapped[float | None] = mapped_column(Float)
    error: Mapped[str | None] = mapped_column(Text)

    study: Mapped[StudyRow] = relationship(back_populates="runs")
    params: Mapped[list[ParamRow]] = relationship(cascade="all, delete-orphan")
    metrics: Mapped[list[MetricRow]] = relationship(cascade="all, delete-orphan")
    artifacts: Mapped[list[ArtifactRow]] = relationship(cascade="all, delete-orphan")


class ParamRow(Base):
    """A resolved config value under its dotted key; strings as is, others as JSON."""

    __tablename__ = "params"

    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id"), primary_key=True)
    key: Mapped[str] = mapped_column(String(200), primary_key=True)
    value: Mapped[str] = mapped_column(Text)


class MetricRow(Base):
    __tablename__ = "metrics"

    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id"), index=True)
    name: Mapped[str] = mapped_column(String(200))
    step: Mapped[int] = mapped_column(default=0)
    value: Mapped[float] = mapped_column(NaNFloat, nullable=True)  # NULL is NaN


class ArtifactRow(Base):
    __tablename__ = "artifacts"

    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id"), index=True)
    name: Mapped[str] = mapped_column(String(200))
    path: Mapped[str] = mapped_column(Text)
    sha256: Mapped[str] = mapped_column(String(64))
    bytes: Mapped[int]


class ProbeRunRow(Base):
    """One probe config run on one trained run. Keyed by the run's key (not a study's
    row), so a probe added to any study sharing the network finds it done; a failed one
    keeps its error and is retried (framework/probes/store.py writes these)."""

    __tablename__ = "probe_runs"
    __table_args__ = (UniqueConstraint("run_key", "key"), CheckConstraint(f"status IN {STATUSES}", name="probe_status"))

    id: Mapped[int] = mapped_column(primary_key=True)
    run_key: Mapped[str] = mapped_column(String(64), index=True)
    probe: Mapped[str] = mapped_column(String(200))
    key: Mapped[str] = mapped_column(String(64))
    config: Mapped[str] = mapped_column(Text)  # JSON: the probe's full params
    status: Mapped[str] = mapped_column(String(16))
    error: Mapped[str | None] = mapped_column(Text)
    started_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))
    finished_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))
    duration_s: Mapped[float | None] = mapped_column(Float)

    results: Mapped[list[ProbeResultRow]] = relationship(cascade="all, delete-orphan")
    artifacts: Mapped[list[ProbeArtifactRow]] = relationship(cascade="all, delete-orphan")


class ProbeResultRow(Base):
    """The tidy probe results table: one value per (unit, condition, step, name)."""

    __tablename__ = "probe_results"

    id: Mapped[int] = mapped_column(primary_key=True)
    probe_run_id: Mapped[int] = mapped_column(ForeignKey("probe_runs.id"), index=True)
    run_key: Mapped[str] = mapped_column(String(64))
    probe: Mapped[str] = mapped_column(String(200))
    probe_key: Mapped[str] = mapped_column(String(64))
    unit: Mapped[int]  # index in the probe record's unit axis; -1 for population rows
    layer: Mapped[str] = mapped_column(String(64))
    side: Mapped[str] = mapped_column(String(16))
    condition: Mapped[str] = mapped_column(String(200))
    step: Mapped[int] = mapped_column(default=0)
    name: Mapped[str] = mapped_column(String(200))
    value: Mapped[float] = mapped_column(NaNFloat, nullable=True)  # NULL is NaN


class ProbeArtifactRow(Base):
    __tablename__ = "probe_artifacts"

    id: Mapped[int] = mapped_column(primary_key=True)
    probe_run_id: Mapped[int] = mapped_column(ForeignKey("probe_runs.id"), index=True)
    name: Mapped[str] = mapped_column(String(200))
    path: Mapped[str] = mapped_column(Text)
    sha256: Mapped[str] = mapped_column(String(64))
    bytes: Mapped[int]


@dataclass
class RunResult:
    """What a worker returns: metrics as (name, step, value), artifacts as (name, path)."""

    metrics: list[tuple[str, int, float]] = field(default_factory=list)
    artifacts: list[tuple[str, Path]] = field(default_factory=list)


def connect(url: str = DEFAULT_URL) -> Engine:
    """An engine on ``url`` with the tables created; SQLite gets WAL, a 30 s busy
    timeout and ``BEGIN IMMEDIATE`` (SQLAlchemy's documented pysqlite recipe)."""
    engine = create_engine(url)
    if engine.dialect.name == "sqlite":

        @event.listens_for(engine, "connect")
        def _on_connect(dbapi_connection: Any, _record: Any) -> None:
            dbapi_connection.isolation_level = None  # SQLAlchemy emits BEGIN itself
            cursor = dbapi_connection.cursor()
            cursor.execute("PRAGMA journal_mode=WAL")
            cursor.execute("PRAGMA busy_timeout=30000")
            cursor.execute("PRAGMA foreign_keys=ON")
            cursor.close()

        @event.listens_for(engine, "begin")
        def _on_begin(connection: Any) -> None:
            connection.exec_driver_sql("BEGIN IMMEDIATE")

    Base.metadata.create_all(engine)
    return engine


def flatten(config: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"planner": {"eta": 1}}`` → ``{"planner.eta": 1}``; lists stay values."""
    out: dict[str, Any] = {}
    for key, value in config.items():
        if isinstance(value, dict):
            out.update(flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def finished_keys(engine: Engine, study_name: str) -> set[str]:
    """Keys of the study's finished runs: the runs a resumed study skips."""
    query = (
        select(RunRow.key)
        .join(StudyRow)
        .where(StudyRow.name == study_name, RunRow.status == "finished")
    )
    with Session(engine) as session:
        return set(session.scalars(query))


def record_run(
    engine: Engine,
    study: Study,
    spec: RunSpec,
    *,
    result: RunResult | None,
    error: str | None,
    started_at: datetime | None,
    finished_at: datetime | None,
) -> int:
    """Write one run (finished, or failed when ``error`` is set) in one transaction and
    return its id. An earlier unfinished row of the same key is replaced with its params,
    metrics and artifacts; a finished one is never touched (:class:`ValueError`).
    A failed run keeps whatever partial ``result`` it has."""
    if result is None and error is None:
        raise ValueError("record_run needs a result or an error")
    result = result or RunResult()
    artifacts = [_artifact(name, Path(path)) for name, path in result.artifacts]
    config = spec.resolved()
    duration = (finished_at - started_at).total_seconds() if started_at and finished_at else None
    with Session(engine) as session, session.begin():
        study_row = _upsert_study(session, study)
        old = session.scalar(
            select(RunRow).where(RunRow.study_id == study_row.id, RunRow.key == spec.key)
        )
        if old is not None:
            if old.status == "finished":
                raise ValueError(f"run {spec.key} of study {study.name!r} is already finished")
            session.delete(old)
            session.flush()
        run = RunRow(
            study=study_row,
            key=spec.key,
            label=spec.label,
            status="failed" if error is not None else "finished",
            seed=spec.seed,
            config=json.dumps(config),  # field order, for readable param columns
            started_at=started_at,
            finished_at=finished_at,
            duration_s=duration,
            error=error,
            params=[ParamRow(key=k, value=_param_text(v)) for k, v in flatten(config).items()],
            metrics=[MetricRow(name=n, step=int(s), value=float(v)) for n, s, v in result.metrics],
            artifacts=artifacts,
        )
        session.add(run)
        session.flush()
        return run.id


def register_study(engine: Engine, study: Study) -> None:
    """Record the study (description, references, its current run keys) before running:
    a re-run that only skips finished runs still retires the ones edited out."""
    with Session(engine) as session, session.begin():
        _upsert_study(session, study)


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


def _param_text(value: Any) -> str:
    return value if isinstance(value, str) else json.dumps(value)


def _artifact(name: str, path: Path) -> ArtifactRow:
    """An artifact row with the file's checksum and size; ``path`` is stored as given."""
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return ArtifactRow(name=name, path=str(path), sha256=digest.hexdigest(), bytes=path.stat().st_size)
