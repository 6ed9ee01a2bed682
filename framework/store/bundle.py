"""The reference bundle: the runs behind the results pages, shipped with callosum.

A bundle is a folder (``reference/`` in the repository, installed as the package data of
``callosum.reference``) that ``callosum publish`` writes (:mod:`~callosum.framework.store.publish`):

- ``manifest.json`` (:class:`Manifest`): the format, when and from which commit it was
  published, its studies, and every other file with its sha256 and size;
- ``results.db.xz``: a results database (the store's schema, SQLite, xz-compressed: half
  gzip's size on these tables) holding only
  the reference studies' rows: studies, runs, params, metrics, provenance, probe results,
  and one ``weights`` artifact per network run, stored relative to the bundle's folder;
- ``weights/KEY.pt``: those networks' weights.

Reading it (:func:`load_bundle`) checks every file the manifest lists against its
checksum, then expands the database once per machine into the user's cache
(``reference/SHA.db`` there, verified too) and opens it read-only behind an engine whose
URL names the bundle's folder, so that the store's readers take it as any database and
its artifact paths resolve into the bundle. Anything wrong is a :class:`BundleError`, one
line naming the file; nothing is deleted. ``$CALLOSUM_REFERENCE`` points at another bundle
folder (``none``: no bundle).
"""

from __future__ import annotations

import atexit
import importlib.util
import json
import lzma
import os
import shutil
import sqlite3
import tempfile
from dataclasses import dataclass
from datetime import datetime
from functools import lru_cache
from pathlib import Path

from pydantic import BaseModel, ConfigDict, ValidationError
from sqlalchemy import Engine, create_engine, inspect

from callosum.framework.store.atomic import atomic_path
from callosum.framework.store.errors import DatabaseError
from callosum.framework.store.paths import file_sha256
from callosum.framework.store.revisions import REVISIONS, schema_revision

ENV = "CALLOSUM_REFERENCE"  # a bundle folder to read instead of the installed one; "none": no bundle
FORMAT = 2  # manifest.json's format (2: the database xz-compressed); another is refused
MANIFEST = "manifest.json"
DATABASE = "results.db.xz"
WEIGHTS = "weights"
PACKAGE = "callosum.reference"  # where the bundle is installed
REFRESH = "callosum publish --db URL"  # how a bundle is rebuilt, said in errors


class BundleError(DatabaseError):
    """The reference bundle cannot be used: one line naming the file (exit status 2)."""


class BundleFile(BaseModel):
    """A file of the bundle: its path relative to the bundle's folder, sha256 and size."""

    model_config = ConfigDict(frozen=True)

    path: str
    sha256: str
    bytes: int


class BundleStudy(BaseModel):
    """A study of the bundle: its name, description and what it holds."""

    model_config = ConfigDict(frozen=True)

    name: str
    description: str = ""
    runs: int
    networks: int
    probe_rows: int


class Manifest(BaseModel):
    """``manifest.json``: what the bundle holds and the checksums it is verified against.
    ``database`` is the expanded results database (what ``results.db.xz`` expands to),
    ``files`` every file of the bundle but the manifest."""

    model_config = ConfigDict(frozen=True)

    format: int
    created_at: datetime
    commit: str | None
    studies: list[BundleStudy]
    database: BundleFile
    files: list[BundleFile]

    @property
    def total_bytes(self) -> int:
        return sum(f.bytes for f in self.files)

    def study(self, name: str) -> BundleStudy | None:
        return next((s for s in self.studies if s.name == name), None)


@dataclass(frozen=True)
class Bundle:
    """A verified bundle: its folder, its manifest and a read-only engine on its database."""

    folder: Path
    manifest: Manifest
    engine: Engine

    @property
    def studies(self) -> list[str]:
        return [s.name for s in self.manifest.studies]

    def describe(self) -> str:
        """``the reference bundle (published 2025-06-01, commit 1a2b3c4d)``."""
        commit = f", commit {self.manifest.commit[:8]}" if self.manifest.commit else ""
        return f"the reference bundle (published {self.manifest.created_at:%Y-%m-%d}{commit})"


def bundle_folder() -> Path | None:
    """The folder the bundle is read from: ``$CALLOSUM_REFERENCE`` when set (``none``: no
    bundle), else the installed ``callosum.reference``, else (a source tree whose editable
    install predates the bundle) the repository's ``reference/``."""
    given = os.environ.get(ENV, "").strip()
    if given:
        return None if given.lower() == "none" else Path(given)
    try:
        spec = importlib.util.find_spec(PACKAGE)
    except (ImportError, ValueError):
        spec = None
    if spec is not None and spec.submodule_search_locations:
        return Path(next(iter(spec.submodule_search_locations)))
    import callosum

    source = Path(callosum.__file__).resolve().parent.parent
    return source / "reference" if (source / "pyproject.toml").is_file() else None


def load_bundle(folder: Path | None = None) -> Bundle | None:
    """The bundle in ``folder`` (default :func:`bundle_folder`), verified; None when there
    is none (no folder, or no ``manifest.json`` in it: nothing published yet). Raises
    :class:`BundleError` for a bundle that is there but cannot be used."""
    folder = bundle_folder() if folder is None else folder
    if folder is None or not (folder / MANIFEST).is_file():
        return None
    stat = (folder / MANIFEST).stat()
    return _load(str(folder.resolve()), stat.st_mtime_ns, stat.st_size)


@lru_cache(maxsize=4)
def _load(folder: str, mtime_ns: int, size: int) -> Bundle:
    """The bundle in ``folder``, verified once per process and version of its manifest."""
    root = Path(folder)
    manifest = read_manifest(root)
    for entry in manifest.files:
        verify(root, entry)
    if DATABASE not in {f.path for f in manifest.files}:
        raise BundleError(f"{root / MANIFEST}: lists no {DATABASE}; rebuild the bundle with `{REFRESH}`")
    expanded = _expanded(root / DATABASE, manifest.database)
    return Bundle(root, manifest, _engine(root, expanded))


def read_manifest(folder: Path) -> Manifest:
    """``folder/manifest.json``, validated; a :class:`BundleError` naming it otherwise."""
    path = folder / MANIFEST
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BundleError(f"{path}: not a readable manifest ({exc}); rebuild the bundle with `{REFRESH}`") from None
    if isinstance(data, dict) and isinstance(data.get("format"), int) and data["format"] != FORMAT:
        fix = "upgrade callosum" if data["format"] > FORMAT else f"rebuild the bundle with `{REFRESH}`"
        raise BundleError(f"{path}: bundle format {data['format']}, not this callosum's {FORMAT}: {fix}")
    try:
        return Manifest.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(map(str, first["loc"])) or "manifest"
        raise BundleError(f"{path}: {where}: {first['msg']}; rebuild the bundle with `{REFRESH}`") from None


def verify(folder: Path, entry: BundleFile) -> Path:
    """``folder/entry.path``, checked against its size and sha256; a :class:`BundleError`
    naming the file when it is missing or differs."""
    path = folder / entry.path
    if not path.is_file():
        raise BundleError(
            f"{path}: missing from the reference bundle (its manifest lists it); reinstall callosum "
            f"or rebuild the bundle with `{REFRESH}`"
        )
    found = file_sha256(path)
    if found != entry.sha256 or path.stat().st_size != entry.bytes:
        raise BundleError(
            f"{path}: checksum mismatch, the file changed after the bundle was published (sha256 "
            f"{found[:12]}…, manifest {entry.sha256[:12]}…); reinstall callosum or rebuild the bundle with `{REFRESH}`"
        )
    return path


def _expanded(packed: Path, database: BundleFile) -> Path:
    """The expanded database, made once per machine in the user's cache (a temporary
    folder where the cache cannot be written), verified against the manifest."""
    from callosum.framework.store.cache import cache_dir

    for folder in (cache_dir() / "reference", None):
        try:
            target = _expand_into(folder, packed, database)
        except OSError:
            continue
        if target is not None:
            return target
    raise BundleError(f"{packed}: cannot expand the reference database (no writable cache or temporary folder)")


def _expand_into(folder: Path | None, packed: Path, database: BundleFile) -> Path | None:
    if folder is None:
        folder = Path(tempfile.mkdtemp(prefix="callosum-reference-"))
        atexit.register(shutil.rmtree, folder, True)
    target = folder / f"{database.sha256[:24]}.db"
    if target.is_file() and target.stat().st_size == database.bytes and file_sha256(target) == database.sha256:
        return target
    with atomic_path(target) as tmp:
        try:
            with lzma.open(packed, "rb") as source, tmp.open("wb") as sink:
                shutil.copyfileobj(source, sink, 1 << 20)
        except (lzma.LZMAError, EOFError) as exc:
            raise BundleError(
                f"{packed}: not an xz-compressed database ({exc}); rebuild the bundle with `{REFRESH}`"
            ) from None
        if file_sha256(tmp) != database.sha256:
            raise BundleError(
                f"{packed}: expands to a database whose sha256 is not the manifest's; "
                f"rebuild the bundle with `{REFRESH}`"
            )
    return target


def _engine(folder: Path, expanded: Path) -> Engine:
    """A read-only engine on ``expanded`` whose URL names ``folder``'s database, so that
    relative artifact paths resolve into the bundle (:func:`~callosum.framework.store.paths.artifact_root`)."""
    url = f"sqlite:///{folder / 'results.db'}"
    engine = create_engine(
        url, creator=lambda: sqlite3.connect(f"file:{expanded}?mode=ro&immutable=1", uri=True, check_same_thread=False)
    )
    with engine.connect() as connection:
        if not inspect(connection).has_table("runs"):
            raise BundleError(f"{folder / DATABASE}: holds no callosum results (no runs table)")
        found = schema_revision(connection)
    if found not in REVISIONS:
        raise BundleError(
            f"{folder / DATABASE}: schema revision {found}, not one this callosum reads ({REVISIONS[-1]} is its "
            "newest): upgrade callosum"
        )
    return engine
