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

import math

import pytest
import torch

from callosum.framework.configs import RelabelConfig, SelectConfig, TrainingConfig
from callosum.framework.learn.datasets import teacher_dataset
from callosum.framework.learn.ensemble import ensemble_rows, train_pairs_ensemble
from callosum.framework.learn.pairs import dataset_tensors
from callosum.framework.learn.loop import TrainResult
from callosum.framework.learn.training import train_pairs
from callosum.plugins.architectures.feedforward import FeedForward
from helpers import build

SEEDS = [0, 1, 2]
RTOL, ATOL = 1e-4, 1e-6


@pytest.fixture(scope="module", autouse=True)
def _one_thread():
    """One torch thread, as the runner's workers train (and steady on a busy machine)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def row_set(body):
    """A small p2p teacher set (300 trajectories, ~17,000 pairs: 66 minibatches of 256)."""
    return teacher_dataset(body, build("task", "posture-to-posture"), build("planner", "nf1"), 300, seed=4)


def built(seed: int) -> FeedForward:
    torch.manual_seed(seed)  # as trained.build_network seeds the initialisation
    return FeedForward(8, 4, (16, 16), 80.0)


def serial(dataset, cfg: TrainingConfig, folder) -> list[tuple[FeedForward, TrainResult]]:
    out = []
    for seed in SEEDS:
        net = built(seed)
        out.append((net, train_pairs(net, dataset, cfg, folder / f"serial{seed}.pt", seed)))
    return out


def assert_same_as_serial(dataset, cfg: TrainingConfig, folder, kernel: str = "auto") -> list:
    alone = serial(dataset, cfg, folder)
    models = [built(seed) for seed in SEEDS]
    results = train_pairs_ensemble(models, dataset, cfg, SEEDS, folder / "ensemble.pt", kernel=kernel)
    for (net, one), model, result in zip(alone, models, results):
        assert result.epochs == one.epochs and result.samples == one.samples and result.samples_seen == one.samples_seen
        torch.testing.assert_close(result.train_loss, one.train_loss, rtol=1e-5, atol=0)
        torch.testing.assert_close(result.val_loss, one.val_loss, rtol=1e-5, atol=0)
        assert math.isclose(result.best, one.best, rel_tol=1e-5)
        assert list(model.state_dict()) == list(net.state_dict())
        for name, value in net.state_dict().items():
            torch.testing.assert_close(model.state_dict()[name], value, rtol=RTOL, atol=ATOL, msg=name)
        assert not model.training  # left in eval mode, as fit leaves it
    assert not (folder / "ensemble.pt").exists()  # the checkpoint goes once training is done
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
        assert torch.equal(rows.w[rows.w_index(s, local)], own.w)


def test_what_an_ensemble_does_not_train_is_an_error(row_set):
    cfg = TrainingConfig(trajectories=300, epochs=1)
    with pytest.raises(NotImplementedError, match="training.relabel"):
        train_pairs_ensemble([built(0)], row_set, cfg.model_copy(update={"relabel": RelabelConfig()}), [0])
    with pytest.raises(NotImplementedError, match="training.select"):
        train_pairs_ensemble([built(0)], row_set, cfg.model_copy(update={"select": SelectConfig()}), [0])
    with pytest.raises(ValueError, match="2 models for 1 seeds"):
        train_pairs_ensemble([built(0), built(1)], row_set, cfg, [0])
    with pytest.raises(ValueError, match="unknown blocks"):
        train_pairs_ensemble([built(0)], row_set, cfg.model_copy(update={"layer_lr": {"a->b": 2.0}}), [0])


ROW = """
name = "row"
[defaults]
body = { name = "two-arm-planar" }
planner = { name = "nf1" }
evaluation = { n = 10 }
[[runs]]
label = "p2p"
task = { name = "posture-to-posture" }
architecture = { name = "feedforward" }
training = { trajectories = 300, dataset_seed = 4, epochs = 2, batch_size = 512, average = 0.9 }
[sweep]
seed = [0, 1]
"""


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
    relabelled = parse_study(ROW.replace("average = 0.9", "average = 0.9, relabel = {}"), "row.toml").runs
    assert "training.relabel" in str(ensemble_reason(relabelled))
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
