"""Teacher datasets: samples, both teacher forms, holds, caching and memory-mapped loads."""

from __future__ import annotations

import numpy as np
import pytest

from callosum.framework.learn.datasets import teacher_dataset
from helpers import build


@pytest.fixture(scope="module")
def p2p_set(body):
    task = build("task", "posture-to-posture")
    return teacher_dataset(body, task, build("planner", "nf1"), 40, seed=9)


def test_samples_carry_both_teacher_forms(p2p_set):
    a = p2p_set.arrays
    assert len(p2p_set) == len(a["gradient"]) == len(a["delta"]) == len(a["trajectory"])
    assert p2p_set.n_trajectories == 40 and set(np.unique(a["trajectory"])) == set(range(40))
    for t in (0, 17, 39):
        rows = np.flatnonzero(a["trajectory"] == t)
        q = a["posture"][rows].astype(float)
        assert a["step"][rows].tolist() == list(range(len(rows)))
        np.testing.assert_allclose(q[0], p2p_set.problems["start"][t], atol=1e-4)
        np.testing.assert_allclose(q[-1], p2p_set.problems["goal"][t], atol=1e-4)
        np.testing.assert_allclose(a["delta"][rows][:-1], np.diff(q, axis=0), atol=1e-4)
        assert (a["delta"][rows][-1] == 0).all() and (a["gradient"][rows][-1] == 0).all()
        # the step follows the gradient: η along it, or all of it when closer than η
        g = a["gradient"][rows][:-1].astype(float)
        norm = np.linalg.norm(g, axis=1, keepdims=True)
        expected = np.where(norm > 1, g / np.maximum(norm, 1e-12), g)
        np.testing.assert_allclose(a["delta"][rows][:-1], expected, atol=1e-3)


def test_inputs_are_encoded_per_sample(p2p_set, body):
    rows = np.array([0, 5, len(p2p_set) - 1])
    x = p2p_set.inputs(rows)
    traj = p2p_set.arrays["trajectory"][rows]
    expected = p2p_set.task.encode(
        body, p2p_set.arrays["posture"][rows].astype(float), {k: v[traj] for k, v in p2p_set.problems.items()}
    )
    assert x.dtype == np.float32 and x.shape == (3, 8)
    np.testing.assert_allclose(x, expected, atol=1e-6)


def test_second_request_is_a_memory_mapped_cache_hit(p2p_set, body, monkeypatch):
    import callosum.framework.learn.datasets as D

    monkeypatch.setattr(D, "_generate", lambda *a: pytest.fail("regenerated a cached dataset"))
    again = teacher_dataset(body, p2p_set.task, build("planner", "nf1"), 40, seed=9)
    assert isinstance(again.arrays["posture"], np.memmap)
    np.testing.assert_array_equal(again.arrays["gradient"], p2p_set.arrays["gradient"])


def test_key_depends_on_seed_size_and_configs(p2p_set, body):
    other = teacher_dataset(body, p2p_set.task, build("planner", "nf1"), 40, seed=10)
    assert not np.array_equal(other.problems["start"], p2p_set.problems["start"])
    coarse = teacher_dataset(body, p2p_set.task, build("planner", "nf1", {"eta": 2.0}), 5, seed=9)
    assert np.abs(coarse.arrays["delta"]).max() > 1.5


def test_holds_append_still_samples(body):
    task = build("task", "posture-to-posture", {"continuous": {"enabled": True, "hold_max": 4}})
    ds = teacher_dataset(body, task, build("planner", "nf1"), 30, seed=1)
    a, hold = ds.arrays, ds.problems["hold"]
    for t in np.flatnonzero(hold > 0)[:5]:
        rows = np.flatnonzero(a["trajectory"] == t)
        tail = rows[-(hold[t] + 1) :]
        assert (a["delta"][tail] == 0).all() and (a["gradient"][tail] == 0).all()
        assert np.ptp(a["posture"][tail], axis=0).max() == 0
    np.testing.assert_allclose(ds.problems["start"][1:], ds.problems["goal"][:-1])


def test_self_touch_dataset(body):
    task = build("task", "self-touching")
    ds = teacher_dataset(body, task, build("planner", "nf1"), 20, seed=3)
    assert ds.inputs(slice(0, 4)).shape == (4, 20)
    assert set(ds.problems) >= {"start", "target_pos"}


def test_empty_dataset_is_an_error(body):
    with pytest.raises(ValueError, match="at least one"):
        teacher_dataset(body, build("task", "posture-to-posture"), build("planner", "nf1"), 0, seed=0)


def test_strict_demonstrations_keep_the_trajectories_whose_idle_arm_holds_all_the_way(body):
    from callosum.framework.learn.datasets import strict_demonstrations

    task = build("task", "visual-target", {"targets": "one-or-two"})
    full = teacher_dataset(body, task, build("planner", "nf1"), 300, seed=4)
    strict = strict_demonstrations(full)
    a, ids = full.arrays, np.asarray(full.arrays["trajectory"])

    def holds_throughout(t: int) -> bool:
        rows = np.flatnonzero(ids == t)
        problem = {k: v[t : t + 1] for k, v in full.problems.items()}
        return bool(task.holding(body, a["posture"][rows][None].astype(float), problem).all())

    held = np.array([holds_throughout(t) for t in range(full.n_trajectories)])
    assert 0 < strict.n_trajectories < full.n_trajectories  # nf1 bends some idle arms on the way
    assert strict.n_trajectories == held.sum()  # its one-target trajectories all reach; holding decides
    kept = np.flatnonzero(held)
    np.testing.assert_array_equal(strict.problems["start"], full.problems["start"][kept])
    new_ids = np.asarray(strict.arrays["trajectory"])
    assert set(np.unique(new_ids)) == set(range(strict.n_trajectories))
    for new, old in ((0, kept[0]), (strict.n_trajectories - 1, kept[-1])):
        np.testing.assert_array_equal(strict.arrays["posture"][new_ids == new], a["posture"][ids == old])


def test_still_idle_demonstrations_hold_the_idle_arm_where_the_path_stays_clear(body):
    from callosum.framework.learn.datasets import still_idle_demonstrations

    task = build("task", "visual-target", {"targets": "one-or-two"})
    full = teacher_dataset(body, task, build("planner", "nf1"), 300, seed=4)
    still = still_idle_demonstrations(full)
    start = np.asarray(full.problems["start"])
    idle = task.goal_postures(body, full.problems) == start  # (n, 4): the idle arm's joints
    old_ids, new_ids = np.asarray(full.arrays["trajectory"]), np.asarray(still.arrays["trajectory"])
    assert still.n_trajectories == full.n_trajectories
    held = kept = 0
    for t in range(full.n_trajectories):
        old, new = full.arrays["posture"][old_ids == t], still.arrays["posture"][new_ids == t]
        np.testing.assert_array_equal(new[-1], old[-1])  # the same goal
        np.testing.assert_array_equal(still.arrays["step"][new_ids == t], np.arange(len(new)))
        delta = still.arrays["delta"][new_ids == t]
        np.testing.assert_allclose(delta[:-1], np.diff(new.astype(float), axis=0), atol=1e-4)
        assert not delta[-1].any()
        if not idle[t].any():
            np.testing.assert_array_equal(new, old)  # two targets: nothing to hold
        elif (new[:, idle[t]] == start[t, idle[t]].astype(np.float32)).all():
            held += 1
            np.testing.assert_array_equal(new[:, ~idle[t]], old[: len(new), ~idle[t]])  # the moving arm's path
        else:
            kept += 1
            np.testing.assert_array_equal(new, old)  # nf1's own path where holding would collide
    assert held > 0 and held > 5 * kept  # most idle arms can be held
    traj = np.full((still.n_trajectories, int(np.bincount(new_ids).max()), 4), np.nan)
    traj[new_ids, np.asarray(still.arrays["step"])] = still.arrays["posture"]
    _, contact, _ = body.polyline_check(traj, np.bincount(new_ids))
    assert (contact < 0).all()  # every demonstration certified clear
