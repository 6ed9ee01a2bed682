"""Where a run or a study is read from: the user's results database first, then the
reference bundle (:mod:`~callosum.framework.store.bundle`).

A run key (or prefix) that matches no run of the user's database, or a study it does not
hold, is looked up in the bundle; what is found there is a :class:`Source` marked
``reference``, which the commands show as such. A study of the user's may name reference
runs as its ``baselines`` (``baselines = ["table1", "table2:visual target (Fig. 16)"]``:
a reference study, or one label of it); :func:`result_parts` lists them after the
study's own runs, and :func:`grouped`, :func:`summary` and :func:`metrics` read them all
into one frame, each reference row's group or label tagged ``[reference]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import pandas as pd
from sqlalchemy import Engine, func, select
from sqlalchemy.orm import Session

from callosum.framework.store.bundle import Bundle, BundleError, load_bundle
from callosum.framework.store.errors import MissingDatabase
from callosum.framework.store.paths import artifact_root
from callosum.framework.store.reading import engine_for, shown_db, study_row
from callosum.framework.store.schema import RunRow, StudyRow
from callosum.framework.study.names import Baseline

TAG = "reference"


@dataclass(frozen=True)
class Source:
    """What the store's readers read a run or study from: ``db``, and the bundle when
    that is where it is (a reference run)."""

    db: str | Engine
    bundle: Bundle | None = None

    @property
    def reference(self) -> bool:
        return self.bundle is not None


@dataclass(frozen=True)
class Part:
    """A part of a results table: ``study``'s runs in ``source`` (only ``label``'s, if given)."""

    study: str
    source: Source
    label: str | None = None
    baseline: bool = False  # one of another study's baselines

    @property
    def tag(self) -> str:
        """What the part's group and label names carry: ``[reference]`` (a baseline:
        ``[reference table1]``, naming its study), nothing for the user's own."""
        return "" if not self.source.reference else f" [{TAG} {self.study}]" if self.baseline else f" [{TAG}]"


def _matches(db: str | Engine, run: str, study: str | None) -> int:
    """How many runs whose key starts with ``run`` (in ``study``) ``db`` holds; 0 for a
    SQLite database that does not exist."""
    try:
        with engine_for(db) as engine, Session(engine) as session:
            query = select(func.count(RunRow.id)).join(StudyRow).where(RunRow.key.startswith(run))
            return int(session.scalar(query if study is None else query.where(StudyRow.name == study)) or 0)
    except MissingDatabase:
        return 0


def run_source(run: str, db: str | Engine, study: str | None = None) -> Source:
    """Where run ``run`` (a key or unique prefix) is: the user's ``db`` when it holds such
    a run (or cannot be read: its readers then say why), else the bundle when that does,
    else ``db`` (whose readers then say what is not there)."""
    if _matches(db, run, study):
        return Source(db)
    bundle = load_bundle()
    if bundle is not None and _matches(bundle.engine, run, study):
        return Source(bundle.engine, bundle)
    return Source(db)


def has_study(db: str | Engine, study: str) -> bool:
    """Whether ``db`` holds ``study`` (False for a SQLite file that does not exist)."""
    try:
        with engine_for(db) as engine, Session(engine) as session:
            return study_row(session, study) is not None
    except MissingDatabase:
        return False


def result_parts(study: str, db: str | Engine) -> list[Part]:
    """What ``callosum results STUDY`` shows: the user's study and, after it, its study
    file's ``baselines`` from the bundle; a study only the bundle holds, from the bundle;
    else the user's (whose readers then say it is not there)."""
    if has_study(db, study):
        own = [Part(study, Source(db))]
        baselines = baselines_of(study, db) or []
        if not baselines:
            return own
        bundle = load_bundle()
        if bundle is None:
            raise KeyError(f"study {study!r} names baselines ({', '.join(map(str, baselines))}): no reference bundle")
        whole = {b.study for b in baselines if b.label is None}  # a whole study takes in its labels
        shown = dict.fromkeys(b for b in baselines if b.label is None or b.study not in whole)
        return own + [Part(b.study, Source(bundle.engine, bundle), b.label, baseline=True) for b in shown]
    bundle = load_bundle()
    if bundle is not None and study in bundle.studies:
        return [Part(study, Source(bundle.engine, bundle))]
    return [Part(study, Source(db))]


def reference_notes(study: str, db: str | Engine, parts: list[Part]) -> list[str]:
    """The lines under a results table that say where its reference rows come from."""
    bundle = next((p.source.bundle for p in parts if p.source.bundle is not None), None)
    if bundle is None:
        return []
    if parts[0].source.reference:
        return [
            f"[{TAG}]: the runs of {bundle.describe()}, shipped with callosum; {shown_db(db)} has no study {study!r}"
        ]
    names = ", ".join(str(Baseline(p.study, p.label)) for p in parts if p.baseline)
    return [f"[{TAG} …]: the baselines of study {study!r} ({names}), runs of {bundle.describe()}"]


def grouped(parts: list[Part], *, retired: bool = False) -> pd.DataFrame:
    """:func:`~callosum.framework.store.results.grouped` of every part, one frame, the
    reference parts' groups tagged (``retired``: the user's study's retired runs too)."""
    from callosum.framework.store import results as R

    frames = [_only(R.grouped(p.study, db=p.source.db, retired=retired and i == 0), p) for i, p in enumerate(parts)]
    return _joined([f.assign(group=f["group"].astype(str) + p.tag) for f, p in zip(frames, parts)])


def summary(parts: list[Part], *, retired: bool = False) -> pd.DataFrame:
    """:func:`~callosum.framework.store.results.summary` of every part, one frame, the
    reference parts' labels tagged."""
    from callosum.framework.store import results as R

    return _joined(
        [
            _tagged(_only(R.summary(p.study, db=p.source.db, retired=retired and i == 0), p), p)
            for i, p in enumerate(parts)
        ]
    )


def metrics(parts: list[Part], *, retired: bool = False) -> pd.DataFrame:
    """:func:`~callosum.framework.store.results.metrics` of every part, one frame; with a
    reference part, a ``source`` column (``reference``, or ``""`` for the user's rows)."""
    from callosum.framework.store import results as R

    frames = [_only(R.metrics(p.study, db=p.source.db, retired=retired and i == 0), p) for i, p in enumerate(parts)]
    if not any(p.source.reference for p in parts):
        return frames[0]
    return _joined([f.assign(source=TAG if p.source.reference else "") for f, p in zip(frames, parts)])


def _joined(frames: list[pd.DataFrame]) -> pd.DataFrame:
    return frames[0] if len(frames) == 1 else pd.concat(frames, ignore_index=True)


def _only(frame: pd.DataFrame, part: Part) -> pd.DataFrame:
    return frame if part.label is None else frame[frame["label"] == part.label]


def _tagged(frame: pd.DataFrame, part: Part) -> pd.DataFrame:
    return frame.assign(label=frame["label"].fillna("") + part.tag) if part.tag else frame


def studies(db: str | Engine) -> pd.DataFrame:
    """:func:`~callosum.framework.store.results.studies` of the user's database (none when
    its SQLite file does not exist) and, with a ``source`` column, the bundle's."""
    from callosum.framework.store import results as R

    bundle = load_bundle()
    try:
        own = R.studies(db)
    except MissingDatabase:
        if bundle is None:
            raise
        own = R.studies(bundle.engine).iloc[0:0]
    if bundle is None:
        return own
    theirs = R.studies(bundle.engine).assign(source=TAG)
    return pd.concat([own.assign(source=""), theirs], ignore_index=True)


def baselines_of(study: str, db: str | Engine) -> list[Baseline] | None:
    """The ``baselines`` of user's study ``study``, read from its study file as it stands
    (where the store finds it: from the working directory, else under a SQLite database's
    folder); None when that file is gone or no longer valid."""
    from callosum.framework.store.file_runs import study_file
    from callosum.framework.study import StudyError, study_header

    with engine_for(db) as engine, Session(engine) as session:
        row = study_row(session, study)
        path, root = (row.path if row is not None else ""), artifact_root(engine)
    found = study_file(path, root)
    if found is None:
        return None
    try:
        return [Baseline.parse(b) for b in study_header(found).baselines]
    except (StudyError, ValueError):
        return None


def baseline_problems(baselines: list[Baseline]) -> list[tuple[int | None, str]]:
    """Why each baseline names no reference runs (its index; None: all of them, as when no
    bundle is installed), checked against the bundle."""
    from callosum.framework.store import results as R

    try:
        bundle = load_bundle()
    except BundleError as exc:
        return [(None, str(exc))]
    if bundle is None:
        return [(None, "no reference bundle is installed to take baselines from (`callosum publish` builds one)")]
    problems: list[tuple[int | None, str]] = []
    for i, baseline in enumerate(baselines):
        if baseline.study not in bundle.studies:
            problems.append((i, f"no reference study {baseline.study!r} (the bundle has: {', '.join(bundle.studies)})"))
            continue
        labels = [x for x in dict.fromkeys(R.runs(baseline.study, db=bundle.engine)["label"]) if isinstance(x, str)]
        if baseline.label is not None and baseline.label not in labels:
            shown = ", ".join(map(repr, labels)) or "none"
            problems.append(
                (i, f"reference study {baseline.study!r} has no runs labelled {baseline.label!r} (labels: {shown})")
            )
    return problems
