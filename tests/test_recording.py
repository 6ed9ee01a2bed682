"""callosum.framework.drive.recording: headless .rrd output that the rerun CLI accepts and that reads back."""

from __future__ import annotations

import json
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
    traj[1, LENGTHS[1] :] = np.nan
    return traj, np.repeat(b[None], len(LENGTHS), 0)


def _verify(path: Path) -> None:
    cli = _rerun_cli()
    if cli is None:
        pytest.skip("rerun CLI not found")
    res = subprocess.run([cli, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr


def _temporal_rows(path: Path, entity: str) -> int:
    from rerun.chunk import RrdReader

    return sum(
        c.num_rows
        for c in RrdReader(path).stream()
        if c.entity_path == entity and not c.is_static and "step" in c.timeline_names
    )


def test_record_verifies_and_reads_back(tmp_path, body, rollouts):
    traj, goals = rollouts
    out = record_rollouts(tmp_path / "sub" / "r.rrd", body, traj, LENGTHS, goals, OUTCOMES, targets=np.zeros((3, 2, 2)))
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


def _static(path: Path, entity: str) -> list[dict]:
    """The static rows logged at ``entity`` (a property's entity included), as dicts."""
    from rerun.chunk import RrdReader

    return [
        row
        for c in RrdReader(path).stream()
        if c.entity_path == entity and c.is_static
        for row in c.to_record_batch().to_pylist()
    ]


def test_record_carries_the_run_as_properties_and_a_blueprint(tmp_path, body, rollouts):
    from rerun.chunk import RrdReader

    traj, goals = rollouts
    config = {
        "body": {"name": "two-arm-planar"},
        "architecture": {"name": "feedforward", "hidden": [16, 16]},
        "evaluation": {"n": 40, "lesion": None},
        "seed": 3,
    }
    out = record_rollouts(
        tmp_path / "p.rrd",
        body,
        traj,
        LENGTHS,
        goals,
        OUTCOMES,
        run="0123456789abcdef",
        label="p2p ff",
        config=config,
        activations={"h1": np.ones((3, T, 2))},
    )
    _verify(out)
    (run,) = _static(out, "/__properties/run")
    assert run["key"] == ["0123456789abcdef"] and run["label"] == ["p2p ff"]
    assert json.loads(run["config"][0]) == config
    (flat,) = _static(out, "/__properties/config")
    assert flat["architecture.hidden"] == [16, 16] and flat["seed"] == [3] and flat["body.name"] == ["two-arm-planar"]
    assert "evaluation.lesion" not in flat  # None: nothing to show
    names = [row.get("RecordingInfo:name") for row in _static(out, "/__properties")]
    assert ["p2p ff (01234567)"] in names
    assert len(RrdReader(out).blueprints()) == 1  # the layout travels with the file


def test_absent_targets_are_not_logged(tmp_path, body, rollouts):
    traj, goals = rollouts
    targets = np.array(
        [
            [[0.2, 1.0], [0.8, 1.1]],  # both hands have a target
            [[np.nan, np.nan], [0.8, 1.1]],  # the left hand has none
            [[np.nan, np.nan], [np.nan, np.nan]],
        ]
    )  # neither
    out = record_rollouts(tmp_path / "t.rrd", body, traj, LENGTHS, goals, OUTCOMES, targets=targets)
    _verify(out)
    shown = [
        [row["Points2D:positions"] for row in _static(out, f"/rollouts/{i:03d}/targets") if "Points2D:positions" in row]
        for i in range(3)
    ]
    assert len(shown[0]) == len(shown[1]) == 1  # float32 points
    np.testing.assert_allclose(shown[0][0], targets[0], rtol=1e-6)
    np.testing.assert_allclose(shown[1][0], targets[1, 1:], rtol=1e-6)  # only the target that is there
    assert shown[2] == [] and _static(out, "/rollouts/002/targets") == []  # no entity at all
    with pytest.raises(ValueError, match="targets"):
        record_rollouts(tmp_path / "bad.rrd", body, traj, LENGTHS, goals, OUTCOMES, targets=np.zeros((3, 2)))


def test_failed_write_leaves_nothing(tmp_path, body, rollouts):
    traj, goals = rollouts
    with pytest.raises(ValueError):
        record_rollouts(tmp_path / "x.rrd", body, traj, LENGTHS[:2], goals, OUTCOMES)
    bad = {"hidden": np.ones((3, 2))}  # wrong rank: fails mid-write, after the temp file exists
    with pytest.raises(Exception):
        record_rollouts(tmp_path / "y.rrd", body, traj, LENGTHS, goals, OUTCOMES, activations=bad)
    assert list(tmp_path.iterdir()) == []


CHAINED = """\
name = "chained"
seed = 1
[defaults]
body = { name = "two-arm-planar" }
task = { name = "posture-to-posture", continuous = { enabled = true } }
planner = { name = "nf1" }
architecture = { name = "recurrent" }
training = { trajectories = 10, epochs = 1 }
evaluation = { n = 6, record = 2, chain = 3 }
[[runs]]
label = "continuous"
"""


def test_a_chained_run_records_each_chains_first_movement(tmp_path, body):
    """A chained evaluation's trajectories are the chains' first movements (problems 0,
    3, …): the recording and the figure show those problems' goals, targets and outcomes."""
    from rerun.chunk import RrdReader

    from callosum.framework.drive.scoring import Scores
    from callosum.framework.drive.trajectories import Trajectories
    from callosum.framework.resolve import resolve
    from callosum.framework.worker import RunContext
    from callosum.framework.study import parse_study

    (spec,) = parse_study(CHAINED, "chained.toml").runs
    parts = resolve(spec)
    problems = parts.task.sample(body, 6, np.random.default_rng(0))
    first = Trajectories(np.stack([problems["start"][[0, 3]]] * 2, axis=1), np.array([2, 2]), 10)
    outcomes = np.array(["reached", "stopped", "stopped", "colliding", "stopped", "stopped"], dtype=object)
    scores = Scores(outcomes, np.zeros(6, int), np.zeros(6, bool), np.ones(6))
    artifacts = dict(RunContext(spec, parts, tmp_path, tmp_path).record(problems, first, scores))
    assert set(artifacts) == {"rollouts", "trajectories"}  # a network run: its figure too
    logged = {
        c.entity_path: c.to_record_batch().to_pylist()[0]["TextDocument:text"][0]
        for c in RrdReader(artifacts["rollouts"]).stream()
        if c.entity_path.endswith("/outcome")
    }
    assert logged == {
        "/rollouts/000/outcome": "rollout 0: reached after 2 steps",
        "/rollouts/001/outcome": "rollout 1: colliding after 2 steps",
    }  # problem 3's outcome
    goal = [
        r["LineStrips2D:strips"]
        for r in _static(artifacts["rollouts"], "/rollouts/001/goal")
        if "LineStrips2D:strips" in r
    ][0]
    np.testing.assert_allclose(np.asarray(goal, dtype=float)[0], body.forward(problems["goal"][3])[:2], atol=1e-5)


def test_segment_sides_come_from_the_bodys_kinematics(body):
    from callosum.framework.drive.recording import segment_sides

    assert segment_sides(body) == ["left", "left", "", "right", "right"]  # AB, BC, CD (trunk), DE, EF
