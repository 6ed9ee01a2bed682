"""Content-addressed on-disk cache of numpy arrays, verified on every load.

Each entry is ``<key>.npy`` plus ``<key>.json`` holding the array's sha256, shape and
dtype and the metadata it was built from. A missing, corrupt or stale entry is rebuilt
with a warning, never trusted and never fatal. Writes are atomic (temp file + rename),
so an interrupted build leaves no half-written entry behind. Builders of one entry in
parallel processes (two runs sharing a teacher set or a trained network) take a file
lock, so the second waits and then loads what the first built instead of redoing it.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import warnings
from pathlib import Path
from typing import Any, Callable

import numpy as np

from callosum.framework.store.atomic import atomic_path

DEFAULT_DIR = Path(".callosum") / "cache"


class CacheWarning(UserWarning):
    """A cache entry could not be used and was rebuilt."""


def cache_dir() -> Path:
    """``$CALLOSUM_CACHE`` if set, else ``.callosum/cache`` under the working directory."""
    return Path(os.environ.get("CALLOSUM_CACHE", DEFAULT_DIR))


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


def _load_verified(record_path: Path, array_path: Callable[[str], Path], meta: dict[str, Any],
                   mmap: bool) -> dict[str, np.ndarray]:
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
    with _build_lock(record_path.with_suffix(".lock")):
        if record_path.exists():
            try:
                return _load_verified(record_path, array_path, meta, mmap)
            except Exception as exc:  # corrupt, truncated, stale: rebuild rather than crash
                warnings.warn(f"cache entry {record_path} unusable ({exc}); rebuilding", CacheWarning, stacklevel=2)
        return _build(record_path, array_path, meta, build, mmap)


@contextlib.contextmanager
def _build_lock(path: Path):
    """An exclusive advisory lock on ``path`` (POSIX); elsewhere, no lock."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _build(record_path: Path, array_path: Callable[[str], Path], meta: dict[str, Any],
           build: Callable[[], dict[str, np.ndarray]], mmap: bool) -> dict[str, np.ndarray]:
    arrays = {name: np.ascontiguousarray(a) for name, a in build().items()}
    record: dict[str, Any] = {"meta": meta, "arrays": {}}
    for name, array in arrays.items():
        with atomic_path(array_path(name)) as tmp, open(tmp, "wb") as fh:
            np.save(fh, array, allow_pickle=False)
        record["arrays"][name] = {"sha256": _sha256(array_path(name)), "shape": list(array.shape),
                                  "dtype": str(array.dtype)}
    with atomic_path(record_path) as tmp:
        tmp.write_text(json.dumps(record, sort_keys=True))
    if mmap:
        return {name: np.load(array_path(name), mmap_mode="r") for name in arrays}
    return arrays


def cached_array(kind: str, meta: dict[str, Any], build: Callable[[], np.ndarray], *,
                 directory: Path | None = None, mmap: bool = False) -> np.ndarray:
    """One cached array (see :func:`cached_arrays`)."""
    return cached_arrays(kind, meta, lambda: {"array": build()}, directory=directory, mmap=mmap)["array"]
