"""Where a search's optuna study lives: beside the runs it scored.

- a SQLite results database (``sqlite:///results.db``): optuna's journal storage, in the
  file ``results.STUDY.optuna.log`` beside it (optuna advises its journal over SQLite for
  studies several processes write: SQLite's file locks serialise them badly, and fail
  on network file systems);
- a PostgreSQL one: optuna's RDB storage in the same database, in a schema of its own
  (``optuna``), since optuna's tables share names with the results database's
  (``studies``, ``alembic_version``). Parallel workers (``callosum tune`` on several hosts
  against one URL) share its trials;
- anything else, or a storage of your own: ``--storage URL`` (any URL optuna takes, or a
  journal file: ``--storage PATH.log``).

A study's trials are keyed by the study's name, so every call on one study adds trials
to the same optuna study: ``callosum tune`` resumes.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

SCHEMA = "optuna"  # the PostgreSQL schema that holds optuna's tables
JOURNAL = "{stem}.{study}.optuna.log"  # the journal file's name, beside a SQLite results database


class TuneError(Exception):
    """A search that cannot go on, in one line; ``exit_code`` as :class:`DatabaseError`'s."""

    def __init__(self, message: str, exit_code: int = 2) -> None:
        super().__init__(message)
        self.exit_code = exit_code


def journal_path(db_path: Path, study: str) -> Path:
    """The journal file of study ``study`` beside the SQLite database at ``db_path``."""
    return db_path.with_name(JOURNAL.format(stem=db_path.stem, study=study))


def open_storage(db_url: str, study: str, storage: str | None = None) -> tuple[Any, str]:
    """The optuna storage of study ``study`` for results database ``db_url`` (or the
    ``storage`` given) and how to name it in a line. Raises :class:`TuneError`."""
    from sqlalchemy import make_url
    from sqlalchemy.exc import ArgumentError

    from callosum.framework.store.errors import shown_url

    if storage is not None:
        return _explicit(storage)
    try:
        url = make_url(db_url)
    except ArgumentError:
        raise TuneError(f"--db {db_url}: not a database URL (e.g. sqlite:///results.db)") from None
    backend = url.get_backend_name()
    if backend == "sqlite":
        if not url.database or url.database == ":memory:" or url.database.startswith("file:"):
            raise TuneError(f"--db {db_url}: a search is stored beside a database file; name one")
        journal = journal_path(Path(url.database), study)
        return _journal(journal), str(journal)
    if backend == "postgresql":
        return _postgres(url), f"{shown_url(url)} (schema {SCHEMA})"
    raise TuneError(
        f"--db {shown_url(url)}: optuna's tables share names with the results database's on "
        f"{backend}; give the search a storage of its own with --storage URL"
    )


def _explicit(storage: str) -> tuple[Any, str]:
    """``--storage``: a database URL optuna opens itself, or a journal file."""
    if "://" in storage:
        import optuna

        return optuna.storages.RDBStorage(storage), storage
    return _journal(Path(storage)), storage


def _journal(path: Path) -> Any:
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    if not path.parent.is_dir():
        raise TuneError(f"{path}: no folder {path.parent} for the search's journal")
    try:
        return JournalStorage(JournalFileBackend(str(path)))
    except OSError as exc:
        raise TuneError(f"{path}: cannot open the search's journal: {exc.strerror or exc}") from None


def _postgres(url: Any) -> Any:
    """Optuna's RDB storage in schema :data:`SCHEMA` of the results database at ``url``."""
    import optuna
    from sqlalchemy import create_engine
    from sqlalchemy.exc import SQLAlchemyError

    from callosum.framework.store.errors import shown_url

    engine = create_engine(url)
    try:
        with engine.begin() as conn:
            conn.exec_driver_sql(f'CREATE SCHEMA IF NOT EXISTS "{SCHEMA}"')
    except SQLAlchemyError as exc:  # a worker beside this one may have made it first
        said = (str(getattr(exc, "orig", None) or exc).strip().splitlines() or [type(exc).__name__])[0]
        if "already exists" not in said and "duplicate" not in said:
            raise TuneError(f"--db {shown_url(url)}: cannot make schema {SCHEMA!r}: {said}", exit_code=1) from None
    finally:
        engine.dispose()
    options = {"connect_args": {"options": f"-csearch_path={SCHEMA}"}}
    return optuna.storages.RDBStorage(url.render_as_string(hide_password=False), engine_kwargs=options)
