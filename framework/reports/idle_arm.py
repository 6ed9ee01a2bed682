"""Why visual-target networks fail their one-target trials: the idle arm, not the target.

Two things, for the runs of a study with that label (visual-target or dual task):

1. Their teacher: on what share of the teacher set's one-target trajectories nf1's
   idle hand leaves the task's tolerance of its start on the way (it is back at the
   goal: the idle arm's goal is its start), how many trajectories the strict
   reading keeps (``training.strict_teacher``), and that share again with the idle
   arm held still (``training.still_idle_teacher``).
2. Each network, rolled out afresh on ``n`` tune-stream tasks (seed 7, never a run's
   test tasks) under the run's own protocol (settle steps, per-task step budget,
   loose reading): for each outcome, the share of its one-target trials whose moving
   hand ends on its target (within the tolerance) and whose idle hand ends off its
   start (beyond it). An oscillating or stopped trial with both is a trial lost to the
   idle arm alone.
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from callosum.framework.contracts import as_problems
from callosum.framework.drive.protocol import planner_reference
from callosum.framework.drive.rollout import evaluate
from callosum.framework.effectors import effector_tips
from callosum.framework.learn.bridges import load_network
from callosum.framework.learn.datasets import still_idle_demonstrations, strict_demonstrations, teacher_dataset
from callosum.framework.learn.trained import settle_steps
from callosum.framework.reports.runs import labelled_runs
from callosum.framework.seeds import evaluation_rng
from callosum.framework.store import results


def hand_offsets(body: Any, q: np.ndarray, problems: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Per arm (n, 2): each hand's distance from its target and from its start."""
    tips = effector_tips(body)
    hands = body.forward(q)[:, tips]
    start = body.forward(np.asarray(problems["start"], dtype=float))[:, tips]
    return np.linalg.norm(hands - problems["targets"], axis=-1), np.linalg.norm(hands - start, axis=-1)


def visual_task(task: Any) -> Any:
    """The task whose tolerance rules a visual trial: the task itself or the dual task's visual half."""
    return getattr(task, "visual", task)


def detours(data: Any, tolerance: float) -> tuple[float, int]:
    """(share of the one-target trajectories whose idle hand leaves ``tolerance`` of its
    start on the way, number of one-target trajectories) of a teacher set."""
    ids = np.asarray(data.arrays["trajectory"], dtype=np.int64)
    problems = {k: np.asarray(v)[ids] for k, v in data.problems.items()}
    _, from_start = hand_offsets(data.body, np.asarray(data.arrays["posture"], dtype=float), problems)
    off = np.zeros(data.n_trajectories, dtype=bool)
    np.logical_or.at(off, ids, (~problems["target_mask"] & (from_start > tolerance)).any(-1))
    one = np.asarray(data.problems["target_mask"]).sum(-1) == 1
    return float(off[one].mean()), int(one.sum())


def teacher_detours(run: str, study: str, db: str) -> str:
    spec = results.run_spec(run, db=db, study=study)
    assert spec.training is not None  # a network run
    body, task, planner = spec.component("body"), spec.component("task"), spec.component("planner")
    data = teacher_dataset(body, task, planner, spec.training.trajectories, spec.training.dataset_seed)
    tolerance = visual_task(task).config.tolerance
    share, one = detours(data, tolerance)
    held, _ = detours(still_idle_demonstrations(data), tolerance)
    kept = strict_demonstrations(data).n_trajectories
    return (
        f"teacher set ({data.n_trajectories:,} trajectories): the idle hand leaves the tolerance on the way in "
        f"{share:.1%} of the {one:,} one-target trajectories; the strict reading keeps {kept:,}; with the idle "
        f"arm held still (training.still_idle_teacher) it leaves in {held:.1%}"
    )


def final_hands(run: str, study: str, n: int, db: str) -> dict[str, np.ndarray]:
    """Per task (n,): outcome, whether it has one target, its moving hand ends on target,
    its idle hand ends off its start."""
    net = load_network(run, db=db, study=study)
    spec = results.run_spec(run, db=db, study=study)
    assert spec.rollout is not None  # a network run
    problems = {k: np.asarray(v) for k, v in net.task.sample(net.body, n, evaluation_rng(7, "tune")).items()}
    budget = planner_reference(spec, net.body, net.task, as_problems(problems), cache=False).budget(
        spec.evaluation.budget_factor, spec.evaluation.budget_margin, spec.rollout.max_steps
    )
    ev = evaluate(
        net, net.body, net.task, as_problems(problems), spec.rollout, settle=settle_steps(spec), budget=budget
    )
    mask = problems["target_mask"]
    to_target, from_start = hand_offsets(net.body, ev.finals, problems)
    tolerance = visual_task(net.task).config.tolerance
    return {
        "outcome": ev.scores.outcome.astype(str),
        "one": np.asarray(mask.sum(-1) == 1),
        "on_target": np.asarray(np.where(mask, to_target <= tolerance, True).all(-1)),
        "idle_off": np.asarray(np.where(~mask, from_start > tolerance, False).any(-1)),
    }


def network_failures(run: str, study: str, n: int, db: str) -> dict[str, tuple[float, float, float, float]]:
    """Per outcome of the one-target trials: (share of those trials, and of the outcome's
    trials the share with the moving hand on target, the idle hand off its start, both)."""
    f = final_hands(run, study, n, db)
    one, on_target, idle_off = f["one"], f["on_target"], f["idle_off"]
    shares = {}
    for outcome in np.unique(f["outcome"][one]):
        rows = one & (f["outcome"] == outcome)
        both = on_target[rows] & idle_off[rows]
        shares[str(outcome)] = (rows.sum() / one.sum(), on_target[rows].mean(), idle_off[rows].mean(), both.mean())
    return shares


def run(args: argparse.Namespace) -> None:
    keys = labelled_runs(args)
    print(f"{args.study} {args.label!r}")
    print("  " + teacher_detours(keys[0], args.study, args.db))
    for key in keys:
        print(f"  {key[:8]}, {args.n:,} tune tasks (seed 7):")
        for outcome, (share, on_target, idle_off, both) in network_failures(key, args.study, args.n, args.db).items():
            print(
                f"    {outcome}: {share:.2%} of one-target trials; of them, moving hand on target {on_target:.0%}, "
                f"idle hand off its start {idle_off:.0%}, both {both:.0%}"
            )
