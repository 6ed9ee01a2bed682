"""The evaluation protocol (DESIGN §7): which problems a run is scored on, how many steps
a network gets for each, and the metrics every scored run reports.

Kept apart from the runner so that planner runs, network runs, ``callosum evaluate`` and
the probes all score by the same rules.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, cast

import numpy as np

from callosum.framework.contracts import as_problems, problem_arrays
from callosum.framework.store.cores import borrowing
from callosum.framework.store.cache import cached_arrays
from callosum.framework.drive.scoring import Scores, score
from callosum.framework.seeds import evaluation_rng
from callosum.framework.store.metric import Metric

if TYPE_CHECKING:
    from callosum.framework.contracts import Body, Problems, SubsetTask, Task
    from callosum.framework.study import RunSpec


def evaluation_problems(spec: RunSpec, body: Body, task: Task) -> Problems:
    """``evaluation.n`` novel problems from the run's evaluation stream (``test`` or
    ``tune``); with a ``subset``, the first n of that kind."""
    rng = evaluation_rng(spec.seed, spec.evaluation.stream)
    return draw_problems(task, body, spec.evaluation.n, rng, spec.evaluation.subset)


def draw_problems(task: Task, body: Body, n: int, rng: np.random.Generator, subset: str | None = None) -> Problems:
    """``n`` problems drawn with ``rng``; with a ``subset``, the first n of that kind."""
    if subset is None:
        return task.sample(body, n, rng)
    # a subset names one of the task's subsets (checked with the study), so the task has them
    keep, parts, found = cast("SubsetTask", task).subsets[subset], [], 0
    while found < n:
        drawn = problem_arrays(task.sample(body, n, rng))
        mask = keep(as_problems(drawn))
        parts.append({k: v[mask] for k, v in drawn.items()})
        found += int(mask.sum())
    return as_problems({k: np.concatenate([p[k] for p in parts])[:n] for k in parts[0]})


@dataclass(frozen=True)
class PlannerReference:
    """The run's planner on the run's own evaluation problems: its steps per task and
    whether it reached (the yardstick of a network's step budget and path length)."""

    steps: np.ndarray  # (n,) int
    reached: np.ndarray  # (n,) bool

    def budget(self, factor: float, margin: int, cap: int) -> np.ndarray:
        """Per task: ``factor`` × the planner's steps + ``margin``, at most ``cap``; a task
        the planner did not reach gets the cap (there is no length to scale)."""
        scaled = np.ceil(factor * self.steps).astype(np.int64) + margin
        return np.where(self.reached, np.minimum(scaled, cap), cap)


def step_budget(spec: RunSpec, reference: PlannerReference | None, n: int | None = None) -> np.ndarray:
    """The run's per-task step budget on the problems of ``reference``: its
    ``evaluation.budget_factor`` × the planner's steps + ``budget_margin``, at most the
    rollout's ``max_steps``; with no reference (a trainer's run without a planner), the
    ``max_steps`` for each of ``n`` tasks."""
    assert spec.rollout is not None  # a network run: RunSpec fills its rollout config in
    cfg = spec.evaluation
    if reference is None:
        assert n is not None, "a budget without a planner's reference needs the number of tasks"
        return np.full(n, spec.rollout.max_steps, dtype=np.int64)
    return reference.budget(cfg.budget_factor, cfg.budget_margin, spec.rollout.max_steps)


def planner_reference(
    spec: RunSpec, body: Body, task: Task, problems: Problems, cache: bool = True
) -> PlannerReference:
    """Plan the problems with the run's planner. The run's own evaluation problems are
    planned once (cached by everything that determines them); ``cache=False`` for
    problems from elsewhere (``callosum evaluate --problems``)."""

    def plan() -> dict[str, np.ndarray]:
        with borrowing():  # the threads of a worker waiting on a row's training, if any
            traj = spec.component("planner").plan(body, task, problems)
        return {"steps": traj.steps, "reached": score(body, task, problems, traj).outcome == "reached"}

    if not cache:
        arrays = plan()
        return PlannerReference(arrays["steps"], arrays["reached"])
    resolved = spec.resolved()
    meta = {
        "format": 1,
        **{k: resolved[k] for k in ("body", "task", "planner", "seed")},
        "evaluation": {k: resolved["evaluation"].get(k) for k in ("n", "stream", "subset")},
    }
    code = {k: v for k, v in spec.code.items() if k in ("body", "task", "planner")}
    if code:  # the code that samples and plans the problems
        meta["code"] = code
    arrays = cached_arrays("planner-reference", meta, plan)
    return PlannerReference(np.asarray(arrays["steps"]), np.asarray(arrays["reached"]))


def metric_name(outcome: str) -> str:
    return outcome.replace(" ", "_")


def outcome_metrics(scores: Scores, finals: np.ndarray, steps: np.ndarray, goals: np.ndarray) -> list[Metric]:
    """Outcome rates, mean steps, and how far from the goal posture trajectories end
    (degrees, Euclidean; NaN for touch goals, which have no single goal posture)."""
    metrics = [Metric(metric_name(k), 0, v) for k, v in scores.rates().items()]
    error = np.linalg.norm(finals - goals, axis=1)
    final = float(np.nanmean(error)) if np.isfinite(error).any() else float("nan")
    return metrics + [Metric("mean_steps", 0, float(np.mean(steps))), Metric("final_goal_error_deg", 0, final)]


def strict_metrics(scores: Scores) -> list[Metric]:
    """Outcome rates under the task's strict reading of "reached", as ``<outcome>_strict``."""
    return [Metric(f"{metric_name(k)}_strict", 0, v) for k, v in scores.rates().items() if k != "thick contact"]


def path_metrics(reference: PlannerReference, scores: Scores, steps: np.ndarray) -> list[Metric]:
    """The planner's mean steps on the same tasks, and ``path_ratio``: the mean over tasks
    both reached of network steps / planner steps (1 = as direct as the teacher; a net
    that wanders before it arrives shows here, not in ``reached``)."""
    ref_steps, ref_reached = reference.steps[: len(steps)], reference.reached[: len(steps)]  # whole chains only
    both = (scores.outcome == "reached") & ref_reached & (ref_steps > 0)
    ratio = float(np.mean(steps[both] / ref_steps[both])) if both.any() else float("nan")
    return [Metric("planner_mean_steps", 0, float(np.mean(ref_steps))), Metric("path_ratio", 0, ratio)]


def require_chained(body: Body, task: Task, problems: Problems, what: str) -> None:
    """Refuse chains of problems that do not chain: each goal must be the next start."""
    goals = task.goal_postures(body, problems)
    if len(goals) > 1 and not np.allclose(goals[:-1], np.asarray(problems["start"])[1:], equal_nan=True):
        raise ValueError(f"{what} needs chained problems: set the task's continuous = {{ enabled = true }}")
