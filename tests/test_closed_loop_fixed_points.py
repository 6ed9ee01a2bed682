"""The fixed-point finder (plugins/probes/fixed_point_search.py) and the closed-loop
fixed points probe on systems whose answer is known: a 3-bit flip-flop RNN trained
here (8 stable states, FixedPointFinder's standard example), a linear network and body
whose closed loop has eigenvalues chosen in advance, and a recurrent run trained
through the real pipeline, whose stable fixed points the real rollout must leave where
they are."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from callosum.framework.configs import RolloutConfig
from callosum.framework.learn.networks import Network
from callosum.framework.plugins import registry
from callosum.framework.probes import RunShape
from callosum.plugins.architectures.feedforward import FeedForwardBuilder, FeedForwardConfig
from callosum.plugins.architectures.recurrent import RecurrentBuilder, RecurrentConfig
from callosum.plugins.probes import fixed_point_search as fps
from callosum.plugins.probes.closed_loop import ClosedLoop
import test_probes_known_fixed_points as known
from test_probes import context, run_probe, value

pytestmark = pytest.mark.usefixtures("one_torch_thread")


# ---------------------------------------------------------------------- 3-bit flip-flop


def flip_flop_batch(gen: torch.Generator, batch: int, steps: int, p: float = 0.06) -> tuple[torch.Tensor, torch.Tensor]:
    """Inputs (batch, steps, 3) of ±1 pulses (every bit pulsed at step 0, later ones with
    probability p a step) and targets: each bit the sign of its last pulse."""
    pulse = torch.rand(batch, steps, 3, generator=gen) < p
    pulse[:, 0] = True
    sign = torch.where(torch.rand(batch, steps, 3, generator=gen) < 0.5, -1.0, 1.0)
    x = pulse * sign
    last = torch.zeros(batch, 3)
    held = []
    for t in range(steps):
        last = torch.where(pulse[:, t], sign[:, t], last)
        held.append(last)
    return x, torch.stack(held, 1)


def trained_flip_flop(units: int = 24) -> tuple[torch.nn.RNN, torch.nn.Linear, torch.Tensor]:
    """A tanh RNN trained (fixed seed) to hold the last pulse's sign on each of 3 bits;
    returns it, its readout and hidden states visited on fresh trials."""
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(1)
    rnn, read = torch.nn.RNN(3, units, batch_first=True), torch.nn.Linear(units, 3)
    opt = torch.optim.Adam([*rnn.parameters(), *read.parameters()], lr=0.01)
    for _ in range(400):
        x, y = flip_flop_batch(gen, 64, 32)
        h, _ = rnn(x)
        loss = ((read(h) - y) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        x, y = flip_flop_batch(gen, 256, 32)
        h, _ = rnn(x)
        assert ((read(h) - y) ** 2).mean() < 0.02, "the flip-flop did not learn"
    return rnn, read, h.reshape(-1, units)


def test_trained_three_bit_flip_flop_has_eight_stable_fixed_points():
    """At zero input the trained flip-flop's 8 memories are its stable fixed points (one
    per sign pattern of the readout), polished to q < 1e-12."""
    rnn, read, visited = trained_flip_flop()
    rnn = rnn.double()
    w, b = rnn.weight_hh_l0, rnn.bias_hh_l0 + rnn.bias_ih_l0  # input zero: h ↦ tanh(W h + b)
    fmap = fps.torch_map(lambda rows, h: torch.tanh(h @ w.T + b), np.zeros(512, dtype=int))
    gen = torch.Generator().manual_seed(2)
    pick = visited[torch.randint(len(visited), (512,), generator=gen)].double()
    starts = (pick + 0.1 * torch.randn(pick.shape, generator=gen, dtype=torch.float64)).numpy()
    (found,) = fps.find(fmap, starts, np.zeros(512, dtype=int), fps.Search(iterations=600, lr=0.01))
    stable = found["class"] == 0
    assert stable.sum() == 8
    assert np.all(found["q"][stable] < 1e-12)
    with torch.no_grad():
        signs = np.sign(read.double()(torch.from_numpy(found["x"][stable])).numpy())
    assert len({tuple(s) for s in signs}) == 8  # every pattern of three bits once
    assert np.all(found["radius"][stable] < 1)


# ---------------------------------------------------------------------- a linear closed loop


PAIRS = [(0.5, 0.2), (0.9 * np.exp(0.6j), 0.9 * np.exp(-0.6j)), (1.4, 0.3)]
"""The eigenvalue pairs of the linear closed loop, one per hidden unit / joint channel."""


def rotation(n: int, seed: int) -> np.ndarray:
    return np.linalg.qr(np.random.default_rng(seed).normal(size=(n, n)))[0]


class LinearNet(Network):
    """s' = A s + B x + b, out = C s' + d (degrees: output scale 1)."""

    recurrent = True

    def __init__(self, a, b, bias, c, d) -> None:
        n, m = a.shape[0], c.shape[0]
        super().__init__({"input": b.shape[1], "h": n, "out": m}, [("input", "h"), ("h", "h"), ("h", "out")], 1.0)
        for name, matrix in dict(a=a, b=b, bias=bias, c=c, d=d).items():
            self.register_buffer(name, torch.as_tensor(matrix, dtype=torch.float64))

    def initial_state(self, batch: int) -> torch.Tensor:
        return torch.zeros(batch, self.a.shape[0])

    def step(self, x, state):
        s = state @ self.a.T + x @ self.b.T + self.bias
        return s @ self.c.T + self.d, s, {"h": s}


class LinearBody:
    """Three joints in (0, 200), stepping q + out (its own step) or by the kinematic rule."""

    n_joints = 3
    joint_limits = (0.0, 200.0)


class StepBody(LinearBody):
    def step(self, q, out, eta):
        return q + out


class OffsetTask:
    """x = (q − goal) / 50: the input follows the posture, offset by the problem's goal."""

    def encode(self, body, q, problems):
        return (q - problems["goal"]) / 50.0


S_STAR = np.array([0.3, -0.2, 0.5])  # the fixed point's state, and its posture's offset from the goal
OFFSET = np.array([4.0, -3.0, 2.5])


def linear_loop():
    """Matrices whose closed loop is block-diagonal in rotated coordinates with the
    2 × 2 blocks [[a, 1], [c·a, 1 + c]], eigenvalues λ₁, λ₂ when a = λ₁λ₂ and
    c = −(1 − λ₁)(1 − λ₂) (in degrees; the input is the posture / 50), and biases that
    put its fixed point at s = S_STAR, q = goal + OFFSET: C s + d = 0 and
    (I − A) s − b = B (q − goal) / 50."""
    a_i = np.array([(p * q).real for p, q in PAIRS])
    c_i = np.array([(-(1 - p) * (1 - q)).real for p, q in PAIRS])
    r, p = rotation(3, 0), rotation(3, 1)
    a, b, c = r @ np.diag(a_i) @ r.T, 50.0 * r @ p.T, p @ np.diag(c_i) @ r.T
    return a, b, (np.eye(3) - a) @ S_STAR - b @ OFFSET / 50.0, c, -c @ S_STAR


@pytest.mark.parametrize("body", [StepBody(), LinearBody()], ids=["own-step", "kinematic"])
def test_linear_closed_loop_has_its_known_fixed_point_and_eigenvalues(body):
    """The closed loop's one fixed point per problem is the analytic one (s*, goal +
    offset), and the eigenvalues of its joint Jacobian are the chosen ones (a saddle:
    one of them is 1.4)."""
    a, b, bias, c, d = linear_loop()
    net = LinearNet(a, b, bias, c, d)
    goals = np.array([[90.0, 100.0, 110.0], [60.0, 140.0, 80.0]])
    loop = ClosedLoop.of(net, body, OffsetTask(), {"start": goals, "goal": goals}, eta=1e6)
    fmap = fps.torch_map(loop.step, np.repeat([0, 1], 64))
    rng = np.random.default_rng(3)
    starts = np.concatenate([rng.normal(size=(128, 3)), rng.uniform(-1, 1, (128, 3))], 1)
    found = fps.find(fmap, starts, np.repeat([0, 1], 64), fps.Search())
    want = np.sort_complex(np.array([v for pair in PAIRS for v in pair]))
    for goal, points in zip(goals, found):
        assert len(points["x"]) == 1 and points["class"][0] == fps.CLASSES.index("saddle")
        assert np.abs(points["x"][0, :3] - S_STAR).max() < 1e-10
        assert np.abs(loop.posture(points["x"][0]) - (goal + OFFSET)).max() < 1e-8
        assert np.abs(np.sort_complex(points["eigenvalues"][0]) - want).max() < 1e-8
        assert points["radius"][0] == pytest.approx(1.4, abs=1e-8)
        assert points["residual"][0] < 1e-12 and points["q"][0] < 1e-12


# ---------------------------------------------------------------------- the probe on a trained run


TINY = (
    known.TINY.replace("fixed-points-check", "closed-loop-check")
    .replace("n = 20,", "n = 40,")
    .replace(
        '{ name = "fixed-points", problems = 2, inits = 32, iterations = 800 }',
        '{ name = "closed-loop-fixed-points", problems = 40, stopped = 3, others = 1, inits = 32, iterations = 300 }',
    )
)
"""The fixed-points probe's tiny trained study, with this probe."""


def trained_probe(run_study):
    """The probe's rows, its points and the context of a tiny trained run (the real pipeline)."""
    from callosum.framework.probes import store
    from callosum.framework.probes.run import ProbeJob, context
    from callosum.framework.store import db, results
    from callosum.framework.study import ComponentRef

    url = run_study("closed-loop-check", TINY)
    key = results.labelled("closed-loop-check", "vt", db=url)[0]
    engine = db.connect(url)
    try:
        done = store.probe_runs(engine, [key])
        done = done[done["probe"] == "closed-loop-fixed-points"]
        assert list(done["status"]) == ["finished"]
        probe_key, params = done["probe_key"].iloc[0], json.loads(done["config"].iloc[0])
        frame = store.frame(engine, [key], "closed-loop-fixed-points")
        path = next(p for name, p, _ in store.artifacts(engine, key, probe_key) if name == "closed_loop_fixed_points")
    finally:
        engine.dispose()
    with np.load(path) as z:
        points = {k: z[k] for k in z.files}
    spec = results.run_spec(key, db=url)
    ref = ComponentRef(name="closed-loop-fixed-points", params=params)
    ctx = context(ProbeJob(spec, ref, results.artifact(key, "weights", db=url).parent, url))
    return frame, points, ctx, registry().get("probe", "closed-loop-fixed-points").config(**params)


def test_on_a_trained_run_the_probe_finishes_and_counts_the_stopped(run_study):
    """Through the real pipeline (a study trains the run and runs the probe): the share
    of stopped trajectories is what a fresh rollout of the run's network scores, and
    every point stored is polished."""
    frame, points, ctx, cfg = trained_probe(run_study)
    outcome = ctx.collect(ctx.problems(cfg.problems), keep=False).outcome
    share = frame[frame["name"] == "stopped_share"]["value"].to_numpy()
    assert share == pytest.approx([np.mean(outcome == "stopped")])
    assert np.all(points["residual"] < cfg.residual) and np.all(points["q"] < 1e-12)
    searched = np.sort(
        np.concatenate([np.flatnonzero(outcome == "stopped")[:3], np.flatnonzero(outcome != "stopped")[:1]])
    )
    assert np.array_equal(points["end_problem"], searched)


# ---------------------------------------------------------------------- the probe on a known closed loop


P2P_TIGHT = {"name": "posture-to-posture", "params": {"tolerance": 0.2}}


def to_goal_net(task, k: float = 8.0, gain: float = 20.0):
    """Hidden unit j = σ(k (x_goal,j − x_q,j)) of the linear joint codes, no recurrence,
    out_j = gain (h_j − ½): the closed loop's one fixed point is the arm at the goal with
    every unit at ½, and there the joint Jacobian is [[0, B], [0, I + gain·B]] with
    B = −k/(4·80) I (σ'(0) = ¼, the code's half-range 80°): eigenvalues 0 (×4) and
    1 − gain·k/320 = ½ (×4)."""
    net = RecurrentBuilder(RecurrentConfig(hidden=4)).build(task.n_inputs, 4, task, 1.0)
    w_in = np.concatenate([-k * np.eye(4), k * np.eye(4)], 1)
    with torch.no_grad():
        for p in net.parameters():
            p.zero_()
        net.block("input", "hidden").weight.copy_(torch.as_tensor(w_in, dtype=torch.float32))
        net.block("hidden", "out").weight.copy_(torch.as_tensor(gain * np.eye(4), dtype=torch.float32))
        net.biases["out"].fill_(-gain / 2)
    return net


@pytest.mark.parametrize("stop, at", [(0.8, 1.0), (6.0, 0.0)])
def test_stopped_short_trajectories_end_at_the_known_stable_point_or_not(task, tmp_path, stop, at):
    """The to-goal net stops when its output falls below the stop threshold: at 0.8° it
    rests 0.3 … 1.6° from the goal (reach tolerance 0.2°), within the 2° and 0.05 of its
    one stable fixed point (units move k·Δq/320 ≤ 0.04 from ½), so every stopped-short
    trajectory ends at it; at 6° it rests more than 6° away, so none does."""
    ctx = context(to_goal_net(task), tmp_path, P2P_TIGHT, settle=3, max_steps=200)
    ctx.rollout = RolloutConfig(stop=stop, max_steps=200)
    frame, artifacts = run_probe("closed-loop-fixed-points", ctx, problems=12, stopped=3, others=0, inits=16)
    with np.load(dict(artifacts)["closed_loop_fixed_points"]) as z:
        got = {k: z[k] for k in z.files}
    goals = np.asarray(ctx.problems(12)["goal"])
    assert len(got["end_problem"]) == 3 and set(got["end_outcome"]) == {"stopped"}
    assert np.array_equal(got["problem"], got["end_problem"])  # one point per problem
    assert np.all(got["class"] == 0)
    assert np.abs(got["state"] - 0.5).max() < 1e-10
    assert np.abs(got["posture"] - goals[got["problem"]]).max() < 1e-8
    want = np.array([0.5] * 4 + [0.0] * 4)
    assert np.abs(np.sort(np.abs(got["eigenvalues"]), 1)[:, ::-1] - want).max() < 1e-8
    assert value(frame, "stopped_at_stable") == pytest.approx([at])
    error = np.abs(got["end_posture"] - goals[got["end_problem"]]).max(1)
    assert value(frame, "end_posture_distance") == pytest.approx(error, abs=1e-8)
    assert value(frame, "end_goal_error") == pytest.approx(error, abs=1e-6)


def test_unfit_rejects_a_feedforward_network(task):
    probe = registry().get("probe", "closed-loop-fixed-points").build({})
    reason = probe.unfit(RunShape(task, FeedForwardBuilder(FeedForwardConfig()).build(task.n_inputs, 4, task, 1.0)))
    assert reason is not None and "recurrent" in reason
    assert (
        probe.unfit(RunShape(task, RecurrentBuilder(RecurrentConfig(hidden=3)).build(task.n_inputs, 4, task, 1.0)))
        is None
    )
