"""One home for a network as scored (issue 30, requirement 5): :func:`scored_network`
rebuilds a finished run's network exactly as it was scored (weights, settle steps,
lesions, a dual run's half) and :func:`score_network` scores it as the run did (per-task
budgets, chains); ``callosum evaluate`` of a run's own evaluation problems reproduces its
stored metrics to the last bit, and so does the rebuilt network, from its weights file
and from the trained-network cache alike."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from callosum.framework.cli import app
from callosum.framework.contracts import problem_arrays
from callosum.framework.drive.protocol import evaluation_problems, planner_reference, step_budget
from callosum.framework.drive.scored import score_network, scored_network
from callosum.framework.drive.scoring import OUTCOMES
from callosum.framework.store import results

STUDY = """\
name = "scored"
seed = 2

[defaults]
body = { name = "two-arm-planar" }
planner = { name = "nf1" }
task = { name = "posture-to-posture" }
architecture = { name = "feedforward" }
training = { trajectories = 150, epochs = 2, patience = 2 }
evaluation = { n = 40, record = 0 }

[[runs]]
label = "ff"

[[runs]]
label = "ff lesioned"
evaluation = { n = 40, record = 0, lesion = ["h1->out"] }

[[runs]]
label = "dual visual"
task = { name = "dual" }
architecture = { name = "fully-segregated", hidden = 6 }
training = { trajectories = 60, target = "delta", epochs = 1, patience = 1, sequence = { batch = 16, settle = 3 } }
evaluation = { n = 12, record = 0, subset = "visual" }

[[runs]]
label = "dual touch"
task = { name = "dual" }
architecture = { name = "fully-segregated", hidden = 6 }
training = { trajectories = 60, target = "delta", epochs = 1, patience = 1, sequence = { batch = 16, settle = 3 } }
evaluation = { n = 12, record = 0, subset = "touch" }

[[runs]]
label = "chained"
task = { name = "posture-to-posture", continuous = { enabled = true } }
architecture = { name = "recurrent" }
training = { trajectories = 10, epochs = 1 }
evaluation = { n = 6, record = 0, chain = 3 }
"""

LABELS = ("ff", "ff lesioned", "dual visual", "dual touch", "chained")
SCORED = (*(o.replace(" ", "_") for o in OUTCOMES), "thick_contact", "mean_steps", "final_goal_error_deg")


@pytest.fixture(scope="module")
def db(run_study) -> str:
    return run_study("scored", STUDY)


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """As the runner does: tiny nets, and the cores are shared."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def key_of(db: str, label: str) -> str:
    (key,) = results.labelled("scored", label, db=db)
    return key


def stored(db: str, label: str) -> dict[str, str]:
    """The run's stored scores, as reprs (so that NaN equals NaN)."""
    frame = results.metrics("scored", db=db)
    frame = frame[frame.run == key_of(db, label)]
    return {name: repr(float(frame[frame.name == name]["value"].iloc[0])) for name in SCORED}


def scores_of(outcome: np.ndarray, thick: np.ndarray, steps: np.ndarray, finals: np.ndarray, goals: np.ndarray):
    """The runner's outcome metrics (``protocol.outcome_metrics``) of scored trajectories, as reprs."""
    error = np.linalg.norm(finals - goals, axis=1)
    final = float(np.nanmean(error)) if np.isfinite(error).any() else float("nan")
    rates = {o.replace(" ", "_"): float(np.mean(outcome == o)) for o in OUTCOMES}
    values = rates | {"thick_contact": float(np.mean(thick)), "mean_steps": float(np.mean(steps))}
    return {k: repr(v) for k, v in (values | {"final_goal_error_deg": final}).items()}


@pytest.mark.parametrize("label", LABELS)
def test_callosum_evaluate_of_the_runs_own_problems_reproduces_its_metrics(db, label, tmp_path):
    """The run's own evaluation problems (its stream, its subset), written to a problems
    file and scored by ``callosum evaluate``: every stored outcome rate, mean steps and
    goal error, exactly (its per-task budgets, settle steps, lesions, chains)."""
    key = key_of(db, label)
    spec = results.run_spec(key, db=db)
    body, task = spec.component("body"), spec.component("task")
    problems = evaluation_problems(spec, body, task)
    np.savez(tmp_path / "own.npz", **problem_arrays(problems))
    args = ["evaluate", key[:12], "--db", db, "--problems", str(tmp_path / "own.npz"), "--out", str(tmp_path / "e.npz")]
    done = CliRunner().invoke(app, args)
    assert done.exit_code == 0, done.output
    with np.load(tmp_path / "e.npz") as out:
        n = len(out["lengths"])
        assert n == (6 if label == "chained" else spec.evaluation.n)  # whole chains only
        finals = out["trajectories"][np.arange(n), out["lengths"] - 1]
        got = scores_of(out["outcome"], out["thick_contact"], out["lengths"] - 1, finals, out["goal"])
    assert got == stored(db, label)


@pytest.mark.parametrize("label", ["ff lesioned", "dual visual", "dual touch"])
def test_the_rebuilt_network_scores_the_runs_own_rates(db, label):
    """:func:`scored_network` from the run's weights file and from the trained-network
    cache (lesions cut there) gives the same network, and :func:`score_network` on the
    run's own problems within its budget gives the run's stored scores exactly."""
    key = key_of(db, label)
    spec = results.run_spec(key, db=db)
    body, task = spec.component("body"), spec.component("task")
    problems = evaluation_problems(spec, body, task)
    budget = step_budget(spec, planner_reference(spec, body, task, problems))
    saved = scored_network(spec, body, task, weights=results.artifact(key, "weights", db=db))
    cached = scored_network(spec, body, task)  # no weights file: the cache, the run's lesions cut
    assert saved.settle == cached.settle == (3 if label.startswith("dual") else 0)
    assert saved.training == [] and cached.training  # the cache keeps the training metrics
    a, b = saved.model.state_dict(), cached.model.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    if label == "ff lesioned":
        assert not saved.model.block("h1", "out").weight.any()
    for net in (saved, cached):
        ev = score_network(net, problems, budget=budget)
        got = scores_of(
            ev.scores.outcome, ev.scores.thick_contact, ev.steps, ev.finals, task.goal_postures(body, problems)
        )
        assert got == stored(db, label)


def test_the_two_halves_of_a_dual_run_share_one_network(db):
    """The dual task's halves differ only in their evaluation: one training, one network."""
    nets = [scored_network(results.run_spec(key_of(db, half), db=db)) for half in ("dual visual", "dual touch")]
    a, b = (n.model.state_dict() for n in nets)
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_evaluate_refuses_problems_that_do_not_chain_for_a_chained_run(db, tmp_path):
    key = key_of(db, "chained")
    start = np.array([[90, 180, 90, 180], [100, 60, 110, 110], [120, 150, 120, 150]], dtype=float)
    goal = np.array([[120, 150, 120, 150], [110, 110, 100, 60], [90, 180, 90, 180]], dtype=float)
    np.savez(tmp_path / "p.npz", start=start, goal=goal)
    args = ["evaluate", key[:12], "--db", db, "--problems", str(tmp_path / "p.npz"), "--out", str(tmp_path / "e.npz")]
    done = CliRunner().invoke(app, args)
    assert done.exit_code == 2 and "chained problems" in done.output
    assert not (tmp_path / "e.npz").exists()


def test_the_gym_environment_of_a_run_holds_its_network_as_scored(db):
    """``BodyTaskEnv.for_run``: the run's body, task and rollout, and its network as
    scored (the weights file's, lesions included), driven here as a policy."""
    from callosum.framework.drive.gym_env import BodyTaskEnv

    key = key_of(db, "ff lesioned")
    spec = results.run_spec(key, db=db)
    env = BodyTaskEnv.for_run(key[:10], db=db)
    assert env.network is not None and spec.rollout is not None
    assert (env.eta, env.stop, env.max_steps) == (spec.rollout.eta, spec.rollout.stop, spec.rollout.max_steps)
    saved = torch.load(results.artifact(key, "weights", db=db), weights_only=True)["state"]
    state = env.network.model.state_dict()
    assert all(torch.equal(state[k], saved[k]) for k in saved) and not state["blocks.h1->out.weight"].any()
    obs, info = env.reset(seed=0)
    for _ in range(env.max_steps):
        with torch.no_grad():
            out, _, _ = env.network.model.step(torch.from_numpy(obs)[None], None)
        obs, _, terminated, truncated, info = env.step(env.network.model.degrees(out)[0].double().numpy())
        if terminated or truncated:
            break
    assert info["outcome"] is not None
    with pytest.raises(KeyError, match="0 finished runs match"):
        BodyTaskEnv.for_run("ffff", db=db)
