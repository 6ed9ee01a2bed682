"""The planar-chain bodies ``one-arm-planar`` and ``three-link-planar``: the contract,
known answers, the IK's redundancy rule, the certified continuous check against dense
sampling, the grids and the cache key."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pydantic
import pytest

from callosum.api import Body, TouchBody, check_component
from callosum.framework.plugins import registry
from callosum.plugins.planar_chain import kernels as K
from callosum.plugins.two_arm_planar import kernels as two_arm

NAMES = ("one-arm-planar", "three-link-planar")
S = np.sqrt(3) / 2


def body(name: str, **params):
    return registry().get("body", name).build(params)


@pytest.mark.parametrize("name", NAMES)
def test_contract(name):
    b = check_component("body", name)
    assert isinstance(b, Body) and not isinstance(b, TouchBody)
    assert [(e.name, e.joints, e.tip, e.limits) for e in b.effectors] == [
        ("arm", tuple(range(b.n_joints)), 0, (20.0, 180.0))
    ]


def test_forward_known_postures():
    one, three = body("one-arm-planar"), body("three-link-planar")
    assert one.n_joints == 2 and three.n_joints == 3
    assert one.segments == ((0, 1), (1, 2), (2, 3)) and three.segments == ((0, 1), (1, 2), (2, 3), (3, 4))
    up = one.forward(np.array([90.0, 180.0]))  # straight along +y: A, B, C, D
    np.testing.assert_allclose(up, [[0, 2], [0, 1], [0, 0], [1, 0]], atol=1e-12)
    bent = one.forward(np.array([[[90.0, 90.0]]]))  # batch shape kept; forearm along +x
    assert bent.shape == (1, 1, 4, 2)
    np.testing.assert_allclose(bent[0, 0], [[1, 1], [0, 1], [0, 0], [1, 0]], atol=1e-12)
    np.testing.assert_allclose(
        three.forward(np.array([90.0, 180.0, 180.0])), [[0, 3], [0, 2], [0, 1], [0, 0], [1, 0]], atol=1e-12
    )
    np.testing.assert_allclose(
        three.forward(np.array([90.0, 90.0, 120.0])), [[1.5, 1 - S], [1, 1], [0, 1], [0, 0], [1, 0]], atol=1e-12
    )


def test_clearance_and_classify_known_postures():
    one, three = body("one-arm-planar"), body("three-link-planar")
    q = np.array([[90, 90], [90, 45], [90, 30], [60, 60], [10, 90]], dtype=float)
    # forearm along y = 1; A at (√½, 1 − √½); A at (½, 1 − √¾); A on D; out of bounds
    np.testing.assert_allclose(one.clearance(q)[:4], [1.0, 1 - np.sqrt(0.5), 1 - S, 0.0], atol=1e-12)
    assert one.classify(q).tolist() == [0, 0, 1, 2, 3]
    q3 = np.array([[90, 90, 180], [90, 90, 120], [90, 90, 90]], dtype=float)
    # hand link: along y = 1; from (1, 1) down-right, D ½ from it; ending on D
    np.testing.assert_allclose(three.clearance(q3), [1.0, 0.5, 0.0], atol=1e-12)
    assert three.classify(q3).tolist() == [0, 0, 2]
    assert three.in_bounds(q3).all() and not three.in_bounds(np.array([90, 90, 181.0]))


def test_levers_bound_every_pair_distance():
    assert K.chain_pairs(2).tolist() == [two_arm.PAIRS[0].tolist()]  # AB–CD, the two-arm's left arm
    np.testing.assert_array_equal(K.chain_levers(2), two_arm.LEVERS[:1, :2])
    assert K.chain_pairs(3).tolist() == [[0, 1, 2, 3], [0, 1, 3, 4], [1, 2, 3, 4]]
    np.testing.assert_array_equal(K.chain_levers(3), [[0, 2, 1], [3, 2, 1], [2, 1, 0]])
    rng = np.random.default_rng(3)
    for links in (2, 3):
        pairs, levers = K.chain_pairs(links), K.chain_levers(links)
        pts, d0, d1 = np.empty((links + 2, 2)), np.empty(len(pairs)), np.empty(len(pairs))
        for q in rng.uniform(0, 360, size=(300, links)):
            K.pair_distances(q, 1.0, pairs, pts, d0)
            for k in range(links):
                moved = q.copy()
                moved[k] += 0.5
                K.pair_distances(moved, 1.0, pairs, pts, d1)
                assert (np.abs(d1 - d0) <= levers[:, k] * np.radians(0.5) + 1e-12).all()


def test_hand_ik_two_links_inverts_forward():
    b = body("one-arm-planar")
    q = np.random.default_rng(0).uniform(20, 180, size=(500, 2))
    tips = b.forward(q)[:, :1]
    q_ik, valid = b.hand_ik(tips)
    assert q_ik.shape == (500, 2) and valid.shape == (500, 1) and valid.all()
    np.testing.assert_allclose(q_ik, q, atol=1e-6)  # one posture per tip with the elbow ≤ 180°
    beyond, valid = b.hand_ik(np.array([[[0.0, 2.5]], [[-0.5, -0.5]]]))  # out of reach; shoulder out of bounds
    assert not valid.any() and np.isfinite(beyond).all()


def _three_link_candidates(tips, steps):
    """The redundancy rule's candidates (n, steps + 1, 3), from the two-link closed form
    (the one-arm body's hand_ik) at each wrist; and whether each is in reach."""
    one = body("one-arm-planar")
    rho = np.linalg.norm(tips, axis=-1)
    curl = np.degrees(np.arctan2(tips[:, 1], tips[:, 0]) - np.arccos(np.clip((rho - 1) / 2, -1, 1)))
    phi = np.concatenate([np.broadcast_to(np.arange(steps) * 360.0 / steps, (len(tips), steps)), curl[:, None]], 1)
    wrist = tips[:, None] - np.stack([np.cos(np.radians(phi)), np.sin(np.radians(phi))], -1)
    first, _ = one.hand_ik(wrist.reshape(-1, 1, 2))
    reach = np.linalg.norm(wrist, axis=-1) <= 2 + 1e-12
    first = first.reshape(len(tips), steps + 1, 2)
    last = 20 + (phi - (first[..., 0] + first[..., 1] - 180) + 180 - 20) % 360
    return np.concatenate([first, last[..., None]], -1), reach


def test_hand_ik_three_links_follows_its_redundancy_rule():
    b = body("three-link-planar")
    q = np.random.default_rng(1).uniform(20, 180, size=(400, 3))
    tips = b.forward(q)[:, 0]
    q_ik, valid = b.hand_ik(tips[:, None])
    assert q_ik.shape == (400, 3) and valid.shape == (400, 1)
    valid = valid[:, 0]
    assert valid.mean() > 0.99  # the rest: postures whose valid family is narrower than the 1° grid
    np.testing.assert_allclose(b.forward(q_ik[valid])[:, 0], tips[valid], atol=1e-6)
    assert b.in_bounds(q_ik[valid]).all()
    cand, reach = _three_link_candidates(tips, 360)
    ok = reach & b.in_bounds(cand)
    clear = np.where(ok, b.clearance(cand), -1.0)
    np.testing.assert_array_equal(valid, ok.any(axis=1))
    np.testing.assert_allclose(b.clearance(q_ik[valid]), clear[valid].max(axis=1), atol=1e-9)
    any_safe = (ok & (b.classify(cand) == 0)).any(axis=1)
    assert any_safe.sum() > 300 and (b.classify(q_ik[any_safe]) == 0).all()
    coarse = body("three-link-planar", ik_candidates=12).hand_ik(tips[:, None])
    assert coarse[1].sum() <= valid.sum()
    out_of_reach, none = b.hand_ik(np.array([[[0.0, 3.5]]]))
    assert not none.any()
    np.testing.assert_allclose(out_of_reach, [[90, 180, 180]], atol=1e-9)  # stretched toward it
    # near full reach the valid φ is narrower than the grid's step: the equal-bends candidate
    q_far, ok_far = b.hand_ik(np.array([[[0.0, 2.9999]]]))
    assert ok_far.all() and abs(b.forward(q_far)[0, 0, 1] - 2.9999) < 1e-9


def _dense_min(b, qa, qb, step=0.01):
    """Clearance along qa→qb sampled every ``step`` degrees (largest joint), and its minimum."""
    n = int(np.ceil(np.abs(qb - qa).max() / step)) + 1
    s = np.linspace(0, 1, n)[:, None]
    return b.clearance(qa + s * (qb - qa)).min()


@pytest.mark.parametrize("name", NAMES)
def test_polyline_check_agrees_with_dense_sampling(name):
    b = body(name)
    rng = np.random.default_rng(2)
    n = 80
    qa = rng.uniform(20, 180, size=(n, b.n_joints))
    qb = np.clip(qa + rng.uniform(-60, 60, size=qa.shape), 20, 180)
    min_c, hit, thick = b.polyline_check(np.stack([qa, qb], 1), np.full(n, 2))
    dense = np.array([_dense_min(b, a, c) for a, c in zip(qa, qb)])
    assert (hit >= 0).any() and (hit < 0).any() and (~thick).any()  # both outcomes exercised
    assert (hit[dense <= K.CONTACT_EPS] >= 0).all()  # no sampled contact is missed
    assert (dense[hit < 0] > 0).all()
    assert (dense[hit >= 0] < 1e-3).all()  # a reported contact is real (to the sampling's resolution)
    assert thick[dense < b.thickness].all() and (dense[thick] < b.thickness + 1e-3).all()
    assert (min_c >= dense - 1e-3).all()
    starts_in_contact = b.classify(qa) == 2
    assert (hit[starts_in_contact] == 0).all() and (hit[~starts_in_contact] != 0).all()
    np.testing.assert_array_equal(b.segment_clear(qa, qb), hit < 0)


@pytest.mark.parametrize("name", NAMES)
def test_polyline_check_finds_the_first_step_in_contact(name):
    b = body(name)
    rng = np.random.default_rng(4)
    n, T = 30, 5
    traj = np.full((n, T, b.n_joints), np.nan)
    lengths = rng.integers(2, T + 1, size=n)
    expected = np.full(n, -1)
    for i in range(n):
        walk = rng.uniform(20, 180, size=b.n_joints) + np.cumsum(rng.uniform(-40, 40, size=(lengths[i], b.n_joints)), 0)
        walk[0] = rng.uniform(20, 180, size=b.n_joints)
        traj[i, : lengths[i]] = np.clip(walk, 20, 180)
        if b.classify(traj[i, 0]) == 2:
            expected[i] = 0
            continue
        for t in range(lengths[i] - 1):
            if _dense_min(b, traj[i, t], traj[i, t + 1]) <= K.CONTACT_EPS:
                expected[i] = t + 1
                break
    _, hit, _ = b.polyline_check(traj, lengths)
    assert (expected >= 0).any() and (expected < 0).any()
    np.testing.assert_array_equal(hit, expected)


@pytest.mark.parametrize("name, resolution", [("one-arm-planar", 32), ("three-link-planar", 12)])
def test_grid_labels_match_classify_at_the_cell_centres(name, resolution):
    b = body(name)
    labels = b.grid_labels(resolution)
    assert labels.shape == (resolution,) * b.n_joints and labels.dtype == np.uint8
    centres = b.cell_centres(resolution)
    assert centres.shape == (resolution,) and 20 < centres[0] < centres[-1] < 180
    grid = np.stack(np.meshgrid(*[centres] * b.n_joints, indexing="ij"), -1)
    np.testing.assert_array_equal(labels, b.classify(grid))
    assert set(np.unique(labels)) == {0, 1, 2}
    bits = b.touch_bits(labels)
    assert bits.shape == (labels.size, 0) and bits.dtype == np.uint64


def test_params_hash_is_deterministic_and_names_the_body():
    one, three = body("one-arm-planar"), body("three-link-planar")
    assert one.params_hash() == body("one-arm-planar").params_hash()
    blob = json.dumps({"body": "one-arm-planar", **one.config.model_dump()}, sort_keys=True)
    assert one.params_hash() == hashlib.sha256(blob.encode()).hexdigest()[:16]
    assert len({one.params_hash(), three.params_hash(), body("one-arm-planar", thickness=0.2).params_hash()}) == 3
    assert body("three-link-planar", ik_candidates=720).params_hash() != three.params_hash()


def test_config_is_validated():
    with pytest.raises(pydantic.ValidationError, match="joint_min"):
        body("one-arm-planar", joint_min=100, joint_max=90)
    with pytest.raises(pydantic.ValidationError):
        body("one-arm-planar", links=3)  # the number of links is the body's, not a setting
    with pytest.raises(pydantic.ValidationError):
        body("one-arm-planar", ik_candidates=10)  # only the redundant arm has an IK grid
    assert body("three-link-planar", joint_min=0, joint_max=200).joint_limits == (0, 200)
