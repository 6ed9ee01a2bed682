"""``callosum publish``: the reference bundle (:mod:`~callosum.framework.store.bundle`)
rebuilt from a results database.

Each study's runs as ``callosum results`` shows them (the study file as last run, its
``--set`` runs beside it: :func:`~callosum.framework.store.file_runs.shown_runs`), finished
ones only, are copied with their params, metrics, provenance and finished probe results
into a fresh database of the store's schema; of their artifacts only the networks'
weights are copied (verified against their checksums; never recordings, teacher sets or
figures). The database is xz-compressed and the manifest written with every file's sha256.

The bundle is built in a temporary folder beside ``out`` and swapped in whole: a failure
at any point (a corrupt weights file, a bundle over :data:`LIMIT_BYTES`, Ctrl-C) leaves
the old bundle as it was. ``out`` must be a bundle (or hold nothing else): publishing
never replaces a folder of other files.
"""

from __future__ import annotations

import json
import lzma
import os
import shutil
import sqlite3
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable

from sqlalchemy import Connection, Engine, Table, func, insert, inspect, select

from callosum.framework.store.bundle import DATABASE, MANIFEST, WEIGHTS, BundleFile, BundleStudy, Manifest
from callosum.framework.store.bundle import FORMAT
from callosum.framework.store.engines import connect
from callosum.framework.store.file_runs import shown_runs
from callosum.framework.store.paths import file_sha256, path_resolver
from callosum.framework.store.reading import engine_for, shown_db, study_run_rows
from callosum.framework.store.schema import Base

LIMIT_BYTES = 25 * 10**6  # the bundle ships with the package: at most 25 MB
DEFAULT_STUDIES = (
    "planner",
    "table1",
    "table1_next",
    "table2",
    "probes",
    "one-arm",
    "three-link",
    "commissurotomy",
    "agenesis",
    "layered",
    "modular",
    "cspace",
    "visual_to_touch",
    "bilateral_search",
    "bilateral_followup",
)
"""The studies behind the results pages (docs/results/, docs/bodies.md), published when
``--studies`` is not given (those of them the database holds)."""
GENERATED = ("README.md", "__init__.py")  # written beside the data: the package's own files
FORMER = ("results.db.gz",)  # databases of earlier bundle formats (1: gzipped), replaced with the rest
_OWN = {MANIFEST, DATABASE, WEIGHTS, "__pycache__", *GENERATED, *FORMER}  # what a bundle folder may hold
_CHUNK = 20_000  # rows copied per insert


class PublishError(Exception):
    """Why the bundle cannot be published, in one line (exit status 2)."""


@dataclass
class Published:
    """A published bundle: its folder and manifest, and the default studies the database
    did not hold (left out)."""

    folder: Path
    manifest: Manifest
    missing: list[str] = field(default_factory=list)

    def summary(self) -> str:
        m = self.manifest
        runs, nets, probes = (sum(getattr(s, k) for s in m.studies) for k in ("runs", "networks", "probe_rows"))
        names = ", ".join(s.name for s in m.studies)
        return (
            f"published {self.folder}: {_count(len(m.studies), 'study', 'studies')} ({names}), "
            f"{_count(runs, 'run')}, the weights of {_count(nets, 'network')}, {_count(probes, 'probe row')}; "
            f"{megabytes(m.total_bytes)} MB of {megabytes(LIMIT_BYTES)} MB"
        )


def megabytes(n: int) -> str:
    return f"{n / 10**6:.2f}"


def _count(n: int, one: str, many: str | None = None) -> str:
    return f"{n:,} {one if n == 1 else many or one + 's'}"


def publish(
    db: str,
    out: Path,
    studies: Sequence[str] | None = None,
    *,
    limit: int | None = None,
    commit: str | None = None,
    probe_keys: Callable[[str], set[str] | None] | None = None,
) -> Published:
    """Rebuild the bundle in ``out`` from database ``db``: ``studies`` (default: those of
    :data:`DEFAULT_STUDIES` it holds), at most ``limit`` bytes (:data:`LIMIT_BYTES`).
    ``commit``: the source commit to record (default: this checkout's). ``probe_keys``:
    per study, the probe configs whose results to ship (those its study file names
    now; None: every finished one). Raises
    :class:`PublishError`, or the store's :class:`~callosum.framework.store.errors.DatabaseError`."""
    out = Path(out)
    _check_replaceable(out)
    with engine_for(db) as source:
        chosen, missing = _chosen(source, db, studies)
        keys = {study: _finished_keys(source, study) for study in chosen}
        out.parent.mkdir(parents=True, exist_ok=True)
        build = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}-", suffix=".tmp"))
        try:
            wanted = {study: None if probe_keys is None else probe_keys(study) for study in chosen}
            entries = _write_database(source, build, keys, wanted)
            manifest = _finish(build, entries, LIMIT_BYTES if limit is None else limit, commit)
            _swap(build, out)
        except BaseException:
            shutil.rmtree(build, ignore_errors=True)
            raise
    return Published(out, manifest, missing)


def _check_replaceable(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise PublishError(f"--out {out}: not a folder")
    if out.is_dir():
        others = sorted(p.name for p in out.iterdir() if p.name not in _OWN)
        if others:
            raise PublishError(
                f"--out {out}: holds files no bundle has ({', '.join(others[:5])}); publish into a bundle "
                "folder or a new one"
            )


def _chosen(source: Engine, db: str, studies: Sequence[str] | None) -> tuple[list[str], list[str]]:
    """The studies to publish, and the default ones the database lacks."""
    from callosum.framework.store.results import studies as listed

    known = list(listed(source)["study"])
    if studies is not None:
        unknown = [s for s in studies if s not in known]
        if unknown:
            raise PublishError(
                f"--studies: no study {', '.join(map(repr, unknown))} in {shown_db(db)} (studies: {', '.join(known) or 'none'})"
            )
        return list(dict.fromkeys(studies)), []
    chosen = [s for s in DEFAULT_STUDIES if s in known]
    if not chosen:
        raise PublishError(
            f"{shown_db(db)} holds none of the results pages' studies ({', '.join(DEFAULT_STUDIES)}): run them "
            "first, or name others with --studies"
        )
    return chosen, [s for s in DEFAULT_STUDIES if s not in known]


def _finished_keys(source: Engine, study: str) -> list[str]:
    """The study's finished runs as its results show them, in their order."""
    rows = study_run_rows(study, source, load_metrics=False, retired=True)
    finished = {r.key for r in rows if r.status == "finished"}
    keys = [k for k in shown_runs(study, rows, source).keys if k in finished]
    if not keys:
        raise PublishError(f"study {study!r} has no finished runs to publish")
    return keys


def _table(name: str) -> Table:
    return Base.metadata.tables[name]


def _write_database(
    source: Engine, build: Path, keys: dict[str, list[str]], wanted: dict[str, set[str] | None]
) -> list[BundleStudy]:
    """Copy the studies' rows into ``build/results.db`` and their weights into
    ``build/weights/``; what each study holds."""
    target = connect(f"sqlite:///{build / 'results.db'}")  # the store's schema, at the newest revision
    resolve = path_resolver(source)
    entries: list[BundleStudy] = []
    try:
        with source.connect() as src, target.begin() as dst:
            for study, run_keys in keys.items():
                entries.append(_copy_study(src, dst, study, run_keys, resolve, build, wanted[study]))
    finally:
        target.dispose()
    return entries


def _copy_study(
    src: Connection,
    dst: Connection,
    study: str,
    run_keys: list[str],
    resolve: Any,
    build: Path,
    wanted: set[str] | None,
) -> BundleStudy:
    studies, runs, artifacts = _table("studies"), _table("runs"), _table("artifacts")
    row = dict(src.execute(select(studies).where(studies.c.name == study)).mappings().one())
    dst.execute(insert(studies), [{**row, "path": _portable(row["path"])}])
    found = src.execute(select(runs).where(runs.c.study_id == row["id"], runs.c.key.in_(run_keys))).mappings().all()
    by_key = {r["key"]: dict(r) for r in found}
    dst.execute(insert(runs), [by_key[k] for k in run_keys])
    dst.execute(
        insert(_table("study_runs")), [{"study_id": row["id"], "key": k, "position": i} for i, k in enumerate(run_keys)]
    )
    ids = [by_key[k]["id"] for k in run_keys]
    for name in ("params", "metrics"):
        _copy(src, dst, _table(name), _table(name).c.run_id.in_(ids))
    keys = {by_key[k]["id"]: k for k in run_keys}
    weights = src.execute(select(artifacts).where(artifacts.c.run_id.in_(ids), artifacts.c.name == "weights"))
    copied = {
        a["run_id"]: _copy_weights(dict(a), keys[a["run_id"]], resolve, build, study, row["path"])
        for a in weights.mappings()
    }
    if copied:
        dst.execute(insert(artifacts), list(copied.values()))
    for r in by_key.values():
        if json.loads(r["config"]).get("architecture") and r["id"] not in copied:
            raise PublishError(f"run {r['key']} of study {study!r} trained a network but has no weights artifact")
    probe_rows = _copy_probes(src, dst, run_keys, wanted)
    return BundleStudy(
        name=study, description=row["description"], runs=len(run_keys), networks=len(copied), probe_rows=probe_rows
    )


def _copy(src: Connection, dst: Connection, table: Table, where: Any) -> int:
    """Every row of ``table`` matching ``where``, copied as it is, in chunks; how many."""
    n = 0
    result = src.execution_options(yield_per=_CHUNK).execute(select(table).where(where).order_by(*table.primary_key))
    for part in result.mappings().partitions(_CHUNK):
        rows = [dict(r) for r in part]
        dst.execute(insert(table), rows)
        n += len(rows)
    return n


def _copy_probes(src: Connection, dst: Connection, run_keys: list[str], wanted: set[str] | None) -> int:
    """The finished probe runs on these runs (once: another study may share a run; only
    the probe configs ``wanted``, when given) and their result rows, not their artifacts
    (figures, records); the study's probe rows."""
    probe_runs, results = _table("probe_runs"), _table("probe_results")
    if not inspect(src).has_table("probe_runs"):
        return 0
    query = select(probe_runs).where(probe_runs.c.run_key.in_(run_keys), probe_runs.c.status == "finished")
    if wanted is not None:
        query = query.where(probe_runs.c.key.in_(sorted(wanted)))
    done = set(dst.scalars(select(probe_runs.c.id)))
    fresh = [dict(r) for r in src.execute(query).mappings() if r["id"] not in done]
    if fresh:
        dst.execute(insert(probe_runs), fresh)
        _copy(src, dst, results, results.c.probe_run_id.in_([r["id"] for r in fresh]))
    ids = select(probe_runs.c.id).where(probe_runs.c.run_key.in_(run_keys), probe_runs.c.status == "finished")
    if wanted is not None:
        ids = ids.where(probe_runs.c.key.in_(sorted(wanted)))
    return int(dst.scalar(select(func.count()).select_from(results).where(results.c.probe_run_id.in_(ids))) or 0)


def _copy_weights(
    row: dict[str, Any], key: str, resolve: Any, build: Path, study: str, study_path: str
) -> dict[str, Any]:
    """Copy run ``key``'s weights file into ``build/weights/`` (verified against its
    checksum); its artifact row, its path relative to the bundle."""
    path = resolve(row["path"])
    rebuild = f"rebuild it with: callosum run {study_path} --rebuild {key[:12]}"
    if not path.is_file():
        raise PublishError(f"{path}: the weights of run {key[:12]} of study {study!r} are missing; {rebuild}")
    if file_sha256(path) != row["sha256"]:
        raise PublishError(f"{path}: checksum mismatch, the file changed after run {key[:12]} recorded it; {rebuild}")
    name = f"{WEIGHTS}/{key}.pt"
    if (build / name).is_file() and file_sha256(build / name) != row["sha256"]:
        name = f"{WEIGHTS}/{key}-{row['sha256'][:8]}.pt"  # the same key in two studies, other weights
    (build / WEIGHTS).mkdir(exist_ok=True)
    shutil.copyfile(path, build / name)
    return {**row, "path": name}


def _portable(path: str) -> str:
    """A study file's recorded path as the bundle keeps it: relative to the working
    directory (the repository, where publish runs) when it lies under it, else its name;
    never a machine's absolute path."""
    given = Path(path)
    if not given.is_absolute():
        return given.as_posix()
    try:
        return given.resolve().relative_to(Path.cwd().resolve()).as_posix()
    except ValueError:
        return given.name


def _finish(build: Path, studies: list[BundleStudy], limit: int, commit: str | None) -> Manifest:
    """Compress the database (xz), check the size, write the manifest and the package's files."""
    raw = build / "results.db"
    connection = sqlite3.connect(raw)  # one self-contained file (no -wal beside it), compacted
    try:
        connection.execute("PRAGMA journal_mode=DELETE")
        connection.execute("VACUUM")
    finally:
        connection.close()
    database = BundleFile(path="results.db", sha256=file_sha256(raw), bytes=raw.stat().st_size)
    with raw.open("rb") as source, (build / DATABASE).open("wb") as sink:
        with lzma.LZMAFile(sink, "wb", preset=6) as packed:  # no timestamp: the same rows, the same bytes
            shutil.copyfileobj(source, packed, 1 << 20)
    raw.unlink()
    files = [_entry(build, DATABASE)] + [
        _entry(build, f"{WEIGHTS}/{p.name}") for p in sorted((build / WEIGHTS).glob("*.pt"))
    ]
    total = sum(f.bytes for f in files)
    if total > limit:
        raise PublishError(
            f"the bundle would be {megabytes(total)} MB, {megabytes(total - limit)} MB over its {megabytes(limit)} MB "
            "limit: publish fewer studies (--studies)"
        )
    if commit is None:
        from callosum.framework.provenance import git_commit

        commit = git_commit()
    manifest = Manifest(
        format=FORMAT,
        created_at=datetime.now(timezone.utc),
        commit=commit,
        studies=studies,
        database=database,
        files=files,
    )
    (build / MANIFEST).write_text(manifest.model_dump_json(indent=2) + "\n", encoding="utf-8")
    (build / "__init__.py").write_text(INIT, encoding="utf-8")
    (build / "README.md").write_text(readme(manifest), encoding="utf-8")
    return manifest


def _entry(build: Path, name: str) -> BundleFile:
    path = build / name
    return BundleFile(path=name, sha256=file_sha256(path), bytes=path.stat().st_size)


def _swap(build: Path, out: Path) -> None:
    """Put ``build`` in place of ``out``: the old folder renamed aside, the new one
    renamed in, the old removed; a failing rename puts the old one back."""
    os.chmod(build, 0o755)  # mkdtemp's 0700 is no package folder's mode
    if not out.exists():
        os.replace(build, out)
        return
    old = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}-old-", suffix=".tmp"))
    os.rmdir(old)
    os.replace(out, old)
    try:
        os.replace(build, out)
    except BaseException:
        os.replace(old, out)
        raise
    shutil.rmtree(old, ignore_errors=True)


INIT = '"""callosum\'s reference bundle: data, written by ``callosum publish`` (see README.md)."""\n'


def readme(manifest: Manifest | None) -> str:
    """The bundle's README.md: what it is, how it is rebuilt, and what it holds."""
    head = (
        "# The reference bundle\n\n"
        "Generated by `callosum publish`; do not edit. The runs behind the results pages (metrics, probe\n"
        "results, provenance) and their networks' weights, read by `callosum results`, `show`, `probe`,\n"
        "`evaluate`, `view` and `callosum.load_network` beside your own runs, each file checked against\n"
        "the sha256 in `manifest.json`. Rebuild it after retraining the tables:\n\n"
        "    callosum publish --db sqlite:///results.db\n"
    )
    if manifest is None:
        return head + "\nNothing is published yet.\n"
    rows = "".join(f"| {s.name} | {s.runs} | {s.networks} | {s.probe_rows} |\n" for s in manifest.studies)
    commit = f" at commit {manifest.commit}" if manifest.commit else ""
    return (
        f"{head}\nPublished {manifest.created_at:%Y-%m-%d}{commit}, {megabytes(manifest.total_bytes)} MB:\n\n"
        "| study | runs | networks | probe rows |\n|---|---|---|---|\n" + rows
    )
