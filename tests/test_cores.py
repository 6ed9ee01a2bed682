"""Cores lent by a waiting worker (``framework/store/cores.py``): who counts as a lender, what a
borrower's numba threads become, that planners plan the same with any thread count (so
borrowing changes when results come, not what they are), and that a worker waiting on
its row plans the row's evaluation references until the row is trained."""

from __future__ import annotations

import os
import subprocess
import sys
from types import SimpleNamespace

import numba
import numpy as np
import pytest

from callosum.framework import worker
from callosum.framework.store import cores
from callosum.plugins.tasks.visual_target import VisualTarget, VisualTargetConfig
from callosum.plugins.two_arm_planar.planners.nf1 import NF1Config, NF1Planner
from callosum.plugins.two_arm_planar.planners.nf1_clear import NF1ClearConfig, NF1ClearPlanner
from helpers import two_arm

MAX_THREADS = int(numba.config.NUMBA_NUM_THREADS)


def _dead_pid() -> int:
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def _marker(folder, pid: int, threads: int) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{pid}.lent").write_text(str(threads))


def test_only_live_processes_other_than_itself_lend(tmp_path) -> None:
    assert cores.lent(tmp_path) == 0  # no folder yet
    _marker(tmp_path, os.getppid(), 2)  # alive: lends 2
    _marker(tmp_path, os.getpid(), 5)  # this process: never counts
    dead = _dead_pid()
    _marker(tmp_path, dead, 3)  # gone: ignored and removed
    (tmp_path / "notes.lent").write_text("7")  # not a process's marker
    assert cores.lent(tmp_path) == 2
    assert not (tmp_path / f"{dead}.lent").exists()


def test_lending_marks_its_threads_while_inside_and_removes_the_mark(tmp_path) -> None:
    mark = tmp_path / f"{os.getpid()}.lent"
    with cores.lending(3, tmp_path):
        assert mark.read_text() == "3"
    assert not mark.exists()
    with pytest.raises(RuntimeError), cores.lending(1, tmp_path):
        raise RuntimeError("a failed wait")
    assert not mark.exists()
    assert cores.default_folder().parent.is_dir()  # the machine's temporary directory


def test_a_borrower_plans_on_its_threads_and_the_lent_ones_then_on_its_own_again(tmp_path) -> None:
    before = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        with cores.borrowing(tmp_path) as threads:
            assert threads == numba.get_num_threads() == 1  # nobody lends
        _marker(tmp_path, os.getppid(), 1)
        with cores.borrowing(tmp_path) as threads:
            assert threads == numba.get_num_threads() == min(2, MAX_THREADS)
        assert numba.get_num_threads() == 1
        _marker(tmp_path, os.getppid(), 10**6)
        with cores.borrowing(tmp_path) as threads:
            assert threads == MAX_THREADS  # never more than numba started with
        assert numba.get_num_threads() == 1
    finally:
        numba.set_num_threads(before)


def _plans(planner, body, task, problems, threads: int):
    before = numba.get_num_threads()
    numba.set_num_threads(threads)
    try:
        return planner.plan(body, task, problems)
    finally:
        numba.set_num_threads(before)


@pytest.mark.skipif(MAX_THREADS < 2, reason="numba has one thread on this machine")
@pytest.mark.parametrize("kind", ["nf1", "nf1-clear"])
def test_plans_do_not_depend_on_the_thread_count(kind: str, body, task, hard_problems) -> None:
    if kind == "nf1":
        planner, problems = NF1Planner(NF1Config(chunk=64)), hard_problems
    else:
        task = VisualTarget(VisualTargetConfig(targets="one-or-two"), two_arm())
        planner, problems = NF1ClearPlanner(NF1ClearConfig()), task.sample(body, 200, np.random.default_rng(5))
    one, two = (_plans(planner, body, task, problems, n) for n in (1, 2))
    np.testing.assert_array_equal(one.lengths, two.lengths)
    np.testing.assert_array_equal(np.nan_to_num(one.postures, nan=-1e9), np.nan_to_num(two.postures, nan=-1e9))
    assert one.lengths.min() > 1  # they planned (a failed plan is the start alone)


def test_a_waiting_worker_plans_its_rows_references_last_first_until_the_row_is_trained(monkeypatch) -> None:
    planned: list[str] = []
    monkeypatch.setattr(worker, "evaluation_problems", lambda spec, body, task: spec.key)
    monkeypatch.setattr(worker, "planner_reference", lambda spec, body, task, problems: planned.append(problems))
    row = tuple(SimpleNamespace(key=f"seed{s}", planner=SimpleNamespace(name="nf1")) for s in range(5))
    ticks = iter([False, False, True])
    done = worker.plan_row_ahead(row[2], row, None, None, lambda: next(ticks))  # type: ignore[arg-type]
    assert done == planned == ["seed2", "seed4", "seed3"]  # its own, then the last first; stops once free
    planned.clear()
    done = worker.plan_row_ahead(row[0], row, None, None, lambda: False)  # type: ignore[arg-type]
    assert done == ["seed0", "seed4", "seed3", "seed2", "seed1"]  # never freed: every one, each once
