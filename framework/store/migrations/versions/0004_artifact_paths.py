"""Artifact paths relative to the database, not to the working directory (issue 13).

Until this revision a relative path in ``artifacts.path`` and ``probe_artifacts.path``
was relative to the working directory of the ``callosum run`` that wrote it; from now
on it is relative to a SQLite database's folder, and other databases store absolute
paths. Each relative path is rewritten: read against this migration's working
directory (the old meaning; the first writer after an upgrade migrates, which is most
often a ``callosum run`` in the folder the old runs were made in), unless that file is
missing and one at the same path under the database's folder exists (then it already
reads right); stored relative to the database's folder when the file lies under it,
else absolute. Absolute paths are left alone.

Revision ID: 0004
"""

import os
from pathlib import Path

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"


def database_folder(bind) -> Path | None:
    """A SQLite file database's folder, absolute; None for other databases."""
    url = bind.engine.url
    if url.get_backend_name() != "sqlite":
        return None
    database = url.database or ""
    if database.startswith("file:"):
        database = database[len("file:") :]
    if database in ("", ":memory:") or url.query.get("mode") == "memory":
        return None
    return Path(os.path.abspath(database)).parent


def rewritten(stored: str, root: Path | None, cwd: Path) -> str:
    path = Path(stored)
    if path.is_absolute():
        return stored
    if root is not None and not (cwd / path).exists() and (root / path).exists():
        return path.as_posix()
    absolute = Path(os.path.abspath(cwd / path))
    if root is not None:
        try:
            return absolute.relative_to(root).as_posix()
        except ValueError:
            pass
    return str(absolute)


def upgrade() -> None:
    bind = op.get_bind()
    root, cwd = database_folder(bind), Path.cwd()
    for table in ("artifacts", "probe_artifacts"):
        if not sa.inspect(bind).has_table(table):
            continue
        rows = bind.execute(sa.text(f"SELECT id, path FROM {table}")).all()
        for row_id, stored in rows:
            new = rewritten(stored, root, cwd)
            if new != stored:
                bind.execute(sa.text(f"UPDATE {table} SET path = :p WHERE id = :i"), {"p": new, "i": row_id})
