"""The gymnasium environments (issue 34, requirement 7): bounded spaces that pass
gymnasium's checker with no warning on every body, the vectorised environment stepping
N problems with the single one's dynamics, and a run's network settling and driving them
exactly as a rollout does."""

from __future__ import annotations

import types
import warnings

import numpy as np
import pytest
import torch

gym = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

from callosum.framework.configs import RolloutConfig  # noqa: E402
from callosum.framework.contracts import as_problems  # noqa: E402
from callosum.framework.drive.gym_env import ENV_ID, BodyTaskEnv, BodyTaskVectorEnv  # noqa: E402
from callosum.framework.drive.rollout import drive  # noqa: E402
from callosum.framework.drive.scoring import score  # noqa: E402
from callosum.framework.plugins import registry  # noqa: E402

CASES = [
    ("two-arm-planar", "posture-to-posture"),
    ("two-arm-planar", "self-touching"),
    ("two-arm-planar", "visual-target"),
    ("one-arm-planar", "posture-to-posture"),
    ("one-arm-planar", "visual-target"),
    ("three-link-planar", "posture-to-posture"),
]


@pytest.mark.parametrize("body, task", CASES)
def test_check_env_passes_with_warnings_as_errors(body, task) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        made = gym.make(ENV_ID, body=body, task=task, max_steps=5)
        check_env(made.unwrapped)  # registered: it has a spec, so the render check runs too
        check_env(BodyTaskEnv(body, task, max_steps=5), skip_render_check=True)
    env = made.unwrapped
    joints = env.body.n_joints
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (joints,), np.float32)
    assert np.isfinite(env.observation_space.low).all() and np.isfinite(env.observation_space.high).all()


def test_observations_stay_in_their_space_past_the_limits() -> None:
    env = BodyTaskEnv(max_steps=400)
    obs, _ = env.reset(seed=1)
    for _ in range(400):
        obs, reward, terminated, truncated, info = env.step(np.array([1, 0, 0, 0], dtype=np.float32))
        assert env.observation_space.contains(obs)
        if terminated or truncated:
            break
    assert info["outcome"] in ("out of bounds", "colliding") and reward == -1.0


def _problems(body: str, task: str, n: int, seed: int = 4) -> dict[str, np.ndarray]:
    return BodyTaskVectorEnv(n, body, task).batch.sample(n, np.random.default_rng(seed))


@pytest.mark.parametrize("body, task", [CASES[0], CASES[2], CASES[3]])
def test_the_vector_env_steps_each_problem_as_the_single_env(body, task) -> None:
    n, budget = 6, 12
    problems = _problems(body, task, n)
    envs = BodyTaskVectorEnv(n, body, task, max_steps=budget)
    obs, infos = envs.reset(seed=0, options={"problems": problems})
    singles = [BodyTaskEnv(body, task, max_steps=budget) for _ in range(n)]
    firsts = [e.reset(options={"problem": {k: v[i] for k, v in problems.items()}})[0] for i, e in enumerate(singles)]
    np.testing.assert_array_equal(obs, np.stack(firsts))
    assert envs.observation_space.contains(obs) and (infos["steps"] == 0).all()
    rng = np.random.default_rng(7)
    running = np.ones(n, dtype=bool)
    ends = 0
    for _ in range(budget + 1):
        actions = rng.uniform(-1, 1, envs.action_space.shape).astype(np.float32)
        actions[0] *= 0.01  # a move under `stop`: stopped at once
        obs, rewards, terminated, truncated, infos = envs.step(actions)
        for i in np.flatnonzero(running):
            o, r, te, tr, info = singles[i].step(actions[i])
            np.testing.assert_array_equal(obs[i], o)
            assert (rewards[i], terminated[i], truncated[i]) == (r, te, tr)
            assert infos["outcome"][i] == info["outcome"] and infos["steps"][i] == info["steps"]
            np.testing.assert_array_equal(infos["posture"][i], info["posture"])
            if te or tr:
                running[i] = False
                ends += 1
        if not running.any():
            break
    assert ends == n and singles[0].outcome == "stopped" and singles[0].steps == 0


def test_the_vector_env_resets_an_ended_problem_on_the_next_step() -> None:
    envs = BodyTaskVectorEnv(3, max_steps=2)
    envs.reset(seed=1)
    zero = np.zeros((3, 4), dtype=np.float32)
    _, _, terminated, _, infos = envs.step(zero)  # every move under `stop`
    assert terminated.all() and list(infos["outcome"]) == ["stopped"] * 3 and infos["_outcome"].all()
    obs, rewards, terminated, truncated, infos = envs.step(np.ones((3, 4), dtype=np.float32))  # ignored: reset
    assert not (terminated | truncated).any() and (rewards == 0).all() and (infos["steps"] == 0).all()
    assert list(infos["outcome"]) == [None] * 3 and envs.observation_space.contains(obs)
    vec = gym.make_vec(ENV_ID, num_envs=4, vectorization_mode="vector_entry_point", body="one-arm-planar")
    assert vec.observation_space.shape == (4, 4) and vec.action_space.shape == (4, 2)


def _recurrent(body, task, hidden: int = 6):
    builder = registry().get("architecture", "recurrent").build({"hidden": hidden})
    torch.manual_seed(3)
    return builder.build(task.n_inputs, body.n_joints, task, 1.0)


@pytest.mark.parametrize("settle", [0, 4])
def test_a_network_settles_and_drives_the_env_as_a_rollout_does(settle) -> None:
    n, budget = 5, 25
    envs = BodyTaskVectorEnv(n, "two-arm-planar", "visual-target", max_steps=budget)
    body, task = envs.body, envs.task
    problems = envs.batch.sample(n, np.random.default_rng(2))
    model = _recurrent(body, task)
    net = types.SimpleNamespace(model=model, settle=settle)  # what the envs read of a ScoredNetwork
    traj, _ = drive(model, body, task, as_problems(problems), RolloutConfig(max_steps=budget), settle=settle)
    outcome = score(body, task, as_problems(problems), traj).outcome
    envs.network = net
    obs, _ = envs.reset(options={"problems": problems})
    walked = [[envs.batch.q[i].copy()] for i in range(n)]
    ended = np.zeros(n, dtype=bool)
    for _ in range(budget):
        obs, _, terminated, truncated, infos = envs.step(envs.act(obs))
        for i in np.flatnonzero(~ended):
            if infos["steps"][i] > len(walked[i]) - 1:
                walked[i].append(infos["posture"][i].copy())
            if terminated[i] or truncated[i]:
                ended[i] = True
                assert infos["outcome"][i] == outcome[i]
        if ended.all():
            break
    assert ended.all()
    for i in range(n):  # the same path as the rollout's, to where the episode ended
        path = np.array(walked[i])
        np.testing.assert_allclose(path, traj.postures[i, : len(path)], atol=1e-4)
    single = BodyTaskEnv("two-arm-planar", "visual-target", max_steps=budget)
    single.network = net
    single.reset(options={"problem": {k: v[0] for k, v in problems.items()}})
    path = [single.q.copy()]
    while single.outcome is None:
        single.step(single.act())
        path.append(single.q.copy())
    if single.outcome == "stopped":
        path.pop()  # a stop is no move
    np.testing.assert_allclose(np.array(path), np.array(walked[0]), atol=1e-4)
    assert single.outcome == outcome[0]


def test_settling_changes_what_the_network_does() -> None:
    env = BodyTaskEnv("two-arm-planar", "visual-target")
    model = _recurrent(env.body, env.task)
    actions = []
    for settle in (0, 6):
        env.network = types.SimpleNamespace(model=model, settle=settle)
        env.reset(seed=5)
        actions.append(env.act())
    assert not np.allclose(*actions)
    with pytest.raises(RuntimeError, match="no network"):
        BodyTaskEnv().act()


RUN_STUDY = """\
name = "gym-run"
seed = 2
[defaults]
body = { name = "two-arm-planar" }
task = { name = "dual" }
planner = { name = "nf1" }
evaluation = { n = 6, record = 0, subset = "visual" }
[[runs]]
label = "rnn"
architecture = { name = "fully-segregated", hidden = 6 }
training = { trajectories = 60, target = "delta", epochs = 1, patience = 1, sequence = { batch = 16, settle = 3 } }
"""


def test_a_runs_envs_drive_with_its_network_as_its_rollouts_do(run_study) -> None:
    from callosum.framework.drive.gym_env import vector_for_run
    from callosum.framework.store import results

    db = run_study("gym-run", RUN_STUDY)
    (key,) = results.labelled("gym-run", "rnn", db=db)
    single = BodyTaskEnv.for_run(key[:10], db=db)
    envs = vector_for_run(key[:10], 4, db=db)
    assert single.network is not None and envs.network.settle == single.network.settle == 3
    net = envs.network
    problems = envs.batch.sample(4, np.random.default_rng(0))
    traj, _ = drive(net.model, net.body, net.task, as_problems(problems), net.rollout, settle=net.settle)
    outcome = score(net.body, net.task, as_problems(problems), traj).outcome
    single.reset(options={"problem": {k: v[1] for k, v in problems.items()}})
    path = [single.q.copy()]
    while single.outcome is None:
        single.step(single.act())
        path.append(single.q.copy())
    if single.outcome == "stopped":
        path.pop()  # a stop is no move
    np.testing.assert_allclose(np.array(path), traj.postures[1, : len(path)], atol=1e-4)
    assert single.outcome == outcome[1]
    obs, _ = envs.reset(options={"problems": problems})
    for _ in range(net.rollout.max_steps):
        obs, _, terminated, truncated, infos = envs.step(envs.act(obs))
        if (terminated | truncated).any():
            break
    first = np.flatnonzero(terminated | truncated)
    assert [infos["outcome"][i] for i in first] == [outcome[i] for i in first]
