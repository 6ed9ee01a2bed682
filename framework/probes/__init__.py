"""The probe contract: what a probe plugin receives (:class:`ProbeContext`) and returns
(:class:`ProbeResult`: tidy rows and artifacts).

A probe object (built by a ``callosum_probes`` component from its pydantic config)
provides ``unfit(shape)`` → a reason it cannot run on a run of this :class:`RunShape`
(task and untrained network), or None (checked when the study is validated, so a misplaced probe
is a ``file:line`` error, not a failure after training), and ``run(context)`` →
:class:`ProbeResult`. Trials come from :meth:`ProbeContext.collect`, which records
hidden activity through the ordinary rollout (:mod:`callosum.framework.probes.record`).
A probe that needs an optional part of the network contract returns
:func:`callosum.framework.capabilities.missing_capability` from ``unfit`` (it names the
missing member). The protocol a probe object satisfies, and :class:`RunShape`, are in
:mod:`callosum.framework.contracts` (below this layer: a study's checks call ``unfit``).
Plugin authors import these names from :mod:`callosum.api`.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping

import numpy as np

from callosum.framework.configs import RolloutConfig
from callosum.framework.contracts import RunShape as RunShape  # a probe's unfit(shape) sees one
from callosum.framework.contracts import as_problems, problem_arrays
from callosum.framework.probes.record import Record, Units, collect, units_of

if TYPE_CHECKING:
    from callosum.framework.contracts import Body, Problems, Task
    from callosum.framework.drive.rollout import Evaluation
    from callosum.framework.study import RunSpec
    from callosum.framework.learn.networks import Network

COLUMNS = ("unit", "layer", "side", "condition", "step", "name", "value")
"""Columns of a probe's rows (the table adds run, probe and probe key). ``unit`` is the
unit's index in the record's unit axis (−1 for population rows); ``step`` indexes
within a condition (a start location, a time step, a lesion fraction …)."""


def probe_key(name: str, params: Mapping[str, Any], code: str = "") -> str:
    """Hash of a probe's name, full params and code id: results are keyed by (run, this)."""
    blob: dict[str, Any] = {"probe": name, "params": dict(params)} | ({"code": code} if code else {})
    text = json.dumps(blob, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


class Rows:
    """Accumulates tidy rows column-wise, so probes add whole arrays at once."""

    def __init__(self, units: Units) -> None:
        self.units = units
        self._parts: list[dict[str, np.ndarray]] = []

    def per_unit(
        self, name: str, values: np.ndarray, condition: Any = "", step: Any = 0, units: np.ndarray | None = None
    ) -> None:
        """Rows for ``values`` (unit[, k]) of the units ``units`` (default: all), each
        column k labelled by ``condition[k]`` and ``step[k]`` (scalars broadcast)."""
        idx = np.arange(len(self.units)) if units is None else np.asarray(units)
        if not len(idx):
            return
        v = np.asarray(values, dtype=float).reshape(len(idx), -1)
        k = v.shape[1]
        cond = np.broadcast_to(np.asarray(condition, dtype=str), (k,))
        stp = np.broadcast_to(np.asarray(step, dtype=np.int64), (k,))
        self._parts.append(
            {
                "unit": np.repeat(idx, k),
                "layer": np.repeat(self.units.layer[idx], k),
                "side": np.repeat(self.units.side[idx], k),
                "condition": np.tile(cond, len(idx)),
                "step": np.tile(stp, len(idx)),
                "name": np.full(len(idx) * k, name),
                "value": v.ravel(),
            }
        )

    def population(
        self, name: str, values: Any, condition: Any = "", step: Any = 0, layer: str = "", side: str = ""
    ) -> None:
        """Rows about the population (or a layer or side of it): unit −1."""
        v = np.atleast_1d(np.asarray(values, dtype=float)).ravel()
        n = len(v)
        self._parts.append(
            {
                "unit": np.full(n, -1),
                "layer": np.full(n, layer),
                "side": np.full(n, side),
                "condition": np.broadcast_to(np.asarray(condition, dtype=str), (n,)),
                "step": np.broadcast_to(np.asarray(step, dtype=np.int64), (n,)),
                "name": np.full(n, name),
                "value": v,
            }
        )

    def columns(self) -> dict[str, np.ndarray]:
        if not self._parts:
            return {c: np.array([]) for c in COLUMNS}
        return {c: np.concatenate([p[c] for p in self._parts]) for c in COLUMNS}

    def __len__(self) -> int:
        return sum(len(p["value"]) for p in self._parts)


@dataclass
class ProbeResult:
    """What a probe's ``run`` returns: its tidy :class:`Rows` and its artifacts, (name,
    path) pairs of files it wrote (``ProbeContext.path``, ``ProbeContext.figure``)."""

    rows: Rows
    artifacts: list[tuple[str, Path]] = field(default_factory=list)


@dataclass
class ProbeContext:
    """Everything a probe may use: the run, its trained network, and trial collection."""

    spec: RunSpec
    body: Body
    task: Task
    model: Network
    rollout: RolloutConfig
    settle: int
    out_dir: Path
    rng: np.random.Generator
    records: list[Record] = field(default_factory=list)  # saved as the probe's record artifacts
    db_url: str | None = None
    _own: Problems | None = field(default=None, init=False, repr=False)  # the run's evaluation problems

    @property
    def units(self) -> Units:
        return units_of(self.model, self.task.n_inputs, self.body)

    def rows(self) -> Rows:
        return Rows(self.units)

    def collect(self, problems: Mapping[str, np.ndarray] | Problems, keep: bool = True, **kw: Any) -> Record:
        """:func:`callosum.framework.probes.record.collect` with this run's network and settle;
        ``keep`` saves the record as an artifact (off for very large scans)."""
        rec = collect(self.model, self.body, self.task, as_problems(problems), self.rollout, settle=self.settle, **kw)
        if keep:
            self.records.append(rec)
        return rec

    def problems(self, n: int) -> Problems:
        """The first ``n`` of the run's own evaluation problems (the very problems its
        metrics were scored on, subset included); at most ``evaluation.n`` of them."""
        if self._own is None:
            from callosum.framework.drive.protocol import evaluation_problems

            self._own = evaluation_problems(self.spec, self.body, self.task)
        return as_problems({k: np.asarray(v)[:n] for k, v in problem_arrays(self._own).items()})

    def budget(self, n: int) -> np.ndarray:
        """The run's per-task step budget on its first ``n`` evaluation problems (the
        planner's own steps on each, scaled as the run's evaluation scaled them)."""
        from callosum.framework.drive.protocol import planner_reference, step_budget

        spec = self.spec
        if spec.planner is None:  # a trainer's run without one: every task gets rollout.max_steps
            return step_budget(spec, None, min(n, spec.evaluation.n))
        reference = planner_reference(spec, self.body, self.task, self.problems(spec.evaluation.n))
        return step_budget(spec, reference)[:n]

    def score(self, problems: Problems, budget: np.ndarray | None, model: Network | None = None) -> Evaluation:
        """``model`` (default: the run's network) driven and scored on ``problems`` within
        ``budget`` exactly as the run scored its own
        (:func:`~callosum.framework.drive.scored.score_network`: this context's rollout and
        settle steps, chained if the run was); with :meth:`problems` and :meth:`budget`,
        the intact network's score is the run's stored one."""
        from callosum.framework.drive.scored import ScoredNetwork, score_network

        net = ScoredNetwork(self.spec, self.body, self.task, self.model, self.settle, self.rollout)
        return score_network(net if model is None else net.with_model(model), problems, budget=budget)

    def earlier(self, probe: str) -> Any:
        """Finished results of another probe on this run (a DataFrame, columns of
        :data:`callosum.framework.probes.store.RESULT_COLUMNS`), e.g. the units it classed."""
        from callosum.framework.store.db import connect
        from callosum.framework.probes import store

        if self.db_url is None:
            raise ValueError(f"no results database to read probe {probe!r} from")
        engine = connect(self.db_url)
        try:
            return store.frame(engine, [self.spec.key], probe)
        finally:
            engine.dispose()

    def path(self, name: str) -> Path:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        return self.out_dir / name

    def figure(self, fig: Any, name: str) -> tuple[str, Path]:
        """Save a matplotlib figure as ``name``.png and close it; returns the artifact."""
        import matplotlib.pyplot as plt

        path = self.path(f"{name}.png")
        fig.savefig(path, dpi=90)
        plt.close(fig)
        return name, path


def pyplot() -> Any:
    """matplotlib.pyplot on the headless Agg backend (probes run without a display)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def unit_panels(names: list[str], size: tuple[float, float] = (1.6, 1.6), **kw: Any) -> tuple[Any, list[Any]]:
    """A near-square grid of one panel per unit (the dissertation's per-unit figures),
    each titled with its unit's name, spare panels hidden; returns (figure, panels)."""
    plt = pyplot()
    cols = int(np.ceil(np.sqrt(len(names))))
    rows = int(np.ceil(len(names) / cols))
    fig, axes = plt.subplots(
        rows, cols, figsize=(size[0] * cols, size[1] * rows + 0.4), squeeze=False, layout="constrained", **kw
    )
    panels = list(axes.ravel())
    for ax in panels[len(names) :]:
        ax.set_axis_off()
    for ax, name in zip(panels, names):
        ax.set_title(name, fontsize=7)
    return fig, panels[: len(names)]
