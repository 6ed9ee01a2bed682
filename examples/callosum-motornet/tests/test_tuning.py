"""The ``motornet-tuning`` probe: the cosine fit recovers a known preferred direction and
R², the spread statistics of PDs, and the movements it drives (activity and each hand's
distance from its aim, cue by cue)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from callosum.api import RunShape, check_component
from callosum.framework.plugins import registry
from callosum_motornet.bimanual import BimanualArm26, BimanualConfig
from callosum_motornet.reach import CentreOut, CentreOutConfig
from callosum_motornet.tuning import Tuning, TuningConfig, cosine_fit, cues, spread


def test_the_cosine_fit_recovers_direction_depth_and_r2() -> None:
    theta = 2 * np.pi * np.arange(16) / 16
    pure = 0.4 + 0.2 * np.cos(theta - np.deg2rad(250.0))
    noisy = pure + np.random.default_rng(0).normal(0, 0.05, 16)
    flat = np.full(16, 0.3)
    pd, depth, r2 = cosine_fit(theta, np.stack([pure, noisy, flat], axis=1))
    assert pd[0] == pytest.approx(250.0) and depth[0] == pytest.approx(0.2) and r2[0] == pytest.approx(1.0)
    assert abs(pd[1] - 250.0) < 20 and 0.5 < r2[1] < 0.99
    assert np.isnan(r2[2])  # a constant unit has no tuning to explain


def test_spread_of_even_clustered_and_bimodal_directions() -> None:
    even = spread(np.arange(8) * 45.0 + 10.0)
    assert even["resultant"] == pytest.approx(0.0, abs=1e-12) and even["bimodal"] == pytest.approx(0.0, abs=1e-12)
    assert even["gap"] == pytest.approx(45.0) and list(even["octants"]) == [1] * 8
    one = spread(np.array([80.0, 90.0, 100.0]))
    assert one["resultant"] > 0.98 and one["gap"] == pytest.approx(340.0) and list(one["octants"][1:3]) == [1, 2]
    axis = spread(np.array([120.0, 130.0, 300.0, 310.0]))  # two opposite clusters: an axis at 125°
    assert axis["resultant"] < 0.05 and axis["bimodal"] > 0.95 and axis["axis"] == pytest.approx(125.0)


def test_the_probe_fits_centre_out_only_and_checks_its_lesion() -> None:
    check_component("probe", "motornet-tuning", body="motornet-bimanual-arm26")
    body = BimanualArm26(BimanualConfig())
    task = CentreOut(CentreOutConfig(), body)
    net = registry().get("architecture", "fully-segregated").build().build(task.n_inputs, 12, task, 1.0)
    assert Tuning(TuningConfig()).unfit(RunShape(task, net, body)) is None
    assert "no block" in str(Tuning(TuningConfig(lesion=("left->right+nope",))).unfit(RunShape(task, net, body)))
    reach = registry().get("task", "motornet-reach").build(None, body)
    assert "motornet-centre-out" in str(Tuning(TuningConfig()).unfit(RunShape(reach, net, body)))


def test_movements_hold_the_uncued_hand_and_reach_with_the_cued() -> None:
    body = BimanualArm26(BimanualConfig())
    task = CentreOut(CentreOutConfig(), body)
    torch.manual_seed(0)
    net = registry().get("architecture", "partially-segregated").build().build(task.n_inputs, 12, task, 1.0)
    probe = Tuning(TuningConfig(directions=4, steps=5))
    assert list(cues(body)) == ["left", "right", "both"]
    moved = probe.movements(net, body, task, np.array([True, False]))
    assert moved["activity"].shape == (5, 4, 32) and moved["distance"].shape == (5, 4, 2)
    assert np.allclose(moved["distance"][0, :, 0], 0.1, atol=0.02)  # the cued hand starts 10 cm from its target
    assert (moved["distance"][0, :, 1] < 0.02).all()  # the uncued hand's aim is where it is


def test_the_circular_correlation_of_the_reports_two_arms_table() -> None:
    from callosum_motornet.report import circular_r

    a = np.deg2rad(np.array([10.0, 80.0, 150.0, 200.0, 290.0, 330.0]))
    assert circular_r(a, a + 0.7) == pytest.approx(1.0)  # a rotation keeps the order
    assert circular_r(a, -a) == pytest.approx(-1.0)  # a mirror reverses it
    assert np.isnan(circular_r(a[:2], a[:2]))
