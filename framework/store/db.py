"""Results database (DESIGN §10): studies, runs, params, metrics and artifacts.

SQLAlchemy 2 ORM on any URL; the default is a SQLite file in WAL mode whose transactions
take the write lock up front (``BEGIN IMMEDIATE``), so that concurrent drivers queue on the
busy timeout instead of failing mid-transaction. The driver writes each run in one
transaction; a run that did not finish is replaced when it is recorded again.

Drivers claim a run before computing it (:func:`claim_run`): the run's row says
``running`` and a claim row names the driver and when it last said it was alive, so a
second driver on the same database skips it, and takes it over once the claim is stale
(its driver died: on this host, its process is gone; elsewhere, its heartbeat stopped,
not counting time the database was locked, :func:`_dead`). Writes that meet a lock held
past the busy timeout are retried with backoff (:func:`retrying`): a finished
computation is never dropped for a busy database; a full disk is retried a while, then
reported in one line (:class:`DatabaseFull`) with nothing half-recorded.
The schema is versioned by Alembic migrations (``framework/migrations``), applied by
writers; PostgreSQL (``postgresql+psycopg://``) works as well as SQLite.
"""

from __future__ import annotations

import atexit
import hashlib
import json
import math
import os
import random
import shutil
import sqlite3
import sys
import tempfile
import threading
import time
import uuid
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, TypeVar, cast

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
    exc,
    inspect,
    make_url,
    select,
    text,
    update,
)
from sqlalchemy.engine import CursorResult
from sqlalchemy.orm import DeclarativeBase, Mapped, Session, mapped_column, relationship
from sqlalchemy.types import TypeDecorator

from callosum.framework.study import RunSpec, Study
from callosum.framework.provenance import environment
from callosum.framework.store.metric import Metric

DEFAULT_URL = "sqlite:///results.db"
DEFAULT_ARTIFACTS = Path("runs")  # recordings and weights, one folder per study and run
STATUSES = ("running", "finished", "failed")
BUSY_TIMEOUT_MS = 30_000  # SQLite waits this long for a lock before the retry loop takes over
WRITE_RETRY_S = 3600.0  # and the retry loop this long, backing off, before it gives up
FULL_RETRY_S = 60.0  # a write that finds the database's disk full is retried this long (space may be freed)
LOCK_SPAN_S = 1.0  # a write that waited this long found the database locked (see _LockWatch)
DB_TIMEOUT_S = 30.0  # a database server must answer a connection within this ($CALLOSUM_DB_TIMEOUT)
TIMEOUT_ENV = "CALLOSUM_DB_TIMEOUT"
STATEMENT_TIMEOUTS = 10  # a server statement is cancelled after this many connect timeouts
REVISIONS = ("0001", "0002", "0003", "0004", "0005")  # framework/store/migrations/versions, oldest first
DB_RELATIVE_SINCE = "0004"  # from this revision on, a relative artifact path is relative to the database
T = TypeVar("T")


class DatabaseError(Exception):
    """A database that cannot be used as given, in one line; ``exit_code`` 2 for a bad URL
    or file, 1 for a server that does not answer (it may answer later)."""

    def __init__(self, message: str, exit_code: int = 2) -> None:
        super().__init__(message)
        self.exit_code = exit_code


class MissingDatabase(DatabaseError, FileNotFoundError):
    """Reading a SQLite database that does not exist (reading never creates one)."""


class DatabaseFull(DatabaseError):
    """A write the database's disk had no room for, retried for :data:`FULL_RETRY_S`
    (exit code 1: it works again once space is freed); ``cause`` says what the database
    said and how long it was retried, ``then`` what to do."""

    def __init__(self, cause: str, then: str = "free space and run again") -> None:
        super().__init__(f"the database's disk is full ({cause}); {then}", exit_code=1)
        self.cause = cause


class ClaimLost(Exception):
    """This driver's claim on a run was taken over (it was thought dead), or the run was
    recorded meanwhile by another driver: its result is not recorded, and its attempt's
    artifacts are not moved into place."""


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


@dataclass
class RunResult:
    """What a worker returns: metrics as (name, step, value), artifacts as (name, path)."""

    metrics: list[Metric] = field(default_factory=list)
    artifacts: list[tuple[str, Path]] = field(default_factory=list)


def connect(url: str = DEFAULT_URL, *, write: bool = True, busy_timeout_ms: int | None = None) -> Engine:
    """An engine on ``url``, checked before use, for writing (the schema migrated to the
    newest revision, :func:`migrate`) or only reading (nothing written: a read-only or
    ``mode=ro`` SQLite file works); a schema newer than this code's is refused.

    SQLite gets a busy timeout, foreign keys and ``BEGIN IMMEDIATE`` (SQLAlchemy's
    documented pysqlite recipe) and, for writers, WAL; a PostgreSQL server must answer
    within :func:`db_timeout` (:func:`_server_timeouts`). Anything unusable — a malformed
    URL, an unknown dialect, a missing driver, a file that is no database, a read-only
    database to write, a server that does not answer — raises :class:`DatabaseError`.
    """
    try:
        parsed = make_url(url)
    except exc.ArgumentError:
        raise DatabaseError(f"malformed database URL {url!r} (expected e.g. sqlite:///results.db)") from None
    creator = None
    if parsed.get_backend_name() == "sqlite":
        parsed = _sqlite_url(parsed, write)
        creator = None if write else _wal_copy(parsed)  # the URL stays the file's: artifact paths
    try:
        engine = create_engine(
            parsed, connect_args=_server_timeouts(parsed), **({"creator": creator} if creator else {})
        )
    except exc.NoSuchModuleError:
        raise DatabaseError(f"unknown database dialect {parsed.drivername!r} in {_shown(parsed)}") from None
    except ImportError as error:
        raise DatabaseError(
            f"database driver {error.name or parsed.get_driver_name()!r} for {_shown(parsed)} is "
            "not installed (PostgreSQL: pip install 'callosum[postgres]')"
        ) from None
    if engine.dialect.name == "sqlite":
        timeout = BUSY_TIMEOUT_MS if busy_timeout_ms is None else busy_timeout_ms

        @event.listens_for(engine, "connect")
        def _on_connect(dbapi_connection: Any, _record: Any) -> None:
            dbapi_connection.isolation_level = None  # SQLAlchemy emits BEGIN itself
            cursor = dbapi_connection.cursor()
            if write:  # WAL is a property of the file: a reader never needs to set it
                cursor.execute("PRAGMA journal_mode=WAL")
            cursor.execute(f"PRAGMA busy_timeout={int(timeout)}")
            cursor.execute("PRAGMA foreign_keys=ON")
            cursor.close()

        if write:  # readers take no write lock (and read-only files allow none)

            @event.listens_for(engine, "begin")
            def _on_begin(connection: Any) -> None:
                connection.exec_driver_sql("BEGIN IMMEDIATE")

    try:
        with engine.connect() as connection:
            if not write and not inspect(connection).has_table("runs"):
                raise DatabaseError(f"{_shown(parsed)} holds no callosum results (no runs table)")
            found = schema_revision(connection)
        if found is not None and found not in REVISIONS:
            raise DatabaseError(
                f"{_shown(parsed)} has schema revision {found}, newer than this callosum's "
                f"{REVISIONS[-1]}: upgrade callosum to use it"
            )
        if write and found != REVISIONS[-1]:
            retrying(lambda: migrate(engine))
    except exc.DBAPIError as error:
        engine.dispose()
        raise _database_error(parsed, error) from None
    except DatabaseError:
        engine.dispose()
        raise
    return engine


def db_timeout() -> float:
    """Seconds a database server has to answer a connection: ``$CALLOSUM_DB_TIMEOUT``, else
    :data:`DB_TIMEOUT_S`; anything but a positive number is a bad setting (exit 2)."""
    given = os.environ.get(TIMEOUT_ENV, "").strip()
    if not given:
        return DB_TIMEOUT_S
    try:
        seconds = float(given)
    except ValueError:
        seconds = math.nan
    if not math.isfinite(seconds) or seconds <= 0:
        raise DatabaseError(f"{TIMEOUT_ENV}={given!r}: expected a positive number of seconds")
    return seconds


def _server_timeouts(url: Any) -> dict[str, Any]:
    """libpq's connection parameters that bound every wait on a PostgreSQL server (psycopg
    3 and psycopg2), unless the URL's query sets them itself: ``connect_timeout`` covers
    the whole connection, startup and authentication included (a server that accepts and
    never answers); keepalives and ``tcp_user_timeout`` notice a peer that vanished while
    a statement ran; ``statement_timeout`` has the server cancel a statement (a lock
    waited on) after :data:`STATEMENT_TIMEOUTS` connect timeouts. Other dialects: none."""
    if url.get_backend_name() != "postgresql" or url.get_driver_name() not in ("psycopg", "psycopg2"):
        return {}
    given = url.query.get("connect_timeout")
    seconds = db_timeout() if given is None else float(given) if _number(given) else DB_TIMEOUT_S
    args: dict[str, Any] = {
        "connect_timeout": max(2, math.ceil(seconds)),  # libpq's own floor is 2 s
        "keepalives": 1,
        "keepalives_idle": max(1, math.ceil(seconds)),
        "keepalives_interval": max(1, math.ceil(seconds / 3)),
        "keepalives_count": 3,
        "tcp_user_timeout": max(1000, math.ceil(1000 * seconds)),
        "options": f"-c statement_timeout={max(1000, math.ceil(1000 * seconds * STATEMENT_TIMEOUTS))}",
    }
    return {key: value for key, value in args.items() if key not in url.query}


def _number(text: Any) -> bool:
    try:
        return math.isfinite(float(text)) and float(text) > 0
    except (TypeError, ValueError):
        return False


def schema_revision(connection: Any) -> str | None:
    """The Alembic revision the database's schema is at; None before migrations existed."""
    if not inspect(connection).has_table("alembic_version"):
        return None
    return connection.execute(text("SELECT version_num FROM alembic_version")).scalar()


def migrate(engine: Engine) -> None:
    """Bring the schema to the newest revision with Alembic (``framework/migrations``), in
    one transaction that also serialises concurrent drivers: SQLite's ``BEGIN IMMEDIATE``,
    a PostgreSQL advisory lock. Without Alembic (an install without the ``postgres`` or
    ``test`` extra) a new database is still set up, created whole and stamped; an existing
    one older than this callosum is refused, naming what to install."""
    with engine.begin() as connection:
        if connection.dialect.name == "postgresql":
            connection.exec_driver_sql("SET LOCAL statement_timeout = 0")  # a migration may take long
            connection.exec_driver_sql("SELECT pg_advisory_xact_lock(1999)")
        found = schema_revision(connection)
        if found == REVISIONS[-1]:
            return  # another driver migrated it while this one waited for the lock
        try:
            from alembic import command
            from alembic.config import Config
        except ImportError:
            if found is None and not inspect(connection).has_table("runs"):
                Base.metadata.create_all(connection)
                connection.execute(text("CREATE TABLE alembic_version (version_num VARCHAR(32) PRIMARY KEY)"))
                connection.execute(text("INSERT INTO alembic_version VALUES (:v)"), {"v": REVISIONS[-1]})
                return
            raise DatabaseError(
                f"{_shown(engine.url)} has schema revision {found or 'from before migrations'}; "
                "upgrading it needs Alembic: pip install 'callosum[postgres]'"
            ) from None
        config = Config()
        config.set_main_option("script_location", "callosum.framework.store:migrations")
        config.attributes["connection"] = connection
        command.upgrade(config, "head")


def _shown(url: Any) -> str:
    return url.render_as_string(hide_password=True)


def _sqlite_url(url: Any, write: bool) -> Any:
    """Check a SQLite file up front (SQLite itself would only say "unable to open database
    file"); a read-only file, for reading, is opened immutable (no ``-shm`` file needed)
    unless a ``-wal`` beside it holds transactions not yet in the file, which immutable
    would ignore: then it is opened ``mode=ro``, and :func:`_wal_copy` reads a copy where
    SQLite cannot read the ``-wal`` in place."""
    database, query = url.database, url.query
    if database in (None, "", ":memory:") or query.get("mode") == "memory":
        return url
    path = Path(database[len("file:") :] if database.startswith("file:") else database)
    if path.is_dir():
        raise DatabaseError(f"{path} is a directory, not a database file")
    if not path.parent.is_dir():
        raise DatabaseError(f"{path}: no such directory {path.parent}")
    if not path.exists():
        if not write:
            raise MissingDatabase(f"no results database at {path}")
        return url
    with path.open("rb") as f:
        header = f.read(16)
    if header and header != b"SQLite format 3\x00":
        raise DatabaseError(f"{path} is not a SQLite database")
    read_only = query.get("mode") == "ro" or read_only_file(path)
    if read_only and write:
        raise DatabaseError(f"{path} is read-only: results cannot be written there")
    if read_only and query.get("mode") != "ro":
        immutable = {} if pending_wal(path) else {"immutable": "1"}
        return url.set(database=f"file:{path}", query={"mode": "ro", **immutable, "uri": "true"})
    return url


def read_only_file(path: Path) -> bool:
    """Can ``path`` not be written (its mode, or a read-only file system; root ignores the first)?"""
    return not os.access(path, os.W_OK) or _read_only_fs(path)


def _read_only_fs(path: Path) -> bool:
    return bool(os.statvfs(path).f_flag & os.ST_RDONLY)


def pending_wal(path: Path) -> bool:
    """Does a ``-wal`` beside ``path`` hold frames (committed transactions, perhaps not
    yet checkpointed into the file)? Its 32-byte header alone holds none."""
    wal = path.with_name(path.name + "-wal")
    return wal.is_file() and wal.stat().st_size > 32


_COPIES: dict[tuple[str, int, int, int, int], Path] = {}  # a read-only database and its -wal, as copied


def _wal_copy(url: Any) -> Callable[[], Any] | None:
    """For reading a ``mode=ro`` SQLite file whose ``-wal`` SQLite cannot read in place (no
    ``-shm`` beside it and none can be made there: read-only media), connections on a copy
    of the file and its ``-wal`` in a temporary folder, made once per process (while they
    are unchanged) and removed at exit: the copy's WAL is applied there, so every
    committed transaction is read. None where SQLite reads the file itself. A copy that
    cannot be made raises :class:`DatabaseError` saying so."""
    database = url.database or ""
    if url.query.get("mode") != "ro" or url.query.get("immutable") or database in ("", ":memory:"):
        return None
    path = Path(database[len("file:") :] if database.startswith("file:") else database)
    if not path.is_file() or not pending_wal(path) or _reads_in_place(path):
        return None
    wal = path.with_name(path.name + "-wal")
    db_stat, wal_stat = path.stat(), wal.stat()
    key = (str(path.resolve()), db_stat.st_size, db_stat.st_mtime_ns, wal_stat.st_size, wal_stat.st_mtime_ns)
    if key not in _COPIES:
        try:
            folder = Path(tempfile.mkdtemp(prefix="callosum-read-"))
            atexit.register(shutil.rmtree, folder, True)
            shutil.copyfile(path, folder / path.name)
            shutil.copyfile(wal, folder / wal.name)
        except OSError as error:
            raise DatabaseError(
                f"{path}: its -wal holds transactions that SQLite cannot read where they are (read-only, "
                f"no -shm file beside them), and copying them to read failed ({error.strerror or error}); "
                f"copy {path.name} with {wal.name} to writable storage and read the copy"
            ) from None
        _COPIES[key] = folder / path.name
    copy = _COPIES[key]
    return lambda: sqlite3.connect(f"file:{copy}?mode=ro", uri=True, check_same_thread=False)


def _reads_in_place(path: Path) -> bool:
    """Can SQLite read ``path`` read-only with its ``-wal``? It needs a ``-shm`` file beside
    them, which it makes where it can write and reads where one already is."""
    try:
        connection = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        try:
            connection.execute("SELECT count(*) FROM sqlite_master").fetchone()
        finally:
            connection.close()
    except sqlite3.Error:
        return False
    return True


def _database_error(url: Any, error: exc.DBAPIError) -> DatabaseError:
    """One line for a driver's error: the URL and the first line of what it said."""
    said = str(error.orig).strip().splitlines()[0] if str(error.orig).strip() else type(error.orig).__name__
    if url.get_backend_name() == "sqlite":
        if "readonly" in said or "read-only" in said:
            return DatabaseError(f"{url.database} is read-only: results cannot be written there")
        return DatabaseError(f"{url.database}: {said}")
    if isinstance(error, exc.OperationalError):
        if "timeout" in said.lower() or "timed out" in said.lower():
            waited = _server_timeouts(url).get("connect_timeout", url.query.get("connect_timeout"))
            said += f" (no answer within {waited} s; ${TIMEOUT_ENV} or the URL's ?connect_timeout= sets it)"
        return DatabaseError(f"cannot reach the database at {_shown(url)}: {said}", exit_code=1)
    return DatabaseError(f"database {_shown(url)}: {said}")


def retrying(write: Callable[[], T], *, deadline_s: float | None = None, say: Callable[[str], None] | None = None) -> T:
    """``write()``, retried with exponential backoff (capped at 10 s, with jitter) while the
    database is locked or a concurrent writer won a race (a unique key inserted at once,
    a serialisation failure): a lock held past the busy timeout costs time, not results.
    A disk too full for the write is retried for :data:`FULL_RETRY_S` (at most until the
    deadline): then :class:`DatabaseFull`, in one line."""
    start = time.monotonic()
    deadline = start + (WRITE_RETRY_S if deadline_s is None else deadline_s)
    delay, conflicts, noted_full = 0.05, 0, False
    while True:
        try:
            return write()
        except (exc.OperationalError, exc.IntegrityError) as error:
            conflicts += isinstance(error, exc.IntegrityError)
            said = (str(error.orig).strip().splitlines() or [type(error.orig).__name__])[0]
            full = _disk_full(error)
            full_until = min(deadline, start + FULL_RETRY_S)
            if full and time.monotonic() + delay > full_until:
                raise DatabaseFull(f"{said}; retried for {time.monotonic() - start:.0f} s") from None
            if not (full or _transient(error)) or conflicts > 3 or time.monotonic() + delay > deadline:
                raise
            if not full:
                (say or _warn)(f"database busy ({said}); retrying in {delay:.1f} s")
            elif not noted_full:  # once: the retries end in one line either way
                (say or _warn)(f"database full ({said}); retrying for up to {full_until - start:.0f} s")
                noted_full = True
            time.sleep(delay * (1 + random.random() / 2))
            delay = min(delay * 2, 10.0)


def _transient(error: exc.DBAPIError) -> bool:
    said = str(error.orig).lower()
    if isinstance(error, exc.IntegrityError):
        return "unique" in said or "duplicate" in said
    return any(s in said for s in ("locked", "busy", "could not serialize", "deadlock"))


def _disk_full(error: exc.DBAPIError) -> bool:
    """SQLite's SQLITE_FULL, PostgreSQL's disk_full (53100) and ENOSPC as drivers word them."""
    said = str(error.orig).lower()
    code = getattr(error.orig, "sqlstate", None) or getattr(error.orig, "pgcode", None)
    return code == "53100" or any(s in said for s in ("disk is full", "disk full", "no space left", "could not extend"))


def _warn(message: str) -> None:
    print(message, file=sys.stderr)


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
    query = select(RunRow.key).join(StudyRow).where(StudyRow.name == study_name, RunRow.status == "finished")
    with Session(engine) as session:
        return set(session.scalars(query))


def driver_id() -> str:
    """This driver's name in claims: host, process, a random part and, where ``/proc``
    tells it, when the process started (a pid reused later names another process)."""
    started = _process_stat(os.getpid())
    return f"{os.uname().nodename}:{os.getpid()}:{uuid.uuid4().hex[:8]}" + (f":{started[1]}" if started else "")


_LIVE_HERE: set[str] = set()  # owners this process claimed runs for and has not released


class _LockWatch:
    """When this process found one database locked, as wall-clock spans: a write waited
    on it (:data:`LOCK_SPAN_S` or longer), failed on it, or is still waiting. A lock
    that blocked this process's writes blocked every driver's heartbeat as well, so
    :func:`_dead` does not count that time against another driver's heartbeat."""

    def __init__(self) -> None:
        self.guard = threading.Lock()
        self.spans: deque[tuple[float, float]] = deque(maxlen=1000)
        self.waiting: dict[int, float] = {}  # writes in progress: since when
        self.blocked_since: float | None = None  # a write failed on the lock and none succeeded since

    @contextmanager
    def write(self) -> Iterator[None]:
        token, start = object(), time.time()
        with self.guard:
            self.waiting[id(token)] = start
        try:
            yield
        except exc.OperationalError as error:
            if _transient(error):
                with self.guard:
                    self.blocked_since = start if self.blocked_since is None else min(self.blocked_since, start)
            raise
        else:
            end = time.time()
            with self.guard:
                since = start if self.blocked_since is None else min(self.blocked_since, start)
                self.blocked_since = None
                if end - since >= LOCK_SPAN_S:
                    self.spans.append((since, end))
        finally:
            with self.guard:
                del self.waiting[id(token)]

    def locked(self, since: float, until: float) -> float:
        """Seconds of ``[since, until]`` this process found the database locked."""
        with self.guard:
            spans = [*self.spans, *((start, until) for start in self.waiting.values())]
            if self.blocked_since is not None:
                spans.append((self.blocked_since, until))
        total, reached = 0.0, since
        for start, end in sorted(spans):
            start, end = max(start, reached), min(end, until)
            if end > start:
                total, reached = total + end - start, end
        return total


_WATCHES: dict[str, _LockWatch] = {}


def _watch(engine: Engine) -> _LockWatch:
    """The lock watch of ``engine``'s database (shared by engines on one URL)."""
    return _WATCHES.setdefault(engine.url.render_as_string(hide_password=False), _LockWatch())


def claim_run(
    engine: Engine, study: Study, spec: RunSpec, owner: str, *, stale_after_s: float, rebuild: bool = False
) -> str | None:
    """Claim ``spec`` for driver ``owner`` and return the attempt's name, or None when the
    run is finished or claimed by another driver that sent a heartbeat within
    ``stale_after_s``. A failed or stale run is taken over: its row is replaced by one
    saying ``running``. With ``rebuild`` a finished run is claimed too and its row stays
    as it is until :func:`record_run` (``replace``) commits the rebuilt one. The study
    must be registered (:func:`register_study`)."""

    def claim() -> str | None:
        with Session(engine) as session, session.begin():
            study_id = session.scalar(select(StudyRow.id).where(StudyRow.name == study.name))
            if study_id is None:
                raise ValueError(f"study {study.name!r} is not registered")
            run = session.scalar(
                select(RunRow).where(RunRow.study_id == study_id, RunRow.key == spec.key).with_for_update()
            )
            if run is not None and run.status == "finished" and not rebuild:
                return None
            now = datetime.now(timezone.utc)
            claim = session.get(ClaimRow, (study_id, spec.key), with_for_update=True)
            if claim is not None and claim.owner != owner and not _dead(claim, now, stale_after_s, watch):
                return None
            if run is not None and run.status != "finished":
                session.delete(run)
                session.flush()
            if run is None or run.status != "finished":  # a rebuilt run's finished row stays until replaced
                session.add(_run_row(study_id, spec, status="running", started_at=now))
            attempt = uuid.uuid4().hex[:12]
            if claim is None:
                session.add(ClaimRow(study_id=study_id, key=spec.key, owner=owner, attempt=attempt, heartbeat_at=now))
            else:
                claim.owner, claim.attempt, claim.heartbeat_at = owner, attempt, now
            return attempt

    watch = _watch(engine)
    with watch.write():  # its own wait for the lock counts as the database locked
        attempt = retrying(claim)
    if attempt is not None:
        _LIVE_HERE.add(owner)
    return attempt


def _dead(claim: ClaimRow, now: datetime, stale_after_s: float, watch: _LockWatch | None = None) -> bool:
    """Has the claim's driver stopped? A driver on this host is asked directly: a process
    gone (a ``kill -9``) or another one under its pid is dead at once, a live one is not,
    however old its heartbeat (a lock may have kept it from beating; it beats once the
    lock is released). A driver elsewhere is dead once its heartbeat is ``stale_after_s``
    old, not counting the time this process found the database locked since (``watch``,
    :class:`_LockWatch`): that lock blocked its heartbeat too."""
    host, pid, _, started, *_ = claim.owner.split(":") + ["", "", ""]  # host:pid:token[:start]
    if host == os.uname().nodename and pid.isdigit():
        if int(pid) == os.getpid():
            return claim.owner not in _LIVE_HERE
        return not _process_alive(int(pid), started)
    beat = _aware(claim.heartbeat_at)
    locked = watch.locked(beat.timestamp(), now.timestamp()) if watch is not None else 0.0
    return (now - beat).total_seconds() - locked >= stale_after_s


def _process_alive(pid: int, started: str = "") -> bool:
    """Is process ``pid`` running (not a zombie), and the one that started at ``started``
    (ticks since boot, as :func:`driver_id` wrote it) where that is known?"""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        pass
    stat = _process_stat(pid)
    if stat is None:
        return True
    state, start = stat
    return state != "Z" and (not started or start == started)


def _process_stat(pid: int) -> tuple[str, str] | None:
    """A process's state letter and start time (``/proc/PID/stat``); None without ``/proc``."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (fields[0], fields[19]) if len(fields) > 19 else None


def heartbeat(engine: Engine, owner: str) -> int:
    """Say that ``owner`` is alive: refresh every claim it holds; returns how many. Not
    retried here (the driver's heartbeat thread tries again soon); a lock met is noted
    (:class:`_LockWatch`)."""
    with _watch(engine).write(), Session(engine) as session, session.begin():
        now = datetime.now(timezone.utc)
        # an UPDATE's result is a CursorResult (with rowcount); Session.execute is typed Result
        result = session.execute(update(ClaimRow).where(ClaimRow.owner == owner).values(heartbeat_at=now))
        return cast("CursorResult[Any]", result).rowcount


def release_claims(engine: Engine, owner: str, *, deadline_s: float = 30.0) -> None:
    """Give up ``owner``'s claims (an interrupted driver): their runs, never recorded, are
    removed, so the next driver starts them at once instead of waiting for staleness.
    Whether or not that write succeeds, ``owner`` is no longer live in this process."""

    def release() -> None:
        with Session(engine) as session, session.begin():
            for claim in session.scalars(select(ClaimRow).where(ClaimRow.owner == owner)).all():
                run = session.scalar(
                    select(RunRow).where(
                        RunRow.study_id == claim.study_id, RunRow.key == claim.key, RunRow.status == "running"
                    )
                )
                if run is not None:
                    session.delete(run)  # with its params (an ORM cascade)
                session.delete(claim)

    try:
        with _watch(engine).write():
            retrying(release, deadline_s=deadline_s)
    finally:
        _LIVE_HERE.discard(owner)


def drop_claim(engine: Engine, study: Study, key: str, owner: str) -> None:
    """End ``owner``'s claim on run ``key`` without recording anything (a rebuild that
    failed or disagreed): a ``running`` row of it goes, a finished one stays as it was."""

    def drop() -> None:
        with Session(engine) as session, session.begin():
            study_id = session.scalar(select(StudyRow.id).where(StudyRow.name == study.name))
            claim = session.get(ClaimRow, (study_id, key), with_for_update=True)
            if claim is None or claim.owner != owner:
                return
            run = session.scalar(
                select(RunRow).where(RunRow.study_id == study_id, RunRow.key == key, RunRow.status == "running")
            )
            if run is not None:
                session.delete(run)
            session.delete(claim)

    retrying(drop, deadline_s=30.0)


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
            run = _run_row(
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

    with _watch(engine).write():
        return retrying(write, deadline_s=deadline_s)


def _put_back(moved: list[tuple[Path, Path, Path | None]]) -> None:
    """Undo :func:`record_run`'s moves after its transaction failed: each file goes back
    to its attempt's folder, and what it replaced back in place."""
    for src, dst, kept in reversed(moved):
        if dst.exists() and not src.exists():
            os.replace(dst, src)
        if kept is not None and kept.exists():
            os.replace(kept, dst)


def run_provenance(session: Session, run: RunRow) -> dict[str, Any]:
    """A run's recorded provenance; empty for runs recorded before it was (and for a
    database whose schema is older than revision 0005, which readers leave as it is)."""
    if "provenance" not in {c["name"] for c in inspect(session.get_bind()).get_columns("runs")}:
        return {}
    text_ = session.scalar(select(RunRow.provenance).where(RunRow.id == run.id))
    return json.loads(text_) if text_ else {}


def _run_row(study_id: int, spec: RunSpec, *, status: str, started_at: datetime | None) -> RunRow:
    config = spec.resolved()
    return RunRow(
        study_id=study_id,
        key=spec.key,
        label=spec.label,
        status=status,
        seed=spec.seed,
        config=json.dumps(config),  # field order, for readable param columns
        started_at=started_at,
        provenance=json.dumps({"code": spec.code, **environment(spec.code)}),
        params=[ParamRow(key=k, value=_param_text(v)) for k, v in flatten(config).items()],
    )


def _aware(moment: datetime) -> datetime:
    """SQLite hands back naive datetimes; they were written in UTC."""
    return moment if moment.tzinfo else moment.replace(tzinfo=timezone.utc)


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


def artifact_root(db: Engine | Any) -> Path | None:
    """The folder relative artifact paths are stored against: a SQLite file database's own
    folder (absolute), so that the database and its ``runs/`` move together and read the
    same from any working directory; None for other databases (PostgreSQL, in memory),
    which store absolute paths."""
    url = db.url if isinstance(db, Engine) else make_url(db) if isinstance(db, str) else db
    if url.get_backend_name() != "sqlite":
        return None
    database = url.database or ""
    if database.startswith("file:"):
        database = database[len("file:") :]
    if database in ("", ":memory:") or url.query.get("mode") == "memory":
        return None
    return Path(os.path.abspath(database)).parent


def stored_path(path: Path | str, root: Path | None) -> str:
    """How an artifact's path is stored: relative to ``root`` (:func:`artifact_root`) when
    the file lies under it, else absolute; never relative to the working directory."""
    absolute = Path(os.path.abspath(path))
    if root is not None:
        try:
            return absolute.relative_to(root).as_posix()
        except ValueError:
            pass
    return str(absolute)


def artifact_base(engine: Engine) -> Path:
    """The folder relative stored artifact paths are read against: the SQLite database's
    folder; the working directory for a database not yet at revision 0004 (or one that is
    no SQLite file, where only such old rows are relative)."""
    root = artifact_root(engine)
    with engine.connect() as connection:
        found = schema_revision(connection)
    legacy = found is None or (found in REVISIONS and REVISIONS.index(found) < REVISIONS.index(DB_RELATIVE_SINCE))
    return Path.cwd() if legacy or root is None else root


def path_resolver(engine: Engine) -> Callable[[str], Path]:
    """Stored artifact path → usable path: an absolute one as is, a relative one under the
    database's folder; in a database not yet migrated to revision 0004 (a reader does not
    migrate), a relative path keeps its old meaning, relative to the working directory."""
    base = artifact_base(engine)

    def resolve(stored: str) -> Path:
        path = Path(stored)
        return path if path.is_absolute() else base / path

    return resolve


def _param_text(value: Any) -> str:
    return value if isinstance(value, str) else json.dumps(value)


def _checksum(path: Path) -> tuple[str, int]:
    """The file's sha256 and size."""
    return file_sha256(path), path.stat().st_size


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with Path(path).open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()
