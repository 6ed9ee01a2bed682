"""``callosum export mlflow STUDY --to mlflow.db``: a study's runs as MLflow runs in an
SQLite tracking database (``pip install 'callosum[mlflow]'``; nothing else needs MLflow).
``--to`` is a SQLite file (created if missing; ``mlflow ui --backend-store-uri
sqlite:///mlflow.db`` opens it) or any tracking URI (``sqlite:///…``, ``postgresql://…``,
``http://…``); no file store, no environment variable.

The mapping (:func:`mlflow_runs`) is plain data and needs no MLflow: experiment = the
study's name (its description as the experiment's note), run name = the run's label
(else its key), params = the flattened resolved config (dotted keys, values as
``callosum results`` stores them), metrics = every metric with its step (outcomes at
step 0, learning curves by epoch), tags = ``callosum.run`` (the key), ``callosum.seed``,
``callosum.status``, ``callosum.study`` and ``callosum.artifact.NAME`` (each file's
absolute path); a run that was probed has its probe results (the rows of
``callosum.probe_results``) as the artifact ``probe_results.parquet`` and their names in
the tag ``callosum.probes``. A new experiment in a SQLite file keeps its artifacts in
``mlartifacts/`` beside it. Exporting again replaces a run exported before (found by its
key), so a database can be refreshed as a study goes on. Runs of the study file as last
run, of any status (failed ones as FAILED, with their error's last line as a tag).
"""

from __future__ import annotations

import json
import logging
import tempfile
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import pandas as pd

from sqlalchemy import Engine, select
from sqlalchemy.orm import Session

from callosum.framework.store.engines import DEFAULT_URL
from callosum.framework.store.paths import path_resolver
from callosum.framework.store.probe_results import probe_frame
from callosum.framework.store.reading import engine_for, study_run_rows
from callosum.framework.store.schema import ArtifactRow, RunRow, StudyRow, flatten

INSTALL = "callosum export mlflow needs MLflow: pip install 'callosum[mlflow]' (or pip install mlflow-skinny)"
STATUS = {"finished": "FINISHED", "failed": "FAILED", "running": "RUNNING"}
PARAM_VALUE_MAX = 6000  # MLflow's limits on a param value, a tag value and one log_batch call
TAG_VALUE_MAX = 5000
BATCH = {"metrics": 1000, "params": 100, "tags": 100}


class ExportError(Exception):
    """The export cannot be done as asked: one line for the user (exit status 2)."""


@dataclass
class MlflowRun:
    """One callosum run as MLflow will hold it."""

    key: str
    name: str
    status: str
    start_ms: int | None
    end_ms: int | None
    params: dict[str, str] = field(default_factory=dict)
    metrics: list[tuple[str, float, int]] = field(default_factory=list)  # (name, value, step)
    tags: dict[str, str] = field(default_factory=dict)
    probes: pd.DataFrame | None = None  # the run's probe results (tidy), None when never probed


def _ms(moment: datetime | None) -> int | None:
    if moment is None:
        return None
    moment = moment if moment.tzinfo else moment.replace(tzinfo=timezone.utc)  # SQLite: naive UTC
    return int(moment.timestamp() * 1000)


def _text(value: Any, limit: int) -> str:
    text = value if isinstance(value, str) else json.dumps(value)
    return text if len(text) <= limit else text[: limit - 1] + "…"


def study_runs(study: str, db: str | Engine = DEFAULT_URL) -> tuple[str, list[MlflowRun]]:
    """(the study's description, its runs mapped to MLflow): the runs of the study file as
    last run, in its order, any status. Raises KeyError for an unknown study."""
    rows = study_run_rows(study, db, load_metrics=True)
    with engine_for(db) as engine, Session(engine) as session:
        resolve = path_resolver(engine)
        description = session.scalar(select(StudyRow.description).where(StudyRow.name == study)) or ""
        files: dict[int, list[tuple[str, str]]] = {}
        query = select(ArtifactRow.run_id, ArtifactRow.name, ArtifactRow.path).where(
            ArtifactRow.run_id.in_([r.id for r in rows])
        )
        for run_id, name, path in session.execute(query):
            files.setdefault(run_id, []).append((name, str(resolve(path))))
        probed = probe_frame(engine, [r.key for r in rows])
    runs = [mlflow_run(study, r, files.get(r.id, [])) for r in rows]
    for run in runs:
        mine = probed[probed["run"] == run.key]
        if len(mine):
            run.probes = mine.reset_index(drop=True)
            run.tags["callosum.probes"] = _text(", ".join(dict.fromkeys(mine["probe"])), TAG_VALUE_MAX)
    return description, runs


def mlflow_run(study: str, row: RunRow, files: list[tuple[str, str]]) -> MlflowRun:
    """One run row (with its metrics loaded) as an :class:`MlflowRun`."""
    config = json.loads(row.config)
    tags = {
        "callosum.run": row.key,
        "callosum.seed": str(row.seed),
        "callosum.status": row.status,
        "callosum.study": study,
    }
    if row.label:
        tags["callosum.label"] = row.label
    if row.error:
        tags["callosum.error"] = _text(row.error.rstrip().splitlines()[-1], TAG_VALUE_MAX)
    tags |= {f"callosum.artifact.{name}": _text(path, TAG_VALUE_MAX) for name, path in files}
    return MlflowRun(
        key=row.key,
        name=row.label or row.key[:8],
        status=STATUS.get(row.status, "FAILED"),
        start_ms=_ms(row.started_at),
        end_ms=_ms(row.finished_at),
        params={k: _text(v, PARAM_VALUE_MAX) for k, v in flatten(config).items()},
        metrics=[(m.name, float(m.value), int(m.step)) for m in sorted(row.metrics, key=lambda m: (m.name, m.step))],
        tags=tags,
    )


def _chunks(items: list[Any], size: int) -> list[list[Any]]:
    return [items[i : i + size] for i in range(0, len(items), size)] or [[]]


def tracking_uri(to: str | Path) -> str:
    """The MLflow tracking URI of ``--to``: a URI as given, else the SQLite file at that
    path (its folder created); a directory, MLflow's old file store, is refused."""
    text = str(to)
    if "://" in text:
        return text
    path = Path(text).expanduser()
    if path.is_dir():
        raise ExportError(
            f"--to {to}: a directory (MLflow's file store); give a SQLite file, e.g. --to mlflow.db, or a tracking URI"
        )
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ExportError(f"--to {to}: cannot create its folder: {exc}") from None
    return f"sqlite:///{path.resolve()}"


def export(study: str, to: str | Path, db: str | Engine = DEFAULT_URL) -> tuple[str, int, int]:
    """Write the study's runs into the MLflow tracking database ``to`` (a SQLite file or
    a tracking URI: :func:`tracking_uri`); returns (experiment id, runs written, runs
    replaced)."""
    try:
        from mlflow.entities import Metric, Param, RunTag
        from mlflow.tracking import MlflowClient
    except ImportError:
        raise ExportError(INSTALL) from None
    description, runs = study_runs(study, db)
    uri = tracking_uri(to)
    sqlite = uri.startswith("sqlite:///")
    artifacts = Path(uri.removeprefix("sqlite:///")).parent / "mlartifacts" if sqlite else None
    quiet = [logging.getLogger(name) for name in ("mlflow", "alembic")]  # "Creating initial MLflow database tables…"
    levels = [log.level for log in quiet]
    for log in quiet:
        log.setLevel(logging.WARNING)
    try:
        client = MlflowClient(tracking_uri=uri)
        return _write(client, study, description, runs, (Metric, Param, RunTag), artifacts)
    finally:
        for log, level in zip(quiet, levels):
            log.setLevel(level)


def _write(
    client: Any,
    study: str,
    description: str,
    runs: list[MlflowRun],
    entities: tuple[Any, Any, Any],
    artifacts: Path | None,
) -> tuple[str, int, int]:
    Metric, Param, RunTag = entities
    experiment = client.get_experiment_by_name(study)
    if experiment is not None:
        experiment_id = experiment.experiment_id
    elif artifacts is not None:  # beside the SQLite file, not in the working directory's ./mlruns
        experiment_id = client.create_experiment(study, artifact_location=(artifacts / study).resolve().as_uri())
    else:
        experiment_id = client.create_experiment(study)
    if description:
        client.set_experiment_tag(experiment_id, "mlflow.note.content", _text(description, TAG_VALUE_MAX))
    replaced = 0
    for run in runs:
        for old in client.search_runs([experiment_id], filter_string=f"tags.`callosum.run` = '{run.key}'"):
            client.delete_run(old.info.run_id)
            replaced += 1
        created = client.create_run(
            experiment_id, start_time=run.start_ms, tags={"callosum.run": run.key}, run_name=run.name
        )
        run_id = created.info.run_id
        stamp = run.end_ms or run.start_ms or 0
        metrics = [Metric(n, v, stamp, s) for n, v, s in run.metrics]
        for part in _chunks([Param(k, v) for k, v in run.params.items()], BATCH["params"]):
            client.log_batch(run_id, params=part)
        for part in _chunks([RunTag(k, v) for k, v in run.tags.items()], BATCH["tags"]):
            client.log_batch(run_id, tags=part)
        for part in _chunks(metrics, BATCH["metrics"]):
            client.log_batch(run_id, metrics=part)
        if run.probes is not None:
            with tempfile.TemporaryDirectory() as tmp:
                path = Path(tmp) / "probe_results.parquet"
                run.probes.to_parquet(path, index=False)
                client.log_artifact(run_id, str(path))
        if run.status != "RUNNING":
            client.set_terminated(run_id, status=run.status, end_time=run.end_ms)
    return experiment_id, len(runs), replaced
