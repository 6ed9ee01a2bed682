"""The schema's Alembic revisions (``framework/store/migrations``): which one a database is
at, and bringing it to the newest (writers only: readers never migrate)."""

from __future__ import annotations

from typing import Any

from sqlalchemy import Engine, inspect, text

from callosum.framework.store.errors import DatabaseError, shown_url
from callosum.framework.store.schema import Base

REVISIONS = ("0001", "0002", "0003", "0004", "0005")  # framework/store/migrations/versions, oldest first
DB_RELATIVE_SINCE = "0004"  # from this revision on, a relative artifact path is relative to the database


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
                f"{shown_url(engine.url)} has schema revision {found or 'from before migrations'}; "
                "upgrading it needs Alembic: pip install 'callosum[postgres]'"
            ) from None
        config = Config()
        config.set_main_option("script_location", "callosum.framework.store:migrations")
        config.attributes["connection"] = connection
        command.upgrade(config, "head")
