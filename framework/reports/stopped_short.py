"""How far from the goal a study's networks come to rest when they are scored *stopped*.

Each network of the study's runs with that label is rolled out afresh on ``n``
tune-stream tasks (seed 7, never a run's test tasks) under the run's rollout rule (its flat
step cap, not the per-task budget);
for the trajectories that stop (|out| below the stop threshold away from the goal) it
prints the quantiles of the largest joint's distance from the goal at the resting
posture, beside the same for the reached ones (reached: every joint within the task's
tolerance). A net that stops just outside the tolerance lacks final-approach precision;
one that stops far off has a spurious fixed point.
"""

from __future__ import annotations

import argparse

import numpy as np

from callosum.framework.drive.rollout import drive
from callosum.framework.drive.scoring import score
from callosum.framework.learn.bridges import load_network
from callosum.framework.reports.runs import labelled_runs
from callosum.framework.seeds import evaluation_rng
from callosum.framework.store import results

QUANTILES = (0.0, 0.25, 0.5, 0.75, 1.0)


def resting_error(run: str, study: str, n: int, db: str) -> tuple[float, np.ndarray, np.ndarray]:
    """(stopped share, max-joint error of stopped trajectories, of reached ones), degrees."""
    net = load_network(run, db=db, study=study)
    spec = results.run_spec(run, db=db, study=study)
    assert spec.rollout is not None  # a network run
    problems = net.task.sample(net.body, n, evaluation_rng(7, "tune"))
    traj, _ = drive(net, net.body, net.task, problems, spec.rollout)
    outcome = score(net.body, net.task, problems, traj).outcome
    rest = traj.postures[np.arange(len(traj.lengths)), traj.lengths - 1]
    error = np.abs(rest - np.asarray(problems["goal"])).max(axis=1)
    return float((outcome == "stopped").mean()), error[outcome == "stopped"], error[outcome == "reached"]


def quantiles(errors: np.ndarray) -> str:
    return " ".join(f"{v:.2f}" for v in np.quantile(errors, QUANTILES)) if len(errors) else "-"


def run(args: argparse.Namespace) -> None:
    keys = labelled_runs(args)
    q = "/".join(f"{x:g}" for x in QUANTILES)
    print(f"{args.study} {args.label!r}: resting max-joint error (deg) at quantiles {q}, {args.n:,} tune tasks each")
    for key in keys:
        share, stopped, reached = resting_error(key, args.study, args.n, args.db)
        print(f"  {key[:8]}: stopped {share:.2%}: {quantiles(stopped)} | reached: {quantiles(reached)}")
