"""How a study's training splits its loss between the task's kinds of problems.

For each distinct training of the study's network runs (runs that differ only in seed
or evaluation share one), the teacher set as that training sees it (still-idle or
strict teacher applied) and, for each of the task's subsets (the dual task's visual
and touch halves), its share of the teacher samples and of their loss weight:
``training.subset_weights``, ``sequence.idle_weight``, ``sequence.near_contact`` and
the loss floor together, before the common rescaling to mean 1 (for a feedforward run
its goal samples are left out), and its samples' mean weight against the loss floor's
alone (1 for a subset nothing weighs). Why: a weight on one
part of a problem (the idle arm) also moves loss between subsets, and the recipe that
meant to change only the first should say what it did to the second.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from callosum.framework.contracts import as_problems
from callosum.framework.learn.sequences import TeacherSequences
from callosum.framework.learn.trained import training_dataset
from callosum.framework.learn.weighting import loss_weights
from callosum.framework.reports import ReportError
from callosum.framework.study import RunSpec, StudyError, load_study


def loss_shares(spec: RunSpec) -> tuple[int, dict[str, tuple[float, float, float]]]:
    """(teacher samples, per subset (share of the samples, share of the loss weight, its
    samples' mean weight as a multiple of the loss floor's alone))."""
    assert spec.training is not None  # a network run
    task = spec.component("task")
    data = training_dataset(spec, spec.component("body"), task, spec.component("planner"))
    sequences = TeacherSequences(data, spec.training, output_scale=1.0)
    weights = sequences.teacher_weights
    floor = loss_weights(sequences.target, spec.training.loss_floor)
    ids = np.asarray(data.arrays["trajectory"], dtype=np.int64)
    problems = as_problems({k: np.asarray(v) for k, v in data.problems.items()})
    shares = {}
    for name, member in getattr(task, "subsets", {}).items():
        rows = np.asarray(member(problems), dtype=bool)[ids]
        loss = float(weights[rows].sum() / weights.sum())
        shares[name] = (float(rows.mean()), loss, float(weights[rows].mean() / floor[rows].mean()))
    return len(ids), shares


def run(args: argparse.Namespace) -> None:
    try:
        study = load_study(args.study)
    except StudyError as error:
        raise ReportError("\n".join(error.messages)) from None
    trainings: dict[str, list[RunSpec]] = {}
    for spec in study.runs:
        if spec.training is not None and args.label in (None, spec.label):
            key = {k: v for k, v in spec.resolved().items() if k not in ("evaluation", "seed")}
            trainings.setdefault(json.dumps(key, sort_keys=True, default=str), []).append(spec)
    if not trainings:
        raise ReportError(f"{args.study}: no network run" + (f" labelled {args.label!r}" if args.label else ""))
    for specs in trainings.values():
        n, shares = loss_shares(specs[0])
        labels = sorted({s.label or "" for s in specs})
        print(f"{'; '.join(labels)} ({n:,} teacher samples)")
        for name, (samples, loss, factor) in shares.items():
            print(f"  {name}: {samples:.1%} of the samples, {loss:.1%} of the loss, mean weight {factor:.2f}x")
        if not shares:
            print("  (the task has no subsets)")
