"""Preferred-direction, bimanual and receptive-field probes held against known answers
(issue 36): units with set tuning, gain and trial noise (their own, or the probes'
declared ``response_noise``), so that every verdict is decided against real variability
and can fail — PDs within 1°, gains within 5 %, false positives of untuned noisy units
within ±2 % of α over ≥ 1,000 units, and exact classes."""

from __future__ import annotations

import numpy as np
import pytest

from callosum.framework.plugins import registry
from callosum.plugins.probes import stats
from test_probes import HandNet, P2P, context, left_hand, posture, run_probe, still, to_goal, value
from test_probes import _one_thread  # noqa: F401  (the autouse fixture: one torch thread)
from helpers import two_arm

ALPHA = 0.05


def noisy(units, sd: np.ndarray, seed: int):
    """``units`` plus each unit's own Gaussian trial noise of sd ``sd`` (per unit)."""
    rng = np.random.default_rng(seed)
    return lambda x: units(x) + rng.normal(size=(len(x), len(sd))) * sd


def movement_angle(body, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The left hand's movement direction (radians) and whether it moves at all."""
    d = left_hand(body, posture(x, 4)) - left_hand(body, posture(x))
    return np.arctan2(d[:, 1], d[:, 0]), np.linalg.norm(d, axis=1) > 1e-9


# ---------------------------------------------------------------------- statistics


def test_cosine_fit_gain_direction_and_cosine_share_on_synthetic_tuning():
    rng = np.random.default_rng(3)
    theta = np.repeat(np.arange(8) * 45.0, 4)
    t = np.radians(theta)
    clean = np.stack(
        [
            0.5 + 0.3 * np.cos(t - np.radians(30.0)),  # pure cosine
            0.5 + 0.3 * np.cos(2 * (t - np.radians(40.0))),  # second harmonic only
            0.5 + 0.1 * np.cos(t - np.radians(200.0)) + 0.2 * np.cos(2 * t),  # share 0.1² / (0.1² + 0.2²) = 0.2
            np.full(len(t), 0.5),  # flat
        ]
    )
    fit = stats.cosine_fit(theta, clean, rng, 200)
    assert fit["pd"][0] == pytest.approx(30.0, abs=1e-9) and fit["b"][0] == pytest.approx(0.3, rel=1e-9)
    assert fit["pd"][2] == pytest.approx(200.0, abs=1e-9) and fit["b"][2] == pytest.approx(0.1, rel=1e-9)
    np.testing.assert_allclose(fit["share"][:3], [1.0, 0.0, 0.2], atol=1e-9)
    assert np.isnan(fit["share"][3])
    rec = stats.recorded(np.repeat(clean[:1], 200, 0), 0.005, rng)  # 200 noisy recordings of the cosine
    noisy_fit = stats.cosine_fit(theta, rec, rng, 100)
    assert np.abs(stats.angle_diff(noisy_fit["pd"], 30.0)).max() < 1.0  # every one within 1°
    assert np.abs(noisy_fit["b"] / 0.3 - 1).max() < 0.05
    assert noisy_fit["share"].min() > 0.98 and noisy_fit["p"].max() < ALPHA


def test_permutation_tests_hold_their_level_on_pure_noise():
    """2,000 flat noisy units: P(p < α) = 25/501 at 500 shuffles, for both tests."""
    rng = np.random.default_rng(4)
    theta = np.repeat(np.arange(8) * 45.0, 4)
    y = stats.recorded(np.full((2000, len(theta)), 0.5), 0.05, rng)
    p_cos = stats.cosine_fit(theta, y, rng, 500)["p"]
    _, p_anova = stats.anova_pvalue(y, np.repeat(np.arange(8), 4), 8, rng, 500)
    assert abs((p_cos < ALPHA).mean() - ALPHA) < 0.02
    assert abs((p_anova < ALPHA).mean() - ALPHA) < 0.02


# ---------------------------------------------------------------------- preferred direction


def tuning_net(body, tunings: list[tuple[float, float, float, float]], sd: list[float]) -> HandNet:
    """Unit u = 0.5 + a1·cos(θ − pd) + a2·cos(2(θ − pd2)) + its own noise (sd[u]), θ the
    left hand's movement direction; ``tunings`` = [(a1, pd, a2, pd2)], angles in degrees."""
    a1, pd, a2, pd2 = np.asarray(tunings, dtype=float).T
    pd, pd2 = np.radians(pd), np.radians(pd2)

    def units(x: np.ndarray) -> np.ndarray:
        th, moves = movement_angle(body, x)
        th = th[:, None]
        return 0.5 + np.where(moves[:, None], a1 * np.cos(th - pd) + a2 * np.cos(2 * (th - pd2)), 0.0)

    return HandNet(8, noisy(units, np.asarray(sd), 5), len(tunings), to_goal)


PD_TRIALS = dict(grid=2, directions=8, repeats=4, initial=1, steps=3, bootstrap=0, figures=False)


def test_preferred_direction_recovers_set_gain_direction_and_cosine_shape(body, tmp_path):
    """Set cosine units (θpd within 1°, b within 5 %), a second-harmonic and a mixed unit
    (tuned, not cosine-tuned), and a significant but too shallow one (not tuned). The
    units carry their own trial noise, so the declared one is off here."""
    tunings = [
        (0.3, 30.0, 0.0, 0.0),  # 0: cosine
        (0.1, 250.0, 0.0, 0.0),  # 1: weaker cosine, less noise
        (0.0, 0.0, 0.3, 40.0),  # 2: second harmonic only
        (0.1, 120.0, 0.2, 0.0),  # 3: mixed, cosine share 0.2
        (0.005, 300.0, 0.0, 0.0),  # 4: depth ≈ 0.01 < 0.02, but far above its noise
        (0.0, 0.0, 0.0, 0.0),  # 5: constant
    ]
    sd = [0.005, 0.002, 0.005, 0.002, 0.0002, 0.0]
    ctx = context(tuning_net(body, tunings, sd), tmp_path, P2P)
    frame, _ = run_probe(
        "preferred-direction", ctx, response_noise=0.0, shuffles=200, conditions=("left",), **PD_TRIALS
    )
    at = lambda name, u: value(frame, f"{name}_initial", "left", unit=u)  # noqa: E731
    assert len(at("pd", 0)) >= 2  # starts
    for u in (0, 1, 3):
        gain, pd = tunings[u][:2]
        assert np.abs(stats.angle_diff(at("pd", u), pd)).max() < 1.0, u
        assert np.abs(at("b", u) / gain - 1).max() < 0.05, u
    expect = {0: (1, 1), 1: (1, 1), 2: (1, 0), 3: (1, 0), 4: (0, 0), 5: (0, 0)}  # unit: (tuned, cosine-tuned)
    for u, (tuned, cosine) in expect.items():
        assert np.all(at("tuned", u) == tuned) and np.all(at("cosine_tuned", u) == cosine), u
    assert at("cosine_share", 0).min() > 0.99 and at("cosine_share", 2).max() < 0.05
    assert np.abs(at("cosine_share", 3) - 0.2).max() < 0.02
    assert np.all(at("anova_p", 4) < ALPHA) and np.all(at("depth", 4) < 0.02)  # shallow: p alone would say tuned
    assert np.all(at("p", 2) > ALPHA)  # the cosine fit's own test misses a pure second harmonic
    assert value(frame, "tuned_fraction_initial", "left")[0] == pytest.approx(4 / 6)
    assert value(frame, "cosine_tuned_fraction_initial", "left")[0] == pytest.approx(2 / 6)
    assert value(frame, "declared", "depth")[0] == 0.02


def test_preferred_direction_false_positives_of_untuned_noisy_units(body, tmp_path):
    """1,000 flat units and 1,000 with a cosine of depth 2e-5, all deterministic, under the
    default declared trial noise: 'tuned' by p alone (depth 0) at rate α ± 0.02 — the
    shallow ones too, whose p sat at its floor when jitter was the only variability."""
    n = 1000

    def units(x: np.ndarray) -> np.ndarray:
        th, _ = movement_angle(body, x)
        faint = 0.5 + 1e-5 * np.cos(th - 1.0)
        return np.concatenate([np.full((len(x), n), 0.5), np.repeat(faint[:, None], n, 1)], 1)

    ctx = context(HandNet(8, units, 2 * n, to_goal), tmp_path, P2P)
    frame, _ = run_probe("preferred-direction", ctx, depth=0.0, shuffles=500, conditions=("left",), **PD_TRIALS)
    left = frame[frame["condition"] == "left"]
    for first in (0, n):  # flat, faint
        rows = left[left["unit"].between(first, first + n - 1)]
        of = lambda name: rows[rows["name"] == f"{name}_initial"]["value"].to_numpy()  # noqa: E731
        assert len(of("tuned")) >= 2 * n  # unit × start tests
        assert abs(of("tuned").mean() - ALPHA) < 0.02, first
        assert abs((of("p") < ALPHA).mean() - ALPHA) < 0.02, first  # the cosine fit's own p too
        assert (of("anova_p") <= 1 / 501 + 1e-12).mean() < 0.01, first  # not at the floor
    assert value(frame, "tuned_fraction_initial", "left")[0] == pytest.approx(of("tuned").mean(), abs=0.02)
    assert value(frame, "declared", "response_noise")[0] == 0.01


# ---------------------------------------------------------------------- bimanual


def test_bimanual_known_classes_and_guarded_weights(body, tmp_path):
    """Left-only, right-only, both, exclusively bilateral, barely-right (range 4e-5) and
    flat units with their own trial noise, under the default declared noise: classes
    exact; the barely-used hand's weight and the flat units' weights are undefined."""

    def direction(x: np.ndarray, hand: int) -> tuple[np.ndarray, np.ndarray]:
        tips = lambda q: body.forward(q)[:, 0 if hand == 0 else 5]  # noqa: E731
        d = tips(posture(x, 4)) - tips(posture(x))
        return np.arctan2(d[:, 1], d[:, 0]), np.linalg.norm(d, axis=1) > 1e-9

    def units(x: np.ndarray) -> np.ndarray:
        (al, ml), (ar, mr) = direction(x, 0), direction(x, 1)
        left = np.where(ml, 0.3 * np.cos(al), 0.0)
        right = np.where(mr, 0.3 * np.cos(ar - 1.0), 0.0)
        both_move = np.where(ml & mr, 0.3 * np.cos(al + ar), 0.0)
        barely = left + np.where(mr, 2e-5 * np.cos(ar), 0.0)
        return 0.5 + np.stack([left, right, left + right, both_move, barely, np.zeros(len(x))], -1)

    sd = np.array([0.005, 0.005, 0.005, 0.005, 1e-7, 0.005])
    ctx = context(HandNet(8, noisy(units, sd, 7), 6, to_goal), tmp_path, P2P)
    frame, _ = run_probe("bimanual", ctx, grid=2, directions=4, repeats=3, initial=1, steps=3, shuffles=200)
    classes = {int(u): c for u, c in frame[frame["name"] == "class"][["unit", "condition"]].to_numpy()}
    assert classes == {
        0: "left-only",
        1: "right-only",
        2: "both",
        3: "exclusively-bilateral",
        4: "left-only",
        5: "none",
    }
    depth = lambda c, u: value(frame, "depth", c, unit=u)[0]  # noqa: E731
    assert depth("right", 4) < 1e-4 and depth("left", 4) > 0.5  # the case: a range of 4e-5
    w = {name: np.array([value(frame, name, unit=u)[0] for u in range(6)]) for name in ("w_left", "w_right", "r2")}
    np.testing.assert_array_equal(np.isnan(w["w_left"]), [False, True, False, True, False, True])
    np.testing.assert_array_equal(np.isnan(w["w_right"]), [True, False, False, True, True, True])
    assert w["w_left"][[0, 2, 4]] == pytest.approx(1.0, abs=0.03)
    assert w["w_right"][[1, 2]] == pytest.approx(1.0, abs=0.03)
    assert np.all(w["r2"][[0, 1, 2, 4]] > 0.99)
    assert abs(w["r2"][3]) < 1e-6 and abs(w["r2"][5]) < 1e-6  # no unilateral response: intercept alone
    assert value(frame, "weights_undefined", "w_left")[0] == 3
    assert value(frame, "weights_undefined", "w_right")[0] == 4
    assert value(frame, "declared", "min_range")[0] == 0.02


# ---------------------------------------------------------------------- receptive field

SOMA = 36  # the dual task's somatotopic code: inputs 36…51, centres at s = 7·j/15


def test_receptive_field_of_a_unit_wired_to_one_sensor(tmp_path):
    """Under the default declared noise: a unit reading sensor 10 (s = 4.67, the right
    arm) has one significant patch there; a visual unit has no touch field; and 200
    deterministic units with a field of depth 2e-5 are not significant, nor is their p
    at its floor (as it was with jitter the only variability)."""
    task = registry().get("task", "dual").build({}, two_arm())
    n_faint = 200

    def units(x: np.ndarray) -> np.ndarray:
        sensor = x[:, SOMA + 10]
        wired = np.stack([0.2 + 0.6 * sensor, 0.2 + 0.6 * x[:, 9]], -1)
        return np.concatenate([wired, np.repeat(0.5 + 2e-5 * sensor[:, None], n_faint, 1)], -1)

    ctx = context(HandNet(task.n_inputs, units, 2 + n_faint, still), tmp_path, {"name": "dual"})
    frame, _ = run_probe("receptive-field", ctx, postures=2, arc=29, grid=4, repeats=3, shuffles=200, figures=False)
    at = lambda name, c, u: value(frame, name, c, unit=u)  # noqa: E731
    assert np.all(at("significant", "somatotopic", 0) == 1)
    assert np.all(at("patches", "somatotopic", 0) == 1) and np.all(at("bilateral", "somatotopic", 0) == 0)
    field = frame[(frame["name"] == "field") & (frame["unit"] == 0) & frame["condition"].str.startswith("somato")]
    arc = np.linspace(0, 7, 29)
    assert field["condition"].nunique() == 2  # postures
    for _, f in field.groupby("condition"):
        assert abs(arc[f.sort_values("step")["value"].to_numpy().argmax()] - 7 * 10 / 15) <= 0.25 + 1e-9
    assert np.all(at("significant", "somatotopic", 1) == 0) and np.all(at("significant", "visual-left", 1) == 1)
    p_faint = np.concatenate([at("p", "somatotopic", u) for u in range(2, 2 + n_faint)])
    assert abs((p_faint < ALPHA).mean() - ALPHA) < 0.03  # the noise decides
    assert (p_faint <= 1 / 201 + 1e-12).mean() < 0.02
    assert not any(at("significant", "somatotopic", u).any() for u in range(2, 2 + n_faint))
    assert np.all(at("depth", "somatotopic", 2) < 1e-4)
    assert value(frame, "declared", "response_noise")[0] == 0.01
