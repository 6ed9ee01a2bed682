"""Running probes on finished runs: from a study (only the probe configs not yet done
on each run) or one at a time (``callosum probe``).

The network is the run's network as it was scored (:mod:`callosum.framework.drive.scored`):
its saved weights (lesions included) or, when that file is gone, the trained-network
cache with the run's lesions cut. A probe that raises is recorded as failed with its traceback;
the run's own rows are never touched.
"""

from __future__ import annotations

import traceback
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from sqlalchemy import Engine

from callosum.framework.store import db
from callosum.framework.plugins import registry
from callosum.framework.probes import ProbeContext, RunShape, probe_key
from callosum.framework.probes import store
from callosum.framework.probes.nulls import null_network
from callosum.framework.study import ComponentRef, RunSpec, Study
from callosum.framework.study.names import run_folder
from callosum.framework.effectors import n_controls
from callosum.framework.provenance import code_of

if TYPE_CHECKING:
    from callosum.framework.learn.networks import Network

_PROBES = 0x9_0BE5  # random-stream tag of probe trials (see callosum.framework.seeds)


@dataclass(frozen=True)
class ProbeJob:
    spec: RunSpec
    probe: ComponentRef
    run_dir: Path
    db_url: str | None = None  # where earlier probe results of the run are read
    weights: Path | None = None  # the run's weights file, when not run_dir/weights.pt (a reference run's)

    @property
    def key(self) -> str:
        return probe_key(self.probe.name, self.probe.params, self.probe.code)


@dataclass
class ProbeOutcome:
    columns: dict[str, np.ndarray] | None
    artifacts: list[tuple[str, Path]]
    error: str | None
    started_at: datetime
    finished_at: datetime

    @property
    def n_rows(self) -> int:
        return 0 if self.columns is None else len(self.columns["value"])


def context(job: ProbeJob, model: Network | None = None) -> ProbeContext:
    """The probe's context: the run's network as it was scored (:func:`~callosum.framework.drive.scored.scored_network`:
    its weights file, else the trained-network cache with the run's lesions cut), or
    ``model`` (for benchmarks)."""
    from callosum.framework.drive.scored import scored_network
    from callosum.framework.learn.trained import settle_steps

    spec = job.spec
    body, task = spec.component("body"), spec.component("task")
    rng = np.random.default_rng([spec.seed, _PROBES, int(job.key[:12], 16)])
    if model is None:
        weights = job.weights or job.run_dir / "weights.pt"
        model = scored_network(spec, body, task, weights=weights, run_dir=job.run_dir).model
        if job.probe.params.get("null"):  # a control network in place of the trained one
            model = null_network(job.probe.params["null"], spec, body, task, model)
    assert spec.rollout is not None  # probes run on network runs, whose rollout RunSpec fills in
    return ProbeContext(
        spec=spec,
        body=body,
        task=task,
        model=model,
        rollout=spec.rollout,
        settle=settle_steps(spec),
        out_dir=job.run_dir / "probes" / f"{job.probe.name}-{job.key[:8]}",
        rng=rng,
        db_url=job.db_url,
    )


def execute_probe(job: ProbeJob) -> ProbeOutcome:
    """Run one probe, catching its failure (module-level: executors pickle it)."""
    import torch

    torch.set_num_threads(1)  # as for training: tiny nets, and numba shares the cores
    started = datetime.now(timezone.utc)
    try:
        ctx = context(job)
        probe = registry().get("probe", job.probe.name).build(job.probe.params)
        result = probe.run(ctx)
        artifacts = result.artifacts + [
            (f"record-{i}", r.save(ctx.path(f"record-{i}.npz"))) for i, r in enumerate(ctx.records)
        ]
        return ProbeOutcome(result.rows.columns(), artifacts, None, started, datetime.now(timezone.utc))
    except Exception:
        return ProbeOutcome(None, [], traceback.format_exc(limit=8), started, datetime.now(timezone.utc))


def record(engine: Engine, job: ProbeJob, out: ProbeOutcome) -> None:
    store.record_probe(
        engine,
        job.spec.key,
        job.probe.name,
        job.key,
        job.probe.params,
        columns=out.columns,
        artifacts=out.artifacts,
        error=out.error,
        started_at=out.started_at,
        finished_at=out.finished_at,
    )


def pending(study: Study, engine: Engine, artifacts: Path) -> list[ProbeJob]:
    """The study's probe configs not yet finished on its finished runs."""
    finished_runs = db.finished_keys(engine, study.name)
    done = store.finished(engine, finished_runs)
    url = engine.url.render_as_string(hide_password=False)
    jobs = [
        ProbeJob(spec, ref, run_folder(artifacts, study.name, spec.key), url)
        for spec in study.runs
        if spec.key in finished_runs
        for ref in spec.probes
    ]
    unique = {(j.spec.key, j.key): j for j in jobs if (j.spec.key, j.key) not in done}
    return list(unique.values())


def run_probes(study: Study, engine: Engine, executor: Any, artifacts: Path, say: Any = print) -> dict[str, int]:
    """Run every pending probe of ``study`` through its executor; counts by status."""
    counts = {"probes_finished": 0, "probes_failed": 0}
    for job, out in executor.map(execute_probe, pending(study, engine, artifacts)):
        if isinstance(out, BaseException):  # the worker itself died
            now = datetime.now(timezone.utc)
            out = ProbeOutcome(None, [], f"{type(out).__name__}: {out}", now, now)
        try:
            record(engine, job, out)
        except ValueError:  # another driver finished the same probe first
            say(f"probe {job.probe.name} {job.key[:8]} on run {job.spec.key[:8]}: done by another driver")
            continue
        counts["probes_failed" if out.error else "probes_finished"] += 1
        say(describe(job, out))
    return counts


def describe(job: ProbeJob, out: ProbeOutcome) -> str:
    took = (out.finished_at - out.started_at).total_seconds()
    head = f"probe {job.probe.name} {job.key[:8]} on run {job.spec.key[:8]} {job.spec.label or ''}:"
    if out.error:
        return f"{head} failed after {took:.1f} s: {out.error.rstrip().splitlines()[-1]}"
    return f"{head} {out.n_rows} rows, {len(out.artifacts)} artifacts in {took:.1f} s"


def shape(spec: RunSpec) -> RunShape:
    """The run's task and untrained network, for :meth:`unfit` checks."""
    body, task = spec.component("body"), spec.component("task")
    builder = spec.component("architecture")
    return RunShape(task, builder.build(task.n_inputs, n_controls(body), task, 1.0), body)


class ProbeUsageError(Exception):
    """A ``callosum probe`` request that cannot run as given (exit status 2)."""


def parse_sets(pairs: list[str]) -> dict[str, Any]:
    """``k=v`` pairs → nested params; each value is read as TOML (``3``, ``[0, 0.5]``,
    ``"x"``), else taken as a bare string; dotted keys nest (``a.b=1``)."""
    import tomllib

    params: dict[str, Any] = {}
    for pair in pairs:
        key, sep, raw = pair.partition("=")
        if not sep or not key.strip():
            raise ProbeUsageError(f"--set {pair!r}: expected key=value")
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw
        *parents, leaf = key.strip().split(".")
        node = params
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return params


def reference_run_dir(db_url: str, key: str) -> Path:
    """Where a probe of reference run ``key`` writes its files: ``runs/reference/KEY``
    beside a SQLite database (so that they move together), else under the working directory."""
    from callosum.framework.store.paths import DEFAULT_ARTIFACTS, artifact_root

    return (artifact_root(db_url) or Path.cwd()) / DEFAULT_ARTIFACTS / "reference" / key


def probe_once(run: str, name: str, sets: list[str], db_url: str, say: Any = print, study: str | None = None) -> bool:
    """``callosum probe RUN NAME [--set k=v] [--study S]``: run one probe config on a
    finished run (skipped if that config is already done there); True unless the probe
    failed. ``study`` picks the run's weights where its key is in several studies. A run
    ``db_url`` lacks is looked up in the reference bundle: its verified weights are
    probed, the result recorded in ``db_url``, the probe's files written under
    ``runs/reference/KEY`` beside that database (:func:`reference_run_dir`)."""
    from pydantic import ValidationError

    from callosum.framework.store import results
    from callosum.framework.store.sources import run_source
    from callosum.framework.plugins import PluginError

    source = run_source(run, db_url)
    spec = results.run_spec(run, db=source.db)
    key = spec.key
    if spec.architecture is None:
        raise ProbeUsageError(f"run {key} trained no network: probes need one")
    weights = results.artifacts(key, db=source.db, name="weights", study=study)
    if not weights:
        raise ProbeUsageError(f"run {key} has no weights artifact")
    try:
        component = registry().get("probe", name)
        params = component.config(**parse_sets(sets)).model_dump(mode="json")
    except PluginError as exc:
        raise ProbeUsageError(str(exc)) from None
    except ValidationError as exc:
        raise ProbeUsageError("\n".join(f"--set {'.'.join(map(str, e['loc']))}: {e['msg']}" for e in exc.errors()))
    ref = ComponentRef(name=name, params=params, code=code_of(component.factory))
    if source.bundle is None:
        job = ProbeJob(spec, ref, weights[0].parent, db_url)
    else:  # its weights verified against their checksum; its files beside your database
        verified = results.artifact(key, "weights", db=source.db, study=study)
        job = ProbeJob(spec, ref, reference_run_dir(db_url, key), db_url, weights=verified)
    reason = component.build(params).unfit(shape(spec))
    if reason:
        raise ProbeUsageError(f"probe {name!r} does not fit run {key}: {reason}")
    if source.bundle is not None and (key, job.key) in store.finished(source.bundle.engine, [key]):
        say(f"probe {name} {job.key[:8]} on run {key[:8]} [reference]: already done in {source.bundle.describe()}")
        return True
    engine = db.connect(db_url)
    if (spec.key, job.key) in store.finished(engine, [spec.key]):
        say(f"probe {name} {job.key[:8]} on run {key[:8]}: already done")
        return True
    out = execute_probe(job)
    record(engine, job, out)
    say(describe(job, out))
    return out.error is None
