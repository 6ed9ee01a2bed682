"""Recurrent and segregated networks: wiring, segregation, detached commissure, BPTT."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from callosum.framework.configs import RolloutConfig, SequenceConfig, TrainingConfig
from callosum.framework.learn.datasets import teacher_dataset
from callosum.framework.drive.rollout import drive
from callosum.plugins.architectures.recurrent import LogisticRecurrence
from helpers import build

SEGREGATED = ("partially-segregated", "fully-segregated")


@pytest.fixture(scope="module")
def visual():
    return build("task", "visual-target", {"targets": "one-or-two"})


def net(name: str, task, **params):
    torch.manual_seed(0)
    return build("architecture", name, params).build(task.n_inputs, 4, task, 1.0)


@pytest.mark.parametrize("name", ["recurrent", *SEGREGATED])
def test_shapes_blocks_and_hidden_activity(name, visual):
    model = net(name, visual)
    x = torch.rand(7, 5, visual.n_inputs)
    out, hs = model.run(x, model.initial_state(5))
    assert out.shape == (7, 5, 4) and hs.shape == (7, 5, 32)
    assert ((hs > 0) & (hs < 1)).all()  # logistic units
    step_out, state, hidden = model.step(x[0], model.initial_state(5))
    torch.testing.assert_close(step_out, out[0])
    torch.testing.assert_close(state, hs[0])
    if name == "recurrent":
        assert set(model.blocks) == {"input->hidden", "hidden->hidden", "hidden->out"}
        assert set(hidden) == {"hidden"} and model.n_parameters() == 36 * 32 + 32 * 32 + 32 * 4 + 32 + 4
    else:
        source = "input" if name == "partially-segregated" else "input_left"
        assert f"{source}->left" in model.blocks and {"left->right", "right->left"} <= set(model.blocks)
        assert set(hidden) == {"left", "right"} and hidden["left"].shape == (5, 16)
        assert model.block("left", "out_left").weight.shape == (2, 16)
    # running step by step equals running the whole sequence at once
    h = model.initial_state(5)
    for t in range(7):
        o, h, _ = model.step(x[t], h)
    torch.testing.assert_close(o, out[-1])


@pytest.mark.parametrize("comm", [False, True])
def test_hand_written_bptt_matches_autograd(comm):
    torch.manual_seed(1)
    T, B, H = 6, 3, 5
    d, h0 = torch.randn(T, B, H, dtype=torch.double), torch.rand(B, H, dtype=torch.double)
    w, c = torch.randn(H, H, dtype=torch.double), torch.randn(H, H, dtype=torch.double)
    leaves = [t.requires_grad_() for t in (d, h0, w, c)]

    def reference():
        h, out = h0, []
        for t in range(T):
            h = torch.sigmoid(d[t] + h @ w.T + (h.detach() @ c.T if comm else 0))
            out.append(h)
        return torch.stack(out)

    g = torch.randn(T, B, H, dtype=torch.double)
    mine = torch.autograd.grad((LogisticRecurrence.apply(d, h0, w, c if comm else None) * g).sum(), leaves[: 3 + comm])
    ref = torch.autograd.grad((reference() * g).sum(), leaves[: 3 + comm])
    for a, b in zip(mine, ref):
        torch.testing.assert_close(a, b)


@pytest.mark.parametrize("comm", [False, True])
def test_in_place_bptt_is_bit_identical_to_the_per_step_formula(comm):
    """The kernel writes each step into preallocated rows; the numbers must stay those of
    the plain per-step formula (h = σ(d + h W^T); δ = (g + carry) · h · (1 − h)), bit
    for bit in float32, so that the in-place rewrite changes no trained network."""
    torch.manual_seed(2)
    T, B, H = 40, 32, 32
    d, h0 = torch.randn(T, B, H), torch.rand(B, H)
    w, c, g = torch.randn(H, H) * 0.3, torch.randn(H, H) * 0.3, torch.randn(T, B, H)
    leaves = [t.clone().requires_grad_() for t in (d, h0, w, c)]
    out = LogisticRecurrence.apply(*leaves[:3], leaves[3] if comm else None)
    grads = torch.autograd.grad((out * g).sum(), leaves[: 3 + comm])

    whole = w + c if comm else w
    h, states = h0, []
    for t in range(T):
        h = torch.sigmoid(torch.addmm(d[t], h, whole.T))
        states.append(h)
    hs = torch.stack(states)
    grad_pre, carry = torch.empty_like(hs), torch.zeros_like(h0)
    for t in range(T - 1, -1, -1):
        grad_pre[t] = (g[t] + carry) * hs[t] * (1.0 - hs[t])
        carry = grad_pre[t] @ w
    grad_w = grad_pre.reshape(-1, H).T @ torch.cat([h0[None], hs[:-1]]).reshape(-1, H)
    assert torch.equal(out, hs)
    for mine, ref in zip(grads, [grad_pre, carry, grad_w, grad_w]):
        assert torch.equal(mine, ref)


def _grad(model, loss_of_out, x):
    x = x.clone().requires_grad_()
    out, _ = model.run(x, model.initial_state(x.shape[1]))
    model.zero_grad()
    loss_of_out(out).backward()
    return x.grad, {name: block.weight.grad for name, block in model.blocks.items()}


@pytest.mark.parametrize("name", SEGREGATED)
def test_each_side_drives_only_its_own_arm(name, visual):
    model = net(name, visual)
    x = torch.rand(1, 4, visual.n_inputs)
    _, grads = _grad(model, lambda out: out[..., :2].sum(), x)  # left arm's outputs, one step
    assert grads["right->out_right"].abs().sum() == 0
    assert grads["left->out_left"].abs().sum() > 0
    # within one step the right layer cannot reach the left arm (the commissure takes a step)
    right_in = "input->right" if name == "partially-segregated" else "input_right->right"
    assert grads[right_in].abs().sum() == 0


def test_full_segregation_splits_the_inputs_by_side(visual):
    left, right = (list(visual.input_sides[s]) for s in ("left", "right"))
    x = torch.rand(1, 4, visual.n_inputs)
    full, partial = net("fully-segregated", visual), net("partially-segregated", visual)
    gx, _ = _grad(full, lambda out: out[..., :2].sum(), x)
    assert gx[..., right].abs().sum() == 0 and gx[..., left].abs().sum() > 0
    gx, _ = _grad(partial, lambda out: out[..., :2].sum(), x)
    assert gx[..., right].abs().sum() > 0
    # later steps: the right inputs reach the left arm only through the commissure
    x = torch.rand(5, 4, visual.n_inputs)
    gx, _ = _grad(full, lambda out: out[..., :2].sum(), x)
    assert gx[..., right].abs().sum() > 0
    full.lesion("left->right"), full.lesion("right->left")
    gx, _ = _grad(full, lambda out: out[..., :2].sum(), x)
    assert gx[..., right].abs().sum() == 0


@pytest.mark.parametrize("name", SEGREGATED)
def test_detached_commissure_passes_activity_but_no_error(name, visual):
    model = net(name, visual, detach_commissure=True)
    left = list(visual.input_sides["left"])
    x = torch.rand(6, 4, visual.n_inputs)
    gx, grads = _grad(model, lambda out: out[..., 2:].sum(), x)  # error on the right arm only
    left_in = "input->left" if name == "partially-segregated" else "input_left->left"
    assert grads[left_in].abs().sum() == 0 and grads["left->left"].abs().sum() == 0
    assert grads["left->right"].abs().sum() > 0  # the receiving side's commissure weights learn
    if name == "fully-segregated":
        assert gx[..., left].abs().sum() == 0
    # ... while activity crosses: changing the left inputs moves the right arm's output
    other = x.clone()
    other[..., left] = torch.rand(6, 4, len(left))
    with torch.no_grad():
        a = model.run(x, model.initial_state(4))[0][-1, :, 2:]
        b = model.run(other, model.initial_state(4))[0][-1, :, 2:]
    assert (a - b).abs().max() > 1e-4
    attached = net(name, visual)
    _, grads = _grad(attached, lambda out: out[..., 2:].sum(), x)
    assert grads[left_in].abs().sum() > 0


@pytest.fixture(scope="module")
def visual_set(body, visual):
    return teacher_dataset(body, visual, build("planner", "nf1"), 200, seed=5)


def test_sequence_training_lowers_the_loss_and_is_deterministic(visual_set, visual, tmp_path):
    from callosum.framework.learn.sequences import train_sequences

    cfg = TrainingConfig(
        trajectories=200,
        target="delta",
        epochs=6,
        patience=10,
        lr=1e-2,
        sequence=SequenceConfig(batch=8, noise=0.5, delay=2),
    )
    runs = []
    for name in ("a", "b"):
        model = net("fully-segregated", visual)
        result = train_sequences(model, visual_set, cfg, tmp_path / f"{name}.pt", seed=0)
        runs.append((model, [v for n, _, v in result.metrics if n == "val_loss"]))
    (model, losses), (again, _) = runs
    assert len(losses) == 6 and losses[-1] < 0.8 * losses[0]
    for a, b in zip(model.state_dict().values(), again.state_dict().values()):
        torch.testing.assert_close(a, b)


def test_sequences_settle_then_follow_the_teacher(visual_set, visual):
    from callosum.framework.learn.sequences import TeacherSequences

    cfg = TrainingConfig(trajectories=200, target="delta", sequence=SequenceConfig(settle=3, delay=2))
    data = TeacherSequences(visual_set, cfg, 1.0)
    ids = np.array([0, 1, 2])
    batch = data.batch(ids)
    n = int(data.lengths[ids].max())
    assert batch.x.shape == (3 + n + 2, 3, visual.n_inputs)
    assert (batch.x[:3, :, 4:] == 0).all()  # target withheld while settling
    assert (batch.y[:5] == 0).all()  # settle + delay: keep still
    first = data.starts[0]
    torch.testing.assert_close(batch.y[5, 0], torch.tensor(visual_set.arrays["delta"][first]))
    padded = batch.w[:, int(np.argmin(data.lengths[ids]))]
    assert (padded[5 + int(data.lengths[ids].min()) :] == 0).all() and (padded[:5] > 0).all()


@pytest.mark.parametrize("seq", [SequenceConfig(settle=3, hold=2, delay=2, idle_weight=2.0), SequenceConfig(settle=0)])
def test_stored_segments_are_the_computed_ones_bit_for_bit(visual_set, seq):
    from callosum.framework.learn.relabel import Relabelled
    from callosum.framework.learn.sequences import TeacherSequences

    data = TeacherSequences(visual_set, TrainingConfig(trajectories=200, target="delta", sequence=seq), 1.0)
    # two relabelled sequences, the first's opening samples unscored (the net's own prefix)
    first, n = data.starts[[4, 9]], data.lengths[[4, 9]]
    rows = np.concatenate([np.arange(a, a + k) for a, k in zip(first, n)])
    scored = np.ones(len(rows), dtype=bool)
    scored[:3] = False
    extra = Relabelled(
        data.posture[rows], data.target[rows], scored, n, {k: v[[4, 9]] for k, v in data.problems.items()}
    )
    for extended in (False, True):
        if extended:
            data.extend(extra)
        ids = np.array([len(data) - 1, 0, 7, len(data) - 2, 3])
        for settle in (True, False):
            stored, computed = data._stored(ids, settle), data._computed(ids, None, settle)
            for a, b in zip(stored, computed):
                assert a.shape == b.shape
                np.testing.assert_array_equal(a, b.astype(a.dtype))
                assert a.dtype == b.dtype or (a.dtype == np.float32 and b.dtype == np.float64)


@pytest.mark.parametrize("seq", [SequenceConfig(settle=3, hold=2, idle_weight=2.0), SequenceConfig(settle=0)])
def test_batches_gathered_time_major_are_the_padded_ones_bit_for_bit(visual_set, seq):
    """Single movements without lag: the batch gathered straight into time-major order
    is the general path's (padding, concatenations, transpose), tensor for tensor, on
    the teacher's sequences and on appended ones with an unscored prefix."""
    from callosum.framework.learn.relabel import Relabelled
    from callosum.framework.learn.sequences import TeacherSequences

    cfg = TrainingConfig(trajectories=200, target="delta", loss_floor=3.0, sequence=seq)
    data = TeacherSequences(visual_set, cfg, 7.5)
    first, n = data.starts[[2, 5]], data.lengths[[2, 5]]
    rows = np.concatenate([np.arange(a, a + k) for a, k in zip(first, n)])
    scored = np.arange(len(rows)) >= 2
    data.extend(
        Relabelled(data.posture[rows], data.target[rows], scored, n, {k: v[[2, 5]] for k, v in data.problems.items()})
    )
    for ids in (np.array([len(data) - 1, 0, 7, len(data) - 2, 3]), np.arange(40)):
        fast, general = data._gathered(ids), data._padded(ids, None)
        for a, b in zip((fast.x, fast.y, fast.w), (general.x, general.y, general.w)):
            assert a.dtype == b.dtype and a.shape == b.shape and a.is_contiguous()
            assert torch.equal(a.view(torch.int32), b.view(torch.int32))  # bit for bit (a -0.0 is not a 0.0)


def test_posture_noise_bypasses_the_segment_store(visual_set):
    from callosum.framework.learn.sequences import TeacherSequences

    cfg = TrainingConfig(trajectories=200, target="delta", sequence=SequenceConfig(noise=0.5))
    data = TeacherSequences(visual_set, cfg, 1.0)
    ids = np.arange(5)
    noisy = [data.batch(ids, np.random.default_rng(i)).x for i in (0, 1)]
    assert not torch.equal(*noisy)  # fresh offsets each draw
    assert torch.equal(data.batch(ids).x, data.batch(ids).x)  # validation: no rng, no noise


def test_rollout_settles_at_the_start_posture(body, visual):
    model = net("recurrent", visual)
    problems = visual.sample(body, 20, np.random.default_rng(0))
    cfg = RolloutConfig(max_steps=5)
    with torch.no_grad():
        model.blocks["hidden->hidden"].weight.mul_(3.0)  # make the settle period matter
    plain, _ = drive(model, body, visual, problems, cfg)
    settled, _ = drive(model, body, visual, problems, cfg, settle=10)
    np.testing.assert_array_equal(settled.postures[:, 0], problems["start"])
    assert np.nanmax(np.abs(settled.postures[:, 1:] - plain.postures[:, 1:])) > 0


@pytest.mark.parametrize(
    "name, params",
    [
        ("posture-to-posture", {}),
        ("self-touching", {}),
        ("visual-target", {}),
        ("dual", {}),
    ],
)
def test_withheld_targets_encode_as_no_target(body, name, params):
    task = build("task", name, params)
    problems = task.sample(body, 10, np.random.default_rng(2))
    x = task.encode(body, problems["start"], task.withheld(problems))
    if name == "posture-to-posture":
        np.testing.assert_allclose(x[:, 4:], x[:, :4])  # goal = where the arms are
    else:
        assert (x[:, 4:] == 0).all()


NETWORK_RUN = """\
name = "s"
[[runs]]
body = {{ name = "two-arm-planar" }}
planner = {{ name = "nf1" }}
task = {{ name = "{task}" }}
architecture = {{ name = "{arch}" }}
{extra}
"""


def _errors(text: str) -> str:
    from callosum.framework.study import StudyError, parse_study

    with pytest.raises(StudyError) as info:
        parse_study(text, "studies/s.toml")
    return str(info.value)


def test_recurrent_runs_train_through_time_and_others_cannot():
    from callosum.framework.study import parse_study

    (spec,) = parse_study(NETWORK_RUN.format(task="visual-target", arch="recurrent", extra=""), "s.toml").runs
    assert spec.training.sequence == SequenceConfig()  # filled in: part of the run's key
    assert "sequence" in spec.resolved()["training"]
    (ff,) = parse_study(NETWORK_RUN.format(task="posture-to-posture", arch="feedforward", extra=""), "s.toml").runs
    assert ff.training.sequence is None and "sequence" not in ff.resolved()["training"]
    text = NETWORK_RUN.format(task="posture-to-posture", arch="feedforward", extra="training = { sequence = {} }")
    assert "studies/s.toml:7: runs.0.training.sequence: architecture 'feedforward' is not recurrent" in _errors(text)
    text = NETWORK_RUN.format(task="visual-target", arch="recurrent", extra="training = { relabel = {} }")
    assert "runs.0.training.relabel: architecture 'recurrent' is recurrent: its own-rollout rounds are" in _errors(text)
    text = NETWORK_RUN.format(task="posture-to-posture", arch="feedforward", extra="training = { relabel = {} }")
    assert parse_study(text, "s.toml").runs[0].training.relabel is not None


def test_select_rolls_out_single_movements_so_chains_are_refused():
    chained = "training = { select = {}, sequence = { chain = 3 } }"
    text = NETWORK_RUN.format(task="visual-target", arch="recurrent", extra=chained)
    assert "select rolls out single movements: it takes no sequence.chain" in _errors(text)
    text = NETWORK_RUN.format(task="visual-target", arch="recurrent", extra="training = { select = { strict = true } }")
    from callosum.framework.study import parse_study

    assert parse_study(text, "s.toml").runs[0].training.select.strict


def test_evaluation_subset_and_lesion_are_checked_against_the_components():
    text = NETWORK_RUN.format(task="visual-target", arch="recurrent", extra='evaluation = { subset = "touch" }')
    assert "evaluation.subset: task 'visual-target' has no subset of that name (subsets: none)" in _errors(text)
    text = NETWORK_RUN.format(
        task="visual-target", arch="fully-segregated", extra='evaluation = { lesion = ["left->rigth"] }'
    )
    message = _errors(text)
    assert "evaluation.lesion: architecture 'fully-segregated' has no block 'left->rigth'" in message
    assert "left->right" in message  # the blocks it does have are listed
    text = NETWORK_RUN.format(task="dual", arch="recurrent", extra="training = { subset_weights = { visuals = 2 } }")
    message = _errors(text)
    assert "training.subset_weights.visuals: task 'dual' has no subset of that name" in message
    assert "'visual', 'touch'" in message


def test_relabelling_adds_own_rollout_sequences_and_resumes(visual_set, visual, tmp_path):
    from callosum.framework.configs import RelabelConfig
    from callosum.framework.learn.relabel import own_rollout_sequences
    from callosum.framework.learn.sequences import TeacherSequences, train_sequences

    relabel = RelabelConfig(rounds=1, problems=40, epochs=1)
    cfg = TrainingConfig(
        trajectories=200,
        target="delta",
        epochs=2,
        patience=2,
        lr=1e-2,
        sequence=SequenceConfig(batch=16, relabel=relabel),
    )
    planner, roll = build("planner", "nf1"), RolloutConfig(max_steps=120)
    model = net("recurrent", visual)
    data = TeacherSequences(visual_set, cfg, 1.0)
    new = own_rollout_sequences(
        model,
        visual_set.body,
        visual_set.task,
        data.problems,
        planner,
        roll,
        relabel,
        settle=data.seq.settle,
        target=cfg.target,
        teacher_ids=np.arange(100),
        rng=np.random.default_rng(0),
    )
    ids = data.extend(new)
    assert len(ids) > 0 and len(data) == 200 + len(ids)
    for i in ids[:10]:
        rows = slice(data.starts[i], data.starts[i] + data.lengths[i])
        scored = data.scored[rows]
        b = int(np.argmax(scored))  # the network's own prefix, not scored, then the planner's way on
        assert b >= 1 and not scored[:b].any() and scored[b:].all()
        q = data.posture[rows]
        assert np.abs(np.diff(q[b:], axis=0)).max() <= 1.0 + 1e-6  # planner steps of at most eta
        np.testing.assert_allclose(data.target[rows][b:-1], np.diff(q[b:], axis=0), atol=1e-4)  # float32 storage
    # whole training with a relabel round; a rerun after the end finds nothing to resume
    result = train_sequences(
        net("recurrent", visual), visual_set, cfg, tmp_path / "c.pt", 0, planner=planner, rollout=roll
    )
    names = [m[0] for m in result.metrics]
    assert names.count("val_loss") == 3 and ("relabelled_sequences" in names)
    assert list(tmp_path.iterdir()) == []


def test_interrupted_relabelling_resumes_to_the_same_weights(visual_set, visual, tmp_path, monkeypatch):
    import callosum.framework.learn.phases as phases_module
    from callosum.framework.configs import RelabelConfig
    from callosum.framework.learn.sequences import train_sequences

    cfg = TrainingConfig(
        trajectories=200,
        target="delta",
        epochs=1,
        patience=1,
        lr=1e-2,
        sequence=SequenceConfig(batch=32, relabel=RelabelConfig(rounds=1, problems=30, epochs=1)),
    )
    planner, roll = build("planner", "nf1"), RolloutConfig(max_steps=100)
    whole = net("recurrent", visual)
    train_sequences(whole, visual_set, cfg, tmp_path / "a" / "c.pt", 0, planner=planner, rollout=roll)

    real = phases_module.own_rollout_sequences

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(phases_module, "own_rollout_sequences", interrupted)
    (tmp_path / "b").mkdir()
    with pytest.raises(KeyboardInterrupt):
        train_sequences(
            net("recurrent", visual), visual_set, cfg, tmp_path / "b" / "c.pt", 0, planner=planner, rollout=roll
        )
    assert (tmp_path / "b" / "c.phase0.pt").exists()  # the finished phase is kept
    monkeypatch.setattr(phases_module, "own_rollout_sequences", real)
    resumed = net("recurrent", visual)
    train_sequences(resumed, visual_set, cfg, tmp_path / "b" / "c.pt", 0, planner=planner, rollout=roll)
    for a, b in zip(whole.state_dict().values(), resumed.state_dict().values()):
        torch.testing.assert_close(a, b)


@pytest.fixture(scope="module")
def chained():
    return build("task", "posture-to-posture", {"continuous": {"enabled": True, "hold_max": 3}})


def test_chain_training_feeds_movements_in_order_with_the_state_carried(body, chained, tmp_path):
    from callosum.framework.learn.sequences import TeacherSequences, train_sequences

    data_set = teacher_dataset(body, chained, build("planner", "nf1"), 60, seed=2)
    cfg = TrainingConfig(
        trajectories=60,
        target="delta",
        epochs=2,
        patience=2,
        lr=1e-2,
        sequence=SequenceConfig(batch=4, settle=2, chain=3),
    )
    data = TeacherSequences(data_set, cfg, 1.0)
    assert data.n_units == 20
    batch = data.batch(np.array([0, 5]))
    members = np.array([[0, 1, 2], [15, 16, 17]])
    longest = sum(int(data.lengths[members[:, j]].max()) for j in range(3))
    assert batch.x.shape == (2 + longest, 2, chained.n_inputs)
    # the second movement of chain 0 starts (after its first movement and the wait for the
    # batch's longest) from the first movement's goal: the teacher chain, in order
    second = 2 + int(data.lengths[members[:, 0]].max())
    second_start = data.posture[data.starts[1]]
    np.testing.assert_allclose(
        batch.x[second, 0, :4].numpy(),
        chained.encode(body, second_start[None], {k: v[1:2] for k, v in data.problems.items()})[0, :4],
        atol=1e-6,
    )
    goal0 = chained.goal_postures(body, {k: v[:1] for k, v in data.problems.items()})[0]
    np.testing.assert_allclose(data.posture[data.starts[1]], goal0, atol=1e-9)
    model = net("recurrent", chained)
    result = train_sequences(model, data_set, cfg, tmp_path / "c.pt", seed=0)
    assert np.isfinite([v for n, _, v in result.metrics if n == "val_loss"]).all()
    # independent (reset) problems cannot be trained as chains
    reset = teacher_dataset(body, build("task", "posture-to-posture"), build("planner", "nf1"), 30, seed=2)
    with pytest.raises(ValueError, match="chained problems"):
        train_sequences(
            net("recurrent", chained), reset, cfg.model_copy(update={"trajectories": 30}), tmp_path / "d.pt", seed=0
        )


def test_chained_evaluation_carries_the_state_and_scores_every_movement(body, chained):
    from callosum.framework.drive.rollout import evaluate, evaluate_chained

    model = net("recurrent", chained)
    with torch.no_grad():
        model.blocks["hidden->hidden"].weight.mul_(3.0)  # make the carried state matter
    problems = chained.sample(body, 12, np.random.default_rng(0))
    cfg = RolloutConfig(max_steps=6)
    reset = evaluate(model, body, chained, problems, cfg, settle=2)
    carried = evaluate_chained(model, body, chained, problems, cfg, chain=3, settle=2)
    assert len(carried.steps) == 12 and set(carried.scores.outcome) <= {
        "reached",
        "colliding",
        "stopped",
        "out of bounds",
        "oscillating",
    }
    # the first movement of each chain is the same as with resets; later ones start from
    # the carried state and differ
    first = np.arange(0, 12, 3)
    np.testing.assert_array_equal(carried.finals[first], reset.finals[first])
    assert np.abs(carried.finals - reset.finals).max() > 0


@pytest.fixture(scope="module")
def dual_set(body):
    task = build("task", "dual", {"visual": {"targets": "one-or-two"}})
    return teacher_dataset(body, task, build("planner", "nf1"), 40, seed=3)


def test_subset_weights_weigh_each_kind_of_trajectory_and_keep_the_mean(dual_set):
    from callosum.framework.learn.sequences import TeacherSequences

    def weights(subset_weights):
        cfg = TrainingConfig(trajectories=40, target="delta", subset_weights=subset_weights, sequence=SequenceConfig())
        data = TeacherSequences(dual_set, cfg, 1.0)
        ids = np.arange(len(data))
        return data.batch(ids).w.numpy()[..., 0], data, ids  # one weight for all outputs here

    plain, data, ids = weights(None)
    weighted, _, _ = weights({"visual": 3.0})
    touch = dual_set.task.is_touch({k: v[ids] for k, v in data.problems.items()})
    assert touch.any() and (~touch).any()
    scored = plain > 0
    ratio = weighted[scored] / plain[scored]
    per_trajectory = np.broadcast_to(np.where(touch, 1.0, 3.0), plain.shape)[scored]
    # visual samples weigh 3x touch ones, sample for sample: one rescaling constant
    np.testing.assert_allclose(ratio / per_trajectory, (ratio / per_trajectory)[0], rtol=1e-5)
    # rescaled so that the teacher samples' weights sum as plain training's do
    steps = np.arange(plain.shape[0])[:, None] - data.seq.settle
    teacher = (steps >= 0) & (steps < data.lengths[ids][None, :])
    np.testing.assert_allclose(weighted[teacher].sum(), plain[teacher].sum(), rtol=1e-5)


def test_idle_weight_weighs_the_outputs_of_an_arm_without_a_target_and_keeps_the_mean(visual_set):
    from callosum.framework.learn.sequences import TeacherSequences

    def weights(idle_weight):
        seq = SequenceConfig(idle_weight=idle_weight)
        data = TeacherSequences(visual_set, TrainingConfig(trajectories=200, target="delta", sequence=seq), 1.0)
        ids = np.arange(len(data))
        return data.batch(ids).w.numpy(), data, ids

    plain, data, ids = weights(None)
    weighted, _, _ = weights(4.0)
    idle_joints = np.repeat(~data.problems["target_mask"][ids], 2, axis=1)  # (B, 4): θ1, θ2 left; θ3, θ4 right
    assert idle_joints.any() and (~idle_joints).all(1).any()  # one-target and two-target trajectories
    scored = plain > 0
    ratio = weighted[scored] / plain[scored]
    expected = np.broadcast_to(np.where(idle_joints, 4.0, 1.0)[None], plain.shape)[scored]
    np.testing.assert_allclose(ratio / expected, (ratio / expected)[0], rtol=1e-5)  # 4x, one rescaling
    steps = np.arange(plain.shape[0])[:, None] - data.seq.settle
    teacher = (steps >= 0) & (steps < data.lengths[ids][None, :])
    np.testing.assert_allclose(weighted[teacher].sum(), plain[teacher].sum(), rtol=1e-5)


def test_near_contact_weighs_teacher_samples_by_clearance_and_keeps_the_mean(visual_set):
    from callosum.framework.configs import NearContactConfig
    from callosum.framework.learn.sequences import TeacherSequences

    def weights(near_contact):
        seq = SequenceConfig(near_contact=near_contact)
        data = TeacherSequences(visual_set, TrainingConfig(trajectories=200, target="delta", sequence=seq), 1.0)
        ids = np.arange(len(data))
        return data.batch(ids).w.numpy()[..., 0], data, ids

    plain, data, ids = weights(None)
    weighted, _, _ = weights(NearContactConfig(gain=3.0, scale=0.05))
    steps = np.arange(plain.shape[0])[:, None] - data.seq.settle
    teacher = (steps >= 0) & (steps < data.lengths[ids][None, :])
    rows = data.starts[ids][None, :] + np.clip(steps, 0, None)
    clearance = visual_set.body.clearance(data.posture[np.where(teacher, rows, 0)])
    ratio = weighted / np.where(plain > 0, plain, 1.0)
    constant = ratio[~teacher & (plain > 0)]  # settle steps: weight 1 before the rescaling
    np.testing.assert_allclose(constant, constant[0], rtol=1e-5)
    expected = (1.0 + 3.0 * np.exp(-clearance / 0.05)) * constant[0]
    np.testing.assert_allclose(ratio[teacher], expected[teacher], rtol=1e-4)
    c = clearance[teacher]
    near, far = c < np.percentile(c, 10), c > np.percentile(c, 90)
    assert ratio[teacher][near].min() > ratio[teacher][far].max()
    # rescaled so the teacher samples' weights sum as plain training's do
    np.testing.assert_allclose(weighted[teacher].sum(), plain[teacher].sum(), rtol=1e-5)


def test_subset_weights_weigh_pair_training_rows_by_their_trajectory(body):
    from callosum.framework.learn.pairs import dataset_tensors

    task = build("task", "dual", {"visual": {"targets": "one-or-two"}})
    data = teacher_dataset(body, task, build("planner", "nf1"), 40, seed=3)
    plain = dataset_tensors(data, TrainingConfig(trajectories=40, goal_samples=0), 1.0)
    weighted = dataset_tensors(
        data, TrainingConfig(trajectories=40, goal_samples=0, subset_weights={"touch": 2.0}), 1.0
    )
    touch = task.is_touch(data.problems)[np.asarray(data.arrays["trajectory"])]
    ratio = (weighted.w / plain.w).numpy()
    np.testing.assert_allclose(ratio[touch] / ratio[~touch].mean(), 2.0, rtol=1e-5)
    np.testing.assert_allclose(float(weighted.w.mean()), 1.0, rtol=1e-5)
