"""The fixed-points probe on recurrent nets whose fixed points are known in closed form
(or by a scalar root solve to machine precision)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from callosum.framework.plugins import registry
from callosum.framework.probes import RunShape
from callosum.plugins.architectures.recurrent import RecurrentBuilder, RecurrentConfig
from callosum.plugins.probes import fixed_points as fp
from test_probes import P2P, context, run_probe


def low_root() -> float:
    """The root of σ(8h − 4) = h below ½, by bisection to machine precision."""
    a, b = 1e-6, 0.4  # σ(8a − 4) > a, σ(8b − 4) < b
    for _ in range(200):
        mid = 0.5 * (a + b)
        a, b = (mid, b) if fp.sigmoid(8 * mid - 4) > mid else (a, mid)
    return 0.5 * (a + b)


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def wired(task, w: np.ndarray, bias: np.ndarray):
    """A recurrent net with recurrence ``w`` and hidden bias ``bias``, nothing else wired."""
    net = RecurrentBuilder(RecurrentConfig(hidden=len(bias))).build(task.n_inputs, 4, task, 1.0)
    with torch.no_grad():
        for p in net.parameters():
            p.zero_()
        net.block("hidden", "hidden").weight.copy_(torch.as_tensor(w, dtype=torch.float32))
        net.biases["hidden"].copy_(torch.as_tensor(bias, dtype=torch.float32))
    return net


def probe(task, tmp_path, net, **params):
    """The probe held at the withheld input of one problem (the recurrent net settles 3 steps)."""
    ctx = context(net, tmp_path, P2P, settle=3, max_steps=5)
    frame, artifacts = run_probe("fixed-points", ctx, inputs=("withheld",), problems=1, **params)
    return frame, dict(artifacts)


def rows(frame, name, condition="withheld"):
    return frame[(frame["name"] == name) & (frame["condition"] == condition)]["value"].to_numpy()


def stored_points(artifacts) -> dict[str, np.ndarray]:
    with np.load(artifacts["fixed_points"]) as z:
        return {k: z[k] for k in z.files}


def test_two_units_with_strong_self_excitation(task, tmp_path):
    """h_i = σ(4h₁ + 4h₂ − 4): both units always equal, so the fixed points lie on the
    diagonal, h = σ(8h − 4): h = ½ (eigenvalues 2 and 0: a saddle) and h* and 1 − h*
    (stable), h* the root of σ(8h − 4) − h below ½."""
    net = wired(task, np.full((2, 2), 4.0), np.full(2, -4.0))
    frame, artifacts = probe(task, tmp_path, net, inits=64)
    assert [rows(frame, f"n_{c}")[0] for c in fp.CLASSES] == [2, 1, 0]
    low = low_root()
    known = np.array([[low, low], [0.5, 0.5], [1 - low, 1 - low]])
    got = stored_points(artifacts)
    assert len(got["h"]) == 3
    for point in known:
        assert np.min(np.abs(got["h"] - point).max(1)) < 1e-8
    assert np.all(got["residual"] < 1e-12)
    assert np.isfinite(rows(frame, "max_radius")).all()
    assert rows(frame, "max_radius")[0] == pytest.approx(2.0, abs=1e-6)  # the saddle's unstable eigenvalue


def test_a_contraction_has_exactly_one_fixed_point(task, tmp_path):
    """‖W‖₂ < 4 and σ' ≤ ¼ make h ↦ F(h) a contraction: one fixed point, stable, where
    iterating the map ends."""
    rng = np.random.default_rng(3)
    w = rng.normal(size=(12, 12))
    w *= 3.6 / np.linalg.norm(w, 2)
    bias = rng.normal(size=12)
    net = wired(task, w, bias)
    frame, artifacts = probe(task, tmp_path, net, inits=128)
    assert [rows(frame, f"n_{c}")[0] for c in fp.CLASSES] == [1, 0, 0]
    h = np.full(12, 0.5)
    for _ in range(2000):
        h = fp.sigmoid(bias.astype(np.float32).astype(np.float64) + w.astype(np.float32).astype(np.float64) @ h)
    assert np.abs(stored_points(artifacts)["h"][0] - h).max() < 1e-10


def test_three_bit_flip_flop_has_eight_stable_states(task, tmp_path):
    """Three uncoupled bistable units (h ↦ σ(8h − 4) each, the hand-wired 3-bit flip-flop
    at rest): 2³ = 8 stable states, 12 saddles with one unstable direction, 6 with two,
    and one unstable point — 27 points, each counted once."""
    net = wired(task, 8 * np.eye(3), np.full(3, -4.0))
    frame, artifacts = probe(task, tmp_path, net, inits=512, iterations=1500, lr=0.05)
    assert [rows(frame, f"n_{c}")[0] for c in fp.CLASSES] == [8, 18, 1]
    got = stored_points(artifacts)
    low = low_root()
    stable = got["h"][got["class"] == 0]
    corners = np.array(np.meshgrid(*[[low, 1 - low]] * 3)).reshape(3, -1).T
    assert np.abs(np.sort(stable, 0) - np.sort(corners, 0)).max() < 1e-8


def test_copies_of_one_point_merge_and_slow_points_are_dropped():
    """Points 1e-4 apart around one fixed point merge after the polish; a start far from
    any fixed point on a slow manifold does not survive it."""
    w, drive = np.full((2, 2), 4.0), np.full((5, 2), -4.0)
    low = low_root()
    starts = np.array([[low, low]]) + np.array([[0, 0], [1e-4, 0], [0, -2e-4], [3e-3, 1e-3], [-2e-3, 0]])
    h, size = fp.newton_polish(drive, w, starts, 60, 1e-12)
    assert np.all(size < 1e-12)
    keep = fp.merge(h, fp.error_bounds(drive, w, h), 10.0)
    assert len(keep) == 1 and np.abs(h[keep[0]] - low).max() < 1e-12


def test_unfit_names_the_missing_member(task):
    class NoMatrices:
        recurrent = True

    reason = registry().get("probe", "fixed-points").build({}).unfit(RunShape(task, NoMatrices()))
    assert "matrices()" in reason and "w_rec" in reason


TINY = """\
name = "fixed-points-check"

[defaults]
body = { name = "two-arm-planar" }
planner = { name = "nf1" }
task = { name = "visual-target" }
architecture = { name = "fully-segregated", hidden = 6 }
training = { trajectories = 60, target = "delta", epochs = 1, patience = 1, sequence = { batch = 16, settle = 3 } }
evaluation = { n = 20, record = 0 }

[[runs]]
label = "vt"
probes = [{ name = "fixed-points", problems = 2, inits = 32, iterations = 800 }]
"""


def test_exhaustive_check_agrees_on_a_trained_run(run_study):
    """bench/fixed_points_check.py (an independent float64 search) agrees with the probe."""
    import subprocess
    import sys
    from pathlib import Path

    url = run_study("fixed-points-check", TINY)
    script = Path(__file__).parents[1] / "bench" / "fixed_points_check.py"
    done = subprocess.run(
        [sys.executable, str(script), "--study", "fixed-points-check", "--label", "vt", "--db", url]
        + ["--forward", "100", "--newton", "100"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert done.stdout.strip().splitlines()[-1] == "AGREE 6/6 inputs"
