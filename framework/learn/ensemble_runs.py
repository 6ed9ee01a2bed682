"""A row's runs trained as one ensemble, each stored as its own run (issue 31): the
runs of a study that differ only in their seed (a row of Table 1) are trained together
by :func:`.ensemble.train_pairs_ensemble` and each seed's network goes into the
trained-network cache under its own run's key (:func:`.trained.network_meta`), with the
arrays :func:`.trained.trained_network` stores (``param.*`` and the training metrics).
A run of the row then takes its network from the cache as if it had trained it alone,
so it is keyed, scored, probed and stored exactly as today.

A seed's network is the same, bit for bit, in an ensemble of its row as in an ensemble
of its own (tests/test_ensemble.py), so every run that can train in an ensemble does
(:func:`.ensemble_rules.ensemble_trains`): alone (a row of one) or with its row, its numbers are the
same. The runner hands a worker a row (:attr:`~callosum.framework.worker.Job.row`); the
worker calls :func:`train_row` before the row's first run, and the row's other runs,
queued behind it, find their networks in the cache.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Sequence

import numpy as np

from callosum.framework.learn.ensemble_rules import network_reason, spec_reason
from callosum.framework.learn.trained import build_network, network_arrays, network_meta, training_dataset
from callosum.framework.seeds import training_seed
from callosum.framework.store.cache import build_lock, cached_arrays, content_key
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
    network runs trained on pairs without select, differing in their seed alone
    (everything else of their network's cache key equal), seeds distinct."""
    if not specs:
        return "no runs"
    for spec in specs:
        reason = spec_reason(spec)
        if reason is not None:
            return reason
    first = _row_meta(specs[0])
    if any(_row_meta(spec) != first for spec in specs[1:]):
        return "the runs differ in more than their seed"
    if len({spec.seed for spec in specs}) != len(specs):
        return "two runs share a seed"
    return None


def row_key(spec: RunSpec) -> str:
    """What the runs of one row share: their network's cache key but the seed."""
    return content_key(_row_meta(spec))


def ensemble_key(row: Sequence[RunSpec]) -> str:
    """One ensemble of a row: the row's key and its seeds (a row cut in parts trains
    each part under its own lock, so two workers can train one row)."""
    return content_key(_row_meta(row[0]) | {"seeds": [spec.seed for spec in row]})


def equal_parts(row: tuple[RunSpec, ...], most: int | None) -> list[tuple[RunSpec, ...]]:
    """``row`` cut, in order, into the fewest parts of at most ``most`` runs (None: one
    part), their sizes differing by one at most: 6 seeds at most 4 are 3 + 3, not 4 + 2,
    so that no part is the critical path alone."""
    n = len(row)
    parts = 1 if most is None else -(-n // most)
    bounds = [n * i // parts for i in range(parts + 1)]
    return [row[a:b] for a, b in zip(bounds, bounds[1:])]


def seed_rows(specs: Sequence[RunSpec], most: int | None = None) -> dict[str, tuple[RunSpec, ...]]:
    """Each run's ensemble (by run key): the runs of ``specs`` that train as one ensemble
    with it, one run per network (runs sharing a network, such as lesions of it, train
    it once), in study order; runs in no row of two or more are left out.
    ``most``: at most this many seeds in one ensemble (the study's ``ensemble_seeds``),
    a longer row cut by :func:`equal_parts` (a part may be one seed, which trains
    alone); a seed's network is the same in any of them."""
    net = {spec.key: content_key(network_meta(spec)) for spec in specs}  # run key -> its network's
    networks: dict[str, RunSpec] = {}
    for spec in specs:
        if ensemble_reason([spec]) is None:
            networks.setdefault(net[spec.key], spec)
    groups: dict[str, list[RunSpec]] = {}
    for spec in networks.values():
        groups.setdefault(row_key(spec), []).append(spec)
    rows = {key: tuple(group) for key, group in groups.items() if len(group) > 1 and ensemble_reason(group) is None}
    # a run sharing a seed's network (a lesion of it) waits on that seed's part
    parts = {net[spec.key]: part for row in rows.values() for part in equal_parts(row, most) for spec in part}
    return {spec.key: parts[net[spec.key]] for spec in specs if net[spec.key] in parts}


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


def _train(
    specs: Sequence[RunSpec],
    todo: list[int],
    body: Body,
    task: Task,
    row_dir: Path,
    planner: Planner | None,
    builder: ArchitectureBuilder | None,
    device: str,
) -> dict[int, dict[str, np.ndarray]]:
    """Train runs ``todo`` of the row as one ensemble; each one's arrays, cached under its key."""
    from callosum.framework.learn.ensemble import train_pairs_ensemble
    from callosum.framework.learn.ensemble_sequences import train_sequences_ensemble

    spec0 = specs[todo[0]]
    assert spec0.training is not None  # ensemble_reason: network runs
    teacher = planner if planner is not None else spec0.component("planner")
    dataset = training_dataset(spec0, body, task, teacher)
    models = [build_network(specs[i], body, task, builder) for i in todo]
    cfg = spec0.training
    reason = next((r for r in (network_reason(m, cfg) for m in models) if r is not None), None)
    if reason is not None:
        raise ValueError(f"these runs cannot train as one ensemble: {reason}")
    seeds = [training_seed(specs[i].seed) for i in todo]
    row_dir.mkdir(parents=True, exist_ok=True)
    checkpoint = row_dir / "ensemble.pt"
    if cfg.sequence is not None:
        results = train_sequences_ensemble(models, dataset, cfg, seeds, checkpoint, device=device)
    else:
        results = train_pairs_ensemble(
            models, dataset, cfg, seeds, checkpoint, device=device, planner=teacher, rollout=spec0.rollout
        )
    arrays = {}
    for i, model, result in zip(todo, models, results):
        arrays[i] = cached_arrays("network", network_meta(specs[i]), _given(network_arrays(model, result)))
    return arrays


def train_row(
    specs: Sequence[RunSpec],
    body: Body,
    task: Task,
    row_dir: Path,
    planner: Planner | None = None,
    builder: ArchitectureBuilder | None = None,
    device: str = "cpu",
    while_waiting: Callable[[Callable[[], bool]], None] | None = None,
) -> list[tuple[Network, list[Metric]]]:
    """Each run's trained network and training metrics, as
    :func:`~callosum.framework.learn.trained.trained_network` gives them: the runs whose
    networks are not cached yet are trained as one ensemble (its checkpoint in
    ``row_dir``), then stored under their own keys. ``planner``/``builder``: the row's
    built teacher and architecture (built here when not given); ``while_waiting``: what
    to do first when another process is training the row."""
    import torch

    reason = ensemble_reason(specs)
    if reason is not None:
        raise ValueError(f"these runs cannot train as one ensemble: {reason}")
    # one row trains once: a second worker given a run of the row waits here, then finds it cached
    with build_lock("ensemble", {"ensemble": ensemble_key(specs)}, while_waiting=while_waiting):
        arrays: dict[int, dict[str, np.ndarray]] = {}
        for i, spec in enumerate(specs):
            found = _cached(spec)
            if found is not None:
                arrays[i] = found
        todo = [i for i in range(len(specs)) if i not in arrays]
        if todo:
            arrays |= _train(specs, todo, body, task, row_dir, planner, builder, device)
    out = []
    for i, spec in enumerate(specs):
        model = build_network(spec, body, task, builder)
        got = arrays[i]
        params = {k[len("param.") :]: torch.from_numpy(np.array(v)) for k, v in got.items() if k.startswith("param.")}
        model.load_state_dict(params)
        columns = (got["metric.name"].tolist(), got["metric.step"].tolist(), got["metric.value"].tolist())
        out.append((model, [Metric(*m) for m in zip(*columns)]))
    return out
