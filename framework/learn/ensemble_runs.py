"""A row's runs trained as one ensemble, each stored as its own run (issue 31): the
runs of a study that differ only in their seed (a row of Table 1) are trained together
by :func:`.ensemble.train_pairs_ensemble` and each seed's network goes into the
trained-network cache under its own run's key (:func:`.trained.network_meta`), with the
arrays :func:`.trained.trained_network` stores (``param.*`` and the training metrics).
A run of the row then takes its network from the cache as if it had trained it alone,
so it is keyed, scored, probed and stored exactly as today.

The worker calls :func:`ensemble_reason` on a row's specs (None: the row can train as
one) and then :func:`train_row` once before the row's runs, or inside the first of them.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Sequence

import numpy as np

from callosum.framework.learn.trained import build_network, network_meta, training_dataset
from callosum.framework.seeds import training_seed
from callosum.framework.store.cache import cached_arrays
from callosum.framework.store.metric import Metric

if TYPE_CHECKING:
    from callosum.framework.contracts import ArchitectureBuilder, Body, Planner, Task
    from callosum.framework.learn.networks import Network
    from callosum.framework.study import RunSpec


class _Missing(Exception):
    """Raised by a cache probe's build: the entry is not there."""


def _row_meta(spec: RunSpec) -> dict[str, Any]:
    meta = network_meta(spec)
    return meta | {"run": {k: v for k, v in meta["run"].items() if k != "seed"}}


def ensemble_reason(specs: Sequence[RunSpec]) -> str | None:
    """Why these runs cannot train as one ensemble (None: they can): they must be
    network runs trained on pairs without relabelling or select, differing in their seed
    alone (everything else of their network's cache key equal), seeds distinct."""
    if not specs:
        return "no runs"
    for spec in specs:
        cfg = spec.training
        if cfg is None:
            return f"{spec.label}: not a network run"
        if cfg.sequence is not None:
            return f"{spec.label}: a recurrent network (trained through time)"
        if cfg.relabel is not None:
            return f"{spec.label}: training.relabel (the ensemble has no relabelling rounds yet)"
        if cfg.select is not None:
            return f"{spec.label}: training.select"
    first = _row_meta(specs[0])
    if any(_row_meta(spec) != first for spec in specs[1:]):
        return "the runs differ in more than their seed"
    if len({spec.seed for spec in specs}) != len(specs):
        return "two runs share a seed"
    return None


def _cached(spec: RunSpec) -> dict[str, np.ndarray] | None:
    """The run's cached network arrays, or None (nothing is built)."""

    def missing() -> dict[str, np.ndarray]:
        raise _Missing

    try:
        return cached_arrays("network", network_meta(spec), missing)
    except _Missing:
        return None


def _given(arrays: dict[str, np.ndarray]) -> Callable[[], dict[str, np.ndarray]]:
    return lambda: arrays


def train_row(
    specs: Sequence[RunSpec],
    body: Body,
    task: Task,
    row_dir: Path,
    planner: Planner | None = None,
    builder: ArchitectureBuilder | None = None,
    device: str = "cpu",
) -> list[tuple[Network, list[Metric]]]:
    """Each run's trained network and training metrics, as
    :func:`~callosum.framework.learn.trained.trained_network` gives them: the runs whose
    networks are not cached yet are trained as one ensemble (its checkpoint in
    ``row_dir``), then stored under their own keys. ``planner``/``builder``: the row's
    built teacher and architecture (built here when not given)."""
    import torch

    from callosum.framework.learn.ensemble import train_pairs_ensemble

    reason = ensemble_reason(specs)
    if reason is not None:
        raise ValueError(f"these runs cannot train as one ensemble: {reason}")
    arrays: dict[int, dict[str, np.ndarray]] = {}
    for i, spec in enumerate(specs):
        found = _cached(spec)
        if found is not None:
            arrays[i] = found
    todo = [i for i in range(len(specs)) if i not in arrays]
    if todo:
        spec0 = specs[todo[0]]
        assert spec0.training is not None  # ensemble_reason: network runs
        teacher = planner if planner is not None else spec0.component("planner")
        dataset = training_dataset(spec0, body, task, teacher)
        models = [build_network(specs[i], body, task, builder) for i in todo]
        seeds = [training_seed(specs[i].seed) for i in todo]
        row_dir.mkdir(parents=True, exist_ok=True)
        results = train_pairs_ensemble(models, dataset, spec0.training, seeds, row_dir / "ensemble.pt", device=device)
        for i, model, result in zip(todo, models, results):
            names, steps, values = zip(*result.metrics)
            trained = {f"param.{k}": v.numpy() for k, v in model.state_dict().items()}
            trained |= {
                "metric.name": np.array(names),
                "metric.step": np.array(steps),
                "metric.value": np.array(values),
            }
            arrays[i] = cached_arrays("network", network_meta(specs[i]), _given(trained))
    out = []
    for i, spec in enumerate(specs):
        model = build_network(spec, body, task, builder)
        got = arrays[i]
        params = {k[len("param.") :]: torch.from_numpy(np.array(v)) for k, v in got.items() if k.startswith("param.")}
        model.load_state_dict(params)
        columns = (got["metric.name"].tolist(), got["metric.step"].tolist(), got["metric.value"].tolist())
        out.append((model, [Metric(*m) for m in zip(*columns)]))
    return out
