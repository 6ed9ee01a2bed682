"""Which of a study's runs the results show by default: the study file's own runs, and
beside them the runs of its last ``--set`` run, each with the overrides that made it.

``callosum run FILE --set KEY=VALUE`` records runs whose configs are the file's with the
overrides in; the study's current runs are then those, and the file's own runs would
read as retired. :func:`shown_runs` puts them back beside each other: it reads the study
file where it was run from (the path recorded, from the working directory, else from a
SQLite database's folder) and validates it as it stands, without overrides; a current run
whose config is none of the file's is a ``--set`` run, shown after the file's run it is
nearest to, with ``overrides``: the ``key=value`` pairs where their configs differ (keys
the run lacks, config fields added since, left out). The file is read only when the
study has runs outside its current list (so a study never run with ``--set`` costs
nothing); a file that is gone, moved, no longer valid, or edited since its current runs
started (then it no longer says what they were run from) leaves the current runs as
they are, without overrides.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from datetime import datetime, timezone
from functools import lru_cache
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, select

from callosum.framework.store.paths import artifact_root
from callosum.framework.store.reading import engine_for, study_row
from callosum.framework.store.schema import RunRow, flatten


OwnRuns = list[tuple[str, dict[str, Any], dict[str, str], str | None]]  # the file's runs: key, config, code ids, label


@dataclass
class Shown:
    """Run keys in the order the results list them, and each ``--set`` run's overrides
    (``"training.epochs=5, rollout.eta=2"``) by key."""

    keys: list[str]
    overrides: dict[str, str] = field(default_factory=dict)


def shown_runs(study: str, rows: list[RunRow], db: str | Engine) -> Shown:
    """The runs shown by default among ``rows`` (every run of ``study``): the current
    ones and, when some are ``--set`` runs of the study file, the file's own beside them."""
    from sqlalchemy.orm import Session

    with engine_for(db) as engine, Session(engine) as session:
        row = study_row(session, study)
        current = [c.key for c in sorted(row.current, key=lambda c: c.position)] if row is not None else []
        if row is None or not current or {r.key for r in rows} <= set(current):
            return Shown(current or [r.key for r in rows])
        path, root = row.path, artifact_root(engine)
        query = select(RunRow.key, RunRow.provenance).where(RunRow.study_id == row.id)
        codes = {k: json.loads(p or "{}").get("code", {}) for k, p in session.execute(query)}
    starts = [_utc(r.started_at) for r in rows if r.key in set(current) and r.started_at is not None]
    own = _file_configs(study, path, root, max(starts, default=None))
    return Shown(current) if own is None else _beside(current, rows, own, codes)


def _utc(moment: datetime) -> datetime:
    return moment if moment.tzinfo else moment.replace(tzinfo=timezone.utc)  # SQLite: naive UTC


def _file_configs(study: str, recorded: str, root: Path | None, newest: datetime | None) -> OwnRuns | None:
    """(key, resolved config, code ids, label) of each run of the study file as it
    stands, or None (no such file, not valid, or changed after ``newest``, its newest
    current run's start)."""
    path = study_file(recorded, root)
    if path is None:
        return None
    stat = path.stat()
    if newest is not None and datetime.fromtimestamp(stat.st_mtime, timezone.utc) > newest:
        return None
    return _parsed(study, str(path.resolve()), stat.st_mtime_ns, stat.st_size)


def study_file(recorded: str, root: Path | None) -> Path | None:
    """The study file recorded as ``recorded``: from the working directory, else (a
    relative path) under ``root``, a SQLite database's folder; None when it is not there."""
    path = Path(recorded)
    if not path.is_file() and not path.is_absolute() and root is not None:
        path = root / recorded
    return path if recorded and path.is_file() else None


@lru_cache(maxsize=8)
def _parsed(study: str, path: str, mtime_ns: int, size: int) -> OwnRuns | None:
    """The file's runs, validated once per version of it (a command reads several frames)."""
    from callosum.framework.plugins import PluginError
    from callosum.framework.study import StudyError, load_study

    try:
        parsed = load_study(path)
    except (StudyError, PluginError, OSError, ValueError):
        return None
    if parsed.name != study:
        return None
    return [(spec.key, spec.resolved(), spec.code, spec.label) for spec in parsed.runs]


def _beside(current: list[str], rows: list[RunRow], own: OwnRuns, codes: dict[str, dict[str, str]]) -> Shown:
    """The file's own runs in the file's order, each followed by the current runs that
    are nearest to it and none of the file's (``codes``: each run's code ids). A file's
    run is found by its key, else (its code changed since) as a run of its label with no
    difference: a current one first, else the latest."""
    configs = {r.key: json.loads(r.config) for r in rows}
    labels = {r.key: r.label for r in rows}
    order = current + [r.key for r in reversed(rows) if r.key not in set(current)]

    def differences(key: str, i: int) -> list[str]:
        return _differences(configs[key], own[i][1], codes.get(key, {}), own[i][2])

    mine: dict[int, str] = {}
    for i, (key, _, _, label) in enumerate(own):
        found = (
            key if key in configs else next((k for k in order if labels[k] == label and not differences(k, i)), None)
        )
        if found is not None and found not in mine.values():
            mine[i] = found
    after: dict[int, list[str]] = {i: [] for i in range(len(own))}
    overrides: dict[str, str] = {}
    for key in current:
        if key in mine.values() or key not in configs:
            continue
        ranked = [(len(d), own[i][3] != labels[key], i, d) for i in range(len(own)) for d in [differences(key, i)]]
        _, _, nearest, pairs = min(ranked)  # fewest differences, then the same label, then the first
        after[nearest].append(key)
        if pairs:  # else another run of the file's own, by other code
            overrides[key] = ", ".join(pairs)
    keys = [k for i in range(len(own)) for k in ([mine[i]] if i in mine else []) + after[i]]
    return Shown(keys + [k for k in current if k not in keys], overrides)


def _differences(run: dict[str, Any], file_run: dict[str, Any], code: dict[str, str], now: dict[str, str]) -> list[str]:
    """``key=value`` (the run's value) for each flattened key where the configs differ.
    Not a difference: a key only the file's config has (a config field added since the
    run), nor one under a component (of the same name) whose code changed since (``code``
    the run's ids, ``now`` the file's: its defaults may have); a key only the run has (``--set`` of
    another component's field) is ``key=…``."""
    a, b = flatten(run), flatten(file_run)
    same = [f for f in set(code) | set(now) if (run.get(f) or {}).get("name") == (file_run.get(f) or {}).get("name")]
    changed = tuple(f"{f}." for f in same if code.get(f) != now.get(f))
    a = {k: v for k, v in a.items() if not k.startswith(changed)}
    return [f"{k}={_shown(v)}" for k, v in a.items() if k in b and v != b[k]] + [f"{k}=…" for k in a if k not in b]


def _shown(value: Any) -> str:
    return value if isinstance(value, str) else json.dumps(value)
