"""Seeds trained as one ensemble (framework/learn/ensemble.py, issue 31): each seed's
network, curves and kept epoch are those of the seed trained alone by ``train_pairs``.

Tolerance: weights within rtol 1e-4, atol 1e-6 (for weights near 0), curves within
rtol 1e-5, after 2–3 epochs of 33–66 steps. The ensemble does the serial run's
arithmetic element by element (the same Adam / SGD / average ops in the same order, the
same draws, the same rows); only the matmuls sum in another order (a grouped bmm over
all seeds with the blocks into a layer as one matrix, against one mm per block), a
float32 rounding of ~1e-7 per step that the following steps carry on. Measured over
these tests' configs (and 10 epochs at batch 256): weights at most 3.3e-7 apart
(4e-5 relative, for |w| > 1e-3), curves 3e-7 relative: ≥ 30x inside the tolerance,
while a wrong draw, step size or mask is off by 1e-3 or more.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from callosum.framework.configs import RelabelConfig, RolloutConfig, SelectConfig, TrainingConfig
from callosum.framework.learn.datasets import teacher_dataset
from callosum.framework.learn.ensemble import ensemble_rows, train_pairs_ensemble
from callosum.framework.learn.pairs import dataset_tensors
from callosum.framework.learn.loop import TrainResult
from callosum.framework.learn.training import train_pairs
from callosum.plugins.architectures.feedforward import FeedForward
from helpers import ROW, build

pytestmark = pytest.mark.usefixtures("one_torch_thread")
SEEDS = [0, 1, 2]
RTOL, ATOL = 1e-4, 1e-6


@pytest.fixture(scope="module")
def row_set(body):
    """A small p2p teacher set (300 trajectories, ~17,000 pairs: 66 minibatches of 256)."""
    return teacher_dataset(body, build("task", "posture-to-posture"), build("planner", "nf1"), 300, seed=4)


def built(seed: int) -> FeedForward:
    torch.manual_seed(seed)  # as trained.build_network seeds the initialisation
    return FeedForward(8, 4, (16, 16), 80.0)


def serial(dataset, cfg: TrainingConfig, folder, **teacher) -> list[tuple[FeedForward, TrainResult]]:
    out = []
    for seed in SEEDS:
        net = built(seed)
        out.append((net, train_pairs(net, dataset, cfg, folder / f"serial{seed}.pt", seed, **teacher)))
    return out


def assert_same_as_serial(dataset, cfg: TrainingConfig, folder, kernel: str = "auto", **teacher) -> list:
    """``teacher``: the planner and rollout rule of relabelling rounds."""
    alone = serial(dataset, cfg, folder, **teacher)
    models = [built(seed) for seed in SEEDS]
    results = train_pairs_ensemble(models, dataset, cfg, SEEDS, folder / "ensemble.pt", kernel=kernel, **teacher)
    for (net, one), model, result in zip(alone, models, results):
        assert result.relabelled == one.relabelled
        assert result.epochs == one.epochs and result.samples == one.samples and result.samples_seen == one.samples_seen
        torch.testing.assert_close(result.train_loss, one.train_loss, rtol=1e-5, atol=0)
        torch.testing.assert_close(result.val_loss, one.val_loss, rtol=1e-5, atol=0)
        assert math.isclose(result.best, one.best, rel_tol=1e-5)
        assert list(model.state_dict()) == list(net.state_dict())
        for name, value in net.state_dict().items():
            torch.testing.assert_close(model.state_dict()[name], value, rtol=RTOL, atol=ATOL, msg=name)
        assert not model.training  # left in eval mode, as fit leaves it
    assert not list(folder.glob("ensemble*"))  # the checkpoints go once training is done
    return results


@pytest.mark.parametrize("average", [None, 0.9])  # 0.9: the moving average of the weights
def test_each_seed_of_an_ensemble_trains_as_it_would_alone(row_set, tmp_path, average):
    cfg = TrainingConfig(trajectories=300, epochs=3, patience=50, batch_size=512, average=average)
    assert_same_as_serial(row_set, cfg, tmp_path)


@pytest.mark.parametrize(("average", "epochs", "stopped"), [(None, 3, [3, 2, 3]), (0.9, 4, [4, 3, 3])])
def test_each_seed_stops_early_on_its_own_and_keeps_its_own_best_epoch(row_set, tmp_path, average, epochs, stopped):
    """Patience 1 at a high lr: a seed whose validation loss rises stops there and keeps
    the epoch before (with the average: the average's), masked while the others go on."""
    cfg = TrainingConfig(trajectories=300, epochs=epochs, patience=1, batch_size=256, lr=0.03, average=average)
    results = assert_same_as_serial(row_set, cfg, tmp_path)
    assert [r.epochs for r in results] == stopped
    assert results[1].best == results[1].val_loss[-2] < results[1].val_loss[-1]


def test_momentum_with_per_block_learning_rates_and_the_vmap_kernel(row_set, tmp_path):
    """The dissertation's momentum SGD with a layer_lr multiplier, and the generic kernel
    (the network's own forward under torch.vmap) with the average."""
    cfg = TrainingConfig(
        trajectories=300,
        epochs=2,
        patience=50,
        batch_size=512,
        optimizer="momentum",
        lr=0.01,
        layer_lr={"input->h1": 4},
    )
    assert_same_as_serial(row_set, cfg, tmp_path / "momentum")
    cfg = TrainingConfig(trajectories=300, epochs=2, patience=50, batch_size=1024, average=0.9)
    assert_same_as_serial(row_set, cfg, tmp_path / "vmap", kernel="vmap")


TEACHER = {"rollout": RolloutConfig()}


def relabelled(strict: bool) -> TrainingConfig:
    relabel = RelabelConfig(
        rounds=2, problems=120, epochs=2, lr=1e-3, strict=strict, branch_from=0.5 if strict else None
    )
    return TrainingConfig(trajectories=300, epochs=2, patience=50, batch_size=512, average=0.9, relabel=relabel)


@pytest.mark.parametrize("strict", [False, True])
def test_a_relabelling_round_is_each_seeds_own_round(row_set, strict, monkeypatch):
    """One round of the ensemble gives each seed exactly what its own round gives it
    (own_rollout_sequences: its network's rollouts, its draws, the planner's way on),
    though the planner continues every seed's branch points in one stream of chunks
    (here 37 problems each, so that chunks straddle the seeds' boundaries)."""
    from callosum.framework.learn import ensemble_relabel
    from callosum.framework.learn.ensemble_relabel import relabel_round
    from callosum.framework.learn.relabel import own_rollout_sequences

    monkeypatch.setattr(ensemble_relabel, "PLAN_CHUNK", 37)
    planner, cfg = build("planner", "nf1"), relabelled(strict)
    models = [built(seed) for seed in SEEDS]
    train_pairs_ensemble(models, row_set, cfg.model_copy(update={"relabel": None}), SEEDS)
    rows, _ = ensemble_rows(row_set, cfg, 80.0, SEEDS)
    kw = {"target": cfg.target, "teacher_ids": rows.teacher_ids, "seeds": SEEDS, "number": 2}
    together = list(relabel_round(models, row_set, planner, TEACHER["rollout"], cfg.relabel, **kw))
    for s, (model, seed) in enumerate(zip(models, SEEDS)):
        alone = own_rollout_sequences(
            model,
            row_set.body,
            row_set.task,
            row_set.problems,
            planner,
            TEACHER["rollout"],
            cfg.relabel,
            settle=0,
            target=cfg.target,
            teacher_ids=rows.teacher_ids[s],
            rng=np.random.default_rng([seed, 10**6 + 2]),
        )
        assert alone is not None and together[s] is not None and len(alone.lengths) > 10
        for field in ("posture", "target", "scored", "lengths"):
            np.testing.assert_array_equal(getattr(together[s], field), getattr(alone, field), err_msg=field)
        for name, value in alone.problems.items():
            np.testing.assert_array_equal(together[s].problems[name], value, err_msg=name)


@pytest.mark.parametrize("strict", [False, True])
def test_each_seed_of_an_ensemble_relabels_and_trains_as_it_would_alone(row_set, tmp_path, strict):
    """With relabelling rounds a seed's network is the same, bit for bit, in an ensemble
    of three as in an ensemble of its own, and its rounds are its own. (Against serial
    train_pairs the rounds are not float-close: a ~1e-7 weight difference moves a
    rollout across a collision or stopping threshold now and then, and the branch then
    differs; bench/bench_tables.py compares the rates instead.)"""
    planner = build("planner", "nf1")
    cfg = relabelled(strict)
    three = [built(seed) for seed in SEEDS]
    results = train_pairs_ensemble(three, row_set, cfg, SEEDS, tmp_path / "e.pt", planner=planner, **TEACHER)
    assert all(len(r.relabelled) == 2 and min(r.relabelled) > 0 for r in results)
    assert len({tuple(r.relabelled) for r in results}) > 1  # each seed's own rounds
    assert len(results[0].val_loss) == 6 and not list(tmp_path.glob("e*"))  # 2 + 2 × 2 epochs; checkpoints gone
    for s, seed in enumerate(SEEDS):
        one = [built(seed)]
        alone = train_pairs_ensemble(one, row_set, cfg, [seed], planner=planner, **TEACHER)[0]
        assert dataclasses.replace(alone, seconds=0.0) == dataclasses.replace(results[s], seconds=0.0)
        for a, b in zip(one[0].state_dict().values(), three[s].state_dict().values()):
            assert torch.equal(a, b)


def test_a_seed_trains_the_same_in_an_ensemble_of_one_and_of_three(row_set):
    """Grouping does not change a seed's network: bit for bit (the grouped bmm computes
    each seed's product apart), so a run trains the same alone or with its row."""
    cfg = TrainingConfig(trajectories=300, epochs=2, patience=50, batch_size=512, average=0.9, goal_samples=4)
    three = [built(seed) for seed in SEEDS]
    train_pairs_ensemble(three, row_set, cfg, SEEDS)
    one = [built(SEEDS[1])]
    train_pairs_ensemble(one, row_set, cfg, SEEDS[1:2])
    for a, b in zip(one[0].state_dict().values(), three[1].state_dict().values()):
        assert torch.equal(a, b)


def test_an_interrupted_ensemble_resumes_from_its_checkpoint(row_set, tmp_path):
    cfg = TrainingConfig(trajectories=300, epochs=3, patience=50, batch_size=512, average=0.9)
    straight = [built(seed) for seed in SEEDS]
    train_pairs_ensemble(straight, row_set, cfg, SEEDS)

    def interrupt(seed: int, epoch: int, seconds: float) -> bool:
        if epoch == 2:
            raise KeyboardInterrupt  # after epoch 1's checkpoint
        return False

    with pytest.raises(KeyboardInterrupt):
        train_pairs_ensemble([built(seed) for seed in SEEDS], row_set, cfg, SEEDS, tmp_path / "e.pt", interrupt)
    assert (tmp_path / "e.pt").exists()
    resumed = [built(seed) for seed in SEEDS]
    results = train_pairs_ensemble(resumed, row_set, cfg, SEEDS, tmp_path / "e.pt")
    assert [len(r.val_loss) for r in results] == [3, 3, 3]
    for a, b in zip(straight, resumed):
        for x, y in zip(a.state_dict().values(), b.state_dict().values()):
            assert torch.equal(x, y)  # the same arithmetic from the same state: bit for bit


@pytest.mark.parametrize("goal_samples", [0, 8])
def test_the_ensembles_pairs_are_each_seeds_own_bit_for_bit(row_set, goal_samples):
    """The teacher set is encoded once for all seeds; each seed's rows, goal samples and
    normalised weights are exactly its dataset_tensors'."""
    cfg = TrainingConfig(trajectories=300, goal_samples=goal_samples, loss_floor=10.0)
    rows, _ = ensemble_rows(row_set, cfg, 80.0, SEEDS)
    for s, seed in enumerate(SEEDS):
        own = dataset_tensors(row_set, cfg, 80.0, seed)
        local = torch.arange(len(own.x))
        xy = rows.xy[rows.x_index(s, local)]
        assert torch.equal(xy[:, :8], own.x) and torch.equal(xy[:, 8:], own.y)
        assert torch.equal(rows.w[s][local], own.w)


def test_what_an_ensemble_does_not_train_is_an_error(row_set):
    cfg = TrainingConfig(trajectories=300, epochs=1)
    with pytest.raises(ValueError, match="training.relabel needs the run's planner"):
        train_pairs_ensemble([built(0)], row_set, cfg.model_copy(update={"relabel": RelabelConfig()}), [0])
    with pytest.raises(NotImplementedError, match="training.select"):
        train_pairs_ensemble([built(0)], row_set, cfg.model_copy(update={"select": SelectConfig()}), [0])
    with pytest.raises(ValueError, match="2 models for 1 seeds"):
        train_pairs_ensemble([built(0), built(1)], row_set, cfg, [0])
    with pytest.raises(ValueError, match="unknown blocks"):
        train_pairs_ensemble([built(0)], row_set, cfg.model_copy(update={"layer_lr": {"a->b": 2.0}}), [0])


def test_a_rows_runs_train_as_one_and_are_each_cached_under_their_own_key(row_set, body, tmp_path, monkeypatch):
    """train_row stores each seed's network where trained_network looks for that run's:
    the run then takes it from the cache, as if it had trained alone (and it is what
    training alone gives, to float tolerance)."""
    import callosum.framework.learn.training as training
    from callosum.framework.learn.ensemble_runs import ensemble_reason, train_row
    from callosum.framework.learn.trained import build_network, trained_network
    from callosum.framework.seeds import training_seed
    from callosum.framework.study import parse_study

    specs = parse_study(ROW, "row.toml").runs
    task = specs[0].component("task")
    assert ensemble_reason(specs) is None
    selected = parse_study(ROW.replace("average = 0.9", "average = 0.9, select = {}"), "row.toml").runs
    assert "training.select" in str(ensemble_reason(selected))
    faster = parse_study(ROW.replace("average = 0.9", "average = 0.9, lr = 0.01"), "row.toml").runs
    assert ensemble_reason([specs[0], faster[1]]) == "the runs differ in more than their seed"
    row = train_row(specs, body, task, tmp_path / "row")
    monkeypatch.setattr(training, "train_pairs", lambda *a, **k: pytest.fail("trained again"))
    for spec, (model, metrics) in zip(specs, row):
        cached, again = trained_network(spec, body, task, tmp_path / spec.key)
        assert again == metrics and [m.name for m in metrics].count("val_loss") == 2
        for a, b in zip(model.state_dict().values(), cached.state_dict().values()):
            assert torch.equal(a, b)
    monkeypatch.undo()
    for spec, (model, _) in zip(specs, row):
        alone = build_network(spec, body, task)
        assert spec.training is not None
        train_pairs(alone, row_set, spec.training, tmp_path / "alone.pt", training_seed(spec.seed))
        for name, value in alone.state_dict().items():
            torch.testing.assert_close(model.state_dict()[name], value, rtol=RTOL, atol=ATOL, msg=name)


def test_a_study_trains_each_row_once_and_a_seed_the_same_with_or_without_its_row(tmp_path, monkeypatch):
    """Through the runner: the row's seeds train as one ensemble (once: the other seed's
    run finds its network cached), and a study of one seed of the row gives that run
    the same metrics, bit for bit, as the whole row's study."""
    import callosum.framework.learn.ensemble as ensemble
    from callosum.framework.runner import run_study, trainings_first
    from callosum.framework.learn.ensemble_runs import seed_rows
    from callosum.framework.store.results import metrics
    from callosum.framework.study import load_study

    monkeypatch.setenv("CALLOSUM_CACHE", str(tmp_path / "cache"))
    text = ROW.replace("average = 0.9", "average = 0.9, relabel = { rounds = 1, problems = 50, epochs = 1 }")
    (tmp_path / "row.toml").write_text(text)
    (tmp_path / "one.toml").write_text(text.replace('name = "row"', 'name = "one"').replace("[0, 1]", "[1]"))
    row, one = load_study(tmp_path / "row.toml"), load_study(tmp_path / "one.toml")
    rows = seed_rows(row.runs)
    assert [s.seed for s in rows[row.runs[0].key]] == [0, 1] and not seed_rows(one.runs)
    assert [s.seed for s in trainings_first(row.runs)] == [0, 1]
    calls = []
    real = ensemble.train_pairs_ensemble
    monkeypatch.setattr(ensemble, "train_pairs_ensemble", lambda *a, **k: calls.append(len(a[3])) or real(*a, **k))
    url = f"sqlite:///{tmp_path / 'results.db'}"
    assert run_study(row, url, tmp_path / "runs")["finished"] == 2
    assert calls == [2]  # the row, once
    monkeypatch.setenv("CALLOSUM_CACHE", str(tmp_path / "fresh"))  # trained anew, alone
    assert run_study(one, url, tmp_path / "runs")["finished"] == 1
    assert calls == [2, 1]
    together, alone = metrics("row", url), metrics("one", url)
    timing = ["train_seconds", "samples_per_s", "evaluation_seconds", "rollouts_per_s"]
    both = [frame[~frame.name.isin(timing)].set_index(["name", "step"])["value"].sort_index()
            for frame in (together[together.seed == 1], alone)]  # fmt: skip
    assert len(both[0]) > 20
    assert both[0].equals(both[1])


@pytest.mark.parametrize("relabel", [None, RelabelConfig(rounds=1, problems=50)])
def test_rows_grow_in_place_or_into_a_larger_store(row_set, relabel):
    """A round's rows land after every earlier row, each seed's numbered on from its own
    last row: in the reserved tail of the store, or (no reserve) in a larger one."""
    cfg = TrainingConfig(trajectories=300, goal_samples=4, loss_floor=10.0, relabel=relabel)
    rows, _ = ensemble_rows(row_set, cfg, 80.0, SEEDS)
    before = [rows.xy[rows.x_index(s, torch.arange(len(rows.w[s])))].clone() for s in range(len(SEEDS))]
    sizes = [len(w) for w in rows.w]
    store = rows.store
    extra = [
        (torch.full((5 + s, rows.xy.shape[1]), float(s)), torch.full((5 + s,), 2.0 + s)) for s in range(len(SEEDS))
    ]
    extra[1] = None  # a seed whose round relabelled nothing
    rows.grow(extra)
    assert (rows.store is store) == (relabel is not None)  # in place when the reserve holds them
    for s, more in enumerate(extra):
        old = torch.arange(sizes[s])
        assert torch.equal(rows.xy[rows.x_index(s, old)], before[s])  # earlier rows unmoved
        if more is None:
            assert len(rows.w[s]) == sizes[s]
            continue
        new = torch.arange(sizes[s], sizes[s] + len(more[0]))
        assert torch.equal(rows.xy[rows.x_index(s, new)], more[0]) and torch.equal(rows.w[s][new], more[1])
        assert torch.equal(rows.train[s][-len(new) :], new)
