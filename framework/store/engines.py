"""Opening the results database (:func:`connect`): SQLAlchemy on any URL; the default is a
SQLite file in WAL mode whose transactions take the write lock up front (``BEGIN
IMMEDIATE``), so that concurrent drivers queue on the busy timeout instead of failing
mid-transaction. SQLite files are checked before use (read-only ones read, a ``-wal``
included); PostgreSQL (``postgresql+psycopg://``) servers must answer within a timeout.
Anything unusable is a :class:`~callosum.framework.store.errors.DatabaseError` in one
line."""

from __future__ import annotations

import atexit
import math
import os
import shutil
import sqlite3
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, create_engine, event, exc, inspect, make_url

from callosum.framework.store.errors import DatabaseError, MissingDatabase, shown_url
from callosum.framework.store.retry import retrying
from callosum.framework.store.revisions import REVISIONS, migrate, schema_revision

DEFAULT_URL = "sqlite:///results.db"
BUSY_TIMEOUT_MS = 30_000  # SQLite waits this long for a lock before the retry loop (retry.py) takes over
DB_TIMEOUT_S = 30.0  # a database server must answer a connection within this ($CALLOSUM_DB_TIMEOUT)
TIMEOUT_ENV = "CALLOSUM_DB_TIMEOUT"
STATEMENT_TIMEOUTS = 10  # a server statement is cancelled after this many connect timeouts


def connect(url: str = DEFAULT_URL, *, write: bool = True, busy_timeout_ms: int | None = None) -> Engine:
    """An engine on ``url``, checked before use, for writing (the schema migrated to the
    newest revision, :func:`migrate`) or only reading (nothing written: a read-only or
    ``mode=ro`` SQLite file works); a schema newer than this code's is refused.

    SQLite gets a busy timeout, foreign keys and ``BEGIN IMMEDIATE`` (SQLAlchemy's
    documented pysqlite recipe) and, for writers, WAL; a PostgreSQL server must answer
    within :func:`db_timeout` (:func:`server_timeouts`). Anything unusable — a malformed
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
            parsed, connect_args=server_timeouts(parsed), **({"creator": creator} if creator else {})
        )
    except exc.NoSuchModuleError:
        raise DatabaseError(f"unknown database dialect {parsed.drivername!r} in {shown_url(parsed)}") from None
    except ImportError as error:
        raise DatabaseError(
            f"database driver {error.name or parsed.get_driver_name()!r} for {shown_url(parsed)} is "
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
                raise DatabaseError(f"{shown_url(parsed)} holds no callosum results (no runs table)")
            found = schema_revision(connection)
        if found is not None and found not in REVISIONS:
            raise DatabaseError(
                f"{shown_url(parsed)} has schema revision {found}, newer than this callosum's "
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


def server_timeouts(url: Any) -> dict[str, Any]:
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
            waited = server_timeouts(url).get("connect_timeout", url.query.get("connect_timeout"))
            said += f" (no answer within {waited} s; ${TIMEOUT_ENV} or the URL's ?connect_timeout= sets it)"
        return DatabaseError(f"cannot reach the database at {shown_url(url)}: {said}", exit_code=1)
    return DatabaseError(f"database {shown_url(url)}: {said}")
