"""``callosum export mlflow STUDY --to DIR``: a study's runs as MLflow runs in a
file-based tracking directory (``pip install 'callosum[mlflow]'``; nothing else needs MLflow).

The mapping (:func:`mlflow_runs`) is plain data and needs no MLflow: experiment = the
study's name (its description as the experiment's note), run name = the run's label
(else its key), params = the flattened resolved config (dotted keys, values as
``callosum results`` stores them), metrics = every metric with its step (outcomes at
step 0, learning curves by epoch), tags = ``callosum.run`` (the key), ``callosum.seed``,
``callosum.status``, ``callosum.study`` and ``callosum.artifact.NAME`` (each file's
absolute path). Exporting again replaces a run exported before (found by its key), so
a directory can be refreshed as a study goes on. Runs of the study file as last run,
of any status (failed ones as FAILED, with their error's last line as a tag).
"""

from __future__ import annotations

import contextlib
import json
import os
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, select
from sqlalchemy.orm import Session

from callosum.framework.store.engines import DEFAULT_URL
from callosum.framework.store.paths import path_resolver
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
    return description, [mlflow_run(study, r, files.get(r.id, [])) for r in rows]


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


def export(study: str, to: Path, db: str | Engine = DEFAULT_URL) -> tuple[str, int, int]:
    """Write the study's runs into the file-based MLflow tracking directory ``to``;
    returns (experiment id, runs written, runs replaced)."""
    try:
        from mlflow.entities import Metric, Param, RunTag
        from mlflow.tracking import MlflowClient
    except ImportError:
        raise ExportError(INSTALL) from None
    description, runs = study_runs(study, db)
    to = Path(to)
    if to.exists() and not to.is_dir():
        raise ExportError(f"--to {to}: not a directory")
    to.mkdir(parents=True, exist_ok=True)
    with _file_store_allowed():
        return _write(MlflowClient(tracking_uri=to.resolve().as_uri()), study, description, runs, Metric, Param, RunTag)


@contextlib.contextmanager
def _file_store_allowed():
    """MLflow 3 keeps its file store behind an opt-in (``MLFLOW_ALLOW_FILE_STORE``); a file
    store is what this command writes. Set for the export only."""
    before = os.environ.get("MLFLOW_ALLOW_FILE_STORE")
    os.environ["MLFLOW_ALLOW_FILE_STORE"] = "true"
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("MLFLOW_ALLOW_FILE_STORE", None)
        else:
            os.environ["MLFLOW_ALLOW_FILE_STORE"] = before


def _write(
    client: Any, study: str, description: str, runs: list[MlflowRun], Metric: Any, Param: Any, RunTag: Any
) -> tuple[str, int, int]:
    experiment = client.get_experiment_by_name(study)
    experiment_id = experiment.experiment_id if experiment else client.create_experiment(study)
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
        if run.status != "RUNNING":
            client.set_terminated(run_id, status=run.status, end_time=run.end_ms)
    return experiment_id, len(runs), replaced
