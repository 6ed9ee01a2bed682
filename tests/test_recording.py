"""callosum.framework.drive.recording: headless .rrd output that the rerun CLI accepts and that reads back."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rerun")
ROOT = str(Path(__file__).resolve().parents[1])
if ROOT not in sys.path:  # the repo root holds `framework` and `plugins`
    sys.path.insert(0, ROOT)

from callosum.framework.drive.recording import record_rollouts  # noqa: E402
from callosum.plugins.two_arm_planar.body import TwoArmPlanar, TwoArmPlanarConfig  # noqa: E402

T = 10
LENGTHS = np.array([10, 6, 10])
OUTCOMES = ["reached", "stopped", "colliding"]


def _rerun_cli() -> str | None:
    venv = Path(sys.executable).parent / "rerun"
    return str(venv) if venv.exists() else shutil.which("rerun")


@pytest.fixture
def body():
    return TwoArmPlanar(TwoArmPlanarConfig())


@pytest.fixture
def rollouts():
    a, b = np.array([90.0, 180, 90, 180]), np.array([120.0, 150, 60, 160])
    line = a + np.linspace(0.0, 1.0, T)[:, None] * (b - a)
    traj = np.repeat(line[None], len(LENGTHS), 0)
    traj[1, LENGTHS[1]:] = np.nan
    return traj, np.repeat(b[None], len(LENGTHS), 0)


def _verify(path: Path) -> None:
    cli = _rerun_cli()
    if cli is None:
        pytest.skip("rerun CLI not found")
    res = subprocess.run([cli, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr


def _temporal_rows(path: Path, entity: str) -> int:
    from rerun.chunk import RrdReader

    return sum(c.num_rows for c in RrdReader(path).stream()
               if c.entity_path == entity and not c.is_static and "step" in c.timeline_names)


def test_record_verifies_and_reads_back(tmp_path, body, rollouts):
    traj, goals = rollouts
    out = record_rollouts(tmp_path / "sub" / "r.rrd", body, traj, LENGTHS, goals, OUTCOMES,
                          targets=np.zeros((3, 2, 2)))
    assert out == tmp_path / "sub" / "r.rrd"
    assert out.is_file() and out.stat().st_size > 0
    assert [p.name for p in out.parent.iterdir()] == ["r.rrd"]  # no temp file left behind
    _verify(out)
    for i, n in enumerate(LENGTHS):
        assert _temporal_rows(out, f"/rollouts/{i:03d}/body") == n
        assert _temporal_rows(out, f"/rollouts/{i:03d}/events") == 1


def test_record_with_activations(tmp_path, body, rollouts):
    traj, goals = rollouts
    acts = {"hidden": np.random.default_rng(0).random((3, T, 4)), "out": np.ones((3, T, 2))}
    out = record_rollouts(tmp_path / "a.rrd", body, traj, LENGTHS, goals, OUTCOMES, activations=acts)
    _verify(out)
    assert _temporal_rows(out, "/rollouts/001/activations/hidden/3") == LENGTHS[1]
    assert _temporal_rows(out, "/rollouts/002/activations/out/1") == LENGTHS[2]


def test_failed_write_leaves_nothing(tmp_path, body, rollouts):
    traj, goals = rollouts
    with pytest.raises(ValueError):
        record_rollouts(tmp_path / "x.rrd", body, traj, LENGTHS[:2], goals, OUTCOMES)
    bad = {"hidden": np.ones((3, 2))}  # wrong rank: fails mid-write, after the temp file exists
    with pytest.raises(Exception):
        record_rollouts(tmp_path / "y.rrd", body, traj, LENGTHS, goals, OUTCOMES, activations=bad)
    assert list(tmp_path.iterdir()) == []
