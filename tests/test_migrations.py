"""Alembic migrations: the migrated schema is the ORM's, a database made by the schema
before migrations (commit a58df47) is upgraded with its data, a newer schema is refused,
and without Alembic a new database is still set up (SQLite and PostgreSQL)."""

from __future__ import annotations

import sqlite3
import sys
from datetime import datetime, timezone
from pathlib import Path

import pytest
from sqlalchemy import create_engine, text

from callosum.framework.store import db, results
from test_db import make_study

alembic = pytest.importorskip("alembic", reason="Alembic is not installed: pip install 'callosum[postgres]'")
from alembic import command  # noqa: E402
from alembic.autogenerate import compare_metadata  # noqa: E402
from alembic.config import Config  # noqa: E402
from alembic.migration import MigrationContext  # noqa: E402
from alembic.script import ScriptDirectory  # noqa: E402

OLD_SCHEMA = Path(__file__).parent / "data" / "schema_a58df47.sql"
NOW = datetime(2024, 1, 1, tzinfo=timezone.utc)


def alembic_config(connection) -> Config:
    config = Config()
    config.set_main_option("script_location", "callosum.framework.store:migrations")
    config.attributes["connection"] = connection
    return config


def schema_differences(url: str) -> list:
    engine = create_engine(url)
    with engine.connect() as connection:
        diff = compare_metadata(MigrationContext.configure(connection), db.Base.metadata)
    engine.dispose()
    return diff


def make_old_database(url: str) -> None:
    """A database as commit a58df47 wrote it (no alembic_version), with one finished run."""
    engine = create_engine(url)
    if engine.dialect.name == "sqlite":
        with sqlite3.connect(engine.url.database) as conn:
            conn.executescript(OLD_SCHEMA.read_text())
    else:  # the same schema, from revision 0001, then unversioned again
        with engine.begin() as connection:
            command.upgrade(alembic_config(connection), "0001")
            connection.execute(text("DROP TABLE alembic_version"))
    with engine.begin() as connection:
        connection.execute(
            text(
                "INSERT INTO studies (id, name, description, path, reference, created_at) "
                "VALUES (1, 'old', '', 'old.toml', '{}', :t)"
            ),
            {"t": NOW},
        )
        connection.execute(text("INSERT INTO study_runs VALUES (1, 'k1', 0)"))
        connection.execute(
            text(
                "INSERT INTO runs (id, study_id, key, label, status, seed, config) "
                "VALUES (1, 1, 'k1', 'a', 'finished', 3, '{\"seed\": 3}')"
            )
        )
        connection.execute(text("INSERT INTO metrics (run_id, name, step, value) VALUES (1, 'reached', 0, 0.5)"))
    engine.dispose()


def test_revisions_are_the_ones_the_code_knows() -> None:
    script = ScriptDirectory.from_config(alembic_config(None))
    chain = [r.revision for r in reversed(list(script.walk_revisions()))]
    assert tuple(chain) == db.REVISIONS and script.get_current_head() == db.REVISIONS[-1]


def test_a_new_database_has_the_orms_schema(db_url) -> None:
    db.connect(db_url).dispose()
    assert schema_differences(db_url) == []


def test_a_database_from_before_migrations_is_upgraded(db_url) -> None:
    make_old_database(db_url)
    engine = db.connect(db_url)
    with engine.connect() as connection:
        assert db.schema_revision(connection) == db.REVISIONS[-1]
    assert schema_differences(db_url) == []
    tidy = results.metrics("old", db=engine)
    assert tidy[["run", "name", "value"]].values.tolist() == [["k1", "reached", 0.5]]
    study = make_study("new")  # and the upgraded database takes new runs and claims
    db.register_study(engine, study)
    assert db.claim_run(engine, study, study.runs[0], "me", stale_after_s=60)
    db.record_run(
        engine,
        study,
        study.runs[0],
        result=db.RunResult([("x", 0, 1.0)]),
        error=None,
        started_at=NOW,
        finished_at=NOW,
        owner="me",
    )
    assert db.finished_keys(engine, "new") == {study.runs[0].key}
    engine.dispose()


def test_a_database_at_an_older_revision_is_upgraded(db_url) -> None:
    engine = create_engine(db_url)
    with engine.begin() as connection:
        command.upgrade(alembic_config(connection), "0002")
    engine.dispose()
    db.connect(db_url).dispose()
    assert schema_differences(db_url) == []


def test_readers_read_an_older_revision_without_migrating_it(db_url) -> None:
    from callosum.framework.store.inspection import run_record

    make_old_database(db_url)
    engine = create_engine(db_url)
    with engine.begin() as connection:
        command.upgrade(alembic_config(connection), "0004")  # before runs.provenance
    engine.dispose()
    assert results.runs("old", db=db_url)["run"].tolist() == ["k1"]
    assert run_record("k1", db=db_url).provenance == {}  # recorded before provenance was
    with create_engine(db_url).connect() as connection:
        assert db.schema_revision(connection) == "0004"  # a reader leaves it as it is


def test_a_newer_schema_is_refused(db_url) -> None:
    db.connect(db_url).dispose()
    engine = create_engine(db_url)
    with engine.begin() as connection:
        connection.execute(text("UPDATE alembic_version SET version_num = '0999'"))
    engine.dispose()
    for write in (True, False):
        with pytest.raises(
            db.DatabaseError, match=f"has schema revision 0999, newer than this callosum's {db.REVISIONS[-1]}: upgrade"
        ):
            db.connect(db_url, write=write)


def test_without_alembic_a_new_database_is_set_up_and_an_old_one_refused(tmp_path, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "alembic", None)  # `import alembic` now fails
    new = f"sqlite:///{tmp_path / 'new.db'}"
    db.connect(new).dispose()
    old = f"sqlite:///{tmp_path / 'old.db'}"
    monkeypatch.undo()
    make_old_database(old)
    monkeypatch.setitem(sys.modules, "alembic", None)
    with pytest.raises(db.DatabaseError, match="from before migrations; upgrading it needs Alembic"):
        db.connect(old)
    monkeypatch.undo()
    assert schema_differences(new) == []
    engine = db.connect(new)  # stamped at the newest revision: nothing to migrate
    with engine.connect() as connection:
        assert db.schema_revision(connection) == db.REVISIONS[-1]
    engine.dispose()
