"""One run in full, and two runs side by side: ``callosum show`` and ``callosum diff``.

>>> from callosum.framework.store.inspection import run_record, diff_runs
>>> rec = run_record("2e10", db="sqlite:///results.db")          # doctest: +SKIP
>>> rec.label, rec.status, rec.config["planner"]["name"]          # doctest: +SKIP
('p2p nf1', 'finished', 'nf1')
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

from sqlalchemy import Engine, select
from sqlalchemy.orm import Session, selectinload

from callosum.framework.store.engines import DEFAULT_URL
from callosum.framework.store.paths import path_resolver
from callosum.framework.store.reading import engine_for, run_provenance, shown_db
from callosum.framework.store.schema import RunRow, StudyRow, flatten
from callosum.framework.store.metric import Metric

_MISSING = "—"


@dataclass
class RunRecord:
    """Everything the database holds about one run of one study."""

    study: str
    key: str
    label: str | None
    status: str
    seed: int
    config: dict[str, Any]
    error: str | None
    started_at: datetime | None
    finished_at: datetime | None
    duration_s: float | None
    metrics: list[Metric] = field(default_factory=list)
    artifacts: list[tuple[str, str, str, int]] = field(default_factory=list)  # name, path, sha256, bytes
    provenance: dict[str, Any] = field(default_factory=dict)  # code ids, packages, git, python, platform

    def last_metrics(self) -> dict[str, float]:
        """Each metric's value at its last step (a learning curve's last epoch)."""
        out: dict[str, tuple[int, float]] = {}
        for name, step, value in self.metrics:
            if name not in out or step >= out[name][0]:
                out[name] = (step, value)
        return {name: value for name, (_, value) in out.items()}


def run_record(run: str, db: str | Engine = DEFAULT_URL, *, study: str | None = None) -> RunRecord:
    """The run whose key starts with ``run`` (in ``study``, if given), of any status.
    Raises KeyError naming the candidates when none or several match, or when the key
    is in several studies and ``study`` is not given."""
    with engine_for(db) as engine, Session(engine) as session:
        resolve = path_resolver(engine)  # artifacts' paths, absolute (stored relative to the database)
        query = (
            select(RunRow, StudyRow.name)
            .join(StudyRow)
            .where(RunRow.key.startswith(run))
            .options(selectinload(RunRow.metrics), selectinload(RunRow.artifacts))
        )
        if study is not None:
            query = query.where(StudyRow.name == study)
        rows = session.execute(query).all()
        keys = sorted({r.key for r, _ in rows})
        where = f"{shown_db(db)}" + (f" study {study!r}" if study else "")
        if len(keys) != 1:
            raise KeyError(
                f"run {run!r}: {len(keys)} runs match in {where}"
                + (f" ({', '.join(k[:12] for k in keys[:5])})" if keys else "")
            )
        if len(rows) > 1:
            studies = ", ".join(sorted(s for _, s in rows))
            raise KeyError(f"run {run!r} is in several studies ({studies}): choose one with --study")
        row, study_name = rows[0]
        return RunRecord(
            study=study_name,
            key=row.key,
            label=row.label,
            status=row.status,
            seed=row.seed,
            config=json.loads(row.config),
            error=row.error,
            started_at=row.started_at,
            finished_at=row.finished_at,
            duration_s=row.duration_s,
            metrics=[Metric(m.name, m.step, m.value) for m in sorted(row.metrics, key=lambda m: m.id)],
            artifacts=[(a.name, str(resolve(a.path)), a.sha256, a.bytes) for a in row.artifacts],
            provenance=run_provenance(session, row),
        )


def config_diff(a: RunRecord, b: RunRecord) -> list[tuple[str, Any, Any]]:
    """(dotted key, value in a, value in b) for every resolved-config value and component
    code id (``code.<field>``) that differs; a key one run lacks shows as ``—``."""
    code = lambda rec: {f"code.{k}": v for k, v in rec.provenance.get("code", {}).items()}
    fa, fb = flatten(a.config) | code(a), flatten(b.config) | code(b)
    keys = list(dict.fromkeys([*fa, *fb]))
    return [(k, fa.get(k, _MISSING), fb.get(k, _MISSING)) for k in keys if fa.get(k, _MISSING) != fb.get(k, _MISSING)]


def metric_diff(a: RunRecord, b: RunRecord, *, all_metrics: bool = False) -> list[tuple[str, float, float, float]]:
    """(metric, a, b, b − a) at each metric's last step, for metrics that differ (all
    of them with ``all_metrics``); a metric one run lacks is NaN there."""
    ma, mb = a.last_metrics(), b.last_metrics()
    out = []
    for name in dict.fromkeys([*ma, *mb]):
        va, vb = ma.get(name, math.nan), mb.get(name, math.nan)
        same = va == vb or (math.isnan(va) and math.isnan(vb))
        if all_metrics or not same:
            out.append((name, va, vb, vb - va))
    return out


def describe_run(rec: RunRecord) -> list[str]:
    """``callosum show``: the run as plain text lines."""
    lines = [
        f"run       {rec.key}",
        f"study     {rec.study}",
        f"label     {rec.label or ''}",
        f"status    {rec.status}",
        f"seed      {rec.seed}",
    ]
    if rec.started_at is not None:
        lines.append(f"started   {rec.started_at.isoformat(timespec='seconds')}")
    if rec.duration_s is not None:
        lines.append(f"duration  {rec.duration_s:.1f} s")
    lines += ["", "config (resolved):"]
    lines += [f"  {k} = {json.dumps(v)}" for k, v in flatten(rec.config).items()]
    if rec.provenance:
        lines += ["", "provenance:"]
        lines += [f"  code.{k} = {v}" for k, v in rec.provenance.get("code", {}).items()]
        lines += [f"  packages.{k} = {v}" for k, v in rec.provenance.get("packages", {}).items()]
        lines += [f"  {k} = {rec.provenance[k]}" for k in ("git", "python", "platform") if k in rec.provenance]
    last = rec.last_metrics()
    steps: dict[str, int] = {}
    for name, step, _ in rec.metrics:
        steps[name] = steps.get(name, 0) + 1
    if last:
        lines += ["", "metrics (last step):"]
        width = max(map(len, last))
        for name, value in last.items():
            curve = f"  ({steps[name]} steps)" if steps[name] > 1 else ""
            lines.append(f"  {name:<{width}}  {value:.6g}{curve}")
    if rec.artifacts:
        lines += ["", "artifacts:"]
        lines += [f"  {name}  {path}  ({size} bytes, sha256 {sha[:12]}…)" for name, path, sha, size in rec.artifacts]
    if rec.error:
        lines += ["", "error:"]
        lines += [f"  {line}" for line in rec.error.rstrip().splitlines()]
    return lines
