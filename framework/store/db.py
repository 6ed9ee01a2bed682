"""Results database (DESIGN §10): studies, runs, params, metrics and artifacts — the API
the driver, the probes and the tests use, gathered from the modules that do each job:

- :mod:`~callosum.framework.store.engines` — opening a database (:func:`connect`):
  SQLAlchemy 2 on any URL; the default is a SQLite file in WAL mode whose transactions
  take the write lock up front (``BEGIN IMMEDIATE``), so that concurrent drivers queue
  on the busy timeout instead of failing mid-transaction; PostgreSQL
  (``postgresql+psycopg://``) works as well, within a connection timeout.
- :mod:`~callosum.framework.store.schema` — the tables (ORM rows).
- :mod:`~callosum.framework.store.revisions` — the schema's Alembic revisions
  (``framework/store/migrations``), applied by writers.
- :mod:`~callosum.framework.store.errors` — what cannot be used, in one line.
- :mod:`~callosum.framework.store.retry` — writes that meet a lock held past the busy
  timeout are retried with backoff (:func:`retrying`): a finished computation is never
  dropped for a busy database; a full disk is retried a while, then reported in one
  line (:class:`DatabaseFull`) with nothing half-recorded.
- :mod:`~callosum.framework.store.claims` — drivers claim a run before computing it
  (:func:`claim_run`): the run's row says ``running`` and a claim row names the driver
  and when it last said it was alive, so a second driver on the same database skips
  it, and takes it over once the claim is stale (its driver died: on this host, its
  process is gone; elsewhere, its heartbeat stopped, not counting time the database was
  locked).
- :mod:`~callosum.framework.store.recording` — the driver writes each run in one
  transaction (:func:`record_run`); a run that did not finish is replaced when it is
  recorded again.
- :mod:`~callosum.framework.store.reading` — what is recorded (:func:`finished_keys`).
- :mod:`~callosum.framework.store.paths` — where artifacts are, as stored.

Modules of ``framework/store`` import from those modules themselves; this one only
gathers their names for the code above the store. Its settings (``BUSY_TIMEOUT_MS``,
``FULL_RETRY_S``) are set where they are read: ``engines``, ``retry``.
"""

from __future__ import annotations

from callosum.framework.store.claims import claim_run, driver_id, drop_claim, heartbeat, release_claims
from callosum.framework.store.engines import DEFAULT_URL, connect
from callosum.framework.store.errors import ClaimLost, DatabaseError, DatabaseFull
from callosum.framework.store.paths import DEFAULT_ARTIFACTS, artifact_root, file_sha256, path_resolver, stored_path
from callosum.framework.store.reading import finished_keys, finished_metrics
from callosum.framework.store.recording import RunResult, record_run, register_study
from callosum.framework.store.revisions import REVISIONS, schema_revision
from callosum.framework.store.schema import (
    ArtifactRow,
    Base,
    ClaimRow,
    MetricRow,
    ParamRow,
    ProbeArtifactRow,
    ProbeResultRow,
    ProbeRunRow,
    RunRow,
    StudyRow,
)

__all__ = [
    "DEFAULT_ARTIFACTS",
    "DEFAULT_URL",
    "REVISIONS",
    "ArtifactRow",
    "Base",
    "ClaimLost",
    "ClaimRow",
    "DatabaseError",
    "DatabaseFull",
    "MetricRow",
    "ParamRow",
    "ProbeArtifactRow",
    "ProbeResultRow",
    "ProbeRunRow",
    "RunResult",
    "RunRow",
    "StudyRow",
    "artifact_root",
    "claim_run",
    "connect",
    "driver_id",
    "drop_claim",
    "file_sha256",
    "finished_keys",
    "finished_metrics",
    "heartbeat",
    "path_resolver",
    "record_run",
    "register_study",
    "release_claims",
    "schema_revision",
    "stored_path",
]
