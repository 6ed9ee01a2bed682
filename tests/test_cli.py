"""The command line end to end: validate, run (resume, failures), results, plan, plugins."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from callosum.framework.store import results

from callosum.framework import worker
from callosum.framework.cli import app

STUDY = """\
name = "tiny"
seed = 3

[defaults]
body = { name = "two-arm-planar" }
task = { name = "posture-to-posture" }
evaluation = { n = 40, record = 3 }

[[runs]]
label = "nf1"
planner = { name = "nf1" }

[[runs]]
label = "straight"
planner = { name = "straight-line" }
"""


@pytest.fixture
def env(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "tiny.toml").write_text(STUDY)
    return tmp_path


def invoke(*args: str):
    return CliRunner().invoke(app, list(args))


def test_validate_ok_and_error(env):
    ok = invoke("validate", "tiny.toml")
    assert ok.exit_code == 0 and "2 run(s)" in ok.output
    (env / "bad.toml").write_text(STUDY.replace("n = 40", "n = -4"))
    bad = invoke("validate", "bad.toml")
    assert bad.exit_code == 2
    assert "bad.toml:7: defaults.evaluation.n: Input should be greater than 0 (got -4)" in bad.output
    assert not (env / "results.db").exists()


def test_run_writes_results_and_resumes(env):
    first = invoke("run", "tiny.toml")
    assert first.exit_code == 0, first.output
    assert "2 finished, 0 failed, 0 already done" in first.output
    frame = results.metrics("tiny", db="sqlite:///results.db")
    reached = frame[frame.name == "reached"].set_index("label")["value"]
    assert reached["nf1"] == 1.0 and reached["straight"] < 1.0
    again = invoke("run", "tiny.toml")
    assert "0 finished, 0 failed, 2 already done" in again.output
    assert len(results.metrics("tiny", db="sqlite:///results.db")) == len(frame)  # no duplicate rows
    table = invoke("results", "tiny")
    assert table.exit_code == 0 and "nf1" in table.output and "thick_contact" in table.output
    csv = invoke("results", "tiny", "--csv")
    assert csv.output.splitlines()[0].startswith("study,run,label,status,seed")


def test_recording_is_an_artifact_rerun_accepts(env):
    assert invoke("run", "tiny.toml").exit_code == 0
    key = results.runs("tiny", db="sqlite:///results.db").set_index("label").loc["nf1", "run"]
    (path,) = results.artifacts(key, db="sqlite:///results.db", name="rollouts")
    assert path.exists() and path.suffix == ".rrd"
    cli = Path(sys.executable).parent / "rerun"
    if not cli.exists():
        pytest.skip("rerun CLI not installed")
    assert subprocess.run([str(cli), "rrd", "verify", str(path)], capture_output=True).returncode == 0


def test_failed_run_is_recorded_and_study_goes_on(env, monkeypatch):
    real = worker.evaluate_planner

    def flaky(ctx):
        if ctx.spec.label == "nf1":
            raise RuntimeError("boom")
        return real(ctx)

    monkeypatch.setattr(worker, "evaluate_planner", flaky)
    out = invoke("run", "tiny.toml")
    assert out.exit_code == 1 and "1 finished, 1 failed" in out.output
    runs = results.runs("tiny", db="sqlite:///results.db").set_index("label")
    assert runs.loc["nf1", "status"] == "failed" and "RuntimeError: boom" in runs.loc["nf1", "error"]
    monkeypatch.setattr(worker, "evaluate_planner", real)
    retry = invoke("run", "tiny.toml")
    assert "1 finished, 0 failed, 1 already done" in retry.output
    runs = results.runs("tiny", db="sqlite:///results.db")
    assert sorted(runs.status) == ["finished", "finished"] and len(runs) == 2


def test_interrupted_study_keeps_finished_runs(env, monkeypatch):
    real = worker.evaluate_planner

    def interrupt(ctx):
        if ctx.spec.label == "straight":
            raise KeyboardInterrupt
        return real(ctx)

    monkeypatch.setattr(worker, "evaluate_planner", interrupt)
    invoke("run", "tiny.toml")
    runs = results.runs("tiny", db="sqlite:///results.db")
    assert runs.label.tolist() == ["nf1"] and runs.status.tolist() == ["finished"]
    monkeypatch.setattr(worker, "evaluate_planner", real)
    assert "1 finished, 0 failed, 1 already done" in invoke("run", "tiny.toml").output


def test_plan_sampled_and_from_problems_file(env):
    out = invoke(
        "plan", "--task", "posture-to-posture", "--planner", "nf1", "--n", "25", "--seed", "4", "--out", "teach.npz"
    )
    assert out.exit_code == 0, out.output
    with np.load(env / "teach.npz") as data:
        assert {"start", "goal", "trajectories", "lengths", "outcome", "thick_contact"} <= set(data.files)
        n, width, _ = data["trajectories"].shape
        assert n == 25 and data["lengths"].max() == width
        assert (data["outcome"] == "reached").all()
        i = int(np.argmin(data["lengths"]))
        assert np.isnan(data["trajectories"][i, data["lengths"][i] :]).all()
        np.savez(env / "problems.npz", start=data["start"][:5], goal=data["goal"][:5])
        first_five = data["trajectories"][:5]
    out = invoke(
        "plan", "--task", "posture-to-posture", "--planner", "nf1", "--problems", "problems.npz", "--out", "again.npz"
    )
    assert out.exit_code == 0, out.output
    with np.load(env / "again.npz") as data:
        w = data["trajectories"].shape[1]
        np.testing.assert_array_equal(np.nan_to_num(data["trajectories"]), np.nan_to_num(first_five[:, :w]))


@pytest.mark.parametrize(
    "args, message",
    [
        (["--n", "5", "--problems", "p.npz"], "exactly one of"),
        (["--problems", "missing.npz"], "cannot read problems file"),
        (["--n", "5", "--planner", "nf9"], "unknown planner 'nf9'"),
    ],
)
def test_plan_bad_input(env, args, message):
    base = {"--task": "posture-to-posture", "--planner": "nf1", "--out": "x.npz"}
    for flag, value in zip(args[::2], args[1::2]):
        base[flag] = value
    out = invoke("plan", *[t for kv in base.items() for t in kv])
    assert out.exit_code == 2 and message in out.output
    assert not (env / "x.npz").exists()


def test_plan_problems_file_with_wrong_arrays(env):
    np.savez(env / "p.npz", start=np.zeros((3, 4)))
    out = invoke("plan", "--task", "posture-to-posture", "--planner", "nf1", "--problems", "p.npz", "--out", "x.npz")
    assert out.exit_code == 2 and "goal" in out.output


def test_plugins_lists_components_with_providers():
    out = invoke("plugins")
    assert out.exit_code == 0
    for text in (
        "two-arm-planar",
        "nf1",
        "straight-line",
        "posture-to-posture",
        "local",
        "callosum.plugins.two_arm_planar.planners.nf1",
    ):
        assert text in out.output


@pytest.mark.parametrize(
    "task, problems",
    [
        ("self-touching", {"start": [[90, 180, 90, 180], [100, 100, 120, 140]], "target_pos": [2.5, 5.2]}),
        (
            "visual-target",
            {
                "start": [[90, 180, 90, 180], [90, 180, 90, 180]],
                "targets": [[[0.5, 1.2], [1.2, 1.5]], [[0.2, 1.4], [np.nan, np.nan]]],
                "target_mask": [[True, True], [True, False]],
            },
        ),
    ],
)
def test_plan_every_task_from_a_problems_file(env, task, problems):
    np.savez(env / "p.npz", **{k: np.array(v) for k, v in problems.items()})
    out = invoke("plan", "--task", task, "--planner", "nf1", "--problems", "p.npz", "--out", "t.npz")
    assert out.exit_code == 0, out.output
    with np.load(env / "t.npz") as data:
        assert data["trajectories"].shape[0] == 2 and (data["outcome"] == "reached").all()
        assert {"lengths", "thick_contact", *problems} <= set(data.files)
