"""A run's sample rollouts, as :class:`~callosum.framework.figures.workspace.RolloutSample`:
from arrays in hand (at the end of a run) or redone from what the database holds.

Redoing them is exact: the run's first evaluation problems (its own stream, the same
draws), the same per-task step budgets, and the planner or the run's saved network
(verified weights, lesions included), driven and scored by the same code as the run.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any, TYPE_CHECKING

import numpy as np

from callosum.framework.contracts import as_problems, problem_arrays
from callosum.framework.figures.workspace import RolloutSample

if TYPE_CHECKING:
    from callosum.framework.contracts import Body, Problems, Task

ARTIFACT = "trajectories"  # the network run's figure artifact: trajectories.png
SAMPLES = 8  # rollouts drawn for one run


def sample_of(
    label: str,
    body: Body,
    task: Task,
    problems: Problems,
    traj: Any,
    outcomes: Sequence[str] | np.ndarray,
    k: int = SAMPLES,
) -> RolloutSample:
    """The first ``k`` of scored trajectories ``traj`` on ``problems`` as a sample."""
    k = min(k, len(traj), len(outcomes))
    rows = as_problems({name: np.asarray(v)[:k] for name, v in problem_arrays(problems).items()})
    targets = rows.get("targets")
    return RolloutSample(
        label=label,
        body=body,
        postures=np.asarray(traj.postures[:k]),
        lengths=np.asarray(traj.lengths[:k]),
        outcomes=[str(o) for o in list(outcomes)[:k]],
        goals=np.asarray(task.goal_postures(body, rows), dtype=float),
        targets=None if targets is None else np.asarray(targets, dtype=float),
    )


def write_figure(path: Path, sample: RolloutSample, title: str | None = None) -> Path:
    """The trajectories figure of ``sample``, saved as PNG at ``path`` (about 0.3 s)."""
    from callosum.framework.figures import save
    from callosum.framework.figures.workspace import trajectories

    return save(trajectories([sample], title=title or f"{sample.label}: first {len(sample)} rollouts"), path)


def redo(run: str, db: Any, study: str | None = None, k: int = SAMPLES) -> RolloutSample:
    """The first ``k`` rollouts of finished run ``run``, planned or driven again."""
    from callosum.framework.drive.protocol import evaluation_problems
    from callosum.framework.drive.scoring import score
    from callosum.framework.store import results as R
    from callosum.framework.study import RunSpec

    key, label, config = R.run_config(run, db=db, study=study)
    spec = RunSpec.from_resolved(config, label)
    body, task = spec.component("body"), spec.component("task")
    problems = evaluation_problems(spec, body, task)
    chain = int(spec.evaluation.chain or 0) if spec.architecture is not None else 0
    step = max(chain, 1)  # a chained run's rollouts: each chain's first movement, problems 0, c, 2c …
    m = min(k, len(problems["start"]) // step)
    rows = np.arange(m) * step
    head = as_problems({name: np.asarray(v)[: m * step] for name, v in problem_arrays(problems).items()})
    name = label or key[:8]
    if spec.architecture is None:
        traj = spec.component("planner").plan(body, task, head)
        return sample_of(name, body, task, head, traj, score(body, task, head, traj).outcome, k)
    from callosum.framework.drive.scored import score_network, scored_network

    # the saved weights (lesions included), scored as the run scored them; budgets are per
    # task, so the run's rule on the head of its problems is its own budget there
    net = scored_network(spec, body, task, weights=R.artifact(key, "weights", db=db, study=study))
    ev = score_network(net, head)
    firsts = as_problems({n: v[rows] for n, v in problem_arrays(head).items()})
    return sample_of(name, body, task, firsts, ev.first, ev.scores.outcome[rows], k)
