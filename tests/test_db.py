"""Results database: schema, SQLite settings, recording runs, retries, NaN round-trip."""

from __future__ import annotations

import hashlib
import math
from datetime import datetime, timedelta, timezone

import pytest
from pydantic import Field
from sqlalchemy import event, func, inspect, select, text
from sqlalchemy.orm import Session

from callosum.framework.components import Component, ComponentConfig
from callosum.framework.store.db import (
    MetricRow,
    ParamRow,
    RunResult,
    RunRow,
    StudyRow,
    connect,
    finished_keys,
    record_run,
)
from callosum.framework.plugins import Registry
from callosum.framework.study import Study, parse_study

T0 = datetime(2024, 1, 1, tzinfo=timezone.utc)
T1 = T0 + timedelta(seconds=90)


class EtaConfig(ComponentConfig):
    eta: float = Field(1.0, gt=0)


def make_study(name: str = "s") -> Study:
    registry = Registry()
    for kind, cname in [("body", "arm"), ("task", "reach"), ("planner", "nf1"), ("executor", "local")]:
        registry.add(kind, Component(cname, lambda cfg: cfg, EtaConfig, "a fake"), "tests")
    text_ = f"""
name = "{name}"
[defaults]
body = {{ name = "arm" }}
task = {{ name = "reach" }}
planner = {{ name = "nf1" }}
[[runs]]
label = "a"
[sweep]
"planner.eta" = [0.5, 2.0]
"""
    return parse_study(text_, f"{name}.toml", registry)


@pytest.fixture
def engine(db_url):
    engine = connect(db_url)
    yield engine
    engine.dispose()


@pytest.fixture
def sqlite_engine(tmp_path):
    engine = connect(f"sqlite:///{tmp_path / 'results.db'}")
    yield engine
    engine.dispose()


def count(engine, model) -> int:
    with Session(engine) as session:
        return session.scalar(select(func.count()).select_from(model))


def test_tables_created_and_sqlite_settings(sqlite_engine) -> None:
    engine = sqlite_engine
    assert {"studies", "runs", "params", "metrics", "artifacts"} <= set(inspect(engine).get_table_names())
    with engine.connect() as conn:
        assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar() == 30000


def test_transactions_begin_immediate(sqlite_engine) -> None:
    engine = sqlite_engine
    statements: list[str] = []
    event.listen(engine, "before_cursor_execute", lambda c, cur, s, *a: statements.append(s))
    with engine.begin() as conn:
        conn.execute(text("SELECT 1"))
    assert statements[0] == "BEGIN IMMEDIATE"


def test_connect_other_urls_unchanged() -> None:
    engine = connect("sqlite://")  # in memory: WAL does not apply, tables still created
    assert "runs" in inspect(engine).get_table_names()


def test_record_finished_run(engine, tmp_path) -> None:
    study = make_study()
    spec = study.runs[0]
    weights = tmp_path / "weights.bin"
    weights.write_bytes(b"0123456789")
    result = RunResult(metrics=[("loss", 0, 0.5), ("loss", 1, 0.25)], artifacts=[("weights", weights)])
    run_id = record_run(engine, study, spec, result=result, error=None, started_at=T0, finished_at=T1)

    with Session(engine) as session:
        run = session.get(RunRow, run_id)
        assert (run.key, run.label, run.status, run.seed) == (spec.key, "a", "finished", 0)
        assert run.duration_s == 90.0 and run.error is None
        assert run.study.name == "s" and run.study.path == "s.toml"
        params = {p.key: p.value for p in run.params}
        assert params == {
            "seed": "0",
            "body.name": "arm",
            "body.eta": "1.0",
            "task.name": "reach",
            "task.eta": "1.0",
            "planner.name": "nf1",
            "planner.eta": "0.5",
            "evaluation.n": "1000",
            "evaluation.record": "20",
            "evaluation.stream": "test",
            "evaluation.strict": "true",
            "evaluation.budget_factor": "2.0",
            "evaluation.budget_margin": "20",
        }
        assert sorted((m.name, m.step, m.value) for m in run.metrics) == [("loss", 0, 0.5), ("loss", 1, 0.25)]
        [artifact] = run.artifacts
        assert artifact.path == ("weights.bin" if engine.dialect.name == "sqlite" else str(weights))  # not cwd-relative
        assert artifact.bytes == 10
        assert artifact.sha256 == hashlib.sha256(b"0123456789").hexdigest()
    assert finished_keys(engine, "s") == {spec.key}
    assert finished_keys(engine, "other") == set()


def test_failed_run_is_retried_without_duplicates(engine) -> None:
    study = make_study()
    spec = study.runs[1]
    partial = RunResult(metrics=[("loss", 0, 1.0)])
    record_run(engine, study, spec, result=partial, error="Traceback: boom", started_at=T0, finished_at=T1)
    with Session(engine) as session:
        failed = session.scalars(select(RunRow)).one()
        assert failed.status == "failed" and failed.error == "Traceback: boom"
    assert finished_keys(engine, "s") == set()
    assert count(engine, MetricRow) == 1

    result = RunResult(metrics=[("loss", 0, 0.1), ("acc", 0, 0.9)])
    record_run(engine, study, spec, result=result, error=None, started_at=T0, finished_at=T1)
    assert count(engine, StudyRow) == 1
    assert count(engine, RunRow) == 1
    assert count(engine, ParamRow) == 13
    assert count(engine, MetricRow) == 2
    assert finished_keys(engine, "s") == {spec.key}


def test_finished_run_is_never_replaced(engine) -> None:
    study = make_study()
    spec = study.runs[0]
    record_run(engine, study, spec, result=RunResult([("x", 0, 1.0)]), error=None, started_at=T0, finished_at=T1)
    with pytest.raises(ValueError, match="already finished"):
        record_run(engine, study, spec, result=None, error="late", started_at=T0, finished_at=T1)
    with Session(engine) as session:
        run = session.scalars(select(RunRow)).one()
        assert run.status == "finished" and [m.value for m in run.metrics] == [1.0]


def test_record_run_needs_result_or_error(engine) -> None:
    study = make_study()
    with pytest.raises(ValueError, match="result or an error"):
        record_run(engine, study, study.runs[0], result=None, error=None, started_at=T0, finished_at=T1)
    assert count(engine, RunRow) == 0


def test_failed_transaction_leaves_nothing(engine, tmp_path) -> None:
    study = make_study()
    result = RunResult(metrics=[("x", 0, 1.0)], artifacts=[("gone", tmp_path / "missing.bin")])
    with pytest.raises(FileNotFoundError):
        record_run(engine, study, study.runs[0], result=result, error=None, started_at=T0, finished_at=T1)
    assert count(engine, StudyRow) == 0 and count(engine, RunRow) == 0


def test_study_row_is_shared_and_updated(engine) -> None:
    study = make_study()
    for spec in study.runs:
        record_run(engine, study, spec, result=RunResult(), error=None, started_at=T0, finished_at=T1)
    assert count(engine, StudyRow) == 1 and count(engine, RunRow) == 2
    assert finished_keys(engine, "s") == {r.key for r in study.runs}


def test_nan_and_inf_round_trip(engine) -> None:
    study = make_study()
    values = [math.nan, math.inf, -math.inf, 0.0, -1.5]
    metrics = [("m", step, v) for step, v in enumerate(values)]
    record_run(engine, study, study.runs[0], result=RunResult(metrics), error=None, started_at=T0, finished_at=T1)
    with Session(engine) as session:
        got = [m.value for m in session.scalars(select(MetricRow).order_by(MetricRow.step))]
    assert math.isnan(got[0])
    assert got[1:] == values[1:]
    with engine.connect() as conn:  # NaN is stored as NULL
        assert conn.exec_driver_sql("SELECT count(*) FROM metrics WHERE value IS NULL").scalar() == 1
