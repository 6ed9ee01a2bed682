"""Executor ``dask`` on a 2-worker LocalCluster: the same metrics as ``local``, a worker
killed mid-run is retried (and, with its retries spent, the run fails with the cause),
and neither a finished nor a SIGTERMed study leaves a process behind."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from callosum.framework.store import results
from callosum.framework.runner import run_study
from callosum.framework.study import load_study
from test_faults import alive, children, wait_for

pytest.importorskip("distributed", reason="the dask extra is not installed: pip install 'callosum[dask]'")
from distributed import KilledWorker  # noqa: E402

from callosum.plugins.executors.dask import DaskConfig, DaskExecutor  # noqa: E402

CALLOSUM = Path(sys.executable).parent / "callosum"
STUDY = """\
name = "d"
seed = 7
executor = {executor}
[defaults]
body = {{ name = "two-arm-planar" }}
task = {{ name = "posture-to-posture" }}
evaluation = {{ n = {n}, record = 2 }}
[[runs]]
label = "nf1"
planner = {{ name = "nf1" }}
[[runs]]
label = "line"
planner = {{ name = "straight-line" }}
[sweep]
"seed" = [1, 2]
"""
TIMINGS = {"plan_ms_per_task"}


def die_once(marker: Path) -> int:
    """Kill this worker process the first time, as the OOM killer or a lost node would."""
    if not marker.exists():
        marker.touch()
        os.kill(os.getpid(), signal.SIGKILL)
    return os.getpid()


def descendants(pid: int) -> list[int]:
    """Live processes under ``pid``, but for multiprocessing's resource tracker, which
    lives as long as its parent and exits with it."""
    found = [c for c in children(pid) if alive(c) and b"resource_tracker" not in _cmdline(c)]
    return found + [d for c in found for d in descendants(c)]


def _cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except FileNotFoundError:
        return b""


def test_dask_metrics_equal_local_ones(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    frames = {}
    for name, executor in [("local", '{ name = "local" }'), ("dask", '{ name = "dask", workers = 2 }')]:
        (tmp_path / f"{name}.toml").write_text(STUDY.format(executor=executor, n=60))
        url = f"sqlite:///{tmp_path / name}.db"
        counts = run_study(load_study(tmp_path / f"{name}.toml"), url, tmp_path / name)
        assert (counts["finished"], counts["failed"]) == (4, 0)
        tidy = results.metrics("d", db=url)
        frames[name] = tidy[~tidy.name.isin(TIMINGS)].sort_values(["run", "name", "step"]).reset_index(drop=True)
    assert len(frames["local"]) > 0
    assert frames["local"][["run", "name", "step", "value"]].equals(frames["dask"][["run", "name", "step", "value"]])
    assert not descendants(os.getpid())  # the cluster is gone with the study


def test_a_killed_worker_is_retried_and_then_fails_with_the_cause(tmp_path) -> None:
    markers = [tmp_path / name for name in "abc"]
    for m in markers[1:]:
        m.touch()  # these runs' workers live; the first one's dies
    out = dict(DaskExecutor(DaskConfig(workers=2)).map(die_once, markers))
    assert all(isinstance(out[m], int) for m in markers), out
    markers[0].unlink()
    ((_, err),) = DaskExecutor(DaskConfig(workers=1, retries=0)).map(die_once, markers[:1])
    assert isinstance(err, KilledWorker)
    assert not descendants(os.getpid())


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc (Linux)")
def test_sigterm_stops_a_dask_study_and_leaves_no_process(tmp_path) -> None:
    (tmp_path / "s.toml").write_text(STUDY.format(executor='{ name = "dask", workers = 2 }', n=20000))
    driver = subprocess.Popen(
        [str(CALLOSUM), "run", "s.toml"], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    try:
        assert wait_for(lambda: len(descendants(driver.pid)) >= 2, 90), "the cluster never started"
        time.sleep(3)  # the workers are planning
        spawned = descendants(driver.pid)
        driver.send_signal(signal.SIGTERM)
        output = driver.communicate(timeout=60)[0]
        assert driver.returncode == 143, output
        assert wait_for(lambda: not any(alive(p) for p in spawned), 20), "dask processes left behind"
    finally:
        driver.kill()


def test_an_existing_scheduler_is_used_and_left_running(tmp_path) -> None:
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        markers = [tmp_path / "x", tmp_path / "y"]
        for m in markers:
            m.touch()
        out = dict(DaskExecutor(DaskConfig(address=cluster.scheduler_address)).map(die_once, markers))
        assert len({out[m] for m in markers}) == 1  # both ran on the cluster's one worker
        with Client(cluster.scheduler_address) as client:  # which is still there for others
            assert len(client.nthreads()) == 1
