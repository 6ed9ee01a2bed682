"""Where a run's artifacts are, as stored: paths relative to a SQLite database's own folder
(so the database and its ``runs/`` move together), else absolute; and their checksums."""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, make_url

from callosum.framework.store.revisions import DB_RELATIVE_SINCE, REVISIONS, schema_revision

DEFAULT_ARTIFACTS = Path("runs")  # recordings and weights, one folder per study and run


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


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with Path(path).open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()
