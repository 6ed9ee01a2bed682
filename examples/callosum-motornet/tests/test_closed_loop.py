"""The ``motornet-closed-loop-fixed-points`` probe on a closed loop whose answer is known.

A GRU with every weight and bias zero but its readout bias holds its state at 0 with
eigenvalue 1/2 on every unit (r = z = ½, the candidate tanh(0) = 0: h' = h/2) and
drives the muscles with one constant excitation. Its closed loop is then block
triangular: the fixed point is h = 0 with the arm where MotorNet, driven directly with
that excitation, comes to rest; ½ is an eigenvalue once per unit; and kicks away from it
come back. The arm's own eigenvalues are not compared: at rest MotorNet's step has a
kink (its one-sided Jacobians differ, shown below), so there is no one Jacobian to match.
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import torch

from callosum.api import RunShape
from callosum.plugins.probes import fixed_point_search as search
from callosum_motornet.arm26 import Arm26, Arm26Config
from callosum_motornet.arms import make_effector
from callosum_motornet.closed_loop import MuscleClosedLoop, MuscleLoop, MuscleLoopConfig, starts
from callosum_motornet.gru import MotorNetGRU
from callosum_motornet.reach import CentreOut, CentreOutConfig
from callosum_motornet.tuning import movement_targets

EXCITATION = np.array([0.36, 0.11, 0.22, 0.24, 0.35, 0.26])  # the arm comes to rest at (123°, 126°), inside its limits


@pytest.fixture(scope="module")
def loop() -> MuscleLoop:
    body = Arm26(Arm26Config())
    task = CentreOut(CentreOutConfig(), body)
    net = MotorNetGRU(task.n_inputs, body.n_controls, 6, 1.0)
    with torch.no_grad():
        for p in net.parameters():
            p.zero_()
        net.biases["out"].copy_(torch.from_numpy(np.log(EXCITATION / (1 - EXCITATION))))  # σ(b) = the excitation
    _, targets = movement_targets(body, task, np.ones((2, 1), dtype=bool), 2)
    return MuscleLoop(net, body, task, targets)


def test_the_joint_state_holds_motornets_whole_state(loop: MuscleLoop) -> None:
    start = np.array([[45.0, 90.0], [30.0, 60.0]])
    state = loop.body.initial_state(start)
    h, back = loop.split(torch.as_tensor(loop.start(start)))
    assert torch.equal(h, torch.zeros(2, 6, dtype=torch.float64))
    for key in ("joint", "muscle", "geometry", "cartesian", "fingertip"):
        assert torch.allclose(back[key], state[key].double(), rtol=1e-6, atol=1e-7), key


def arm_at_rest(
    body: Arm26, start: np.ndarray, u: torch.Tensor, steps: int = 4000, side: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Where MotorNet's own float64 integration under the constant excitation u (1, 6)
    comes to rest, and the Jacobian there of its step on its own state (the joint state
    and the 7 × 6 muscle state, in MotorNet's units; the geometry is the joint state's),
    by one-sided differences (``side`` +1 forward, −1 backward)."""
    eff = make_effector(body.config.timestep, body.config.damping).double()
    eff.reset(options={"batch_size": 1, "joint_state": torch.tensor(np.deg2rad(start), dtype=torch.float64)})
    for _ in range(steps):
        eff.step(u)

    def step(x: np.ndarray) -> np.ndarray:
        joint = torch.tensor(x[:4][None])
        cartesian = eff.joint2cartesian(joint_state=joint)
        eff.states = {
            "joint": joint,
            "muscle": torch.tensor(x[4:].reshape(1, 7, 6)),
            "geometry": eff.get_geometry(joint),
            "cartesian": cartesian,
            "fingertip": cartesian.chunk(2, dim=-1)[0],
        }
        eff.step(u)
        return np.concatenate([eff.states["joint"][0].numpy(), eff.states["muscle"][0].numpy().ravel()])

    x0 = np.concatenate([eff.states["joint"][0].numpy(), eff.states["muscle"][0].numpy().ravel()])
    eps = 1e-7 * np.maximum(1.0, np.abs(x0))
    jac = np.stack([side * (step(x0 + side * e) - step(x0)) / e.sum() for e in np.diag(eps)], 1)
    return np.rad2deg(x0[:2]), jac


def test_the_fixed_point_is_the_arm_at_rest_and_attracts(loop: MuscleLoop) -> None:
    start = np.tile([45.0, 90.0], (2, 1))
    orbits = loop.orbit(loop.start(start), 100)
    later = loop.orbit(orbits[-1], 900)[-1]
    index = np.repeat(np.arange(2), 8)
    z = starts(orbits, later, 8, np.random.default_rng(0)).reshape(-1, loop.size)
    found = search.find(search.torch_map(loop.step, index), z, index, MuscleLoopConfig(iterations=200))
    u = torch.sigmoid(loop.model.biases["out"].detach())[None]  # EXCITATION as the net's float32 bias gives it
    posture, _ = arm_at_rest(loop.body, start[:1], u)
    assert 10 < posture[0] < 125 and 10 < posture[1] < 145  # inside the limits
    for p, points in enumerate(found):  # the two targets: the input changes, the output does not
        assert list(points["class"]) == [0]  # one point, stable
        assert np.abs(points["x"][0, : loop.n_state]).max() < 1e-12  # the network state at 0
        assert np.abs(loop.posture(points["x"])[0] - posture).max() < 1e-6  # where MotorNet's arm rests
        assert points["residual"][0] < 1e-11
        assert np.sum(np.isclose(points["eigenvalues"][0], 0.5, atol=1e-9)) >= 6  # ½ once per unit at least
        assert loop.returns(np.array([p]), points["x"], 4, 1e-4, 1000, np.random.default_rng(1))[0] == 1.0


def test_motornets_muscle_has_a_kink_at_rest(loop: MuscleLoop) -> None:
    """Why the probe kicks its points: at the arm's rest the one-sided Jacobians of
    MotorNet's own step differ (the force–velocity curve's two branches meet at v = 0)."""
    u = torch.sigmoid(loop.model.biases["out"].detach())[None]
    _, forward = arm_at_rest(loop.body, np.array([[45.0, 90.0]]), u, side=1)
    _, backward = arm_at_rest(loop.body, np.array([[45.0, 90.0]]), u, side=-1)
    assert np.abs(forward - backward).max() > 1.0  # not float noise: a different slope
    for jac in (forward, backward):
        assert np.abs(np.linalg.eigvals(jac)).max() < 1  # stable on either side


def test_the_probe_needs_a_recurrent_net_on_centre_out(loop: MuscleLoop) -> None:
    probe = MuscleClosedLoop(MuscleLoopConfig())
    assert probe.unfit(RunShape(loop.task, loop.model, loop.body)) is None
    reach = copy.copy(loop.task)
    reach.__class__ = type("Reach", (), {})
    assert "motornet-centre-out" in str(probe.unfit(RunShape(reach, loop.model, loop.body)))


def test_the_probe_finds_the_rest_the_movement_settles_at(loop: MuscleLoop, tmp_path: Path) -> None:
    from callosum.framework.configs import RolloutConfig
    from callosum.framework.probes import ProbeContext

    net = copy.deepcopy(loop.model).float()
    ctx = ProbeContext(
        None, loop.body, loop.task, net, RolloutConfig(max_steps=100), 0, tmp_path, np.random.default_rng(0)
    )  # type: ignore[arg-type]
    result = MuscleClosedLoop(MuscleLoopConfig(directions=2, inits=8, iterations=100)).run(ctx)
    cols = result.rows.columns()
    mine = (cols["condition"] == "arm") & (cols["step"] == -1)
    per_cue = dict(zip(cols["name"][mine], cols["value"][mine]))
    assert per_cue["stable_per_problem"] == 1.0
    assert per_cue["share_ends_at_stable"] == 0.0  # 100 steps in, the arm is still on its way (|λ| ≈ 0.99)
    assert per_cue["share_settles_at_stable"] == 1.0  # run on, it comes to rest there
    saved = np.load(tmp_path / "closed_loop_fixed_points.npz")
    assert saved["z"].shape == (2, loop.size) and list(saved["returns"]) == [1.0, 1.0]
