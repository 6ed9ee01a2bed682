"""The probes on bodies other than the two-arm one: ``one-arm-planar`` (one 2-link arm,
effector ``arm``) and ``three-link-planar`` (one redundant 3-link arm). Hand-wired
networks with known answers, through a ProbeContext of the body (the helpers of
``test_probes``): shapes follow the body, rows are labelled by its effector, and a
one-effector body has no bimanual conditions, no held arm and no bimanual probe."""

from __future__ import annotations

import numpy as np
import pytest

from callosum.framework.plugins import registry
from callosum.framework.probes import RunShape
from callosum.plugins.probes import stats
from callosum.plugins.probes.preferred_direction import conditions_of, hand_directions
from test_probes import HALF, MID, HandNet, bistable, context, linear_ff, posture, run_probe, still, to_goal, value
from test_probes import _one_thread  # noqa: F401  (the autouse fixture: one torch thread)

BODIES = ("one-arm-planar", "three-link-planar")
P2P = {"name": "posture-to-posture"}
VISUAL = {"name": "visual-target"}


def body_of(name: str):
    return registry().get("body", name).build({})


def task_of(name: str, body):
    return registry().get("task", name).build({}, body)


def hand(body, q: np.ndarray) -> np.ndarray:
    """The arm's hand tip (n, 2): its one effector's tip."""
    return body.forward(q)[:, body.effectors[0].tip]


def cosine_net(body, pd_deg: float) -> HandNet:
    """Posture-to-posture on ``body``: unit 0 = 0.5 + 0.4·cos(θ − ``pd_deg``) of the hand's
    movement direction θ (start hand → goal hand), unit 1 constant; steps to the goal."""
    j = body.n_joints
    u = np.array([np.cos(np.radians(pd_deg)), np.sin(np.radians(pd_deg))])

    def units(x: np.ndarray) -> np.ndarray:
        d = hand(body, posture(x, j, j)) - hand(body, posture(x, 0, j))
        size = np.linalg.norm(d, axis=1)
        cos = np.where(size > 1e-9, d @ u / np.maximum(size, 1e-12), 0.0)
        return np.stack([0.5 + 0.4 * cos, np.full(len(x), 0.3)], -1)

    return HandNet(2 * j, units, 2, lambda x: to_goal(x, j), n_outputs=j)


def field_net(body, n_inputs: int) -> HandNet:
    """Unit 0 = 0.5 + 0.2·x, unit 1 = 0.5 + 0.1·y of the hand's position (read from the
    joint code, the first n_joints inputs of either task); stands still."""
    j = body.n_joints

    def units(x: np.ndarray) -> np.ndarray:
        tip = hand(body, posture(x, 0, j))
        return np.stack([0.5 + 0.2 * tip[:, 0], 0.5 + 0.1 * tip[:, 1]], -1)

    return HandNet(n_inputs, units, 2, lambda x: still(x, j), n_outputs=j)


# ---------------------------------------------------------------------- the record


@pytest.mark.parametrize("name", BODIES)
def test_record_shapes_follow_the_body(name, tmp_path):
    body = body_of(name)
    ctx = context(linear_ff(task_of("posture-to-posture", body)), tmp_path, P2P, max_steps=20, body=name)
    rec = ctx.collect(ctx.problems(5), direction=np.full((5, 1), 45.0))
    j = body.n_joints
    assert rec.start.shape == (5, j) and rec.postures.shape[::2] == (5, j)
    assert rec.hands.shape == (5, 1, 2) and rec.target.shape == (5, 1, 2) and rec.direction.shape == (5, 1)
    np.testing.assert_allclose(rec.hands[:, 0], hand(body, rec.start))
    assert set(rec.units.side) == {"all"}  # no layer is named after the arm


# ---------------------------------------------------------------------- preferred direction


@pytest.mark.parametrize("name", BODIES)
def test_preferred_direction_of_a_wired_cosine_unit(name, tmp_path):
    """PD = the declared 30° at every start, in the one condition the body has (``arm``)."""
    ctx = context(cosine_net(body_of(name), 30.0), tmp_path, P2P, body=name)
    frame, artifacts = run_probe(
        "preferred-direction", ctx, grid=2, repeats=2, initial=1, steps=3, shuffles=100, bootstrap=20
    )
    pd, r2, p = (value(frame, f"{n}_initial", "arm", unit=0) for n in ("pd", "r2", "p"))
    assert len(pd) >= 2  # starts
    assert np.abs(stats.angle_diff(pd, 30.0)).max() <= 1.0 and np.all(r2 > 0.99) and np.all(p < 0.05)
    assert np.all(value(frame, "cosine_tuned_initial", "arm", unit=0) == 1)
    assert np.all(value(frame, "tuned_initial", "arm", unit=1) == 0)  # the constant unit
    assert value(frame, "cosine_tuned_fraction_initial", "arm")[0] == 0.5
    conditions = set(frame[frame["unit"] >= 0]["condition"])
    assert conditions == {"arm"}  # no bimanual condition on one effector, nor any '@' fit
    starts = value(frame, "start_arm_x", "arm")
    assert len(starts) == len(pd) and not len(value(frame, "start_left_x"))
    assert not len(value(frame, "fraction_tuned_both_arms_initial"))
    assert [n for n, _ in artifacts] == ["pd_arm"]


def test_conditions_and_directions_per_body():
    """The default conditions: every effector alone, then the bimanual ones on two (the
    two-arm body's six, in the old order); a bimanual one asked of one arm is skipped."""
    assert conditions_of(("left", "right")) == ("left", "right", "parallel", "opposite", "symmetric", "interactive")
    assert conditions_of(("arm",)) == ("arm",)
    assert conditions_of(("arm",), ("arm", "parallel")) == ("arm",)
    with pytest.raises(ValueError, match="no condition 'right'"):
        conditions_of(("arm",), ("right",))
    theta = np.array([10.0, 200.0])
    np.testing.assert_array_equal(hand_directions("arm", theta, ("arm",)), [[10.0], [200.0]])
    two = hand_directions("symmetric", theta, ("left", "right"))
    np.testing.assert_array_equal(two, [[10.0, 170.0], [200.0, 340.0]])
    assert np.isnan(hand_directions("right", theta, ("left", "right"))[:, 0]).all()


def test_preferred_direction_unfit_names_conditions_the_body_lacks():
    body = body_of("one-arm-planar")
    task = task_of("posture-to-posture", body)
    shape = RunShape(task, linear_ff(task), body)
    build = registry().get("probe", "preferred-direction").build
    assert build({}).unfit(shape) is None
    assert build({"conditions": ["arm"]}).unfit(shape) is None
    reason = build({"conditions": ["arm", "parallel"]}).unfit(shape)
    assert reason is not None and "'parallel' moves two effectors" in reason and "(arm)" in reason
    assert "no condition 'left'" in build({"conditions": ["left"]}).unfit(shape)
    assert build({"conditions": ["parallel"]}).unfit(RunShape(task, linear_ff(task))) is None  # body unknown


# ---------------------------------------------------------------------- bimanual and receptive field


def test_bimanual_and_somatotopic_fields_unfit_on_one_arm():
    body = body_of("one-arm-planar")
    task = task_of("visual-target", body)
    shape = RunShape(task, linear_ff(task_of("posture-to-posture", body)), body)
    reason = registry().get("probe", "bimanual").build({}).unfit(shape)
    assert reason == "bimanual needs a body with two effectors; this one has 1 (arm)"
    reason = registry().get("probe", "receptive-field").build({}).unfit(shape)  # visual fields: fine
    assert reason is None
    assert registry().get("probe", "bimanual").build({}).unfit(RunShape(task, None)) is None  # body unknown


def test_visual_field_of_the_one_hand(tmp_path):
    """A unit reading one place-code unit of the arm's target has a significant visual
    field (condition ``visual-arm``); a unit reading the posture has none."""
    body = body_of("one-arm-planar")
    task = task_of("visual-target", body)
    assert task.n_inputs == body.n_joints + 16  # one effector: one 4 × 4 place code

    def units(x: np.ndarray) -> np.ndarray:
        return np.stack([0.2 + 0.6 * x[:, body.n_joints + 5], np.full(len(x), 0.4)], -1)

    ctx = context(
        HandNet(task.n_inputs, units, 2, lambda x: still(x, 2), n_outputs=2), tmp_path, VISUAL, body=body.name
    )
    frame, artifacts = run_probe("receptive-field", ctx, postures=2, grid=4, repeats=2, shuffles=100)
    assert np.all(value(frame, "significant", "visual-arm", unit=0) == 1)
    assert np.all(value(frame, "significant", "visual-arm", unit=1) == 0)
    assert set(frame[frame["name"] == "significant"]["condition"]) == {"visual-arm"}
    assert [n for n, _ in artifacts] == ["visual_fields_arm"]


# ---------------------------------------------------------------------- posture field


@pytest.mark.parametrize("name", BODIES)
@pytest.mark.parametrize("task", ["posture-to-posture", "visual-target"])
def test_posture_field_of_hand_position_units(name, task, tmp_path):
    """Planar fields of the hand's x and y, read at hand_ik's posture of each grid point
    (the three-link arm's: its redundancy rule's); nothing is held on one arm."""
    body = body_of(name)
    built = task_of(task, body)
    ctx = context(field_net(body, built.n_inputs), tmp_path, {"name": task}, body=name)
    frame, artifacts = run_probe("posture-field", ctx, grid=5)
    assert value(frame, "r2", "arm", unit=0)[0] > 0.999
    assert value(frame, "b", "arm", unit=0)[0] == pytest.approx(0.2, abs=1e-6)
    assert abs(value(frame, "c", "arm", unit=0)[0]) < 1e-6
    assert value(frame, "c", "arm", unit=1)[0] == pytest.approx(0.1, abs=1e-6)
    points, reach = value(frame, "points", "arm")[0], value(frame, "reachable", "arm")[0]
    assert 0 < points <= reach <= 25
    assert set(frame["condition"]) - {""} == {"arm"}
    assert not frame["name"].str.startswith("held_").any()  # one effector: no held arm
    assert [n for n, _ in artifacts] == ["posture_field_arm"]
    (rec,) = ctx.records  # the trials start where hand_ik puts each hand of the 5 × 5 grid
    assert all(len(np.unique(np.round(rec.hands[:, 0, k], 9))) <= 5 for k in (0, 1))
    q, valid = body.hand_ik(rec.hands)
    assert valid.all() and (body.classify(rec.start) == 0).all()
    if body.n_joints == 2:  # the closed form: one posture per hand position
        np.testing.assert_allclose(rec.start, q, atol=1e-9)
    else:  # the redundancy rule's choice: the family's largest clearance (ties: any of them)
        np.testing.assert_allclose(body.clearance(rec.start), body.clearance(q), atol=1e-9)


@pytest.mark.parametrize("name", BODIES)
def test_posture_field_tells_a_joint_field_from_a_hand_field(name, tmp_path):
    """A unit linear in the last joint angle has joint-space R² 1 (``mean_r2_joints``);
    a unit planar in the hand's position has hand-space R² 1 (``r2``)."""
    body = body_of(name)
    built = task_of("posture-to-posture", body)
    j = body.n_joints

    def units(x: np.ndarray) -> np.ndarray:
        q = posture(x, 0, j)
        return np.stack([0.3 + 0.002 * q[:, -1], 0.5 + 0.2 * hand(body, q)[:, 0]], -1)

    ctx = context(HandNet(built.n_inputs, units, 2, lambda x: still(x, j), n_outputs=j), tmp_path, P2P, body=name)
    frame, _ = run_probe("posture-field", ctx, grid=7)
    assert value(frame, "r2", "arm", unit=1)[0] > 0.999
    joint_only = value(frame, "mean_r2_joints", "arm")[0]
    hand_fit = value(frame, "r2", "arm", unit=0)[0]
    assert joint_only == pytest.approx((1.0 + stats_r2_joints(ctx, frame)) / 2, abs=1e-6)  # float32 activity
    assert hand_fit < 0.999  # an elbow (or wrist) angle is not planar in the hand's position


def stats_r2_joints(ctx, frame) -> float:
    """The joint-space R² of unit 1 (the hand's x), computed here from the recorded trials."""
    from callosum.plugins.probes.stats import linear_r2

    (rec,) = ctx.records
    x = hand(ctx.body, rec.start)[:, 0]
    return float(linear_r2(rec.start, (0.5 + 0.2 * x)[None])[0])


def test_posture_field_unfit_names_effectors_and_joints_the_body_lacks():
    body = body_of("three-link-planar")
    task = task_of("posture-to-posture", body)
    shape = RunShape(task, linear_ff(task), body)
    build = registry().get("probe", "posture-field").build
    assert build({"hands": ["arm"]}).unfit(shape) is None
    assert build({"hands": ["left"]}).unfit(shape) == "no effector 'left' to move (effectors: arm)"
    reason = build({"other": [MID, HALF, MID, HALF]}).unfit(shape)
    assert reason == "'other' gives 4 joint angles; the body has 3 joints"


# ---------------------------------------------------------------------- lesion


@pytest.mark.parametrize("name", BODIES)
def test_lesion_per_joint_rows_follow_the_body(name, tmp_path):
    """Cutting input→out stops the arm; a block the output never uses changes nothing;
    one (signed) mean-step row per joint of the body."""
    body = body_of(name)
    ctx = context(linear_ff(task_of("posture-to-posture", body)), tmp_path, P2P, body=name)
    frame, _ = run_probe("lesion", ctx, blocks=("h1->h2", "input->out"), fractions=(0.0, 1.0), draws=1, n=30)
    reached = value(frame, "reached", "h1->h2")
    assert len(reached) == 2 and reached[0] == reached[1] > 0.3
    assert value(frame, "reached", "input->out")[-1] == 0
    for j in range(body.n_joints):
        assert value(frame, f"mean_step_theta{j + 1}", "input->out")[-1] == 0  # nothing moves
        assert value(frame, f"mean_step_theta{j + 1}", "h1->h2")[0] != 0  # the intact arm moves
    assert not len(value(frame, f"mean_step_theta{body.n_joints + 1}"))


# ---------------------------------------------------------------------- collision decoder


@pytest.mark.parametrize("name", BODIES)
def test_decoder_reading_the_collision_flag_scans_the_bodys_space(name, tmp_path):
    body = body_of(name)
    j = body.n_joints
    flag = lambda x: (body.classify(posture(x, 0, j)) != 0).astype(float)[:, None]  # noqa: E731
    ctx = context(HandNet(2 * j, flag, 1, lambda x: still(x, j), n_outputs=j), tmp_path, P2P, body=name)
    frame, artifacts = run_probe("collision-decoder", ctx, train=2000, resolution=5, goals=2, epochs=200)
    assert value(frame, "accuracy", "hidden")[0] == 1.0
    assert 0 < value(frame, "unsafe_cells")[0] < 1
    assert [n for n, _ in artifacts] == ["collision_map"]


# ---------------------------------------------------------------------- fixed points


@pytest.mark.parametrize("name", BODIES)
def test_fixed_points_of_a_bistable_pair(name, tmp_path):
    body = body_of(name)
    task = task_of("posture-to-posture", body)
    ctx = context(bistable(task, body.n_joints), tmp_path, P2P, settle=3, max_steps=5, body=name)
    frame, _ = run_probe(
        "fixed-points", ctx, inputs=("withheld", "goal"), problems=1, inits=200, iterations=1500, lr=0.05
    )
    for held in ("withheld", "goal"):
        counts = {c: value(frame, f"n_{c}", held)[0] for c in ("stable", "saddle", "unstable")}
        assert counts == {"stable": 4, "saddle": 4, "unstable": 1}, held
    assert value(frame, "stable_out_deg_min", "withheld")[0] == 0
