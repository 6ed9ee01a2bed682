"""Benchmark: a relabelling round's planning with the seeds' shared goals planned together
(issue 31, requirement 3: wavefronts that several problems share are computed once).

Why: in a round of Table 1's posture-to-posture row each of six seeds branches on 20,000
of the row's ~40,500 training tasks, so a task is drawn by about three seeds, and nf1's
wavefront grows from the goal alone. ``plan_together`` now puts the problems that share a
goal into one planner call and nf1 grows their wavefront once, each start entering it
where its own would have let it in. The baseline is the stream as it was planned before:
each seed's problems in calls of ``PLAN_CHUNK``, in which no goal repeats. Here ``--seeds``
seeds each draw ``--draws`` of ``--tasks`` posture-to-posture tasks (the row's ratio by
default, at a third of its size) and branch at a random step along the task's own nf1 plan
(a network's rollout follows it closely); both ways run alternately on all cores, best of
``--repeats``, and every trajectory is compared.
Run: ``.venv/bin/python bench/bench_shared_goals.py [--tasks 13500 --draws 6667 --seeds 6]``.
"""

from __future__ import annotations

import argparse

import numba
import numpy as np

from _common import alternating, fresh_cache, setup
from callosum.framework.contracts import as_problems
from callosum.framework.drive.trajectories import Trajectories
from callosum.framework.learn.ensemble_relabel import PLAN_CHUNK, plan_together
from callosum.plugins.two_arm_planar.planners.nf1 import NF1Config, NF1Planner


def branch_batches(tasks: int, draws: int, seeds: int, seed: int) -> tuple[list[dict], object, object]:
    """Each seed's branch problems: its draw of the tasks, started part-way along each
    task's nf1 plan."""
    body, task, problems = setup(tasks, seed)
    plans = NF1Planner(NF1Config()).plan(body, task, problems)
    rng = np.random.default_rng(seed)
    batches = []
    for _ in range(seeds):
        pick = rng.choice(tasks, size=draws, replace=False)
        step = rng.integers(0, np.maximum(plans.lengths[pick] - 1, 1))
        start = plans.postures[pick, step]
        batches.append({"start": np.ascontiguousarray(start), "goal": problems["goal"][pick]})
    return batches, body, task


def per_seed(planner: NF1Planner, body, task, batches: list[dict]) -> list[Trajectories]:
    """The stream as before: each seed's problems in calls of PLAN_CHUNK."""
    out = []
    for b in batches:
        n = len(b["start"])
        parts = [
            planner.plan(body, task, as_problems({k: v[lo : lo + PLAN_CHUNK] for k, v in b.items()}))
            for lo in range(0, n, PLAN_CHUNK)
        ]
        out.append(Trajectories.concatenate(parts))
    return out


def same(a: list[Trajectories], b: list[Trajectories]) -> bool:
    for x, y in zip(a, b, strict=True):
        if not np.array_equal(x.lengths, y.lengths):
            return False
        for i in range(len(x)):
            n = int(x.lengths[i])
            if not (
                np.array_equal(x.postures[i, :n], y.postures[i, :n])
                and np.array_equal(x.targets[i, :n], y.targets[i, :n])
            ):
                return False
    return True


def main(tasks: int, draws: int, seeds: int, repeats: int, seed: int = 0) -> None:
    with fresh_cache():
        batches, body, task = branch_batches(tasks, draws, seeds, seed)
        planner = NF1Planner(NF1Config())
        n = sum(len(b["start"]) for b in batches)
        goals = len(np.unique(np.concatenate([b["goal"] for b in batches]), axis=0))
        (now, t_now), (then, t_then) = alternating(
            [
                lambda: list(plan_together(planner, body, task, [as_problems(b) for b in batches])),
                lambda: per_seed(planner, body, task, batches),
            ],
            repeats,
        )
    print(
        f"{seeds} seeds x {draws} branch points of {tasks} tasks: {n} problems, {goals} goals "
        f"({n / goals:.2f} a goal); {numba.get_num_threads()} threads, best of {repeats}"
    )
    print(
        f"shared goals planned together: {t_now:.2f} s against {t_then:.2f} s for each seed's calls: "
        f"{t_then / t_now:.2f}x; trajectories identical: {same(now, then)}"
    )


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--tasks", type=int, default=13500)
    ap.add_argument("--draws", type=int, default=6667)
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--repeats", type=int, default=2)
    a = ap.parse_args()
    main(a.tasks, a.draws, a.seeds, a.repeats)
