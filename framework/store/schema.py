"""The results database's tables (DESIGN §10) as SQLAlchemy 2 ORM rows: studies, runs,
params, metrics, artifacts, claims, and the probe tables (written by
``framework/probes/store.py``, read by :mod:`callosum.framework.store.probe_results`).
Alembic migrations (``framework/store/migrations``) build the same schema
(:mod:`callosum.framework.store.revisions`); a test compares the two.
"""

from __future__ import annotations

import json
import math
from datetime import datetime
from typing import Any

from sqlalchemy import CheckConstraint, DateTime, Float, ForeignKey, String, Text, UniqueConstraint
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship
from sqlalchemy.types import TypeDecorator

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


class ClaimRow(Base):
    """The driver computing a run now, and when it last said it was alive (its own table,
    like ``study_runs``). ``attempt`` names the folder the attempt writes its artifacts
    in, moved into place only when that driver records the run."""

    __tablename__ = "run_claims"

    study_id: Mapped[int] = mapped_column(ForeignKey("studies.id"), primary_key=True)
    key: Mapped[str] = mapped_column(String(64), primary_key=True)
    owner: Mapped[str] = mapped_column(String(200))
    attempt: Mapped[str] = mapped_column(String(32))
    heartbeat_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))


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
    # JSON: code ids, packages, git commit, Python, platform (revision 0005). Deferred, so
    # that readers, which never migrate, still read a database of an older revision.
    provenance: Mapped[str | None] = mapped_column(Text, deferred=True)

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


def flatten(config: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"planner": {"eta": 1}}`` → ``{"planner.eta": 1}``; lists stay values."""
    out: dict[str, Any] = {}
    for key, value in config.items():
        if isinstance(value, dict):
            out.update(flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def param_text(value: Any) -> str:
    """A param's value as :class:`ParamRow` stores it: a string as is, others as JSON."""
    return value if isinstance(value, str) else json.dumps(value)
