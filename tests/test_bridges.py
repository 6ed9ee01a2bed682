"""Bridges: a trained run's network as a plain torch module; a gymnasium env over a body + task."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from typer.testing import CliRunner

import callosum.framework
from callosum.framework.store import results
from callosum.framework.cli import app
from callosum.framework.drive.gym_env import BodyTaskEnv
from callosum.framework.study.names import study_folder

NET_STUDY = """\
name = "bridge"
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
label = "planner"
"""


def test_load_network_gives_the_trained_module(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "bridge.toml").write_text(NET_STUDY)
    out = CliRunner().invoke(app, ["run", "bridge.toml"])
    assert out.exit_code == 0, out.output
    db = "sqlite:///results.db"
    frame = results.runs("bridge", db)
    key = frame.set_index("label").loc["net", "run"]
    net = callosum.framework.load_network(key[:8], db=db)
    assert isinstance(net, torch.nn.Module) and not net.training
    assert net.run_key == key and net.label == "net" and net.config["architecture"]["hidden"] == [6, 5]
    assert {"input->h1", "h1->h2", "h2->out"} <= set(net.blocks)
    saved = torch.load(tmp_path / "runs" / study_folder("bridge") / key / "weights.pt", weights_only=True)["state"]
    for name, value in net.state_dict().items():
        torch.testing.assert_close(value, saved[name])  # the trained weights, not a fresh init
    problems = net.task.sample(net.body, 3, np.random.default_rng(0))
    x = torch.from_numpy(net.task.encode(net.body, problems["start"], problems).astype(np.float32))
    y, _, hidden = net.step(x, net.initial_state(3))
    assert y.shape == (3, 4) and set(hidden) >= {"h1", "h2"}
    planner = frame.set_index("label").loc["planner", "run"]
    with pytest.raises(KeyError, match="trained no network"):
        callosum.framework.load_network(planner, db=db)
    with pytest.raises(KeyError, match="0 finished runs match"):
        callosum.framework.load_network("ffff", db=db)


def test_a_loaded_recurrent_network_keeps_its_run_method(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    study = (
        NET_STUDY.replace('name = "bridge"', 'name = "bridge-rnn"')
        .replace(
            'architecture = { name = "feedforward", hidden = [6, 5] }',
            'architecture = { name = "recurrent", hidden = 6 }',
        )
        .replace("batch_size = 256", 'target = "delta"')
    )
    (tmp_path / "rnn.toml").write_text(study)
    out = CliRunner().invoke(app, ["run", "rnn.toml"])
    assert out.exit_code == 0, out.output
    key = results.runs("bridge-rnn", "sqlite:///results.db").set_index("label").loc["net", "run"]
    net = callosum.framework.load_network(key, db="sqlite:///results.db")
    assert net.run_key == key and callable(net.run)  # the key does not shadow the sequence method
    outputs, hidden = net.run(torch.zeros(3, 2, net.sizes["input"]), net.initial_state(2))  # (T, B, inputs)
    assert outputs.shape == (3, 2, 4) and hidden.shape == (3, 2, 6)


@pytest.fixture(scope="module")
def env() -> BodyTaskEnv:
    return BodyTaskEnv(eta=1.0, stop=0.05, max_steps=5)


def test_env_passes_gymnasiums_checker(env) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any checker warning but these two fails the test:
        # the input code is unbounded in general; actions are degrees (eq. 2), not [-1, 1]
        warnings.filterwarnings("ignore", message=".*Box observation space (minimum|maximum) value.*")
        warnings.filterwarnings("ignore", message=".*symmetric and normalized space.*")
        check_env(env, skip_render_check=True)


def test_reset_is_seeded_and_encodes_the_problem(env) -> None:
    a, info = env.reset(seed=5)
    b, _ = env.reset(seed=5)
    np.testing.assert_array_equal(a, b)
    assert a.dtype == np.float32 and a.shape == env.observation_space.shape
    assert info["outcome"] is None and info["steps"] == 0
    np.testing.assert_array_equal(info["posture"], info["problem"]["start"][0])


def _near_goal(env: BodyTaskEnv, offset: float) -> np.ndarray:
    _, info = env.reset(seed=3)
    start = info["problem"]["start"][0]
    env.reset(options={"problem": {"start": start, "goal": start + [offset, 0, 0, 0], "hold": [0]}})
    return start


def test_step_applies_eq2_and_ends_by_the_scorers_rules(env) -> None:
    start = _near_goal(env, 3.0)
    _, reward, terminated, truncated, info = env.step(np.array([0.3, 0.4, 0, 0], dtype=np.float32))
    np.testing.assert_allclose(info["posture"], start + [0.3, 0.4, 0, 0], atol=1e-6)  # |a| ≤ η: q + a
    assert (reward, terminated, truncated, info["outcome"]) == (0.0, False, False, None)
    _, _, _, _, info = env.step(np.array([30.0, 40.0, 0, 0], dtype=np.float32))
    np.testing.assert_allclose(info["posture"], start + [0.9, 1.2, 0, 0], atol=1e-6)  # |a| > η: η a/|a|
    q = info["posture"]
    _, reward, terminated, truncated, info = env.step((start + [3.0, 0, 0, 0] - q).astype(np.float32))
    assert np.linalg.norm(info["posture"] - q) == pytest.approx(1.0)
    start = _near_goal(env, 0.5)
    _, reward, terminated, truncated, info = env.step(np.array([0.5, 0, 0, 0], dtype=np.float32))
    assert (reward, terminated, truncated, info["outcome"]) == (1.0, True, False, "reached")
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(np.zeros(4, dtype=np.float32))
    _near_goal(env, 3.0)
    _, reward, terminated, _, info = env.step(np.full(4, 0.01, dtype=np.float32))
    assert terminated and info["outcome"] == "stopped"


def test_budget_truncates_and_limits_terminate(env) -> None:
    _near_goal(env, 40.0)
    for _ in range(5):
        _, _, terminated, truncated, info = env.step(np.array([0, 0.2, 0, -0.2], dtype=np.float32))
        assert not terminated
    assert truncated and info["outcome"] == "oscillating"
    env = BodyTaskEnv()  # the default budget: 400 steps
    env.reset(seed=1)
    for _ in range(400):
        _, reward, terminated, truncated, info = env.step(np.array([-1, 0, 0, 0], dtype=np.float32) * 50)
        if terminated or truncated:
            break
    assert info["outcome"] in ("out of bounds", "colliding") and reward == -1.0
