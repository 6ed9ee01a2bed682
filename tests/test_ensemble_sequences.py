"""Recurrent seeds trained as one ensemble through time (framework/learn/ensemble_sequences.py,
issue 31): each seed's network, curves and kept epoch are those of the seed trained alone
by ``train_sequences``.

Tolerance: weights within rtol 1e-4, atol 1e-6, curves within rtol 1e-5, as
tests/test_ensemble.py holds the feedforward ensemble. The ensemble does each seed's
products in that seed's own shapes, as autograd does them for ``sequence_loss``, and
stacks only the steps through time (a grouped bmm per step); where this machine's
grouped bmm of a seed's rows equals its own mm (:func:`grouped_is_serial`, true of MKL
on the x86 CPUs these ran on), the weights and curves are equal bit for bit, and the
tests say so (``torch.equal``); on another BLAS they hold to the tolerance.
"""

from __future__ import annotations

import math

import pytest
import torch

from callosum.framework.configs import RelabelConfig, SelectConfig, SequenceConfig, TrainingConfig
from callosum.framework.learn.datasets import still_idle_demonstrations, teacher_dataset
from callosum.framework.learn.ensemble_sequences import sequences_ensemble_reason, train_sequences_ensemble
from callosum.framework.learn.loop import TrainResult
from callosum.framework.learn.sequences import train_sequences
from callosum.plugins.architectures.recurrent import RecurrentNet
from helpers import build

pytestmark = pytest.mark.usefixtures("one_torch_thread")
SEEDS = [0, 1, 2]
RTOL, ATOL = 1e-4, 1e-6


def grouped_is_serial(hidden: int = 32, batch: int = 16) -> bool:
    """Whether a grouped bmm of one seed's rows gives that seed's own addmm / mm bit for bit
    here (what the ensemble's exactness rests on)."""
    g = torch.Generator().manual_seed(0)
    h, w = torch.rand(3, batch, hidden, generator=g), torch.randn(3, hidden, hidden, generator=g)
    d = torch.randn(3, batch, hidden, generator=g)
    forward, back = d.clone().baddbmm_(h, w.transpose(1, 2)), torch.bmm(h, w)
    return all(
        torch.equal(forward[s], torch.addmm(d[s], h[s], w[s].T)) and torch.equal(back[s], h[s] @ w[s]) for s in range(3)
    )


EXACT = grouped_is_serial(32, 16) and grouped_is_serial(32, 32)


@pytest.fixture(scope="module")
def visual():
    return build("task", "visual-target", {"targets": "one-or-two"})


@pytest.fixture(scope="module")
def visual_set(body, visual):
    """120 one-or-two-target trajectories (~5,600 teacher samples, 7 minibatches of 16)."""
    return teacher_dataset(body, visual, build("planner", "nf1"), 120, seed=5)


@pytest.fixture(scope="module")
def dual_set(body):
    """The dual task's teacher set with the still-idle teacher, as Table 2's dual rows."""
    task = build("task", "dual", {"visual": {"targets": "one-or-two"}})
    return task, still_idle_demonstrations(teacher_dataset(body, task, build("planner", "nf1"), 100, seed=3))


def built(name: str, task, seed: int, **params) -> RecurrentNet:
    torch.manual_seed(seed)  # as trained.build_network seeds the initialisation
    return build("architecture", name, params).build(task.n_inputs, 4, task, 1.0)


def assert_same(model, result: TrainResult, net, one: TrainResult) -> None:
    """``model``/``result`` (the ensemble's) against ``net``/``one`` (the seed alone)."""
    assert result.epochs == one.epochs and result.samples == one.samples and result.samples_seen == one.samples_seen
    assert result.relabelled == one.relabelled == [] and result.val_reached == one.val_reached == []
    assert list(model.state_dict()) == list(net.state_dict())
    if EXACT:
        assert result.train_loss == one.train_loss and result.val_loss == one.val_loss and result.best == one.best
        for name, value in net.state_dict().items():
            assert torch.equal(model.state_dict()[name], value), name
    torch.testing.assert_close(result.train_loss, one.train_loss, rtol=1e-5, atol=0)
    torch.testing.assert_close(result.val_loss, one.val_loss, rtol=1e-5, atol=0)
    assert math.isclose(result.best, one.best, rel_tol=1e-5)
    for name, value in net.state_dict().items():
        torch.testing.assert_close(model.state_dict()[name], value, rtol=RTOL, atol=ATOL, msg=name)
    assert not model.training  # left in eval mode, as fit leaves it


def assert_same_as_serial(dataset, task, name: str, cfg: TrainingConfig, folder, **params) -> list[TrainResult]:
    alone = []
    for seed in SEEDS:
        net = built(name, task, seed, **params)
        alone.append((net, train_sequences(net, dataset, cfg, folder / f"serial{seed}.pt", seed)))
    models = [built(name, task, seed, **params) for seed in SEEDS]
    results = train_sequences_ensemble(models, dataset, cfg, SEEDS, folder / "ensemble.pt")
    for (net, one), model, result in zip(alone, models, results):
        assert_same(model, result, net, one)
    assert not (folder / "ensemble.pt").exists()  # the checkpoint goes once training is done
    return results


@pytest.mark.parametrize(("name", "stopped"), [("recurrent", [2, 3, 3]), ("fully-segregated", [2, 3, 2])])
def test_each_seed_trains_through_time_as_alone_and_stops_on_its_own(visual_set, visual, tmp_path, name, stopped):
    """Patience 1 at a high lr: a seed whose validation loss rises stops there and keeps
    the epoch before, masked while the others go on; minibatches of 16 sequences (the
    last of an epoch shorter) of different lengths in every seed at every step."""
    cfg = TrainingConfig(
        trajectories=120,
        target="delta",
        epochs=3,
        patience=1,
        lr=0.03,
        lr_decay=0.9,
        sequence=SequenceConfig(batch=16, settle=3, idle_weight=4.0),
    )
    results = assert_same_as_serial(visual_set, visual, name, cfg, tmp_path)
    assert [r.epochs for r in results] == stopped
    assert results[0].best == results[0].val_loss[-2] < results[0].val_loss[-1]


def test_table2_dual_recipe_with_subset_and_idle_weights(dual_set, tmp_path):
    """The Table 2 dual rows' options: subset weights (visual trials 3x), the still-idle
    teacher, idle weight 4, lr decay, minibatches of 32, the delta target."""
    task, dataset = dual_set
    cfg = TrainingConfig(
        trajectories=100,
        target="delta",
        epochs=2,
        patience=2,
        lr=0.01,
        lr_decay=0.976,
        subset_weights={"visual": 3.0},
        still_idle_teacher=True,
        sequence=SequenceConfig(batch=32, idle_weight=4.0),
    )
    assert_same_as_serial(dataset, task, "partially-segregated", cfg, tmp_path)


def test_noise_delay_hold_average_and_a_detached_commissure(visual_set, visual, tmp_path):
    """Options beyond Table 2 that the serial training has: posture noise (each seed its
    own draws), a training delay, hold steps, the weight average, a detached commissure."""
    cfg = TrainingConfig(
        trajectories=120,
        target="delta",
        epochs=2,
        patience=5,
        lr=0.01,
        average=0.9,
        sequence=SequenceConfig(batch=16, noise=0.5, delay=2, hold=3, settle=4),
    )
    assert_same_as_serial(visual_set, visual, "fully-segregated", cfg, tmp_path, detach_commissure=True)


def test_chains_carry_the_state_as_alone(body, tmp_path):
    """Table 2's continuous row: chains of movements, the state carried from one to the next."""
    task = build("task", "posture-to-posture", {"continuous": {"enabled": True, "hold_max": 3}})
    dataset = teacher_dataset(body, task, build("planner", "nf1"), 60, seed=2)
    cfg = TrainingConfig(
        trajectories=60,
        target="delta",
        epochs=2,
        patience=2,
        lr=0.01,
        sequence=SequenceConfig(batch=4, settle=2, chain=3),
    )
    assert_same_as_serial(dataset, task, "recurrent", cfg, tmp_path)


def test_a_seed_alone_and_among_others_trains_alike(visual_set, visual):
    """Seed 1 as an ensemble of one and as the middle of three: the others' minibatches
    (other lengths, other sizes, other stopping epochs) do not touch its arithmetic."""
    cfg = TrainingConfig(
        trajectories=120,
        target="delta",
        epochs=3,
        patience=1,
        lr=0.03,
        sequence=SequenceConfig(batch=16, settle=3, idle_weight=4.0),
    )
    one = [built("fully-segregated", visual, 1)]
    (alone,) = train_sequences_ensemble(one, visual_set, cfg, [1])
    three = [built("fully-segregated", visual, seed) for seed in SEEDS]
    among = train_sequences_ensemble(three, visual_set, cfg, SEEDS)
    assert len({r.epochs for r in among}) > 1  # the others stop at other epochs
    assert_same(one[0], alone, three[1], among[1])


def test_an_interrupted_ensemble_resumes_from_its_checkpoint(visual_set, visual, tmp_path):
    cfg = TrainingConfig(
        trajectories=120,
        target="delta",
        epochs=3,
        patience=5,
        lr=0.01,
        average=0.9,
        sequence=SequenceConfig(batch=16, settle=3, noise=0.5),
    )
    straight = [built("recurrent", visual, seed) for seed in SEEDS]
    train_sequences_ensemble(straight, visual_set, cfg, SEEDS)

    def interrupt(seed: int, epoch: int, seconds: float) -> bool:
        if epoch == 2:
            raise KeyboardInterrupt  # after epoch 1's checkpoint
        return False

    with pytest.raises(KeyboardInterrupt):
        models = [built("recurrent", visual, seed) for seed in SEEDS]
        train_sequences_ensemble(models, visual_set, cfg, SEEDS, tmp_path / "e.pt", interrupt)
    assert (tmp_path / "e.pt").exists()
    resumed = [built("recurrent", visual, seed) for seed in SEEDS]
    results = train_sequences_ensemble(resumed, visual_set, cfg, SEEDS, tmp_path / "e.pt")
    assert [len(r.val_loss) for r in results] == [3, 3, 3]
    assert not (tmp_path / "e.pt").exists()
    for a, b in zip(straight, resumed):
        for x, y in zip(a.state_dict().values(), b.state_dict().values()):
            assert torch.equal(x, y)  # the same arithmetic from the same state: bit for bit


class Doubled(RecurrentNet):
    """A recurrent net whose run is not the logistic recurrence of its matrices."""

    def run(self, x, h, m=None):
        out, hs = super().run(x, h, m)
        return 2 * out, hs


def test_what_the_ensemble_does_not_train_is_refused(visual_set, visual):
    cfg = TrainingConfig(trajectories=120, target="delta", epochs=1, sequence=SequenceConfig(batch=16))
    two = [built("recurrent", visual, 0), built("recurrent", visual, 1)]
    assert sequences_ensemble_reason(cfg, two) is None
    relabel = cfg.model_copy(update={"sequence": SequenceConfig(batch=16, relabel=RelabelConfig())})
    with pytest.raises(NotImplementedError, match="sequence.relabel"):
        train_sequences_ensemble(two, visual_set, relabel, [0, 1])
    with pytest.raises(NotImplementedError, match="training.select"):
        train_sequences_ensemble(two, visual_set, cfg.model_copy(update={"select": SelectConfig()}), [0, 1])
    auxiliary = built("recurrent", visual, 2)
    auxiliary.auxiliary_targets = lambda body, postures: None  # type: ignore[attr-defined]
    assert "auxiliary losses" in str(sequences_ensemble_reason(cfg, [auxiliary]))
    with pytest.raises(ValueError, match="trained through time"):
        train_sequences_ensemble(two, visual_set, cfg.model_copy(update={"sequence": None}), [0, 1])
    feedforward = build("architecture", "feedforward", {}).build(visual.n_inputs, 4, visual, 1.0)
    assert "trained through time" in str(sequences_ensemble_reason(cfg, [feedforward]))
    mixed = [built("recurrent", visual, 0), built("fully-segregated", visual, 1)]
    with pytest.raises(ValueError, match="one architecture"):
        train_sequences_ensemble(mixed, visual_set, cfg, [0, 1])
    with pytest.raises(ValueError, match="2 models for 1 seeds"):
        train_sequences_ensemble(two, visual_set, cfg, [0])
    torch.manual_seed(0)
    doubled = Doubled(
        visual.n_inputs,
        4,
        {"hidden": 8},
        {"hidden": None},
        [("hidden", "hidden")],
        {"hidden": (0, 1, 2, 3)},
        (),
        False,
        1.0,
    )
    assert "not the logistic recurrence" in str(sequences_ensemble_reason(cfg, [doubled]))
    with pytest.raises(ValueError, match="unknown blocks"):
        train_sequences_ensemble(two, visual_set, cfg.model_copy(update={"layer_lr": {"a->b": 2.0}}), [0, 1])


def test_the_fused_backward_step_is_torchs_three_ops_bit_for_bit(visual):
    """On the CPU a backward step's (g + carry) · h · (1 − h) is one numba call; its
    gradients are those of torch's add_, mul_, mul_ bit for bit, with seeds of other
    lengths (a step's live seeds a prefix) and a seed alone at the tail."""
    from callosum.framework.learn.ensemble_bptt import RecurrenceKernel
    from callosum.framework.learn.ensemble_kernels import pack

    models = [built("fully-segregated", visual, seed) for seed in SEEDS]
    kernel = RecurrenceKernel(models)
    flat = pack(kernel, models)
    gen = torch.Generator().manual_seed(3)
    batches = []
    for steps in (23, 17, 9):  # one size B, three lengths: live prefixes 3, 2, 1
        x = torch.randn(steps, 16, kernel.n_inputs, generator=gen)
        y = torch.randn(steps, 16, kernel.n_outputs, generator=gen)
        w = torch.rand(steps, 16, kernel.n_outputs, generator=gen)
        batches.append((x, y, w, torch.tensor(1.0 / w.numel())))
    grads = []
    for fuse in (True, False):
        kernel.fuse = fuse
        grads.append(kernel.sums_and_grad(flat, batches)[1].clone())
    assert grads[0].abs().sum() > 0 and torch.equal(grads[0].view(torch.int32), grads[1].view(torch.int32))
