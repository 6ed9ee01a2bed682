"""Known answers for ``time-course`` and ``posture-field`` (issue 36): networks built so
the answer is known, and the probes must find it exactly."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from callosum.framework.configs import RolloutConfig
from callosum.framework.learn.networks import Network
from callosum.framework.probes import ProbeContext
from callosum.framework.study import RunSpec
from callosum.plugins.probes import posture_field, time_course, trials
from test_probes import MID, HALF, HandNet, left_hand, posture, run_probe, value

DANGER = 1 / 3
RAMP = 0.01  # the ramp unit's activity per step still to go


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def make_context(
    model: Network, tmp_path, task: dict, n: int = 10, settle: int = 0, max_steps: int = 80
) -> ProbeContext:
    """As ``tests.test_probes.context``, with ``n`` evaluation problems."""
    spec = RunSpec.model_validate(
        {
            "body": {"name": "two-arm-planar"},
            "task": task,
            "planner": {"name": "nf1"},
            "architecture": {"name": "feedforward"},
            "evaluation": {"n": n},
        }
    )
    return ProbeContext(
        spec=spec,
        body=spec.component("body"),
        task=spec.component("task"),
        model=model,
        rollout=RolloutConfig(max_steps=max_steps),
        settle=settle,
        out_dir=tmp_path / "probe",
        rng=np.random.default_rng(0),
    )


# ---------------------------------------------------------------------- time course


def steps_left(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Posture-to-posture at constant speed: the move d / n lands on the goal in exactly
    n = ⌈|d|⌉ steps (|d / n| ≤ 1 = η), so n − 1 steps remain after this one."""
    d = posture(x, 4) - posture(x)
    n = np.maximum(np.ceil(np.linalg.norm(d, axis=1) - 1e-3), 1.0)
    return d, n


class TwoLayerNet(Network):
    """Layer ``ramp``: one unit = RAMP × the steps still to go (a known function of the
    steps to the end). Layer ``h``: a unit that is 0 up to the last danger posture and 1
    after it (it sees its own straight future path), and a constant unit."""

    def __init__(self, body) -> None:
        sizes = {"input": 8, "ramp": 1, "h": 2, "out": 4}
        super().__init__(sizes, [("input", "ramp"), ("input", "h"), ("ramp", "out"), ("h", "out")], 1.0)
        self.body = body

    def step(self, x: torch.Tensor, state: object) -> tuple[torch.Tensor, object, dict[str, torch.Tensor]]:
        xn = x.double().numpy()
        d, n = steps_left(xn)
        v = d / n[:, None]
        j = np.arange(int(n.max()) + 1)
        future = posture(xn)[:, None] + np.minimum(j[None], n[:, None])[..., None] * v[:, None]
        passed = ~(self.body.clearance(future) < DANGER).any(1)  # no danger here or ahead
        hidden = np.stack([passed.astype(float), np.full(len(xn), 0.7)], -1)
        return (
            torch.from_numpy(v).float(),
            state,
            {"ramp": torch.from_numpy(RAMP * (n[:, None] - 1)).float(), "h": torch.from_numpy(hidden).float()},
        )


def test_time_course_finds_a_set_ramp_to_the_end_and_a_set_step_after_the_last_danger(body, tmp_path, monkeypatch):
    task = {"name": "posture-to-posture", "params": {"tolerance": 0.01}}  # ends where it lands
    ctx = make_context(TwoLayerNet(body), tmp_path, task, n=40, max_steps=400)
    figures, recorded = {}, {}
    draw = ctx.figure

    def figure(fig, name):
        figures[name] = [(line.get_xdata(), line.get_ydata()) for line in fig.axes[1].lines]
        return draw(fig, name)

    def scalars(series):
        for entity, t, v in original(series):
            recorded[entity] = (t, v)
            yield entity, t, v

    original = time_course.scalars
    monkeypatch.setattr(time_course, "scalars", scalars)
    ctx.figure = figure  # type: ignore[method-assign]
    window, span = 12, 30
    frame, artifacts = run_probe("time-course", ctx, n=40, danger=DANGER, window=window, span=span, bootstrap=50)

    # the ramp: at step s from the end (0 = the final step) RAMP·(−s) steps remain, every step
    curve = value(frame, "mean_end", "end", layer="ramp")
    steps = frame[(frame["name"] == "mean_end") & (frame["layer"] == "ramp")]["step"].to_numpy()
    assert list(steps) == list(range(-(span - 1), 1))
    assert np.allclose(curve, RAMP * -steps, atol=1e-6, rtol=0)
    t, v = recorded["probes/time_course/ramp/end"]
    assert list(t) == list(steps) and np.allclose(v, curve)
    x, y = figures["time_course"][0]  # the end panel's first layer: ramp
    assert list(x) == list(steps) and np.allclose(y, curve)

    # the step: 0 before the last danger, 1 after it, whatever the window that exists
    step, constant = 1, 2  # unit indices: ramp:0, h:0, h:1
    assert value(frame, "change", "last danger", unit=step)[0] == pytest.approx(1.0, abs=1e-9)
    assert value(frame, "before", "last danger", unit=step)[0] == 0
    assert value(frame, "after", "last danger", unit=step)[0] == 1
    assert value(frame, "sd_after", "last danger", unit=step)[0] == 0
    assert value(frame, "change", "last danger", unit=constant)[0] == pytest.approx(0, abs=1e-6)

    # the curve matches its own record, every layer: the mean activity k steps before each trial's last step
    rec = ctx.records[0]
    last_index = rec.onset + np.maximum(rec.lengths - 1, 1) - 1
    for layer in dict.fromkeys(rec.units.layer):
        cols = rec.units.layer == layer
        mine = value(frame, "mean_end", "end", layer=layer)
        for k in range(span):
            at = last_index - k
            ok = at >= rec.onset
            expected = rec.activity[np.flatnonzero(ok), at[ok]][:, cols].mean() if ok.any() else np.nan
            assert mine[span - 1 - k] == pytest.approx(expected, abs=1e-6, nan_ok=True)

    # the counts: trials with a danger posture, and where the change rests
    valid = np.arange(rec.postures.shape[1])[None] < rec.lengths[:, None]
    near = valid & (body.clearance(np.nan_to_num(rec.postures, nan=90.0)) < DANGER)
    has = near.any(1)
    last = rec.postures.shape[1] - 1 - np.argmax(near[:, ::-1], axis=1)
    after = rec.lengths - 2 - last  # movement steps after the last danger posture
    kept = has & (after >= 2) & (last >= 2)
    assert value(frame, "trials_with_danger")[0] == has.sum() > 0
    assert value(frame, "change_trials")[0] == kept.sum() > 0
    dropped = value(frame, "dropped_end")[0] + value(frame, "dropped_start")[0]
    assert dropped == has.sum() - kept.sum()
    assert value(frame, "dropped_end")[0] == (has & (after < 2)).sum()
    assert value(frame, "ends_in_danger")[0] == (has & (last == rec.lengths - 1)).sum()
    old_rule = has & (last >= window) & (last + window < rec.lengths - 1)
    partial = kept & (after < window)
    assert partial.any() and kept.sum() > old_rule.sum()  # short windows are used, not dropped
    assert 2 <= value(frame, "after_steps")[0] < window
    assert sorted(n for n, _ in artifacts) == ["time_course", "time_course_rrd"]


def test_time_course_minimum_steps_fit_the_window():
    with pytest.raises(ValueError, match="min_after"):
        time_course.TimeCourseConfig(window=3, min_after=4)


# ---------------------------------------------------------------------- posture field


def test_posture_field_of_planar_gain_field_units_keeps_the_workspace(body, tmp_path):
    """Planar units of each hand: R² ≥ 0.99 on both; the automatic held posture keeps
    every reachable grid point safe, more than the old (100, 80) did."""

    def units(x: np.ndarray) -> np.ndarray:
        q = posture(x)
        a, f = body.forward(q)[:, 0], body.forward(q)[:, 5]
        return np.stack([0.5 + 0.2 * a[:, 0] - 0.1 * a[:, 1], 0.4 - 0.15 * f[:, 0] + 0.2 * f[:, 1]], -1)

    still = lambda x: np.zeros((len(x), 4))  # noqa: E731
    ctx = make_context(HandNet(8, units, 2, still), tmp_path, {"name": "posture-to-posture"})
    frame, artifacts = run_probe("posture-field", ctx, grid=8)
    assert value(frame, "r2", "left", unit=0)[0] >= 0.99 and value(frame, "r2", "right", unit=1)[0] >= 0.99
    assert value(frame, "b", "left", unit=0)[0] == pytest.approx(0.2, abs=1e-5)
    assert value(frame, "c", "left", unit=0)[0] == pytest.approx(-0.1, abs=1e-5)
    assert value(frame, "b", "right", unit=1)[0] == pytest.approx(-0.15, abs=1e-5)
    assert value(frame, "c", "right", unit=1)[0] == pytest.approx(0.2, abs=1e-5)
    assert [n for n, _ in artifacts] == ["posture_field_left", "posture_field_right"]

    again = make_context(HandNet(8, units, 2, still), tmp_path, {"name": "posture-to-posture"})  # the same grid
    old, _ = run_probe("posture-field", again, grid=8, other=(MID, HALF, MID, HALF), figures=False)
    for side in ("left", "right"):
        share, points, reach = (value(frame, n, side)[0] for n in ("safe_share", "points", "reachable"))
        assert share == points / reach and share == 1.0
        assert value(old, "reachable", side)[0] == reach
        assert value(old, "safe_share", side)[0] < 0.7 < share  # the old held arm crossed the workspace
        assert value(old, "held_shoulder", side)[0] == MID and value(old, "held_elbow", side)[0] == HALF
        assert (value(frame, "held_shoulder", side)[0], value(frame, "held_elbow", side)[0]) != (MID, HALF)
    assert not len(value(frame, "rest_share"))  # a feedforward net is read as it is


def test_held_posture_keeps_the_most_points_and_the_typical_posture_wins_ties(body):
    points = trials.grid_points(np.array([[-0.3, 1.0], [0.4, 1.6]]), 6)
    points = points[posture_field.reachable(body, 0, points)]
    typical = np.array([110.0, 80.0, 110.0, 80.0])
    held, safe = posture_field.held_posture(body, 0, points, typical, 5)
    q, ok = trials.one_hand_postures(body, 0, points, held)
    assert safe == ok.sum()
    lo, hi = body.joint_limits
    axis = np.linspace(lo, hi, 5)
    best = 0
    for s in axis:  # a plain loop over the declared candidates, as a check
        for e in axis:
            other = typical.copy()
            other[2:] = s, e
            best = max(best, int(trials.one_hand_postures(body, 0, points, other)[1].sum()))
    assert safe == max(best, int(trials.one_hand_postures(body, 0, points, typical)[1].sum()))
    # when the typical posture itself keeps every point safe, it is the one chosen
    far = np.array([110.0, 80.0, 170.0, 120.0])
    assert trials.one_hand_postures(body, 0, points, far)[1].all()
    held, safe = posture_field.held_posture(body, 0, points, far, 5)
    assert np.array_equal(held, far) and safe == len(points)


class Leaky(Network):
    """A slow linear recurrent net: h ← h + rate·(f(x) − h) from h = 0.5, so its fixed point
    at a posture is f = (0.5 + 0.2·x, 0.5 + 0.1·y) of the left hand, reached only slowly."""

    recurrent = True

    def __init__(self, body, rate: float) -> None:
        super().__init__({"input": 8, "h": 2, "out": 4}, [("input", "h"), ("h", "h"), ("h", "out")], 1.0)
        self.body, self.rate = body, rate

    def fixed(self, q: np.ndarray) -> np.ndarray:
        hand = left_hand(self.body, q)
        return np.stack([0.5 + 0.2 * hand[:, 0], 0.5 + 0.1 * hand[:, 1]], -1)

    def initial_state(self, batch: int) -> torch.Tensor:
        return torch.full((batch, 2), 0.5, dtype=torch.float64)

    def step(self, x: torch.Tensor, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, dict]:
        f = torch.from_numpy(self.fixed(posture(x.double().numpy())))
        h = state + self.rate * (f - state)
        return torch.zeros(len(x), 4), h, {"h": h.float()}


def test_posture_field_reads_a_recurrent_net_at_its_fixed_point(body, tmp_path):
    rate, tol, settle = 0.05, 1e-6, 10
    net = Leaky(body, rate)
    ctx = make_context(net, tmp_path, {"name": "posture-to-posture"}, settle=settle)
    frame, _ = run_probe("posture-field", ctx, grid=6, hands=("left",), rest_tol=tol, figures=False)
    rec = ctx.records[-1]
    fixed = net.fixed(rec.start)
    reading = rec.activity[:, 0].astype(float)
    bound = tol * (1 - rate) / rate + 1e-6  # one step below tol: this close to the fixed point
    assert np.abs(reading - fixed).max() <= bound
    assert value(frame, "rest_share", "left")[0] == 1
    assert value(frame, "steps_to_rest", "left")[0] > settle
    assert value(frame, "rest_delta_max", "left")[0] < tol
    assert value(frame, "b", "left", unit=0)[0] == pytest.approx(0.2, abs=1e-4)
    assert value(frame, "c", "left", unit=1)[0] == pytest.approx(0.1, abs=1e-4)
    assert value(frame, "r2", "left", unit=0)[0] >= 0.99

    # the old reading, the first response after the settle steps, is far from rest
    old = ctx.collect(trials.resting_problems(ctx.task, ctx.body, rec.start), steps=1, keep=False)
    first = old.activity[:, old.onset].astype(float)
    expected = fixed + (0.5 - fixed) * (1 - rate) ** (settle + 1)
    assert np.allclose(first, expected, atol=1e-5)
    assert np.abs(first - fixed).max() > 100 * bound

    capped, _ = run_probe("posture-field", ctx, grid=6, hands=("left",), rest_tol=tol, rest_steps=20, figures=False)
    assert value(capped, "rest_share", "left")[0] == 0 and value(capped, "rest_delta_max", "left")[0] >= tol
