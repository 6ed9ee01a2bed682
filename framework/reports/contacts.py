"""Where networks collide: the first contact of each colliding trial, against the teacher.

For each run of a study with that label, rolled out afresh on ``n`` tune-stream tasks
(seed 7, never a run's test tasks; the run's evaluation subset, if it has one) under
the run's own protocol (settle steps, per-task step budget, loose reading). A rollout
does not stop at a contact (it stops where reached, out of bounds, stopped or out of
budget), so a trial's final posture says nothing about where it collided; this report
finds the first contact with the certified check and prints, over the colliding trials:

- where it lies along the rollout (fraction of its steps) and against the teacher's
  length on the same task;
- how far (degrees, joint space) the contact posture is from the teacher's path;
- the teacher's smallest clearance on those tasks, against all tasks;
- which segment pair touches (the pair closest one step before the contact);
- for target tasks, how many have one target and how many two.
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from callosum.framework.drive.protocol import draw_problems, planner_reference
from callosum.framework.drive.rollout import drive
from callosum.framework.drive.scoring import score
from callosum.framework.learn.bridges import load_network
from callosum.framework.learn.trained import settle_steps
from callosum.framework.reports.runs import labelled_runs
from callosum.framework.seeds import evaluation_rng
from callosum.framework.store import results

# the two-arm body's checked pairs (checked_pairs: its points A..F are the left hand, left
# elbow, left shoulder, right shoulder, right elbow, right hand)
PAIR_NAMES = (
    "left forearm-body",
    "left forearm-right upper arm",
    "forearm-forearm",
    "upper arm-upper arm",
    "left upper arm-right forearm",
    "right forearm-body",
)


def checked_pairs(body: Any) -> np.ndarray:
    """The body's segment pairs that can touch, as point indices (p0, p1, q0, q1) into its
    ``forward`` points: every two of its ``segments`` that share no point, in order (for
    the two-arm body the six pairs of :data:`PAIR_NAMES`, those its collision check reads)."""
    segments = [tuple(s) for s in body.segments]
    return np.array([(*a, *b) for i, a in enumerate(segments) for b in segments[i + 1 :] if not set(a) & set(b)])


def _cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """z of (a − o) × (b − o): its sign says on which side of line o→a point b lies."""
    return (a[..., 0] - o[..., 0]) * (b[..., 1] - o[..., 1]) - (a[..., 1] - o[..., 1]) * (b[..., 0] - o[..., 0])


def _point_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Squared distance from points p to segments ab (degenerate segments allowed)."""
    ab, ap = b - a, p - a
    den = (ab * ab).sum(-1)
    t = np.clip((ap * ab).sum(-1) / np.where(den > 0, den, 1.0), 0.0, 1.0)
    diff = a + t[..., None] * ab - p
    return (diff * diff).sum(-1)


def pair_distances(body: Any, q: np.ndarray) -> np.ndarray:
    """Distance of each of :func:`checked_pairs` at posture ``q`` (0 for a crossing): the
    smallest of the four endpoint-to-segment distances, exact for segments that do not
    cross."""
    pts = np.asarray(body.forward(np.asarray(q, dtype=float)[None]), dtype=float)[0]
    pairs = checked_pairs(body)
    a, b, c, d = (pts[pairs[:, k]] for k in range(pairs.shape[1]))
    d1, d2, d3, d4 = _cross(a, b, c), _cross(a, b, d), _cross(c, d, a), _cross(c, d, b)
    crossing = (np.sign(d1) * np.sign(d2) < 0) & (np.sign(d3) * np.sign(d4) < 0)
    best = np.minimum(
        np.minimum(_point_segment(a, c, d), _point_segment(b, c, d)),
        np.minimum(_point_segment(c, a, b), _point_segment(d, a, b)),
    )
    return np.where(crossing, 0.0, np.sqrt(best))


def first_contacts(run: str, study: str, n: int, db: str) -> dict[str, np.ndarray]:
    """Per colliding trial: the fraction of its rollout at first contact, that step over
    the teacher's steps, the contact posture's distance from the teacher's path
    (degrees), the teacher's smallest clearance, the touching pair (a :func:`checked_pairs`
    row: the pair closest one step before the contact) and the
    number of targets; plus ``teacher_clearance_all`` over every task."""
    net = load_network(run, db=db, study=study)
    spec = results.run_spec(run, db=db, study=study)
    assert spec.rollout is not None  # a network run
    problems = draw_problems(net.task, net.body, n, evaluation_rng(7, "tune"), spec.evaluation.subset)
    budget = planner_reference(spec, net.body, net.task, problems, cache=False).budget(
        spec.evaluation.budget_factor, spec.evaluation.budget_margin, spec.rollout.max_steps
    )
    traj, _ = drive(net, net.body, net.task, problems, spec.rollout, settle=settle_steps(spec), budget=budget)
    colliding = np.flatnonzero(score(net.body, net.task, problems, traj).outcome == "colliding")
    teacher = spec.component("planner").plan(net.body, net.task, problems)
    _, hit, _ = net.body.polyline_check(traj.postures, traj.lengths)
    teacher_clearance = net.body.polyline_check(teacher.postures, teacher.lengths)[0]
    deviation, pair = np.empty(len(colliding)), np.empty(len(colliding), dtype=np.int64)
    for j, i in enumerate(colliding):  # a few hundred trials: one posture each
        q = traj.postures[i, hit[i]]
        deviation[j] = np.linalg.norm(teacher.postures[i, : teacher.lengths[i]] - q, axis=1).min()
        pair[j] = int(np.argmin(pair_distances(net.body, traj.postures[i, max(hit[i] - 1, 0)])))
    mask = np.asarray(problems.get("target_mask", np.zeros((n, 2), dtype=bool)))
    return {
        "along": hit[colliding] / np.maximum(traj.lengths[colliding] - 1, 1),
        "of_teacher": hit[colliding] / np.maximum(teacher.lengths[colliding] - 1, 1),
        "deviation": deviation,
        "teacher_clearance": teacher_clearance[colliding],
        "teacher_clearance_all": teacher_clearance,
        "pair": pair,
        "targets": mask[colliding].sum(axis=1),
        "targets_all": mask.sum(axis=1),
    }


def summary(c: dict[str, np.ndarray], n: int) -> list[str]:
    if not len(c["pair"]):
        return [f"no colliding trial of {n:,}"]

    def pct(x: np.ndarray) -> str:
        return " / ".join(f"{v:.2f}" for v in np.percentile(x, [10, 50, 90]))

    pairs = ", ".join(f"{PAIR_NAMES[k]} {np.mean(c['pair'] == k):.0%}" for k in np.unique(c["pair"]))
    lines = [
        f"{len(c['pair']):,} colliding trials of {n:,}; percentiles 10 / 50 / 90:",
        f"  first contact at this fraction of the rollout: {pct(c['along'])}; of the teacher's steps: {pct(c['of_teacher'])}",
        f"  contact posture's distance from the teacher's path, degrees: {pct(c['deviation'])}",
        f"  teacher's smallest clearance on these tasks: {pct(c['teacher_clearance'])} "
        f"(median over all tasks {np.median(c['teacher_clearance_all']):.2f})",
        f"  touching pair: {pairs}",
    ]
    if c["targets_all"].any():
        two, two_all = np.mean(c["targets"] == 2), np.mean(c["targets_all"] == 2)
        lines.append(f"  two-target trials: {two:.0%} of the colliding ones ({two_all:.0%} of all tasks)")
    return lines


def run(args: argparse.Namespace) -> None:
    keys = labelled_runs(args)
    print(f"{args.study} {args.label!r}")
    for key in keys:
        print(f"  {key[:8]}, {args.n:,} tune tasks (seed 7):")
        for line in summary(first_contacts(key, args.study, args.n, args.db), args.n):
            print("    " + line)
