"""Task ``visual-to-touch``: the nearest-site definition, its input code, nf1 on it."""

from __future__ import annotations

import numpy as np
import pytest

from callosum.framework.drive.scoring import score
from callosum.plugins.tasks.visual_to_touch import site_lift, surface_points
from callosum.plugins.two_arm_planar.touch import CONTACT, N_SENSORS, PER_SIDE, sensor_arcs, surface_frame
from helpers import build


@pytest.fixture(scope="module")
def task():
    return build("task", "visual-to-touch")


@pytest.fixture(scope="module")
def sampled(task, body):
    return task.sample(body, 400, np.random.default_rng(3))


def test_answer_is_the_nearest_site_the_hand_can_touch(task, body, sampled):
    """Brute force over the body's 56 sensors, those whose contact hand (DESIGN §3) is
    the row's hand, each at its half-disc's centroid, in the start posture."""
    visual = task.is_visual(sampled)
    assert visual.sum() == 200 and (~visual).sum() == 200  # alternating, as in the dual task
    arcs = sensor_arcs()
    hand_tip = {0: 0, 1: 5}
    for i in np.flatnonzero(visual):
        h = int(np.flatnonzero(sampled["target_mask"][i])[0])
        ok = (CONTACT[np.arange(N_SENSORS) // PER_SIDE] == hand_tip[h]).any(-1)
        centre, normal = surface_frame(np.broadcast_to(body.forward(sampled["start"][i]), (ok.sum(), 6, 2)), arcs[ok])
        site = centre + 4 * body.config.sensor_radius / (3 * np.pi) * normal
        d = np.linalg.norm(site - sampled["targets"][i, h], axis=-1)
        assert sampled["target_pos"][i] == pytest.approx(arcs[ok][np.argmin(d)])
    right = sampled["target_mask"][:, 1]
    assert (sampled["target_pos"][right] < 4).all() and (sampled["target_pos"][visual & ~right] > 3).all()


def test_a_target_on_a_site_names_that_site(task, body):
    """A visual target placed on a site answers that site."""
    start = np.tile([100.0, 80.0, 100.0, 80.0], (len(task.sites), 1))
    pts = surface_points(body, start, task.sites[:, None], site_lift(body))[:, 0]
    right = task.sites < 3.5  # the left arm's (and half of CD's) sites: the right hand's
    targets = np.full((len(start), 2, 2), np.nan)
    targets[right, 1], targets[~right, 0] = pts[right], pts[~right]
    mask = np.isfinite(targets).all(-1)
    np.testing.assert_allclose(task.nearest_site(body, start, targets, mask), task.sites)


def test_code_shows_only_the_stimulus(task, body, sampled):
    x = task.encode(body, sampled["start"], sampled)
    assert x.shape == (400, 52) and np.isfinite(x).all()
    visual = task.is_visual(sampled)
    soma, vis = x[:, 36:], x[:, 4:36]
    assert (soma[visual] == 0).all() and (soma[~visual] > 0).any(-1).all()  # the answer is never shown
    assert (vis[~visual] == 0).all() and (vis[visual] > 0).any(-1).all()
    left = sampled["target_mask"][:, 0]
    assert (vis[left, 16:] == 0).all() and (vis[visual & ~left, :16] == 0).all()  # the hand's own grid
    w = task.encode(body, sampled["start"], task.withheld(sampled))
    assert (w[:, 4:] == 0).all()
    assert task.subsets["visual"](sampled).sum() == 200


def test_probe_rows_without_the_answer_are_scored_by_it(task, body, sampled):
    """Trials that state only the visual target (the probes') get the nearest site."""
    visual = task.is_visual(sampled)
    bare = {**sampled, "target_pos": np.where(visual, np.nan, sampled["target_pos"])}
    np.testing.assert_array_equal(task.resolved(body, bare)["target_pos"], sampled["target_pos"])
    q = np.repeat(sampled["start"][:, None], 2, 1)
    np.testing.assert_array_equal(task.reached(body, q, bare), task.reached(body, q, sampled))


def test_problems_files(task, sampled):
    arrays = {k: sampled[k] for k in task.problem_keys}
    loaded = task.load_problems(arrays)
    np.testing.assert_array_equal(loaded["target_pos"], sampled["target_pos"])
    two = arrays["target_mask"].copy()
    two[0] = True
    with pytest.raises(ValueError, match="at most one visual target"):
        task.load_problems({**arrays, "target_mask": two})
    with pytest.raises(ValueError, match="target_pos must lie on the surface"):
        task.load_problems({**arrays, "target_pos": arrays["target_pos"] + 8})


def test_visual_only_and_determinism(body):
    task = build("task", "visual-to-touch", {"somatotopic": False})
    a = task.sample(body, 50, np.random.default_rng(1))
    b = task.sample(body, 50, np.random.default_rng(1))
    assert task.is_visual(a).all() and (body.classify(a["start"]) == 0).all()
    for k in a:
        np.testing.assert_array_equal(np.nan_to_num(a[k]), np.nan_to_num(b[k]))


def test_nf1_touches_the_nearest_site(task, body):
    problems = task.sample(body, 80, np.random.default_rng(11))
    traj = build("planner", "nf1").plan(body, task, problems)
    s = score(body, task, problems, traj)
    assert (s.min_clearance > 1e-12).all()
    assert np.mean(s.outcome == "reached") >= 0.95
    assert np.mean(s.outcome[task.is_visual(problems)] == "reached") >= 0.95


def test_contract(callosum_checker):
    callosum_checker("task", "visual-to-touch")
