"""The lesion, collision-decoder and gate-clearance probes held against known answers
(issue 36): a lesion's fraction 0 is the run's own score, exactly; a net whose output
passes through one block loses everything to that block's cut and nothing to any
other's, its nested lesion curve falls monotonically and its intervals have the width
of the problems' sampling; a decoder reading a unit equal to the collision label scores
100 % and one reading noise scores chance; a gate equal to the clearance correlates 1."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pandas as pd
import pytest
import torch

from callosum.framework.contracts import COLLIDING
from callosum.framework.learn.networks import Network
from callosum.framework.plugins import registry
from callosum.framework.probes import ProbeContext, RunShape
from callosum.framework.store import results
from callosum.framework.study import RunSpec

MID, HALF = 100.0, 80.0  # the linear joint code of the default body: (q − 100) / 80


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """As the probe runner does: tiny nets, and the cores are shared."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def posture(x: np.ndarray, at: int = 0) -> np.ndarray:
    return x[:, at : at + 4] * HALF + MID


def context(model: Network, tmp_path, n: int = 10, max_steps: int = 150) -> ProbeContext:
    """A posture-to-posture run of ``n`` evaluation problems (nf1 sets the step budget)."""
    spec = RunSpec.model_validate(
        {
            "seed": 4,
            "body": {"name": "two-arm-planar"},
            "task": {"name": "posture-to-posture"},
            "planner": {"name": "nf1"},
            "architecture": {"name": "feedforward"},
            "rollout": {"max_steps": max_steps},
            "evaluation": {"n": n},
        }
    )
    assert spec.rollout is not None
    return ProbeContext(
        spec=spec,
        body=spec.component("body"),
        task=spec.component("task"),
        model=model,
        rollout=spec.rollout,
        settle=0,
        out_dir=tmp_path / "probe",
        rng=np.random.default_rng(0),
    )


def run_probe(name: str, ctx: ProbeContext, **params) -> pd.DataFrame:
    probe = registry().get("probe", name).build(params)
    assert probe.unfit(RunShape(ctx.task, ctx.model, ctx.body)) is None
    return pd.DataFrame(probe.run(ctx).rows.columns())


def value(frame: pd.DataFrame, name: str, condition: str | None = None) -> np.ndarray:
    sel = frame["name"] == name
    if condition is not None:
        sel &= frame["condition"] == condition
    return frame[sel].sort_values("step")["value"].to_numpy()


# ---------------------------------------------------------------------- lesion: the run's own score

STUDY = """\
name = "lesion-intact"
seed = 3

[defaults]
body = { name = "two-arm-planar" }
task = { name = "posture-to-posture" }
planner = { name = "nf1" }
architecture = { name = "feedforward" }
training = { trajectories = 150, epochs = 2, patience = 2 }
evaluation = { n = 40, record = 1 }
probes = [
  { name = "lesion", blocks = ["h1->out"], fractions = [0.0, 0.5, 1.0], draws = 2, n = 40, bootstrap = 200, figures = false },
]

[[runs]]
label = "ff"
"""

SCORED = ("reached", "colliding", "stopped", "out_of_bounds", "oscillating", "thick_contact")


def test_fraction_zero_is_the_runs_own_score_exactly(run_study):
    """A tiny trained run: the lesion probe's intact point (on all of the run's
    evaluation problems, with its step budget) equals every stored outcome rate and
    mean step of the run to the last bit."""
    db = run_study("lesion-intact", STUDY)
    metrics = results.metrics("lesion-intact", db=db)
    own = {name: float(metrics[metrics.name == name]["value"].iloc[0]) for name in metrics.name}
    rows = results.probes("lesion-intact", probe="lesion", db=db)
    intact = rows[(rows.condition == "h1->out") & (rows.step == 0)]
    at0 = {name: float(v) for name, v in zip(intact.name, intact.value)}
    assert at0["fraction"] == 0.0 and at0["draws"] == 1
    names = [*SCORED, *(f"mean_step_theta{j}" for j in range(1, 5))]
    assert {k: at0[k] for k in names} == {k: own[k] for k in names}
    assert float(rows[rows.name == "problems"]["value"].iloc[0]) == 40
    varied = [k for k in SCORED if 0 < own[k] < 1]
    assert varied  # where outcomes vary, the intact interval has the problems' width
    for k in varied:
        assert at0[f"{k}_lo"] < own[k] < at0[f"{k}_hi"]


# ---------------------------------------------------------------------- lesion: one block carries the output


class Throttle(Network):
    """Steps straight (in joint space) to the goal at gain g: out = g·(goal − posture),
    degrees. g is the one ``gain`` unit, reading ``K`` constant-1 ``h`` units through the
    block ``h->gain`` of positive weights summing to ``total``: the output passes through
    that block alone. A ``side`` layer (``input->side``) feeds nothing.

    Every lesion of ``h->gain`` (weights or ``h`` units) only lowers g, and the path is
    the same straight segment at any g, only walked more slowly (distance left after t
    steps is non-increasing in g, and the stop rule |out| < stop bites at a larger
    distance): a problem reached at some g is reached at every larger g. So nested
    lesions give per-problem, hence mean, curves that never rise."""

    def __init__(self, n_inputs: int, k: int = 12, total: float = 0.3, seed: int = 0) -> None:
        sizes = {"input": n_inputs, "h": k, "gain": 1, "side": 3, "out": 4}
        super().__init__(sizes, [("h", "gain"), ("input", "side")], 1.0)
        rng = np.random.default_rng(seed)
        w = rng.uniform(0.1, 1.0, k)
        with torch.no_grad():
            self.block("h", "gain").weight.copy_(torch.as_tensor(total * w / w.sum(), dtype=torch.float32)[None])
            self.block("input", "side").weight.normal_(generator=torch.Generator().manual_seed(seed))
        self.k = k

    def step(self, x: torch.Tensor, state: object) -> tuple[torch.Tensor, object, dict[str, torch.Tensor]]:
        h = torch.ones(len(x), self.k)
        gain = self.into("gain", {"h": h})
        side = torch.tanh(self.into("side", {"input": x}))
        xn = x.double().numpy()
        delta = torch.from_numpy(posture(xn, 4) - posture(xn)).float()
        return gain * delta, state, {"h": h, "gain": gain, "side": side}


def test_cutting_the_one_block_loses_everything_and_any_other_block_nothing(tmp_path):
    ctx = context(Throttle(8), tmp_path, n=40)
    problems = ctx.problems(40)
    frame = run_probe(
        "lesion",
        ctx,
        blocks=("h->gain", "input->side"),
        units={"side": ("side:0", "side:1", "side:2"), "h": tuple(f"h:{i}" for i in range(12))},
        fractions=(0.0, 0.25, 0.5, 0.75, 0.9, 1.0),
        draws=4,
        n=40,
        bootstrap=400,
        figures=False,
    )
    at_goal = float(np.mean(ctx.task.reached(ctx.body, problems["start"], problems)))
    for target in ("h->gain", "h"):
        reached = value(frame, "reached", target)
        assert reached[-1] == at_goal  # nothing moves: only problems that start at their goal
        assert reached[0] > reached[-1]
        assert np.all(np.diff(reached) <= 0), reached  # nested lesions of positive weights: never rises
        assert np.all(value(frame, "stopped", target)[-1] == 1 - at_goal)
        assert np.allclose(value(frame, "mean_step_theta1", target)[-1], 0)
        assert value(frame, "draws", target).tolist() == [1, 4, 4, 4, 4, 1]
    for target in ("input->side", "side"):  # cut anything else: nothing changes, to the bit
        for name in ("reached", "reached_lo", "reached_hi", "colliding", "stopped", "oscillating"):
            got = value(frame, name, target)
            assert np.all(got == value(frame, name, "h->gain")[0]), (target, name, got)
        steps = value(frame, "mean_step_theta2", target)
        np.testing.assert_allclose(steps, steps[0], rtol=1e-12)
        assert np.isnan(value(frame, "half_intact_fraction", target)[0])
    assert 0 <= value(frame, "half_intact_fraction", "h->gain")[0] <= 1
    assert value(frame, "units", "h").tolist() == [12]


def test_interval_at_fraction_zero_has_the_problems_width(tmp_path):
    """Intact outcomes vary (some straight paths collide), so the bootstrap interval of
    the intact point is not zero-width, and it covers the point; where every problem has
    the same outcome (the full cut: all stopped) it is zero-width at that rate."""
    ctx = context(Throttle(8), tmp_path, n=40)
    frame = run_probe("lesion", ctx, blocks=("h->gain",), fractions=(0.0, 1.0), n=40, figures=False)
    reached, lo, hi = (value(frame, k, "h->gain") for k in ("reached", "reached_lo", "reached_hi"))
    assert 0 < reached[0] < 1
    assert lo[0] < reached[0] < hi[0]
    se = np.sqrt(reached[0] * (1 - reached[0]) / 40)  # the binomial standard error
    assert 2.5 * se < hi[0] - lo[0] < 5.5 * se  # ≈ 2·1.96·se: a 95 % interval of 40 problems
    assert value(frame, "stopped_lo", "h->gain")[-1] == value(frame, "stopped_hi", "h->gain")[-1]
    assert value(frame, "problems")[0] == 40


def test_probe_scores_with_the_runs_step_budget(tmp_path):
    """The budget binds: a budget of 3 steps a task would stop every long path, and the
    probe's intact point is the network scored with ``ctx.budget``, not the rollout cap."""
    from callosum.framework.drive.rollout import evaluate

    ctx = context(Throttle(8, total=0.02), tmp_path, n=10, max_steps=400)  # slow: the budget bites
    budget = ctx.budget(10)
    problems = ctx.problems(10)
    own = evaluate(ctx.model, ctx.body, ctx.task, problems, ctx.rollout, budget=budget).scores.rates()
    capped = evaluate(ctx.model, ctx.body, ctx.task, problems, ctx.rollout).scores.rates()
    assert own != capped  # the budget matters for this net
    frame = run_probe("lesion", ctx, blocks=("h->gain",), fractions=(0.0,), n=10, bootstrap=50, figures=False)
    assert {k: value(frame, k.replace(" ", "_"), "h->gain")[0] for k in own} == own


def test_lesion_orders_nest_and_the_default_is_unchanged():
    torch.manual_seed(0)
    net = Throttle(8, k=40)
    weight = net.block("h", "gain").weight
    order = torch.randperm(40, generator=torch.Generator().manual_seed(2))
    cut = []
    for f in (0.1, 0.3, 0.6):
        copy = Throttle(8, k=40)
        assert copy.lesion("h->gain", f, order=order) == round(f * 40)
        cut.append(set(np.flatnonzero(copy.block("h", "gain").weight.detach().view(-1).numpy() == 0).tolist()))
    assert cut[0] < cut[1] < cut[2] and cut[2] == set(order[:24].tolist())
    # without an order: exactly the old draw, randperm(numel, generator)[:k]
    net.lesion("h->gain", 0.25, torch.Generator().manual_seed(5))
    old = torch.randperm(40, generator=torch.Generator().manual_seed(5))[:10]
    assert set(np.flatnonzero(weight.detach().view(-1).numpy() == 0).tolist()) == set(old.tolist())
    with pytest.raises(ValueError, match="permute"):
        net.lesion("h->gain", 0.5, order=torch.arange(3))


# ---------------------------------------------------------------------- collision decoder


class Units(Network):
    """Hidden units given as a numpy function of the input; stands still."""

    def __init__(self, units: Callable[[np.ndarray], np.ndarray], width: int) -> None:
        super().__init__({"input": 8, "h": width, "out": 4}, [("input", "h"), ("h", "out")], 1.0)
        self.units = units

    def step(self, x: torch.Tensor, state: object) -> tuple[torch.Tensor, object, dict[str, torch.Tensor]]:
        h = torch.from_numpy(np.asarray(self.units(x.double().numpy()), dtype=float)).float()
        return torch.zeros(len(x), 4), state, {"h": h}


DECODER = {"train": 2000, "resolution": 5, "goals": 2, "epochs": 200, "figures": False}


def test_decoder_reading_a_colliding_label_unit_scores_100_percent(body, tmp_path):
    label = lambda x: (body.classify(posture(x)) == COLLIDING).astype(float)[:, None]  # noqa: E731
    frame = run_probe("collision-decoder", context(Units(label, 1), tmp_path), status="colliding", **DECODER)
    assert value(frame, "accuracy", "hidden")[0] == 1.0
    assert value(frame, "train_accuracy", "hidden")[0] == 1.0
    assert 0 < value(frame, "colliding_cells")[0] < 1


NOISE_TOLERANCE = 0.05  # |accuracy − majority rate| for units that know nothing (625 cells)


def test_decoder_reading_noise_scores_chance(tmp_path):
    """Units of seeded noise, fresh at every step: the readout learns only the base
    rate, so on the scan it calls the majority class: accuracy = the majority rate."""
    noise = np.random.default_rng(11)
    frame = run_probe(
        "collision-decoder", context(Units(lambda x: noise.normal(size=(len(x), 6)), 6), tmp_path), **DECODER
    )
    chance = value(frame, "majority_accuracy")[0]
    assert 0.5 <= chance < 0.7
    assert abs(value(frame, "accuracy", "hidden")[0] - chance) <= NOISE_TOLERANCE
    assert value(frame, "accuracy", "input")[0] > chance + 0.1  # the posture itself is informative


# ---------------------------------------------------------------------- gate clearance


class ClearanceGate(Network):
    """Steps straight to the goal; its ``gate`` unit is the body's clearance at the
    posture the network responds to."""

    def __init__(self, body) -> None:
        super().__init__({"input": 8, "gate": 1, "out": 4}, [("input", "gate"), ("gate", "out")], 1.0)
        self.body = body

    def step(self, x: torch.Tensor, state: object) -> tuple[torch.Tensor, object, dict[str, torch.Tensor]]:
        xn = x.double().numpy()
        gate = torch.from_numpy(self.body.clearance(posture(xn))[:, None])
        return torch.from_numpy(posture(xn, 4) - posture(xn)).float(), state, {"gate": gate.float()}


def test_gate_equal_to_the_clearance_correlates_one(body, tmp_path):
    frame = run_probe("gate-clearance", context(ClearanceGate(body), tmp_path, n=10), n=10, figures=False)
    assert value(frame, "pearson_r")[0] == pytest.approx(1.0, abs=1e-9)
    assert value(frame, "spearman_r")[0] == pytest.approx(1.0, abs=1e-9)
    assert value(frame, "within_trial_r")[0] == pytest.approx(1.0, abs=1e-9)
    assert value(frame, "samples")[0] > 100
    binned = value(frame, "bin_samples", "binned") > 0
    np.testing.assert_allclose(
        value(frame, "gate_by_clearance", "binned")[binned], value(frame, "bin_clearance", "binned")[binned], rtol=1e-6
    )


def test_a_linear_readout_cannot_read_a_non_monotone_code(body, tmp_path):
    """A unit at ½ on colliding postures and at 0 or 1 elsewhere (by θ1): the label is a
    non-monotone function of the unit, which a hidden layer reads and a linear readout
    cannot: it does no better on the scan than calling the majority class."""

    def code(x: np.ndarray) -> np.ndarray:
        q = posture(x)
        return np.where(body.classify(q) == COLLIDING, 0.5, (q[:, 0] > 100).astype(float))[:, None]

    frames = {
        kind: run_probe(
            "collision-decoder", context(Units(code, 1), tmp_path), status="colliding", readout=kind, **DECODER
        )
        for kind in ("nonlinear", "linear")
    }
    chance = value(frames["linear"], "majority_accuracy")[0]
    assert value(frames["nonlinear"], "accuracy", "hidden")[0] > 0.99
    assert value(frames["linear"], "accuracy", "hidden")[0] <= chance + NOISE_TOLERANCE
