"""The bodies nobody designed the framework around (issue 30, requirement 3): their
studies (studies/bodies/*.toml) shrunk to tiny sizes through the real pipeline, every run
finished and every probe stored; the gymnasium environment and rerun recordings on them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from callosum.framework.cli import app
from callosum.framework.store import results
from helpers import report
from test_issue14_studies_smoke import DB, shrunk

pytestmark = pytest.mark.slow  # a smoke reproduction (deselect with -m 'not slow')

STUDIES = {"one-arm": "bodies/one_arm", "three-link": "bodies/three_link"}
PROBES = {"preferred-direction", "posture-field", "lesion", "fixed-points"}


@pytest.mark.parametrize("name", list(STUDIES))
def test_body_study_runs_every_run_and_probe(name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    text = shrunk(name, path=STUDIES[name]).replace(
        '{ name = "lesion",', '{ name = "lesion", draws = 2, bootstrap = 20,'
    )
    text = text.replace("n = 30, record = 0", "n = 30, record = 2")
    (tmp_path / "study.toml").write_text(text)
    out = CliRunner().invoke(app, ["run", "study.toml"])
    assert out.exit_code == 0, out.output
    runs = results.runs(f"{name}-smoke", db=DB)
    assert set(runs.status) == {"finished"} and len(runs) == 6, runs[["label", "status", "error"]]
    probes = results.probes(f"{name}-smoke", db=DB)
    assert set(probes.probe) == PROBES
    assert probes.groupby("label").probe.nunique().to_dict() == {
        "feedforward, posture-to-posture": 3,
        "recurrent, visual target": 4,
    }
    recordings = sorted(Path("runs").rglob("*.rrd"))
    assert len(recordings) == 6, recordings  # one per run: planners and networks alike
    printed = report("bodies", "--studies", f"{name}-smoke", "--db", DB)
    assert f"{name}-smoke" in printed and "mean_r2_joints" in printed and "recurrent, visual target" in printed


@pytest.mark.parametrize("body", ["one-arm-planar", "three-link-planar"])
@pytest.mark.parametrize("task", ["posture-to-posture", "visual-target"])
def test_the_gym_environment_drives_the_new_bodies(body, task):
    pytest.importorskip("gymnasium")
    from callosum.framework.drive.gym_env import BodyTaskEnv

    env = BodyTaskEnv(body, task)
    obs, _ = env.reset(seed=3)
    joints = env.body.n_joints
    assert obs.shape == (env.task.n_inputs,) and env.action_space.shape == (joints,)
    start = env.q.copy()
    obs, _, terminated, truncated, info = env.step(np.full(joints, 0.5))
    assert np.allclose(env.q, start + 0.5) and obs.shape == (env.task.n_inputs,)
    assert not (terminated or truncated) or info
