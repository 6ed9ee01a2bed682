"""jPCA (plugins/probes/jpca_fit.py) on synthetic dynamics whose answer is known, and the
``jpca`` probe on a hand-built rotating network and end to end on a tiny trained run."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from callosum.framework.learn.networks import Network
from callosum.framework.probes.record import Record
from callosum.plugins.probes import jpca as probe
from callosum.plugins.probes.jpca_fit import basis, constrained_fit, jpca, prepare
from test_probes import P2P, context, run_probe, value

pytestmark = pytest.mark.usefixtures("one_torch_thread")

FREQUENCIES = (0.05, 0.03, 0.015)  # cycles per step of the three planes, fastest first


def rotation(f: float) -> np.ndarray:
    a = 2 * np.pi * f
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


def block_diagonal(*blocks: np.ndarray) -> np.ndarray:
    n = sum(len(b) for b in blocks)
    out, i = np.zeros((n, n)), 0
    for b in blocks:
        out[i : i + len(b), i : i + len(b)] = b
        i += len(b)
    return out


def simulate(a: np.ndarray, rng: np.random.Generator, conditions: int = 12, steps: int = 30, units: int = 20):
    """Trajectories (condition, time, unit) of z[t+1] = A z[t] from random starts, embedded
    in ``units`` dimensions by a random orthonormal map Q (unit × dim); and Q."""
    z = [rng.normal(size=(conditions, len(a)))]
    for _ in range(steps - 1):
        z.append(z[-1] @ a.T)
    q, _ = np.linalg.qr(rng.normal(size=(units, len(a))))
    return np.stack(z, 1) @ q.T, q


def plane_angle(true: np.ndarray, found: np.ndarray) -> float:
    """The largest principal angle (degrees) between two planes (unit × 2 bases)."""
    cos = np.linalg.svd(np.linalg.qr(true)[0].T @ found, compute_uv=False).min()
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


@pytest.fixture(scope="module")
def rotating():
    return simulate(block_diagonal(*(rotation(f) for f in FREQUENCIES)), np.random.default_rng(0))


def test_rotational_dynamics_recover_plane_frequency_and_full_fit(rotating):
    x, q = rotating
    fit = jpca(x)
    assert fit.k == 6
    assert fit.r2_full == pytest.approx(1.0, abs=1e-9) and fit.r2_skew == pytest.approx(1.0, abs=1e-9)
    assert fit.ratio == pytest.approx(1.0, abs=1e-9) and fit.r2_plane == pytest.approx(1.0, abs=1e-9)
    assert fit.r2_sym < 0.1  # a rotation has no symmetric (expanding or decaying) fit
    assert fit.frequency == pytest.approx(FREQUENCIES[0], rel=1e-9)
    assert np.allclose(fit.frequencies, FREQUENCIES, rtol=1e-9)
    assert fit.period == pytest.approx(1 / FREQUENCIES[0], rel=1e-9)
    assert plane_angle(q[:, :2], fit.plane) < 1e-5
    assert np.allclose(fit.plane.T @ fit.plane, np.eye(2), atol=1e-12)
    assert fit.pca_variance == pytest.approx(1.0, abs=1e-9)
    fastest = x @ q[:, :2]  # the fastest plane's share of the data's variance
    centred = fastest - fastest.mean(0)
    assert fit.plane_variance == pytest.approx((centred**2).sum() / ((x - x.mean(0)) ** 2).sum(), rel=1e-9)
    # the basis is oriented so that every trajectory turns counter-clockwise, jPC1 → jPC2
    p = fit.projection
    turn = p[:, :-1, 0] * p[:, 1:, 1] - p[:, :-1, 1] * p[:, 1:, 0]
    assert (turn > 0).all()
    # M_skew is the exact Cayley transform of the rotation: 2 (R − I)(R + I)⁻¹ in the plane
    r = rotation(FREQUENCIES[0])
    cayley = 2 * np.arctan(np.abs(np.linalg.eigvals(fit.m_skew).imag).max() / 2)
    assert cayley == pytest.approx(np.angle(np.linalg.eigvals(r)).max(), rel=1e-9)


def test_skew_fit_is_the_constrained_solve_not_the_skew_part():
    """On data where the two differ, the constrained M beats the skew part of the
    unconstrained M, and no skew matrix nearby does better."""
    rng = np.random.default_rng(3)
    z = rng.normal(size=(200, 4)) * np.array([3.0, 1.0, 0.5, 0.2])  # an anisotropic Gram
    dz = z @ rng.normal(size=(4, 4))
    skew = constrained_fit(z, dz, "skew")
    full, *_ = np.linalg.lstsq(z, dz, rcond=None)
    part = (full - full.T) / 2
    assert np.allclose(skew, -skew.T) and not np.allclose(skew, part, atol=1e-3)
    sse = lambda m: ((dz - z @ m) ** 2).sum()  # noqa: E731
    assert sse(skew) < sse(part)
    for b in basis(4, "skew"):
        assert sse(skew) <= min(sse(skew + 1e-3 * b), sse(skew - 1e-3 * b))
    sym = constrained_fit(z, dz, "sym")
    assert np.allclose(sym, sym.T) and sse(sym) <= sse(sym + 1e-3 * basis(4, "sym")[1])


def test_symmetric_dynamics_leave_the_skew_fit_little():
    """Pure decay and expansion (a symmetric A): the symmetric fit explains all of dX,
    the skew fit little (declared bound: under 0.1 of it)."""
    rng = np.random.default_rng(1)
    turn, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    a = turn @ np.diag([0.90, 0.93, 0.96, 0.98, 1.02, 1.04]) @ turn.T
    fit = jpca(simulate(a, rng)[0])
    assert fit.r2_full == pytest.approx(1.0, abs=1e-9) and fit.r2_sym == pytest.approx(1.0, abs=1e-9)
    assert fit.r2_skew < 0.1 and fit.ratio < 0.1


def test_noise_within_the_declared_bound(rotating):
    """Independent noise of sd 10 % of the data's on every sample: the plane within 3°,
    the frequency within 2 %, R²_skew / R²_full above 0.99, R²_full above 0.8."""
    x, q = rotating
    noisy = x + np.random.default_rng(2).normal(size=x.shape) * 0.1 * x.std()
    fit = jpca(noisy)
    assert plane_angle(q[:, :2], fit.plane) < 3.0
    assert fit.frequency == pytest.approx(FREQUENCIES[0], rel=0.02)
    assert fit.ratio > 0.99 and fit.r2_full > 0.8


def test_centring_removes_a_condition_independent_signal(rotating):
    x, _ = rotating
    common = np.linspace(0, 5, x.shape[1])[None, :, None] * np.random.default_rng(4).normal(size=x.shape[2])
    a, b = jpca(x), jpca(x + common)
    assert b.r2_skew == pytest.approx(a.r2_skew, abs=1e-9) and b.frequency == pytest.approx(a.frequency, rel=1e-9)
    assert jpca(x + common, centre=False).ratio < 0.9  # the ramp is not a rotation


def test_soft_normalisation_divides_by_range_plus_soft():
    x = np.zeros((2, 3, 2))
    x[0, :, 0], x[1, :, 0] = [0.0, 1.0, 2.0], [0.0, 0.0, 0.0]  # unit 0: range 2
    x[:, :, 1] = 0.5  # unit 1: range 0
    out = prepare(x, soft=0.5, centre=False)
    assert np.allclose(out[..., 0], x[..., 0] / 2.5) and np.allclose(out[..., 1], 0.5 / 0.5)
    assert np.allclose(prepare(x, centre=True).mean(0), 0.0)
    with pytest.raises(ValueError, match="2 conditions"):
        jpca(x[:1])


def test_rank_limits_k(rotating):
    """Data of rank 2: k = 2 whatever is asked (no fit to rounding noise)."""
    x, q = rotating
    flat = x @ q[:, :2] @ q[:, :2].T
    fit = jpca(flat.astype(np.float32), k=6)
    assert fit.k == 2 and fit.frequency == pytest.approx(FREQUENCIES[0], rel=1e-4)


# ---------------------------------------------------------------------- the probe


OMEGA = 0.04  # cycles per step of the hand-built net's rotation


class RotatingNet(Network):
    """Posture-to-posture (inputs: current and goal joint codes): the arm steps toward its
    goal, after a wait of ``delay`` steps at a tenth of the speed (the delay and a phase
    read from the goal at the first step, so both differ by reach); its 6 hidden units
    rotate at OMEGA cycles per step in one fixed plane from movement onset on."""

    def __init__(self, n_inputs: int) -> None:
        super().__init__({"input": n_inputs, "h": 6, "out": 4}, [("input", "h"), ("h", "out")], 1.0)
        self.plane = torch.linalg.qr(torch.randn(6, 2, generator=torch.Generator().manual_seed(5)))[0].float()

    def initial_state(self, batch: int) -> torch.Tensor:
        return torch.zeros(batch, 3)  # step, phase, delay

    def step(self, x: torch.Tensor, state: torch.Tensor):
        t, phase, delay = state.unbind(-1)
        to_goal = (x[:, 4:8] - x[:, :4]) * 80.0
        first = t == 0
        angle = torch.atan2(to_goal[:, 1] + to_goal[:, 3], to_goal[:, 0] + to_goal[:, 2])
        phase = torch.where(first, angle, phase)
        delay = torch.where(first, torch.floor(2.0 * (1.0 + torch.cos(angle))), delay)
        speed = torch.where(t < delay, 0.1, 1.0)[:, None]
        size = to_goal.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        out = to_goal / size * torch.minimum(size, speed)
        s = (t - delay).clamp_min(0.0)
        a = 2 * torch.pi * OMEGA * s + phase
        h = 0.5 + 0.2 * torch.stack([torch.cos(a), torch.sin(a)], -1) @ self.plane.T
        return out, torch.stack([t + 1, phase, delay], -1), {"h": h}


def test_probe_on_a_rotating_net_finds_its_rotation(task, tmp_path):
    """Aligned on movement onset (each reach's own), the hidden trajectories are one pure
    rotation: R²_skew = R²_full = 1, the frequency OMEGA, k = 2 (the data's rank)."""
    ctx = context(RotatingNet(task.n_inputs), tmp_path, P2P, max_steps=120)
    frame, artifacts = run_probe("jpca", ctx, length=12, soft=None, steps=120)
    for arm in ("left", "right"):
        assert value(frame, "conditions", arm)[0] >= 3
        assert value(frame, "unmoved", arm)[0] == 0
        assert value(frame, "padded_after", arm)[0] == 0 and value(frame, "padded_before", arm)[0] == 0
        assert value(frame, "onset_step", arm)[0] > 0.5  # the waits were seen
        assert value(frame, "k", arm, layer="h")[0] == 2
        assert value(frame, "r2_skew", arm, layer="h")[0] == pytest.approx(1.0, abs=1e-5)
        assert value(frame, "ratio", arm, layer="h")[0] == pytest.approx(1.0, abs=1e-5)
        assert value(frame, "frequency", arm, layer="h")[0] == pytest.approx(OMEGA, rel=1e-3)
        assert len(value(frame, "jpc1", arm)) == 6
    assert value(frame, "declared", "length")[0] == 12 and np.isnan(value(frame, "declared", "soft")[0])
    assert {name for name, _ in artifacts} == {"jpca_left", "jpca_right"}
    # aligned on target onset instead (onset_fraction tiny: the first slow step), the waits break it
    frame, _ = run_probe("jpca", ctx, length=12, soft=None, steps=120, onset_fraction=1e-6, figures=False)
    assert value(frame, "onset_step", "left")[0] == 0
    assert value(frame, "r2_full", "left", layer="h")[0] < 0.99


def test_movement_onset_and_padding():
    tips = np.zeros((2, 6, 2))
    tips[0, :, 0] = [0, 0, 0.1, 0.6, 1.6, np.nan]  # speeds 0, 0.1, 0.5, 1.0
    tips[1] = np.nan
    tips[1, 0] = 0.0
    onset = probe.movement_onset(tips, np.array([5, 1]), 0.2)
    assert onset.tolist() == [2, -1]
    act = np.arange(10, dtype=float)[None, :, None]  # time index as activity
    window, early, late = probe.aligned(act, 2, np.array([1]), np.array([5]), 4, 8)
    assert window[0, :, 0].tolist() == [0, 0, 1, 2, 3, 4, 5, 5] and early[0] == 1 and late[0] == 1


TINY = """\
name = "jpca-smoke"
seed = 3

[defaults]
body = { name = "two-arm-planar" }
task = { name = "posture-to-posture" }
planner = { name = "nf1" }
architecture = { name = "feedforward" }
training = { trajectories = 150, epochs = 2, patience = 2 }
evaluation = { n = 20 }
probes = [{ name = "jpca", directions = 6, length = 8 }]

[[runs]]
label = "ff"
"""


def test_probe_end_to_end_matches_its_record(run_study):
    """A tiny trained feedforward run through the real pipeline: the rows are jPCA of
    the record file's trajectories, recomputed here from it."""
    from callosum.framework.probes import store
    from callosum.framework.probes.record import tips_of
    from callosum.framework.store import results
    from callosum.framework.store.db import connect
    from callosum.plugins.two_arm_planar.body import TwoArmPlanar, TwoArmPlanarConfig

    url = run_study("jpca_smoke", TINY)
    frame = results.probes("jpca-smoke", probe="jpca", db=url)
    assert set(frame.layer[frame.name == "r2_skew"]) == {"h1", "h2", ""}
    engine = connect(url)
    runs = store.probe_runs(engine, [frame.run.iloc[0]])
    paths = [p for key in runs.probe_key for name, p, _ in store.artifacts(engine, frame.run.iloc[0], key)]
    rec = Record.load(next(p for p in paths if p.suffix == ".npz"))
    names = ["left", "right"]
    arm = np.array([names.index(c.split(":")[0]) for c in rec.condition])
    cond = np.array([int(c.split(":")[1]) for c in rec.condition])
    all_tips = tips_of(TwoArmPlanar(TwoArmPlanarConfig()), rec.postures)  # the run's body
    moved = probe.movement_onset(all_tips[np.arange(len(arm)), :, arm], rec.lengths, 0.2)
    last = rec.onset + np.maximum(rec.lengths - 1, 1) - 1
    for a, side in enumerate(names):
        mine = (arm == a) & (moved >= 0)
        window, _, _ = probe.aligned(rec.activity.astype(float)[mine], rec.onset, moved[mine], last[mine], 0, 8)
        x = np.stack([window[cond[mine] == c].mean(0) for c in np.unique(cond[mine])])
        for layer in ("h1", "h2", ""):
            cols = rec.units.layer == layer if layer else np.ones(len(rec.units), dtype=bool)
            fit = jpca(x[..., cols], 6, 0.1, True)
            for name in ("r2_full", "r2_skew", "r2_sym", "frequency", "plane_variance"):
                assert value(frame, name, side, layer=layer)[0] == pytest.approx(getattr(fit, name), rel=1e-6, abs=1e-9)
            assert 0 <= fit.r2_skew <= fit.r2_full <= 1 and 0 <= fit.r2_sym <= fit.r2_full
    # the comparison report reads the same rows (the probe config is done: not rerun)
    from typer.testing import CliRunner

    from callosum.framework.cli import app

    same = ["--set", "directions=6", "--set", "length=8"]  # the study's config
    done = CliRunner().invoke(app, ["report", "jpca", "--nets", "jpca-smoke:ff", *same, "--db", url])
    assert done.exit_code == 0, done.output
    lines = [line for line in done.output.splitlines() if line.startswith("| ff | feedforward |")]
    assert len(lines) == 6  # two arms × h1, h2, all
    left_h1 = next(line for line in lines if "| left | h1 |" in line).split(" | ")
    assert float(left_h1[8]) == pytest.approx(value(frame, "r2_skew", "left", layer="h1")[0], abs=5e-4)
    assert "already done" in done.output, done.output
