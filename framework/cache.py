"""Content-addressed on-disk cache of numpy arrays, verified on every load.

Each entry is ``<key>.npy`` plus ``<key>.json`` holding the array's sha256, shape and
dtype and the metadata it was built from. A missing, corrupt or stale entry is rebuilt
with a warning, never trusted and never fatal. Writes are atomic (temp file + rename),
so an interrupted build leaves no half-written entry behind.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from pathlib import Path
from typing import Any, Callable

import numpy as np

from framework.atomic import atomic_path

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


def _load_verified(array_path: Path, meta_path: Path, meta: dict[str, Any], mmap: bool) -> np.ndarray:
    record = json.loads(meta_path.read_text())
    if record.get("meta") != meta:
        raise ValueError("stale: built from different parameters")
    if _sha256(array_path) != record["sha256"]:
        raise ValueError("checksum mismatch")
    array = np.load(array_path, mmap_mode="r" if mmap else None, allow_pickle=False)
    if list(array.shape) != record["shape"] or str(array.dtype) != record["dtype"]:
        raise ValueError("shape or dtype mismatch")
    return array


def cached_array(
    kind: str,
    meta: dict[str, Any],
    build: Callable[[], np.ndarray],
    *,
    directory: Path | None = None,
    mmap: bool = False,
) -> np.ndarray:
    """Return the cached array for ``meta``, building and storing it when needed."""
    directory = Path(directory or cache_dir())
    key = content_key({"kind": kind, **meta})
    array_path = directory / f"{kind}-{key}.npy"
    meta_path = directory / f"{kind}-{key}.json"
    if array_path.exists() or meta_path.exists():
        try:
            return _load_verified(array_path, meta_path, meta, mmap)
        except Exception as exc:  # corrupt, truncated, stale: rebuild rather than crash
            warnings.warn(f"cache entry {array_path} unusable ({exc}); rebuilding", CacheWarning, stacklevel=2)
    array = np.ascontiguousarray(build())
    with atomic_path(array_path) as tmp, open(tmp, "wb") as fh:
        np.save(fh, array, allow_pickle=False)
    record = {"meta": meta, "sha256": _sha256(array_path), "shape": list(array.shape), "dtype": str(array.dtype)}
    with atomic_path(meta_path) as tmp:
        tmp.write_text(json.dumps(record, sort_keys=True))
    return np.load(array_path, mmap_mode="r") if mmap else array
