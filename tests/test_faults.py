"""No orphans, no hangs: pool workers die with a driver killed by SIGKILL, SIGTERM stops
a study with status 143 and no process left, and a full artifacts disk fails its runs
cleanly (recorded failed, the study goes on) instead of hanging."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from callosum.framework.store import results

from callosum.framework import worker
from callosum.framework.cli import app

CALLOSUM = Path(sys.executable).parent / "callosum"
POOL_DRIVER = textwrap.dedent("""\
    import os, sys, time
    from callosum.plugins.executors.local import LocalConfig, LocalExecutor

    def work(i):
        open(os.path.join(sys.argv[1], str(os.getpid())), "w").close()
        time.sleep(120)
        return i

    if __name__ == "__main__":
        for _ in LocalExecutor(LocalConfig(workers=2)).map(work, [0, 1]):
            pass
""")
STUDY = """\
name = "faults"
executor = {{ name = "local", workers = {workers} }}
[defaults]
body = {{ name = "two-arm-planar" }}
task = {{ name = "posture-to-posture" }}
planner = {{ name = "{planner}" }}
evaluation = {{ n = {n}, record = 20 }}
[[runs]]
label = "a"
[sweep]
"seed" = [1, 2]
"""


def alive(pid: int) -> bool:
    """Running or sleeping; a zombie (dead, not yet reaped by its new parent) is not."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def children(pid: int) -> list[int]:
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            if int(stat.read_text().rsplit(")", 1)[1].split()[1]) == pid:
                found.append(int(stat.parent.name))
        except (FileNotFoundError, ValueError, IndexError):
            continue
    return found


def wait_for(condition, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.1)
    return condition()


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc (Linux)")
def test_pool_workers_exit_when_their_driver_is_killed(tmp_path) -> None:
    (tmp_path / "driver.py").write_text(POOL_DRIVER)
    (tmp_path / "pids").mkdir()
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])}
    driver = subprocess.Popen([sys.executable, str(tmp_path / "driver.py"), str(tmp_path / "pids")], env=env)
    try:
        assert wait_for(lambda: len(list((tmp_path / "pids").iterdir())) == 2, 60), "workers never started"
        workers = [int(p.name) for p in (tmp_path / "pids").iterdir()]
        driver.send_signal(signal.SIGKILL)  # no cleanup runs in the driver
        driver.wait()
        assert wait_for(lambda: not any(alive(p) for p in workers), 10), "pool workers outlived their driver"
    finally:
        driver.kill()
        for pid in [int(p.name) for p in (tmp_path / "pids").iterdir()]:
            if alive(pid):
                os.kill(pid, signal.SIGKILL)


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc (Linux)")
def test_sigterm_exits_143_and_leaves_no_process(tmp_path) -> None:
    (tmp_path / "s.toml").write_text(STUDY.format(workers=2, planner="nf1", n=20000))
    driver = subprocess.Popen(
        [str(CALLOSUM), "run", "s.toml"], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    try:
        assert wait_for(lambda: len(children(driver.pid)) >= 2, 60), "the pool never started"
        time.sleep(2)  # the workers are planning
        workers = children(driver.pid)
        driver.send_signal(signal.SIGTERM)
        output = driver.communicate(timeout=30)[0]
        assert driver.returncode == 143, output
        assert "interrupted: finished runs are saved" in output and "Traceback" not in output
        assert wait_for(lambda: not any(alive(p) for p in workers), 10), "workers left behind"
    finally:
        driver.kill()
    runs = results.runs("faults", db=f"sqlite:///{tmp_path / 'results.db'}")
    assert set(runs.status) <= {"finished"}  # nothing half-recorded; interrupted runs are not there


@pytest.fixture
def tiny_disk(tmp_path):
    """A 256 KiB tmpfs: room for a database, not for a study's recordings."""
    mount = tmp_path / "disk"
    mount.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a size-limited tmpfs needs root")
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mount)]).returncode:
        pytest.skip("cannot mount a tmpfs here")
    yield mount
    subprocess.run(["umount", str(mount)])


@pytest.mark.parametrize("min_free", [None, 0], ids=["pre-check", "disk-fills-while-writing"])
def test_a_full_disk_fails_runs_cleanly(tmp_path, tiny_disk, monkeypatch, min_free) -> None:
    monkeypatch.chdir(tmp_path)
    if min_free is not None:  # let the runs start: the recording then fills the disk
        monkeypatch.setattr(worker, "MIN_FREE_BYTES", min_free)
    monkeypatch.setattr("callosum.framework.drive.recording.FLUSH_TIMEOUT_S", 10.0)
    (tmp_path / "s.toml").write_text(STUDY.format(workers=1, planner="straight-line", n=400))
    t0 = time.monotonic()
    result = CliRunner().invoke(app, ["run", "s.toml", "--artifacts", str(tiny_disk)])
    assert time.monotonic() - t0 < 60
    assert result.exit_code == 1 and "0 finished, 2 failed" in result.output, result.output
    runs = results.runs("faults", db="sqlite:///results.db")
    assert list(runs.status) == ["failed", "failed"]
    expected = "MiB free, a run needs 64 MiB" if min_free is None else "No space left on device"
    assert all(expected in error for error in runs.error), list(runs.error)
    assert not list(tiny_disk.rglob("*.rrd")) and not list(tiny_disk.rglob(".*.tmp"))  # nothing half-written
