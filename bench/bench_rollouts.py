"""Benchmark: closed-loop rollouts stepping only the rows still moving (issue 31).

Why: a relabelling round rolls each seed's network out on 20,000 training tasks; most
end in a fraction of the step budget while a few use all 400 steps, so stepping every
row to the end (the baseline: ``drive`` with its working set held at the whole batch)
did most of the work on rows already ended. Both ways run here, in the same process on
one thread, on the Table 1 reference networks (seed 0 of the posture-to-posture row and
of the self-touching row, under its strict rule, from the reference bundle: no training)
and on the Table 2 Fig. 16 net (visual target, its settle steps), and every trajectory is
compared bit for bit. Run: ``.venv/bin/python bench/bench_rollouts.py [--n 20000]``.
"""

from __future__ import annotations

import argparse
import contextlib
from typing import Iterator

import numpy as np

from _common import median, times

RUNS = (  # (study, run key, label): seed 0 of each row, in the reference bundle
    ("table1", "25e4bdc66ce55670", "table1 p2p"),
    ("table1", "d30cd225d936709b", "table1 self-touching (strict)"),
    ("table2", "7902070797b14019", "table2 visual Fig. 16"),
)


@contextlib.contextmanager
def whole_batch() -> Iterator[None]:
    """The baseline: a block so large that every row is the batch's own tail, so the
    working set never shrinks (every row stepped to the end, as before)."""
    from callosum.framework.drive import rollout

    old = rollout._Working.BLOCK
    rollout._Working.BLOCK = 10**9
    try:
        yield
    finally:
        rollout._Working.BLOCK = old


def reference_network(db, study: str, key: str):
    """The reference run's network as it was scored (its run spec, and the ScoredNetwork)."""
    from callosum.framework.drive.gym_env import _scored
    from callosum.framework.store import results

    spec = results.run_spec(key, db=db, study=study)
    return spec, _scored(spec, spec.component("body"), spec.component("task"), db, study)


def main(n: int, repeats: int) -> None:
    import torch

    import callosum
    from callosum.framework.drive.protocol import draw_problems
    from callosum.framework.drive.rollout import drive

    torch.set_num_threads(1)
    db = callosum.reference_db()
    if db is None:
        raise SystemExit("no reference bundle installed")
    ratios = []
    print(
        f"{'rollouts of ' + str(n) + ' tasks (s)':38} {'working set':>12} {'every row':>10} {'ratio':>7}  mean / max steps"
    )
    for study, key, label in RUNS:
        spec, net = reference_network(db, study, key)
        problems = draw_problems(net.task, net.body, n, np.random.default_rng(5))
        strict = bool(spec.evaluation.strict)

        def go():
            return drive(net.model, net.body, net.task, problems, net.rollout, settle=net.settle, strict=strict)[0]

        fast = median(times(go, repeats))
        with whole_batch():
            slow = median(times(go, repeats))
            baseline = go()
        ours = go()
        assert np.array_equal(ours.postures, baseline.postures, equal_nan=True), label
        assert np.array_equal(ours.lengths, baseline.lengths), label
        ratios.append(slow / fast)
        print(
            f"{label:38} {fast:12.2f} {slow:10.2f} {slow / fast:6.1f}x  "
            f"{ours.lengths.mean():.0f} / {ours.lengths.max()}"
        )
    # the floor a joint rollout of several seeds could share: one step of a 64-row working set
    _, net = reference_network(db, RUNS[0][0], RUNS[0][1])
    few = draw_problems(net.task, net.body, 64, np.random.default_rng(6))
    fixed = net.rollout.model_copy(update={"max_steps": 200, "stop": 1e-12})
    floor = median(times(lambda: drive(net.model, net.body, net.task, few, fixed), repeats))
    steps = int(drive(net.model, net.body, net.task, few, fixed)[0].lengths.max()) - 1
    print(f"one step of 64 rows (the working set's smallest): {1e3 * floor / max(steps, 1):.3f} ms")
    print(
        f"rollouts stepping only the rows still moving: {min(ratios):.1f}x to {max(ratios):.1f}x faster "
        f"than stepping every row to the end; trajectories bit-identical"
    )


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n", type=int, default=20000, help="tasks per rollout (a relabelling round's 20,000)")
    p.add_argument("--repeats", type=int, default=3)
    a = p.parse_args()
    main(a.n, a.repeats)
