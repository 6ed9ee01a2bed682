"""Every probe on hand-built networks whose answer is known, plus the record file."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
import torch

from callosum.framework.configs import RolloutConfig
from callosum.framework.learn.networks import Network
from callosum.framework.plugins import registry
from callosum.framework.probes import ProbeContext, RunShape
from callosum.framework.probes.record import Record
from callosum.framework.study import RunSpec
from callosum.plugins.architectures.feedforward import FeedForward
from callosum.plugins.architectures.recurrent import RecurrentBuilder, RecurrentConfig
from helpers import two_arm

MID, HALF = 100.0, 80.0  # the linear joint code of the default body: (q − 100) / 80


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """As the probe runner does: tiny nets, and the cores are shared."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


class HandNet(Network):
    """Hidden units and output given as numpy functions of the input (degrees out; one
    output per joint, ``n_outputs``)."""

    def __init__(
        self,
        n_inputs: int,
        units: Callable[[np.ndarray], np.ndarray],
        width: int,
        move: Callable[[np.ndarray], np.ndarray],
        n_outputs: int = 4,
    ) -> None:
        super().__init__({"input": n_inputs, "h": width, "out": n_outputs}, [("input", "h"), ("h", "out")], 1.0)
        self.units, self.move = units, move

    def step(self, x: torch.Tensor, state: object) -> tuple[torch.Tensor, object, dict[str, torch.Tensor]]:
        xn = x.double().numpy()
        return (
            torch.from_numpy(self.move(xn)).float(),
            state,
            {"h": torch.from_numpy(np.asarray(self.units(xn), dtype=float)).float()},
        )


def posture(x: np.ndarray, at: int = 0, joints: int = 4) -> np.ndarray:
    """The ``joints`` angles linearly coded from input ``at`` on (any body with the default limits)."""
    return x[:, at : at + joints] * HALF + MID


def to_goal(x: np.ndarray, joints: int = 4) -> np.ndarray:
    """Posture-to-posture: step straight (in joint space) to the goal."""
    return posture(x, joints, joints) - posture(x, 0, joints)


def still(x: np.ndarray, joints: int = 4) -> np.ndarray:
    return np.zeros((len(x), joints))


def context(
    model: Network, tmp_path, task: dict, settle: int = 0, max_steps: int = 80, body: str = "two-arm-planar"
) -> ProbeContext:
    spec = RunSpec.model_validate(
        {
            "body": {"name": body},
            "task": {"name": task["name"], "params": task.get("params", {})},
            "planner": {"name": "nf1"},
            "architecture": {"name": "feedforward"},
            "evaluation": {"n": 200},  # probes read the first n of these
        }
    )
    body, built = spec.component("body"), spec.component("task")
    return ProbeContext(
        spec=spec,
        body=body,
        task=built,
        model=model,
        rollout=RolloutConfig(max_steps=max_steps),
        settle=settle,
        out_dir=tmp_path / "probe",
        rng=np.random.default_rng(0),
    )


def run_probe(name: str, ctx: ProbeContext, **params):
    probe = registry().get("probe", name).build(params)
    assert probe.unfit(RunShape(ctx.task, ctx.model, ctx.body)) is None
    result = probe.run(ctx)
    cols = result.rows.columns()
    import pandas as pd

    return pd.DataFrame(cols), result.artifacts


def value(frame, name: str, condition: str | None = None, unit: int | None = None, **more) -> np.ndarray:
    sel = frame["name"] == name
    if condition is not None:
        sel &= frame["condition"] == condition
    if unit is not None:
        sel &= frame["unit"] == unit
    for k, v in more.items():
        sel &= frame[k] == v
    return frame[sel]["value"].to_numpy()


P2P = {"name": "posture-to-posture"}


# ---------------------------------------------------------------------- preferred direction


def left_hand(body, q: np.ndarray) -> np.ndarray:
    return body.forward(q)[:, 0]


def cosine_net(body, pd_deg: float) -> HandNet:
    """Unit 0 cosine-tunes to the left hand's movement direction with PD ``pd_deg``;
    unit 1 is constant."""
    u = np.array([np.cos(np.radians(pd_deg)), np.sin(np.radians(pd_deg))])

    def units(x: np.ndarray) -> np.ndarray:
        d = left_hand(body, posture(x, 4)) - left_hand(body, posture(x))
        size = np.linalg.norm(d, axis=1)
        cos = np.where(size > 1e-9, d @ u / np.maximum(size, 1e-12), 0.0)
        return np.stack([0.5 + 0.4 * cos, np.full(len(x), 0.3)], -1)

    return HandNet(8, units, 2, to_goal)


def test_preferred_direction_recovers_a_wired_cosine_unit(body, tmp_path):
    ctx = context(cosine_net(body, 30.0), tmp_path, P2P)
    frame, artifacts = run_probe(
        "preferred-direction",
        ctx,
        grid=2,
        repeats=2,
        initial=1,
        steps=3,
        shuffles=200,
        bootstrap=50,
        conditions=("left", "right", "parallel"),
    )
    pd, r2, p = (value(frame, f"{n}_initial", "left", unit=0) for n in ("pd", "r2", "p"))
    assert len(pd) >= 2
    assert np.all(np.abs(pd - 30.0) <= 1.0) and np.all(r2 > 0.99) and np.all(p < 0.05)
    assert np.all(value(frame, "depth_initial", "left", unit=0) > 0.7)  # 2 × 0.4 · cos(22.5° or less)
    assert np.all(value(frame, "tuned_initial", "left", unit=0) == 1)
    assert np.all(value(frame, "cosine_share_initial", "left", unit=0) > 0.99)
    assert np.all(value(frame, "cosine_tuned_initial", "left", unit=0) == 1)
    assert np.all(value(frame, "r2_initial", "left", unit=1) == 0)  # the constant unit is untuned
    assert np.all(value(frame, "tuned_initial", "left", unit=1) == 0)
    assert np.all(value(frame, "r2_initial", "right", unit=0) == 0)  # the left hand does not move there
    assert np.all(value(frame, "tuned_initial", "right", unit=0) == 0)
    assert value(frame, "tuned_fraction_initial", "left")[0] == 0.5  # unit 0 at every start, unit 1 nowhere
    assert value(frame, "cosine_tuned_fraction_initial", "left")[0] == 0.5
    assert value(frame, "declared", "min_cosine_share")[0] == 0.8
    # the same unit in the parallel condition: same PD, so no change
    change = value(frame, "pd_change_initial", "left>parallel", unit=0)
    assert np.all(np.abs(change) < 1.0)
    assert value(frame, "fraction_change_over_45_initial", "left>parallel")[0] == 0
    assert {name for name, _ in artifacts} >= {"pd_left", "pd_parallel"}


def test_pd_change_of_a_unit_that_turns_between_conditions(body, tmp_path):
    """PD 30° alone and 120° when the right hand moves too: a 90° change, CI excluding 0."""
    alone, together = cosine_net(body, 30.0), cosine_net(body, 120.0)

    def units(x: np.ndarray) -> np.ndarray:
        right_moves = np.abs(posture(x, 4)[:, 2:] - posture(x)[:, 2:]).max(1) > 1e-6
        return np.where(right_moves[:, None], together.units(x), alone.units(x))

    ctx = context(HandNet(8, units, 2, to_goal), tmp_path, P2P)
    frame, _ = run_probe(
        "preferred-direction",
        ctx,
        grid=2,
        repeats=3,
        initial=1,
        steps=3,
        shuffles=50,
        bootstrap=100,
        conditions=("left", "parallel"),
        figures=False,
    )
    change = value(frame, "pd_change_initial", "left>parallel", unit=0)
    lo = value(frame, "pd_change_lo_initial", "left>parallel", unit=0)
    assert np.all(np.abs(change - 90.0) < 2.0) and np.all(lo > 0)
    assert value(frame, "fraction_change_over_45_initial", "left>parallel")[0] == 1.0


# ---------------------------------------------------------------------- posture field


def test_posture_field_of_a_unit_reading_left_hand_x(body, tmp_path):
    def units(x: np.ndarray) -> np.ndarray:
        hand = left_hand(body, posture(x))
        return np.stack([0.5 + 0.2 * hand[:, 0], 0.5 + 0.1 * hand[:, 1]], -1)

    ctx = context(HandNet(8, units, 2, still), tmp_path, P2P)
    frame, artifacts = run_probe("posture-field", ctx, grid=6, hands=("left",))
    assert value(frame, "r2", "left", unit=0)[0] > 0.999
    b, c = value(frame, "b", "left", unit=0)[0], value(frame, "c", "left", unit=0)[0]
    assert b == pytest.approx(0.2, abs=1e-6) and abs(c) < 1e-6  # a field along x, none along y
    assert value(frame, "c", "left", unit=1)[0] == pytest.approx(0.1, abs=1e-6)
    assert value(frame, "safe_share", "left")[0] == 1.0  # the held arm leaves the workspace free
    assert [n for n, _ in artifacts] == ["posture_field_left"]


# ---------------------------------------------------------------------- lesion


def linear_ff(task) -> FeedForward:
    """The Fig. 6 net with only input→out wired, to step straight to the goal (a
    posture-to-posture task: its inputs are the current and goal joint codes)."""
    j = task.n_inputs // 2
    net = FeedForward(task.n_inputs, j, (16, 16), HALF)
    with torch.no_grad():
        for p in net.parameters():
            p.zero_()
        w = net.block("input", "out").weight
        w[:, :j] = -torch.eye(j)
        w[:, j : 2 * j] = torch.eye(j)
        net.block("h1", "h2").weight.normal_()  # a block the output never uses
    return net


def test_lesion_of_a_block_the_output_never_uses_changes_nothing(task, tmp_path):
    ctx = context(linear_ff(task), tmp_path, P2P)
    frame, artifacts = run_probe(
        "lesion",
        ctx,
        blocks=("h1->h2", "input->out"),
        units={"h2": ("h2:0", "h2:5")},
        fractions=(0.0, 0.5, 1.0),
        draws=2,
        n=60,
    )
    for target in ("h1->h2", "h2"):
        reached = value(frame, "reached", target)
        assert len(reached) == 3 and np.all(reached == reached[0]) and reached[0] > 0.3
        assert np.isnan(value(frame, "half_intact_fraction", target)[0])
    cut = value(frame, "reached", "input->out")
    assert cut[-1] == 0 and 0 <= value(frame, "half_intact_fraction", "input->out")[0] <= 1
    assert np.allclose(value(frame, "mean_step_theta1", "input->out")[-1], 0)  # nothing moves
    assert [n for n, _ in artifacts] == ["lesion"]


def test_lesion_unfit_names_missing_blocks(task):
    probe = registry().get("probe", "lesion").build({"blocks": ["left->right"]})
    assert "no block 'left->right'" in probe.unfit(RunShape(task, linear_ff(task)))


# ---------------------------------------------------------------------- collision decoder


def test_decoder_reading_the_collision_flag_scores_100_percent(body, tmp_path):
    flag = lambda x: (body.classify(posture(x)) != 0).astype(float)[:, None]  # noqa: E731
    ctx = context(HandNet(8, flag, 1, still), tmp_path, P2P)
    frame, artifacts = run_probe("collision-decoder", ctx, train=2000, resolution=5, goals=2, epochs=200)
    assert value(frame, "accuracy", "hidden")[0] == 1.0
    assert value(frame, "fp", "hidden")[0] == 0 and value(frame, "fn", "hidden")[0] == 0
    assert 0 < value(frame, "unsafe_cells")[0] < 1
    assert [n for n, _ in artifacts] == ["collision_map"]


# ---------------------------------------------------------------------- time course


def test_time_course_sees_a_danger_unit_switch_off(body, tmp_path):
    danger = 1 / 3

    def units(x: np.ndarray) -> np.ndarray:
        near = body.clearance(posture(x)) < danger
        return np.stack([near.astype(float), np.full(len(x), 0.7)], -1)

    ctx = context(HandNet(8, units, 2, to_goal), tmp_path, P2P)
    frame, artifacts = run_probe("time-course", ctx, n=60, danger=danger, window=2)
    assert value(frame, "trials_with_danger")[0] >= value(frame, "change_trials")[0] > 0
    assert value(frame, "change", "last danger", unit=0)[0] < -0.5  # on before, off after
    assert value(frame, "change", "last danger", unit=1)[0] == pytest.approx(0, abs=1e-6)
    assert value(frame, "after", "last danger", unit=0)[0] == 0
    onset = value(frame, "mean_onset", "onset", layer="h")
    assert np.isfinite(onset).all() and len(onset) > 3
    assert sorted(n for n, _ in artifacts) == ["time_course", "time_course_rrd"]


# ---------------------------------------------------------------------- bimanual


def test_bimanual_classes_and_weighted_sums(body, tmp_path):
    def direction(x: np.ndarray, hand: int) -> tuple[np.ndarray, np.ndarray]:
        tips = lambda q: body.forward(q)[:, 0 if hand == 0 else 5]  # noqa: E731
        d = tips(posture(x, 4)) - tips(posture(x))
        return np.arctan2(d[:, 1], d[:, 0]), np.linalg.norm(d, axis=1) > 1e-9

    def units(x: np.ndarray) -> np.ndarray:
        (al, ml), (ar, mr) = direction(x, 0), direction(x, 1)
        left = np.where(ml, 0.3 * np.cos(al), 0.0)
        right = np.where(mr, 0.3 * np.cos(ar - 1.0), 0.0)
        both_move = np.where(ml & mr, 0.3 * np.cos(al + ar), 0.0)
        return 0.5 + np.stack([left, right, left + right, both_move, np.zeros(len(x))], -1)

    ctx = context(HandNet(8, units, 5, to_goal), tmp_path, P2P)
    frame, _ = run_probe("bimanual", ctx, grid=2, directions=4, repeats=2, initial=1, steps=3, shuffles=100)
    classes = {int(u): c for u, c in frame[frame["name"] == "class"][["unit", "condition"]].to_numpy()}
    assert classes == {0: "left-only", 1: "right-only", 2: "both", 3: "exclusively-bilateral", 4: "none"}
    for u in (0, 1, 2):  # bilateral response = the sum of the unilateral ones
        assert value(frame, "r2", unit=u)[0] > 0.99
    assert value(frame, "w_left", unit=0)[0] == pytest.approx(1.0, abs=0.01)
    assert value(frame, "w_right", unit=2)[0] == pytest.approx(1.0, abs=0.01)
    assert np.isnan(value(frame, "w_right", unit=0)[0]) and np.isnan(value(frame, "w_left", unit=1)[0])
    assert np.isnan(value(frame, "w_left", unit=3)[0]) and np.isnan(value(frame, "w_right", unit=3)[0])
    assert value(frame, "r2", unit=3)[0] < 0.5
    assert value(frame, "count", "exclusively-bilateral", layer="h", side="all")[0] == 1


# ---------------------------------------------------------------------- receptive field


def test_receptive_fields_somatotopic_visual_bimodal(tmp_path):
    dual = {"name": "dual"}
    spec_task = registry().get("task", "dual").build({}, two_arm())
    visual_left = slice(4, 20)  # the left hand's 4 × 4 visual place code
    soma = slice(36, 52)

    def units(x: np.ndarray) -> np.ndarray:
        s, v = x[:, soma][:, 3], x[:, visual_left][:, 5]
        return 0.2 + 0.6 * np.stack([s, v, 0.5 * (s + v)], -1)

    ctx = context(HandNet(spec_task.n_inputs, units, 3, still), tmp_path, dual)
    frame, artifacts = run_probe("receptive-field", ctx, postures=2, arc=15, grid=4, repeats=2, shuffles=100)
    sig = lambda c, u: value(frame, "significant", c, unit=u)  # noqa: E731
    assert np.all(sig("somatotopic", 0) == 1) and np.all(sig("visual-left", 0) == 0)
    assert np.all(sig("somatotopic", 1) == 0) and np.all(sig("visual-left", 1) == 1)
    assert np.all(value(frame, "bimodal", "bimodal", unit=2) == 1)
    assert np.all(value(frame, "bimodal", "bimodal", unit=0) == 0)
    assert np.all(value(frame, "patches", "somatotopic", unit=0) == 1)
    assert np.all(value(frame, "bilateral", "somatotopic", unit=0) == 0)  # one patch, on the left arm
    assert np.isfinite(value(frame, "coherence", "bimodal", unit=2)).all()
    assert [n for n, _ in artifacts] == ["somatotopic_fields", "visual_fields_left", "visual_fields_right"]


def test_receptive_field_unfit_on_posture_to_posture(task):
    probe = registry().get("probe", "receptive-field").build({"fields": ["somatotopic"]})
    assert "somatotopic fields need" in probe.unfit(RunShape(task, linear_ff(task)))


# ---------------------------------------------------------------------- fixed points


def bistable(task, n_outputs: int = 4) -> Network:
    """Two uncoupled units with h ↦ σ(8h − 4): per unit two stable states and one
    unstable one at ½, so 9 fixed points: 4 stable, 4 saddles, 1 unstable."""
    net = RecurrentBuilder(RecurrentConfig(hidden=2)).build(task.n_inputs, n_outputs, task, 1.0)
    with torch.no_grad():
        for p in net.parameters():
            p.zero_()
        net.block("hidden", "hidden").weight.copy_(8 * torch.eye(2))
        net.biases["hidden"].fill_(-4.0)
    return net


def test_fixed_points_of_a_bistable_pair(task, tmp_path):
    ctx = context(bistable(task), tmp_path, P2P, settle=3, max_steps=5)
    frame, _ = run_probe("fixed-points", ctx, inputs=("withheld",), problems=1, inits=200, iterations=1500, lr=0.05)
    counts = {c: value(frame, f"n_{c}", "withheld")[0] for c in ("stable", "saddle", "unstable")}
    assert counts == {"stable": 4, "saddle": 4, "unstable": 1}
    assert value(frame, "stable_out_deg_min", "withheld")[0] == 0  # no output wired: the arm rests


def test_fixed_points_unfit_on_feedforward(task):
    probe = registry().get("probe", "fixed-points").build({})
    assert "recurrent" in probe.unfit(RunShape(task, linear_ff(task)))


# ---------------------------------------------------------------------- the record


def test_record_round_trips_and_pads_with_nan(body, task, tmp_path):
    ctx = context(linear_ff(task), tmp_path, P2P, max_steps=60)
    problems = ctx.problems(12)
    rec = ctx.collect(problems, condition="c")
    assert rec.activity.shape[:2] == (12, rec.postures.shape[1]) and rec.activity.shape[2] == 32
    steps = rec.lengths - 1
    t = np.arange(rec.activity.shape[1])
    assert np.isnan(rec.activity[t[None] >= np.maximum(steps, 1)[:, None]]).all()
    assert np.isfinite(rec.activity[t[None] < steps[:, None]]).all()
    assert list(dict.fromkeys(rec.units.layer)) == ["h1", "h2"] and set(rec.units.side) == {"all"}
    assert rec.units.blocks[0] == "h1->h2,h1->out"
    back = Record.load(rec.save(tmp_path / "r.npz"))
    assert np.array_equal(back.activity, rec.activity, equal_nan=True)
    assert list(back.condition) == ["c"] * 12 and back.units.names() == rec.units.names()


def test_record_settle_steps_end_in_the_state_drive_moves_from(tmp_path):
    """The recorder's own settle pass and the rollout's must agree (also with input noise)."""
    spec_task = registry().get("task", "posture-to-posture").build({}, two_arm())
    torch.manual_seed(0)
    net = RecurrentBuilder(RecurrentConfig(hidden=6)).build(8, 4, spec_task, 1.0)
    ctx = context(net, tmp_path, P2P, settle=4, max_steps=3)
    problems = ctx.problems(5)
    for noise in (0.0, 0.05):
        rec = ctx.collect(problems, noise=noise, rng=np.random.default_rng(1))
        assert rec.onset == 4 and np.isfinite(rec.activity[:, :4]).all()
        # one more step at the same posture from the settled state ≈ the first movement response
        m = net.matrices()
        with torch.no_grad():
            x = torch.as_tensor(ctx.task.encode(ctx.body, problems["start"], problems), dtype=torch.float32)
            h = torch.sigmoid(m["b_hidden"] + x @ m["w_in"].T + torch.as_tensor(rec.activity[:, 3]) @ m["w_rec"].T)
        tol = 1e-5 if noise == 0 else 0.05
        assert np.allclose(h.numpy(), rec.activity[:, 4], atol=tol)
