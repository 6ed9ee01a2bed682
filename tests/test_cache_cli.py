"""The cache on the command line: ``cache ls``, ``cache clear [--older-than]`` and
``run --no-cache`` (everything cached before is rebuilt; fresh entries are shared)."""

from __future__ import annotations

import json
import os
import time

import numpy as np
import pytest
from typer.testing import CliRunner

from callosum.framework.cli import app
from callosum.framework.store import cache, cores, locks, results

NET_STUDY = """\
name = "nocache"
seed = 2
[defaults]
body = { name = "two-arm-planar" }
task = { name = "posture-to-posture" }
planner = { name = "nf1" }
evaluation = { n = 8, record = 0, strict = false }
[[runs]]
label = "net"
architecture = { name = "feedforward", hidden = [6, 5] }
training = { trajectories = 60, epochs = 1, batch_size = 256 }
[[runs]]
label = "net, another evaluation"
architecture = { name = "feedforward", hidden = [6, 5] }
training = { trajectories = 60, epochs = 1, batch_size = 256 }
evaluation = { n = 9, record = 0, strict = false }
"""


def invoke(*args: str):
    return CliRunner().invoke(app, list(args))


@pytest.fixture
def own_cache(tmp_path, monkeypatch):
    directory = tmp_path / "cache"
    monkeypatch.setenv("CALLOSUM_CACHE", str(directory))
    monkeypatch.delenv(cache.REFRESH_ENV, raising=False)
    return directory


def build(kind: str, value: float, counter: list[int] | None = None, **meta) -> np.ndarray:
    def make() -> np.ndarray:
        if counter is not None:
            counter.append(1)
        return np.full(1000, value)

    return cache.cached_array(kind, {"v": value, **meta}, make)


def age(directory, stem: str, seconds: float) -> None:
    """Make an entry look built ``seconds`` ago."""
    record = directory / f"{stem}.json"
    data = json.loads(record.read_text())
    data["built_at"] = time.time() - seconds
    record.write_text(json.dumps(data))


def test_ls_lists_kind_size_and_age(own_cache) -> None:
    assert "empty" in invoke("cache", "ls").output
    build("cmap", 1.0)
    build("teacher", 2.0)
    (stem,) = [e.stem for e in cache.entries(own_cache) if e.kind == "teacher"]
    age(own_cache, stem, 3 * 86400 + 3600)
    out = invoke("cache", "ls")
    assert out.exit_code == 0, out.output
    assert "cmap" in out.output and "teacher" in out.output and "3d01h" in out.output
    assert "2 entries" in out.output and "KiB" in out.output


def test_clear_older_than_removes_only_old_entries_and_says_what_it_freed(own_cache) -> None:
    build("cmap", 1.0)
    build("network", 2.0)
    build("network", 3.0)
    old = [e for e in cache.entries(own_cache) if e.kind == "network"]
    for e in old:
        age(own_cache, e.stem, 8 * 86400)
    out = invoke("cache", "clear", "--older-than", "7d")
    assert out.exit_code == 0, out.output
    freed = sum(e.bytes for e in old)
    assert f"removed 2 entries (network 2), freed {cache.human_bytes(freed)}" in out.output
    left = cache.entries(own_cache)
    assert [e.kind for e in left] == ["cmap"]
    assert not any(p.name.startswith("network-") for p in own_cache.iterdir())  # records, arrays, locks
    counter: list[int] = []
    build("network", 2.0, counter)  # a cleared entry is simply built again
    assert counter == [1]
    out = invoke("cache", "clear")
    assert "removed 2 entries (cmap 1, network 1)" in out.output
    assert list(own_cache.iterdir()) == []


def test_clear_takes_partial_entries_and_keeps_one_being_built(own_cache) -> None:
    build("cmap", 1.0)
    (entry,) = cache.entries(own_cache)
    (own_cache / f"{entry.stem}.json").unlink()  # an interrupted build: arrays, no record
    (own_cache / ".teacher-0123456789abcdef01234567.array.npy.x1y2.tmp").write_bytes(b"x" * 10)
    assert {e.complete for e in cache.entries(own_cache)} == {False}
    assert "partial" in invoke("cache", "ls").output
    build("network", 2.0)
    (busy,) = [e for e in cache.entries(own_cache) if e.kind == "network"]
    with locks.file_lock(own_cache / f"{busy.stem}.lock"):  # a builder at work on it
        removed, kept = cache.clear(own_cache)
    assert sorted(e.kind for e in removed) == ["cmap", "teacher"] and [e.stem for e in kept] == [busy.stem]
    assert [e.stem for e in cache.entries(own_cache)] == [busy.stem]


def test_clear_refuses_a_bad_duration(own_cache) -> None:
    out = invoke("cache", "clear", "--older-than", "soon")
    assert out.exit_code == 2 and "--older-than: 'soon' is no duration" in out.output
    assert cache.parse_duration("1d12h") == 36 * 3600 and cache.parse_duration("90m") == 5400


def test_refreshing_rebuilds_what_was_built_before_and_shares_what_it_builds(own_cache) -> None:
    counter: list[int] = []
    build("teacher", 1.0, counter)
    build("teacher", 1.0, counter)
    assert len(counter) == 1
    with cache.refreshing():
        assert os.environ[cache.REFRESH_ENV]
        build("teacher", 1.0, counter)  # built before: rebuilt...
        build("teacher", 1.0, counter)  # ...once: the fresh entry is shared
    assert len(counter) == 2 and cache.REFRESH_ENV not in os.environ
    build("teacher", 1.0, counter)
    assert len(counter) == 2


def test_run_no_cache_rebuilds_maps_teacher_sets_and_networks(tmp_path, own_cache, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "s.toml").write_text(NET_STUDY)
    assert invoke("run", "s.toml", "--db", "sqlite:///a.db").exit_code == 0
    before = {e.stem: e.built_at for e in cache.entries(own_cache) if not e.only_lock}
    kinds = {stem.rsplit("-", 1)[0] for stem in before}
    assert {"cmap", "teacher", "network", "planner-reference"} <= kinds
    assert len([s for s in before if s.startswith("network-")]) == 1  # both runs share one training
    out = invoke("run", "s.toml", "--db", "sqlite:///c.db", "--no-cache")
    assert out.exit_code == 0, out.output
    after = {e.stem: e.built_at for e in cache.entries(own_cache) if not e.only_lock}
    assert set(after) == set(before) and all(after[s] > before[s] for s in before)  # each rebuilt, once
    assert cache.REFRESH_ENV not in os.environ
    frame = results.metrics("nocache", db="sqlite:///c.db")
    assert set(frame["label"]) == {"net", "net, another evaluation"}  # the fresh results are written
    reached = frame[frame.name == "reached"]["value"].tolist()
    first = results.metrics("nocache", db="sqlite:///a.db")
    assert reached == first[first.name == "reached"]["value"].tolist()  # deterministic rebuilds


def test_a_build_lock_held_elsewhere_lets_the_waiter_work_first(tmp_path, monkeypatch) -> None:
    """A row's lock held by another builder: the waiter's own work runs once, told that
    the lock is not free yet; then it waits, lending its threads (a marker while it
    blocks, gone once it holds the lock). A free lock is taken at once, without either."""
    import threading

    held, release, order = threading.Event(), threading.Event(), []
    monkeypatch.setattr(cores, "default_folder", lambda: tmp_path / "cores")

    def lending() -> int:
        return len(list((tmp_path / "cores").glob("*.lent")))

    def builder() -> None:
        with cache.build_lock("ensemble", {"row": 1}, tmp_path):
            held.set()
            release.wait(10)
            deadline = time.monotonic() + 10
            while not lending() and time.monotonic() < deadline:  # the waiter blocks on the lock now
                time.sleep(0.01)
            order.append(f"built, {lending()} lending")

    other = threading.Thread(target=builder)
    other.start()
    held.wait(10)

    def meanwhile(free) -> None:
        order.append(f"own work, free: {free()}")
        release.set()

    with cache.build_lock("ensemble", {"row": 1}, tmp_path, while_waiting=meanwhile):
        order.append(f"locked, {lending()} lending")
    other.join(10)
    assert order == ["own work, free: False", "built, 1 lending", "locked, 0 lending"]
    with cache.build_lock("ensemble", {"row": 1}, tmp_path, while_waiting=lambda free: order.append("again")):
        pass
    assert "again" not in order


def test_a_waiter_told_the_lock_is_free_holds_it_and_stops_waiting(tmp_path, monkeypatch) -> None:
    import threading

    monkeypatch.setattr(cores, "default_folder", lambda: tmp_path / "cores")

    held, release, built, order = threading.Event(), threading.Event(), threading.Event(), []

    def builder() -> None:
        with cache.build_lock("ensemble", {"row": 2}, tmp_path):
            held.set()
            release.wait(10)
        built.set()

    other = threading.Thread(target=builder)
    other.start()
    held.wait(10)

    def meanwhile(free) -> None:
        order.append(free())
        release.set()
        built.wait(10)
        order.append(free())

    with cache.build_lock("ensemble", {"row": 2}, tmp_path, while_waiting=meanwhile):
        order.append("locked")
        assert not (tmp_path / "cores").exists()  # it never blocked, so it never lent
    other.join(10)
    assert order == [False, True, "locked"]
