"""Feedforward networks: blocks, lesions, training, checkpoints, rollouts (eq. 2)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from callosum.framework.configs import RolloutConfig, TrainingConfig
from callosum.framework.learn.datasets import teacher_dataset
from callosum.framework.learn.networks import load_weights, save_weights
from callosum.framework.drive.rollout import drive, evaluate
from callosum.framework.drive.scoring import score
from callosum.plugins.architectures.feedforward import FeedForward
from helpers import build

BLOCKS = {"input->h1", "input->h2", "input->out", "h1->h2", "h1->out", "h2->out"}


def test_feedforward_blocks_and_hidden_activations():
    net = build("architecture", "feedforward").build(8, 4, None, 80.0)
    assert set(net.blocks) == BLOCKS
    assert net.block("input", "out").weight.shape == (4, 8) and net.block("h1", "h2").weight.shape == (16, 16)
    out, state, hidden = net.step(torch.randn(5, 8), None)
    assert out.shape == (5, 4) and state is None
    assert set(hidden) == {"h1", "h2"} and hidden["h1"].shape == (5, 16)
    assert ((hidden["h2"] > 0) & (hidden["h2"] < 1)).all()  # logistic units
    assert net.n_parameters() == 8 * 16 + 8 * 16 + 8 * 4 + 16 * 16 + 16 * 4 + 16 * 4 + 16 + 16 + 4
    wide = build("architecture", "feedforward", {"hidden": (8, 3)}).build(20, 4, None, 1.0)
    assert wide.block("h1", "h2").weight.shape == (3, 8)


def test_each_block_is_a_separate_pathway():
    torch.manual_seed(0)
    net = FeedForward(8, 4, (16, 16), 1.0)
    x = torch.randn(64, 8)
    with torch.no_grad():
        for name in ("h1->out", "h2->out", "input->h2", "h1->h2"):
            net.blocks[name].weight.zero_()
        for bias in net.biases.values():
            bias.zero_()
    # only input->out is left to reach the output: the net is exactly that linear map
    torch.testing.assert_close(net(x), x @ net.block("input", "out").weight.T)


def test_lesion_zeroes_a_named_block_or_a_fraction_of_it():
    net = FeedForward(8, 4, (16, 16), 1.0)
    assert net.lesion("input->out") == 32 and (net.block("input", "out").weight == 0).all()
    k = net.lesion("h1->h2", 0.25, torch.Generator().manual_seed(1))
    assert k == 64 and int((net.block("h1", "h2").weight == 0).sum()) == 64
    with pytest.raises(KeyError, match="no block 'left->right'"):
        net.lesion("left->right")


@pytest.fixture(scope="module")
def small_set(body):
    task = build("task", "posture-to-posture")
    return teacher_dataset(body, task, build("planner", "nf1"), 150, seed=4)


def _train(dataset, epochs: int, checkpoint, seed: int = 0, average: float | None = None):
    from callosum.framework.learn.training import train_pairs

    torch.manual_seed(seed)
    net = FeedForward(8, 4, (16, 16), 80.0)
    cfg = TrainingConfig(trajectories=150, epochs=epochs, patience=50, batch_size=256, average=average)
    return net, train_pairs(net, dataset, cfg, checkpoint, seed)


def test_training_lowers_the_loss_and_is_deterministic(small_set, tmp_path):
    net, result = _train(small_set, 4, tmp_path / "a.pt")
    losses = [v for name, _, v in result.metrics if name == "val_loss"]
    assert len(losses) == 4 and all(b < a for a, b in zip(losses, losses[1:])) and losses[-1] < 0.7 * losses[0]
    again, _ = _train(small_set, 4, tmp_path / "b.pt")
    for a, b in zip(net.state_dict().values(), again.state_dict().values()):
        torch.testing.assert_close(a, b)
    assert not (tmp_path / "a.pt").exists()  # the checkpoint goes once training is done


@pytest.mark.parametrize("average", [None, 0.99])  # 0.99: longer than an epoch (~30 steps)
def test_interrupted_training_resumes_from_its_checkpoint(small_set, tmp_path, monkeypatch, average):
    import contextlib

    import callosum.framework.learn.loop as loop

    straight, _ = _train(small_set, 3, tmp_path / "s.pt", average=average)

    class DiesAfterFirstEpoch:  # Ctrl-C right after epoch 1's checkpoint is written
        def __call__(self, k):
            if k:
                raise KeyboardInterrupt

        def note(self, text):
            pass

    real = loop.progress_bar
    monkeypatch.setattr(loop, "progress_bar", lambda *a: contextlib.nullcontext(DiesAfterFirstEpoch()))
    with pytest.raises(KeyboardInterrupt):
        _train(small_set, 3, tmp_path / "r.pt", average=average)
    assert (tmp_path / "r.pt").exists()
    monkeypatch.setattr(loop, "progress_bar", real)
    resumed, result = _train(small_set, 3, tmp_path / "r.pt", average=average)
    assert [e for name, e, _ in result.metrics if name == "val_loss"] == [0, 1, 2]
    for a, b in zip(straight.state_dict().values(), resumed.state_dict().values()):
        torch.testing.assert_close(a, b)


def test_relabelling_a_feedforward_net_adds_the_planners_way_on_from_its_own_rollouts(small_set, body, tmp_path):
    """training.relabel for a stateless net: each round rolls it out on training tasks,
    the planner's continuation from a branch point joins the pairs (all scored), and the
    run is deterministic and leaves no checkpoint behind."""
    from callosum.framework.configs import RelabelConfig
    from callosum.framework.learn.relabel import own_rollout_sequences
    from callosum.framework.learn.training import train_pairs

    relabel = RelabelConfig(rounds=2, problems=60, epochs=1)
    cfg = TrainingConfig(trajectories=150, epochs=2, patience=50, batch_size=256, relabel=relabel)
    planner, roll = build("planner", "nf1"), RolloutConfig(max_steps=120)

    def trained(folder: str) -> tuple[FeedForward, object]:
        torch.manual_seed(0)
        net = FeedForward(8, 4, (16, 16), 80.0)
        (tmp_path / folder).mkdir()
        result = train_pairs(net, small_set, cfg, tmp_path / folder / "c.pt", 0, planner=planner, rollout=roll)
        assert list((tmp_path / folder).iterdir()) == []
        return net, result

    net, result = trained("a")
    names = [m[0] for m in result.metrics]
    added = [v for name, _, v in result.metrics if name == "relabelled_sequences"]
    assert names.count("val_loss") == 2 + 2 and len(added) == 2 and min(added) > 0
    # what a round adds: the planner's way on, scored, from postures the net visited
    new = own_rollout_sequences(
        net, body, small_set.task, small_set.problems, planner, roll, relabel,
        settle=0, target="gradient", teacher_ids=np.arange(150), rng=np.random.default_rng(1),
    )  # fmt: skip
    assert new is not None and new.scored.sum() > 0
    again, _ = trained("b")
    for a, b in zip(net.state_dict().values(), again.state_dict().values()):
        torch.testing.assert_close(a, b)
    with pytest.raises(ValueError, match="training.relabel needs the run's planner"):
        train_pairs(FeedForward(8, 4, (16, 16), 80.0), small_set, cfg, tmp_path / "c.pt", 0)


def test_strict_relabelling_rolls_out_and_keeps_continuations_under_the_strict_rule(body, monkeypatch):
    """relabel.strict: the net's rollouts run on until the strict goal (so its postures
    between the loose and the strict radius become branch points) and every
    continuation kept ends strictly touching; unset, both use the loose rule."""
    import callosum.framework.learn.relabel as R
    from callosum.framework.configs import RelabelConfig

    task, planner = build("task", "self-touching"), build("planner", "nf1")
    touch_set = teacher_dataset(body, task, planner, 60, seed=5)
    torch.manual_seed(0)
    net = FeedForward(task.n_inputs, 4, (16, 16), 80.0)
    rules: list[bool] = []
    real_drive = R.drive

    def drive(*args, **kwargs):
        rules.append(kwargs["strict"])
        return real_drive(*args, **kwargs)

    monkeypatch.setattr(R, "drive", drive)
    for strict in (None, True):
        new = R.own_rollout_sequences(
            net, body, task, touch_set.problems, planner, RolloutConfig(max_steps=150),
            RelabelConfig(problems=60, strict=strict), settle=0, target="delta",
            teacher_ids=np.arange(60), rng=np.random.default_rng(2),
        )  # fmt: skip
        assert new is not None
    ends = np.cumsum(new.lengths) - 1  # each sequence's last sample: the planner's final posture
    assert rules == [False, True]
    assert task.reached(body, new.posture[ends].astype(float), new.problems, strict=True).all()


def test_branch_from_cuts_each_rollout_only_in_its_last_part(small_set, body, monkeypatch):
    """relabel.branch_from = 0.6: every relabelled sequence's own prefix covers at least
    60 % of that task's rollout steps; unset, branch points also fall earlier."""
    import callosum.framework.learn.relabel as R
    from callosum.framework.configs import RelabelConfig

    rollouts: list[tuple[np.ndarray, np.ndarray]] = []
    real_drive = R.drive

    def drive(model, body, task, problems, *args, **kwargs):
        traj, acts = real_drive(model, body, task, problems, *args, **kwargs)
        rollouts.append((np.asarray(problems["start"]), traj.lengths - 1))
        return traj, acts

    monkeypatch.setattr(R, "drive", drive)
    torch.manual_seed(0)
    net = FeedForward(8, 4, (16, 16), 80.0)
    shares = {}
    for branch_from in (None, 0.6):
        new = R.own_rollout_sequences(
            net, body, small_set.task, small_set.problems, build("planner", "nf1"), RolloutConfig(max_steps=120),
            RelabelConfig(problems=150, branch_from=branch_from), settle=0, target="gradient",
            teacher_ids=np.arange(150), rng=np.random.default_rng(3),
        )  # fmt: skip
        assert new is not None
        starts, last = rollouts.pop()
        row = [int(np.nonzero((starts == s).all(axis=1))[0][0]) for s in new.problems["start"]]
        prefix = np.add.reduceat(~new.scored, np.cumsum(new.lengths) - new.lengths)
        shares[branch_from] = prefix / last[row]
    assert shares[0.6].min() >= 0.6 and shares[None].min() < 0.6


def test_select_keeps_the_epoch_whose_rollouts_reach_most(small_set, body, tmp_path):
    """training.select: every epoch of every phase is scored by closed-loop rollouts on
    the validation trajectories' tasks, and the network kept is the one that reached
    most (the earliest of equals), not the one of least validation loss."""
    from callosum.framework.configs import RelabelConfig, SelectConfig
    from callosum.framework.drive.rollout import drive
    from callosum.framework.drive.scoring import score
    from callosum.framework.learn.pairs import split_by_trajectory
    from callosum.framework.learn.training import train_pairs

    cfg = TrainingConfig(
        trajectories=150, epochs=3, patience=50, batch_size=256, validation=0.3,
        relabel=RelabelConfig(rounds=1, problems=60, epochs=2), select=SelectConfig(problems=40),
    )  # fmt: skip
    planner, roll = build("planner", "nf1"), RolloutConfig(max_steps=120)
    torch.manual_seed(0)
    lo, hi = body.joint_limits
    net = FeedForward(8, 4, (16, 16), (hi - lo) / 2)
    with torch.no_grad():  # start from the straight-line field, goal − q, which reaches some tasks
        net.blocks["input->out"].weight.copy_(torch.cat([-torch.eye(4), torch.eye(4)], dim=1))
        net.blocks["h1->out"].weight.zero_()
        net.blocks["h2->out"].weight.zero_()
    result = train_pairs(net, small_set, cfg, tmp_path / "c.pt", 0, planner=planner, rollout=roll)
    curve = [v for name, _, v in result.metrics if name == "val_reached"]
    assert len(curve) == 3 + 2 and len(set(curve)) > 1  # the epochs differ: the choice matters
    _, val_rows = split_by_trajectory(small_set, cfg.validation, torch.Generator().manual_seed(0))
    ids = np.unique(np.asarray(small_set.arrays["trajectory"])[val_rows.numpy()])[:40]
    problems = {k: v[ids] for k, v in small_set.problems.items()}
    traj, _ = drive(net, body, small_set.task, problems, roll)
    kept = float(np.mean(score(body, small_set.task, problems, traj).outcome == "reached"))
    assert kept == max(curve) and result.best == 1.0 - max(curve)
    with pytest.raises(ValueError, match="training.select needs the run's rollout"):
        train_pairs(
            FeedForward(8, 4, (16, 16), 80.0), small_set, cfg.model_copy(update={"relabel": None}), tmp_path / "d.pt", 0
        )


def test_average_keeps_the_moving_average_of_the_weights_step_by_step(small_set, tmp_path, monkeypatch):
    """training.average: an exponential moving average of the weights after every step
    (decay d: a ← d·a + (1 − d)·w, the first step copied) is what is validated and kept,
    while training itself goes on from the weights as trained."""
    import callosum.framework.learn.loop as loop
    from callosum.framework.learn.training import train_pairs

    steps: list[list[torch.Tensor]] = []
    real = loop.make_optimizer

    def recording(model, cfg):
        optimizer = real(model, cfg)
        optimizer.register_step_post_hook(lambda *_: steps.append([p.detach().clone() for p in model.parameters()]))
        return optimizer

    monkeypatch.setattr(loop, "make_optimizer", recording)
    torch.manual_seed(0)
    net = FeedForward(8, 4, (16, 16), 80.0)
    cfg = TrainingConfig(trajectories=150, epochs=1, patience=50, batch_size=256, average=0.7)
    train_pairs(net, small_set, cfg, tmp_path / "c.pt", 0)
    assert len(steps) > 3
    expected = steps[0]
    for weights in steps[1:]:
        expected = [0.7 * e + 0.3 * w for e, w in zip(expected, weights)]
    for kept, e, last in zip(net.parameters(), expected, steps[-1]):
        torch.testing.assert_close(kept.detach(), e)
    assert not all(torch.equal(k.detach(), w) for k, w in zip(net.parameters(), steps[-1]))


class GoalMinusQ(FeedForward):
    """out = goal − q, the straight-line field, from the p2p linear input code."""

    def step(self, x, state=None):
        return x[:, 4:] - x[:, :4], None, {}


def test_rollout_of_the_straight_line_field_matches_the_straight_line_planner(body, task, hard_problems):
    net = GoalMinusQ(8, 4, (1, 1), 80.0)
    traj, _ = drive(net, body, task, hard_problems, RolloutConfig())
    planned = build("planner", "straight-line").plan(body, task, hard_problems)
    s_net, s_plan = score(body, task, hard_problems, traj), score(body, task, hard_problems, planned)
    assert (s_net.outcome == s_plan.outcome).mean() > 0.99
    assert abs(s_net.rates()["colliding"] - s_plan.rates()["colliding"]) < 0.01


def test_rollout_outcomes(body, task):
    problems = {"start": np.array([[90, 180, 90, 180.0]] * 3), "goal": np.array([[120, 150, 120, 150.0]] * 3)}

    class Scripted(FeedForward):
        def step(self, x, state=None):
            out = (x[:, 4:] - x[:, :4]).clone()
            out[1] = 0.0  # row 1 stops at once
            out[2] = torch.tensor([1.0, 0, 0, 0])  # row 2 swings the left arm out past 180°
            return out, None, {}

    traj, _ = drive(Scripted(8, 4, (1, 1), 80.0), body, task, problems, RolloutConfig(max_steps=200))
    s = score(body, task, problems, traj)
    assert s.outcome.tolist() == ["reached", "stopped", "out of bounds"]
    assert traj.lengths[1] == 1


def test_evaluate_scores_in_chunks(body, task, hard_problems):
    net = GoalMinusQ(8, 4, (1, 1), 80.0)
    whole = evaluate(net, body, task, hard_problems, RolloutConfig(chunk=1000))
    chunked = evaluate(net, body, task, hard_problems, RolloutConfig(chunk=70))
    assert whole.scores.outcome.tolist() == chunked.scores.outcome.tolist()
    np.testing.assert_array_equal(whole.finals, chunked.finals)
    assert len(chunked.first) == 70 and len(whole.steps) == len(hard_problems["start"])


def test_weights_round_trip(tmp_path):
    net = FeedForward(8, 4, (16, 16), 80.0)
    save_weights(tmp_path / "w.pt", net, {"run": "abc"})
    state, meta = load_weights(tmp_path / "w.pt")
    other = FeedForward(8, 4, (16, 16), 80.0)
    other.load_state_dict(state)
    assert meta == {"run": "abc"}
    torch.testing.assert_close(other(torch.ones(1, 8)), net(torch.ones(1, 8)))
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="cannot read weights"):
        load_weights(tmp_path / "bad.pt")
