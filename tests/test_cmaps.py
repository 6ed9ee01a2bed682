"""Configuration-space maps and their verified on-disk cache."""

from __future__ import annotations

import json
import time
import warnings

import numpy as np
import pytest

from callosum.framework.store.cache import CacheWarning, cached_array, cached_arrays
from callosum.framework.plan.cmaps import config_space_map
from callosum.framework.provenance import code_of


def test_map_labels_match_classify_at_centres(body, tmp_path):
    cmap = config_space_map(body, 12, cache_dir=tmp_path)
    assert cmap.labels.shape == (12,) * 4 and cmap.labels.dtype == np.uint8
    idx = np.stack(np.meshgrid(*[np.arange(12)] * 4, indexing="ij"), -1).reshape(-1, 4)
    np.testing.assert_array_equal(cmap.labels.reshape(-1), body.classify(cmap.centre(idx)))


def test_default_map_has_all_three_labels(body, tmp_path):
    cmap = config_space_map(body, cache_dir=tmp_path)
    assert cmap.resolution == 32 and cmap.width == pytest.approx(5.0)
    fractions = np.bincount(cmap.labels.ravel(), minlength=3) / cmap.labels.size
    assert all(f > 0.05 for f in fractions)
    # the colliding posture's cell is colliding; straight arms ahead are free
    assert cmap.labels[tuple(cmap.cell_of(np.array([102.5, 82.5, 102.5, 82.5])))] == 2
    assert cmap.free[tuple(cmap.cell_of(np.array([90, 180, 90, 180.0])))]


def test_cache_hit_does_not_rebuild(body, tmp_path):
    first = config_space_map(body, 8, cache_dir=tmp_path)
    calls = []
    meta = {"body": body.params_hash(), "code": code_of(body), "resolution": 8, "format": 1}
    again = cached_array("cmap", meta, lambda: calls.append(1) or first.labels, directory=tmp_path)
    assert calls == [] and np.array_equal(again, first.labels)


def test_cache_key_depends_on_body_and_resolution(body, tmp_path):
    config_space_map(body, 8, cache_dir=tmp_path)
    config_space_map(body, 9, cache_dir=tmp_path)
    assert len(list(tmp_path.glob("cmap-*.json"))) == 2


@pytest.mark.parametrize("damage", ["truncate", "flip", "stale", "bad-json", "missing-array"])
def test_corrupt_or_stale_cache_is_rebuilt_with_warning(body, tmp_path, damage):
    good = config_space_map(body, 8, cache_dir=tmp_path).labels.copy()
    (npy,) = tmp_path.glob("cmap-*.npy")
    (meta,) = tmp_path.glob("cmap-*.json")
    if damage == "truncate":
        npy.write_bytes(npy.read_bytes()[:100])
    elif damage == "flip":
        raw = bytearray(npy.read_bytes())
        raw[-1] ^= 0xFF
        npy.write_bytes(bytes(raw))
    elif damage == "stale":
        record = json.loads(meta.read_text())
        record["meta"]["resolution"] = 99
        meta.write_text(json.dumps(record))
    elif damage == "bad-json":
        meta.write_text("{not json")
    else:
        npy.unlink()
    with pytest.warns(CacheWarning, match="rebuilding"):
        rebuilt = config_space_map(body, 8, cache_dir=tmp_path).labels
    np.testing.assert_array_equal(rebuilt, good)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        config_space_map(body, 8, cache_dir=tmp_path)  # repaired: loads silently


def test_interrupted_write_leaves_no_record(body, tmp_path):
    def explode():
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        cached_array("cmap", {"x": 1}, explode, directory=tmp_path)
    assert [p.name for p in tmp_path.iterdir() if p.suffix != ".lock"] == []  # only the builders' lock


def test_resolution_must_be_sensible(body, tmp_path):
    with pytest.raises(ValueError, match="resolution"):
        config_space_map(body, 1, cache_dir=tmp_path)


def test_parallel_builders_of_one_entry_build_it_once(tmp_path):
    from concurrent.futures import ThreadPoolExecutor

    calls = []

    def build():
        calls.append(1)
        time.sleep(0.3)  # the second builder arrives while the first is still building
        return {"a": np.arange(3)}

    with ThreadPoolExecutor(2) as pool:
        got = list(pool.map(lambda _: cached_arrays("t", {"k": 1}, build, directory=tmp_path)["a"].tolist(), range(2)))
    assert got == [[0, 1, 2], [0, 1, 2]] and len(calls) == 1
