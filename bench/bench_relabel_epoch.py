"""Issue 31: two per-epoch and per-round costs of a Table 1 row's ensemble, each against
the way it was done before, in the same run, on the row's sizes.

1. An epoch's shuffle of every seed (``ensemble_pairs.draw_epoch``): each seed's
   training rows as rows of the shared store and their loss weights, kept from epoch to
   epoch, so a shuffle is a permutation and two gathers; before, every epoch searched
   the seed's segments for every row and gathered three times; and the kept rows
   gathered with ``at[order]`` (advanced indexing, the code before ``index_select``).
   Six seeds, the p2p row's
   2.7 million teacher rows (a seed's training rows ~2.4 million), random rows (the
   gathers do not care what the rows hold). The three plans must be equal.
2. A relabelling round's new sequences (``relabel.continued``, the scoring of the
   planner's continuations apart): every sample written at its place; before, the
   planner's trajectories were flattened by ``trajectory_samples`` and merged behind the
   network's prefixes by a sort (the test's reference, tests/test_relabel_continued.py).
   One seed's p2p round: 18,000 sequences of up to 140 planner steps. Equal bit for bit.

    .venv/bin/python bench/bench_relabel_epoch.py [--repeats 5]

Each is the best of ``--repeats`` timings (a shared machine's noise only ever adds).
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np
import torch

from _common import ROOT, times

sys.path.insert(0, str(ROOT / "tests"))

SEEDS, ROWS, TRAIN, BATCH = 6, 2_700_000, 2_430_000, 1024


def fake_rows():
    from callosum.framework.learn.ensemble_pairs import EnsembleRows

    g = torch.Generator().manual_seed(0)
    xy = torch.randn(ROWS, 12, generator=g)
    w = [torch.rand(ROWS + 40_000, generator=g) for _ in range(SEEDS)]  # + each seed's goal samples
    segments = [torch.tensor([[0, 0], [ROWS, ROWS]]) for _ in range(SEEDS)]
    train = [torch.randperm(ROWS + 40_000, generator=g)[:TRAIN].sort().values for _ in range(SEEDS)]
    store = torch.cat([xy, torch.zeros(40_000, 12)])
    return EnsembleRows(store, 8, w, ROWS, segments, train, [torch.arange(10)] * SEEDS, [1.0] * SEEDS, [], store)


def empty_plan(rows, live, batch):
    """A plan's zeroed row numbers and weights (seeds, steps · batch)."""
    steps = max(math.ceil(len(rows.train[s]) / batch) for s in live)
    shape = (len(rows.train), steps * batch)
    return torch.zeros(shape, dtype=torch.int32), torch.zeros(shape)


def searched_draw(rows, live, generators, batch):
    """The shuffle as it was drawn before (the baseline): all seeds' orders first, then
    per seed a search of its segments and three gathers."""
    orders = {s: rows.train[s][torch.randperm(len(rows.train[s]), generator=generators[s])] for s in live}
    index, weight = empty_plan(rows, live, batch)
    for s, order in orders.items():
        index[s, : len(order)] = rows.x_index(s, order)
        weight[s, : len(order)] = rows.w[s][order]
    return index, weight


def indexed_draw(rows, live, generators, batch):
    """The kept rows' shuffle gathered by advanced indexing (the code before): the same
    draws and rows as ``draw_epoch``."""
    index, weight = empty_plan(rows, live, batch)
    for s in live:
        order = torch.randperm(len(rows.train[s]), generator=generators[s])
        at, w = rows.training_rows(s)
        index[s, : len(order)] = at[order]
        weight[s, : len(order)] = w[order]
    return index, weight


def main(repeats: int) -> None:
    from test_relabel_continued import case, merged_by_sort

    from callosum.framework.learn import relabel
    from callosum.framework.learn.ensemble_pairs import draw_epoch

    torch.set_num_threads(1)  # as the runner's workers
    rows, live = fake_rows(), list(range(SEEDS))
    gens = lambda: [torch.Generator().manual_seed(s) for s in live]  # noqa: E731  # the same draws each time
    new = draw_epoch(rows, live, gens(), BATCH, torch.device("cpu"))
    old = searched_draw(rows, live, gens(), BATCH)
    assert torch.equal(new.index, old[0]) and torch.equal(new.weight, old[1]), "the shuffles differ"
    indexed = indexed_draw(rows, live, gens(), BATCH)
    assert torch.equal(new.index, indexed[0]) and torch.equal(new.weight, indexed[1]), "the shuffles differ"
    ours = min(times(lambda: draw_epoch(rows, live, gens(), BATCH, torch.device("cpu")), repeats))
    before = min(times(lambda: searched_draw(rows, live, gens(), BATCH), repeats))
    gathered = min(times(lambda: indexed_draw(rows, live, gens(), BATCH), repeats))
    print(
        f"an epoch's shuffle of {SEEDS} seeds: {ours:.2f} s against {gathered:.2f} s gathered by advanced "
        f"indexing ({gathered / ours:.1f}x) and {before:.2f} s searched ({before / ours:.1f}x)"
    )

    branches, plan = case(np.random.default_rng(1), n=18_000, width=140, joints=4)
    good = np.random.default_rng(2).random(len(plan)) < 0.9

    class Scored:
        outcome = np.where(good, "reached", "colliding")

    relabel.score = lambda *a, **k: Scored  # the planner's scoring is the same either way: left out
    got = relabel.continued(branches, plan, None, None, strict=False, target="delta")  # type: ignore[arg-type]
    want = merged_by_sort(branches, plan, good, "delta")
    assert got is not None and all(
        np.array_equal(a, b, equal_nan=True) for a, b in zip((got.posture, got.target, got.scored), want)
    ), "the sequences differ"
    fast = min(times(lambda: relabel.continued(branches, plan, None, None, strict=False, target="delta"), repeats))
    slow = min(times(lambda: merged_by_sort(branches, plan, good, "delta"), repeats))
    print(f"one seed's relabelled sequences (18,000): {fast:.2f} s against {slow:.2f} s sorted: {slow / fast:.1f}x")
    print(
        f"relabel epoch costs: shuffle {gathered / ours:.1f}x (the code before), sequences {slow / fast:.1f}x faster "
        "than before; shuffles and sequences identical"
    )


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repeats", type=int, default=5)
    main(p.parse_args().repeats)
