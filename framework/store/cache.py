"""Content-addressed on-disk cache of numpy arrays, verified on every load.

Each entry is ``<key>.npy`` plus ``<key>.json`` holding the array's sha256, shape and
dtype and the metadata it was built from. A missing, corrupt or stale entry is rebuilt
with a warning, never trusted and never fatal. Writes are atomic (temp file + rename),
so an interrupted build leaves no half-written entry behind. Builders of one entry in
parallel processes (two runs sharing a teacher set or a trained network) take a file
lock, so the second waits and then loads what the first built instead of redoing it.

The cache lives in the user's cache directory (``platformdirs.user_cache_dir("callosum")``:
``~/.cache/callosum`` on Linux, ``~/Library/Caches/callosum`` on macOS), so a map is built
once per machine whatever folder a study runs from; ``$CALLOSUM_CACHE`` puts it elsewhere
(a shared folder for a cluster, a temporary one for tests and benchmarks).

``callosum cache ls`` / ``clear`` list and remove entries (:func:`entries`, :func:`clear`);
``callosum run --no-cache`` rebuilds every entry built before it started
(:func:`refreshing`: an environment setting, so worker processes see it too).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from callosum.framework.store.locks import file_lock, try_lock
from callosum.framework.store.atomic import atomic_path

CACHE_ENV = "CALLOSUM_CACHE"  # a folder: where the cache is, instead of the user's cache directory
REFRESH_ENV = "CALLOSUM_CACHE_REFRESH"  # epoch seconds: entries built before then are rebuilt


class CacheWarning(UserWarning):
    """A cache entry could not be used and was rebuilt."""


def default_dir() -> Path:
    """The user's cache directory for callosum (platformdirs; ``~/.cache/callosum`` on Linux,
    ``$XDG_CACHE_HOME/callosum`` where that is set)."""
    import platformdirs

    return Path(platformdirs.user_cache_dir("callosum", appauthor=False))


def cache_dir() -> Path:
    """``$CALLOSUM_CACHE`` if set (and not empty), else :func:`default_dir`: one cache per
    user and machine, not per working directory."""
    return Path(os.environ.get(CACHE_ENV) or default_dir())


def content_key(meta: dict[str, Any]) -> str:
    """Stable hash of the JSON-able metadata an entry is built from."""
    return hashlib.sha256(json.dumps(meta, sort_keys=True).encode()).hexdigest()[:24]


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _paths(directory: Path, kind: str, meta: dict[str, Any]) -> tuple[Path, Callable[[str], Path]]:
    stem = f"{kind}-{content_key({'kind': kind, **meta})}"
    return directory / f"{stem}.json", lambda name: directory / f"{stem}.{name}.npy"


def _load_verified(
    record_path: Path, array_path: Callable[[str], Path], meta: dict[str, Any], mmap: bool
) -> dict[str, np.ndarray]:
    record = json.loads(record_path.read_text())
    if record.get("meta") != meta:
        raise ValueError("stale: built from different parameters")
    arrays = {}
    for name, info in record["arrays"].items():
        if _sha256(array_path(name)) != info["sha256"]:
            raise ValueError(f"checksum mismatch in {name!r}")
        array = np.load(array_path(name), mmap_mode="r" if mmap else None, allow_pickle=False)
        if list(array.shape) != info["shape"] or str(array.dtype) != info["dtype"]:
            raise ValueError(f"shape or dtype mismatch in {name!r}")
        arrays[name] = array
    return arrays


def cached_arrays(
    kind: str,
    meta: dict[str, Any],
    build: Callable[[], dict[str, np.ndarray]],
    *,
    directory: Path | None = None,
    mmap: bool = False,
) -> dict[str, np.ndarray]:
    """Return the cached named arrays for ``meta``, building and storing them when needed.

    The JSON record (checksums, shapes, dtypes, meta) is written last, so an entry
    interrupted mid-write has no record and is simply rebuilt. ``mmap`` loads read-only
    memory maps (large teacher datasets); every load is checksum-verified first.
    """
    directory = Path(directory or cache_dir())
    record_path, array_path = _paths(directory, kind, meta)
    with file_lock(record_path.with_suffix(".lock")):
        refresh = _refresh_after()
        if record_path.exists() and refresh > float("-inf") and _built_at(record_path) < refresh:
            pass  # --no-cache: built before this command started, so rebuilt (and replaced)
        elif record_path.exists():
            try:
                return _load_verified(record_path, array_path, meta, mmap)
            except Exception as exc:  # corrupt, truncated, stale: rebuild rather than crash
                warnings.warn(f"cache entry {record_path} unusable ({exc}); rebuilding", CacheWarning, stacklevel=2)
        return _build(record_path, array_path, meta, build, mmap)


def build_lock(
    kind: str,
    meta: dict[str, Any],
    directory: Path | None = None,
    while_waiting: Callable[[Callable[[], bool]], None] | None = None,
) -> contextlib.AbstractContextManager[None]:
    """An exclusive lock named by ``kind`` and ``meta`` in the cache folder, for work that
    builds several entries at once (a row's networks): one process does it, the others
    wait and then find the entries built. ``while_waiting(free)``: called once, before
    waiting, when another process holds the lock (work of the waiter's own that does not
    need the entries); ``free()`` tells it whether the lock has come free since (and then
    holds it), so that it can stop early. While it then waits, the waiter lends its
    numba threads to the workers on this machine (:func:`~callosum.framework.store.cores.lending`)."""
    path = Path(directory or cache_dir()) / f"{kind}-{content_key(meta)}.lock"
    return file_lock(path, while_waiting, lend=True)


def _build(
    record_path: Path,
    array_path: Callable[[str], Path],
    meta: dict[str, Any],
    build: Callable[[], dict[str, np.ndarray]],
    mmap: bool,
) -> dict[str, np.ndarray]:
    arrays = {name: np.ascontiguousarray(a) for name, a in build().items()}
    record: dict[str, Any] = {"meta": meta, "arrays": {}, "built_at": time.time()}
    for name, array in arrays.items():
        with atomic_path(array_path(name)) as tmp, open(tmp, "wb") as fh:
            np.save(fh, array, allow_pickle=False)
        record["arrays"][name] = {
            "sha256": _sha256(array_path(name)),
            "shape": list(array.shape),
            "dtype": str(array.dtype),
        }
    with atomic_path(record_path) as tmp:
        tmp.write_text(json.dumps(record, sort_keys=True))
    if mmap:
        return {name: np.load(array_path(name), mmap_mode="r") for name in arrays}
    return arrays


def cached_array(
    kind: str,
    meta: dict[str, Any],
    build: Callable[[], np.ndarray],
    *,
    directory: Path | None = None,
    mmap: bool = False,
) -> np.ndarray:
    """One cached array (see :func:`cached_arrays`)."""
    return cached_arrays(kind, meta, lambda: {"array": build()}, directory=directory, mmap=mmap)["array"]


def _refresh_after() -> float:
    """Entries built before this instant are rebuilt (``$CALLOSUM_CACHE_REFRESH``, set by
    :func:`refreshing`); -inf when unset: every valid entry is used."""
    try:
        return float(os.environ.get(REFRESH_ENV, "-inf"))
    except ValueError:
        return float("-inf")


def _built_at(record_path: Path) -> float:
    """When the entry was built: its record's ``built_at``, else (older records) its mtime."""
    try:
        built = json.loads(record_path.read_text()).get("built_at")
    except (OSError, ValueError, AttributeError):
        built = None
    return float(built) if isinstance(built, (int, float)) else record_path.stat().st_mtime


@contextlib.contextmanager
def refreshing():
    """Within the block, every cache entry built before it began is rebuilt on first use
    and replaced; entries built inside it are reused (runs sharing a map, a teacher set or
    a trained network still build it once). Set in the environment, so that worker
    processes started inside the block (a pool, a local dask cluster) do the same."""
    before = os.environ.get(REFRESH_ENV)
    os.environ[REFRESH_ENV] = repr(time.time())
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(REFRESH_ENV, None)
        else:
            os.environ[REFRESH_ENV] = before


@dataclass(frozen=True)
class Entry:
    """One cache entry: its record and array files (or, ``complete`` False, the files an
    interrupted build left without a record), what kind it is, its size and its age."""

    stem: str
    kind: str
    files: tuple[Path, ...]
    bytes: int
    built_at: float
    complete: bool

    @property
    def only_lock(self) -> bool:
        """Only the lock file of an entry since removed (``ls`` leaves these out)."""
        return all(f.suffix == ".lock" for f in self.files)

    def age_s(self, now: float | None = None) -> float:
        return max(0.0, (time.time() if now is None else now) - self.built_at)


_STEM = re.compile(r"^(?P<kind>.+)-(?P<key>[0-9a-f]{24})$")


def _stem_of(path: Path) -> str | None:
    """The entry a file belongs to: ``kind-key`` from ``kind-key.json``, ``kind-key.NAME.npy``,
    ``kind-key.lock`` or an atomic write's ``.kind-key….tmp``; None for other files."""
    name = path.name
    if name.startswith(".") and name.endswith(".tmp"):
        name = name[1:]
    head = name.split(".", 1)[0]
    return head if _STEM.match(head) else None


def entries(directory: Path | None = None) -> list[Entry]:
    """Every entry in the cache folder, oldest first (none when the folder is missing)."""
    directory = Path(directory or cache_dir())
    if not directory.is_dir():
        return []
    groups: dict[str, list[Path]] = {}
    for path in directory.iterdir():
        stem = _stem_of(path)
        if stem is not None and path.is_file():
            groups.setdefault(stem, []).append(path)
    found = []
    for stem, files in groups.items():
        record = directory / f"{stem}.json"
        complete = record in files
        sizes, times = [], []
        for f in files:
            try:
                st = f.stat()
            except FileNotFoundError:  # removed meanwhile
                continue
            sizes.append(st.st_size)
            times.append(st.st_mtime)
        if not times:
            continue
        try:
            built = _built_at(record) if complete else max(times)
        except FileNotFoundError:
            built, complete = max(times), False
        match = _STEM.match(stem)
        assert match is not None  # _stem_of keeps only the stems that match
        found.append(Entry(stem, match["kind"], tuple(sorted(files)), sum(sizes), built, complete))
    return sorted(found, key=lambda e: (e.built_at, e.stem))


def problem(entry: Entry, directory: Path | None = None) -> str | None:
    """What is wrong with a complete entry's files, naming the file (None: its record
    reads and every array's file is there and matches the sha256 the record holds), as a
    load would find it (but whether it is stale: that takes the meta it is looked up by)."""
    directory = Path(directory or cache_dir())
    record_path = directory / f"{entry.stem}.json"
    try:
        record = json.loads(record_path.read_text())
        arrays = record["arrays"]
        items = list(arrays.items())
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        return f"{record_path}: unreadable record ({type(exc).__name__}: {exc})"
    for name, info in items:
        path = directory / f"{entry.stem}.{name}.npy"
        try:
            if _sha256(path) != info["sha256"]:
                return f"{path}: checksum mismatch (truncated or changed since it was built)"
        except FileNotFoundError:
            return f"{path}: missing"
        except (OSError, ValueError, KeyError, TypeError) as exc:
            return f"{path}: unreadable ({exc})"
    return None


def clear(directory: Path | None = None, older_than_s: float | None = None) -> tuple[list[Entry], list[Entry]]:
    """Remove every entry (``older_than_s``: only those built longer ago than that);
    returns (removed, skipped: in use by a builder right now). Each entry goes under its
    build lock, record first: a reader sees the whole entry or none of it, and a
    half-removed entry (no record) is simply rebuilt, like an interrupted build."""
    directory = Path(directory or cache_dir())
    now = time.time()
    removed, busy = [], []
    for entry in entries(directory):
        if older_than_s is not None and entry.age_s(now) <= older_than_s:
            continue
        lock = directory / f"{entry.stem}.lock"
        with try_lock(lock) as held:
            if not held:
                busy.append(entry)
                continue
            record = directory / f"{entry.stem}.json"
            record.unlink(missing_ok=True)
            for f in entry.files:
                if f != lock:
                    f.unlink(missing_ok=True)
            # last, while held: a builder that opened the lock file before waits on it, then
            # finds no record and rebuilds; at worst two builders race, and loads still verify
            lock.unlink(missing_ok=True)
        removed.append(entry)
    return removed, busy


_UNITS = {"s": 1, "m": 60, "h": 3600, "d": 86400, "w": 7 * 86400}


def parse_duration(text: str) -> float:
    """``"7d"``, ``"12h"``, ``"1d12h"``, ``"90m"``, ``"30s"``, ``"2w"`` → seconds."""
    parts = re.findall(r"(\d+(?:\.\d+)?)\s*([smhdw])", text.strip().lower())
    if not parts or re.sub(r"(\d+(?:\.\d+)?)\s*([smhdw])|\s", "", text.strip().lower()):
        raise ValueError(f"{text!r} is no duration (e.g. 7d, 12h, 1d12h, 90m, 30s, 2w)")
    return sum(float(n) * _UNITS[u] for n, u in parts)


def human_bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} TiB"  # pragma: no cover


def human_age(seconds: float) -> str:
    """``12s``, ``7m03s``, ``5h12m``, ``3d04h``."""
    s = int(seconds)
    if s >= 86400:
        return f"{s // 86400}d{s % 86400 // 3600:02d}h"
    if s >= 3600:
        return f"{s // 3600}h{s % 3600 // 60:02d}m"
    return f"{s // 60}m{s % 60:02d}s" if s >= 60 else f"{s}s"
