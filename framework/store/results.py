"""Reading results as pandas DataFrames: ``callosum.framework.store.results.metrics("table1")``.

Param columns come from each run's stored config JSON (so numbers stay numbers), flattened
to dotted keys in order of first appearance; a param a run lacks is missing (NaN/None);
a list-valued param (``architecture.hidden``, ``evaluation.lesion``) is a tuple, so that
every param column can be grouped on, compared and hashed. Every reader names the run's
key ``run``. Learning curves (``train_loss``, ``val_loss`` per epoch) have their own
reader, :func:`curves`; :func:`metrics` still lists them (``step`` = epoch), but
:func:`summary` and :func:`grouped` leave them out: the last epoch's loss is no outcome.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import pandas as pd
from sqlalchemy import Engine, select
from sqlalchemy.orm import Session, selectinload

from callosum.framework.store.engines import DEFAULT_URL
from callosum.framework.store.file_runs import shown_runs
from callosum.framework.store.paths import file_sha256, path_resolver
from callosum.framework.store.probe_results import probe_frame
from callosum.framework.store.reading import engine_for, run_provenance, shown_db, study_row, study_run_rows
from callosum.framework.store.schema import ArtifactRow, RunRow, StudyRow, flatten
from callosum.framework.study.spec import RunSpec

RUN_COLUMNS = ["study", "run", "label", "status", "seed"]
METRIC_COLUMNS = ["name", "step", "value"]
CURVES = ("train_loss", "val_loss")  # per-epoch metrics: see curves()


def metrics(
    study: str, db: str | Engine = DEFAULT_URL, *, include_failed: bool = False, retired: bool = False
) -> pd.DataFrame:
    """One row per metric value: ``study, run, label, status, seed``, the params, then
    ``name, step, value``. Finished runs of the study file as last run (its own runs and
    its last ``--set`` run's: :mod:`~callosum.framework.store.file_runs`), unless
    ``include_failed`` (failed ones too) or ``retired`` (runs since edited out, too)."""
    return _tidy(study, db, include_failed, retired)[0]


def _tidy(study: str, db: str | Engine, include_failed: bool, retired: bool) -> tuple[pd.DataFrame, dict[str, str]]:
    """:func:`metrics`, and the overrides of its ``--set`` runs by key."""
    rows, overrides = _rows(study, db, load_metrics=True, retired=retired)
    if not include_failed:
        rows = [r for r in rows if r.status == "finished"]
    params = _params(rows)
    records = [
        {**_run_record(study, r), **params[r.key], "name": m.name, "step": m.step, "value": m.value}
        for r in rows
        for m in r.metrics
    ]
    columns = RUN_COLUMNS + _param_columns(params) + METRIC_COLUMNS
    frame = pd.DataFrame(records, columns=columns)
    return frame.astype({"seed": "int64", "step": "int64", "value": "float64"}), overrides


def _rows(study: str, db: str | Engine, *, load_metrics: bool, retired: bool = False) -> tuple[list[RunRow], dict]:
    """The study's runs shown (every one with ``retired``) and its ``--set`` runs' overrides."""
    rows = study_run_rows(study, db, load_metrics=load_metrics, retired=True)
    shown = shown_runs(study, rows, db)
    by_key = {r.key: r for r in rows}
    return rows if retired else [by_key[k] for k in shown.keys if k in by_key], shown.overrides


def runs(study: str, db: str | Engine = DEFAULT_URL) -> pd.DataFrame:
    """One row per run of any status: ``run`` (its key), ``label, status, seed,
    duration_s, error, overrides`` (a ``--set`` run's ``key=value`` pairs, else ""), then
    every param as a dotted column.

    >>> frame = runs("planner", db="sqlite:///results.db")             # doctest: +SKIP
    >>> frame[frame.status == "failed"][["run", "label", "error"]]      # doctest: +SKIP
    >>> frame.groupby("architecture.hidden").size()  # list params are tuples: groupable  # doctest: +SKIP
    """
    rows, overrides = _rows(study, db, load_metrics=False)
    params = _params(rows)
    fixed = ["run", "label", "status", "seed", "duration_s", "error", "overrides"]
    values = [(r.key, r.label, r.status, r.seed, r.duration_s, r.error, overrides.get(r.key, "")) for r in rows]
    records = [dict(zip(fixed, v)) | params[r.key] for v, r in zip(values, rows)]
    columns = [*fixed, *_param_columns(params)]
    return pd.DataFrame(records, columns=columns)


def labelled(study: str, label: str, db: str | Engine = DEFAULT_URL) -> list[str]:
    """Keys of the study's finished runs with that label (one per seed), in run order, the
    file's own (not its ``--set`` runs); a ``LookupError`` naming the study's labels when
    there are none."""
    frame = runs(study, db=db)
    keys = frame.loc[(frame.label == label) & (frame.status == "finished") & (frame.overrides == ""), "run"].tolist()
    if not keys:
        known = ", ".join(repr(x) for x in dict.fromkeys(frame.label)) or "none"
        raise LookupError(f"no finished runs labelled {label!r} in study {study!r} (labels: {known})")
    return keys


def unfinished(study: str, db: str | Engine = DEFAULT_URL) -> tuple[int, int]:
    """(runs of the study file as last run that have not finished, runs in that file):
    an interrupted ``callosum run`` of an edited file leaves its new runs unfinished, and
    the default views, which show the file's runs only, then show fewer rows."""
    with engine_for(db) as engine, Session(engine) as session:
        row = study_row(session, study)
        if row is None:
            return 0, 0
        keys = {c.key for c in row.current}
        done = set(session.scalars(select(RunRow.key).where(RunRow.study_id == row.id, RunRow.status == "finished")))
    return len(keys - done), len(keys)


def curves(study: str, db: str | Engine = DEFAULT_URL, *, retired: bool = False) -> pd.DataFrame:
    """Learning curves of the study's finished network runs: one row per run and epoch,
    ``study, run, label, seed, epoch, train_loss, val_loss`` (epochs numbered on over a
    recurrent run's relabelling rounds).

    >>> c = curves("table1", db="sqlite:///results.db")                  # doctest: +SKIP
    >>> c.pivot(index="epoch", columns="label", values="val_loss").plot(logy=True)  # doctest: +SKIP
    """
    tidy = metrics(study, db, retired=retired)
    tidy = tidy[tidy["name"].isin(CURVES)]
    frame = (
        tidy.pivot_table(index=["run", "step"], columns="name", values="value", sort=False)
        .reindex(columns=list(CURVES))
        .reset_index()
        .rename(columns={"step": "epoch"})
    )
    frame.columns.name = None
    per_run = tidy.drop_duplicates("run").set_index("run")
    frame.insert(0, "study", study)
    frame.insert(2, "label", frame["run"].map(per_run["label"]))
    frame.insert(3, "seed", frame["run"].map(per_run["seed"]).astype("int64"))
    position = frame["run"].map({k: i for i, k in enumerate(per_run.index)})  # the study's run order
    frame = frame.assign(_at=position).sort_values(["_at", "epoch"], kind="stable").drop(columns="_at")
    return frame.astype({"epoch": "int64"}).reset_index(drop=True)


def summary(study: str, db: str | Engine = DEFAULT_URL, *, retired: bool = False) -> pd.DataFrame:
    """One row per finished run: ``run``, ``label``, ``overrides`` when some are ``--set``
    runs, the params that differ between runs, then one column per metric holding its
    value at the last step (learning curves left out: :func:`curves`).

    >>> s = summary("planner", db="sqlite:///results.db")             # doctest: +SKIP
    >>> s.set_index("label")[["reached", "colliding"]]                 # doctest: +SKIP
    >>> s.sort_values("reached").tail(3)                                # doctest: +SKIP
    """
    tidy, overrides = _tidy(study, db, False, retired)
    tidy = _outcomes(tidy)
    params = [c for c in tidy.columns if c not in RUN_COLUMNS + METRIC_COLUMNS] + ["seed"]
    per_run = tidy.drop_duplicates("run").set_index("run")
    varying = [c for c in params if per_run[c].astype(str).nunique(dropna=False) > 1]
    last = tidy.sort_values("step", kind="stable").groupby(["run", "name"], sort=False).tail(1)
    values = last.pivot(index="run", columns="name", values="value")
    names = list(dict.fromkeys(tidy["name"]))
    table = per_run[["label", *varying]].join(values[names])
    if any(overrides.get(k) for k in table.index):
        table.insert(1, "overrides", [overrides.get(k, "") for k in table.index])
    return table.reset_index()


def grouped(study: str, db: str | Engine = DEFAULT_URL, *, retired: bool = False) -> pd.DataFrame:
    """Finished runs grouped by what was run: ``label, group, overrides, metric, n, mean,
    sd`` (sd over runs, e.g. seeds) and ``reference``, the study file's published figure
    for the label if it gives one. Runs share a group when they share the label, their
    ``--set`` overrides and the whole resolved config but the seed; a label whose runs
    differ otherwise (e.g. a recipe since changed, with ``retired``) splits into one group
    per config, named by the label and the keys that differ, e.g. ``p2p [training.epochs=30]``;
    a ``--set`` run's group is ``p2p [--set]``, its ``overrides`` e.g. ``training.epochs=5``.
    Learning curves are left out (:func:`curves`).

    >>> g = grouped("table1", db="sqlite:///results.db")                # doctest: +SKIP
    >>> g[g.metric == "reached"][["group", "n", "mean", "sd", "reference"]]  # doctest: +SKIP
    >>> g.pivot(index="group", columns="metric", values="mean")         # doctest: +SKIP
    """
    stats = (
        run_values(study, db, retired=retired)
        .groupby(["label", "group", "overrides", "metric"], sort=False)["value"]
        .agg(n="count", mean="mean", sd="std")
        .reset_index()
    )
    with engine_for(db) as engine, Session(engine) as session:
        ref = json.loads(session.scalar(select(StudyRow.reference).where(StudyRow.name == study)) or "{}")
    stats["reference"] = [ref.get(label, {}).get(m, float("nan")) for label, m in zip(stats["label"], stats["metric"])]
    return stats


def run_values(study: str, db: str | Engine = DEFAULT_URL, *, retired: bool = False) -> pd.DataFrame:
    """Each finished run's last value of every metric, in the groups of :func:`grouped`:
    ``run, label, seed, group, overrides, metric, value`` (what :func:`grouped`
    aggregates; the outcome figure's dots, one per run)."""
    tidy, overrides = _tidy(study, db, False, retired)
    tidy = _outcomes(tidy)
    last = tidy.sort_values("step", kind="stable").groupby(["run", "name"], sort=False).tail(1)
    groups, sets = _config_groups(tidy, overrides), [overrides.get(k, "") for k in last["run"]]
    last = last.assign(group=last["run"].map(groups), overrides=sets).rename(columns={"name": "metric"})
    return last[["run", "label", "seed", "group", "overrides", "metric", "value"]].reset_index(drop=True)


def _outcomes(tidy: pd.DataFrame) -> pd.DataFrame:
    """The tidy frame less the learning curves (per-epoch losses are no outcome)."""
    return tidy[~tidy["name"].isin(CURVES)]


def _config_groups(tidy: pd.DataFrame, overrides: dict[str, str]) -> dict[str, str]:
    """Run key → group name: its label (``label [--set]`` for a ``--set`` run), plus
    ``[key=value, ...]`` for the params that tell apart the configs sharing both (the
    seed never does)."""
    per_run = tidy.drop_duplicates("run").set_index("run")
    params = [c for c in tidy.columns if c not in RUN_COLUMNS + METRIC_COLUMNS]
    text = per_run[params].astype(str)
    tag = {k: " [--set]" if overrides.get(k) else "" for k in per_run.index}
    names = pd.Series([None if pd.isna(x) else x + tag[k] for k, x in per_run["label"].items()], per_run.index)
    out: dict[str, str] = {}
    for name, runs in text.groupby(names, sort=False):
        differ = [c for c in params if runs[c].nunique(dropna=False) > 1]
        for run, row in runs.iterrows():
            out[run] = name if not differ else f"{name} [{', '.join(f'{c}={row[c]}' for c in differ)}]"
    return out


# The outcome table's columns: rates (printed in %), then plain numbers.
RATES = ("reached", "reached_strict", "colliding", "stopped", "out_of_bounds", "oscillating", "thick_contact")
RATIOS = ("path_ratio",)


def outcome_table(stats: pd.DataFrame) -> pd.DataFrame:
    """Rows per group of :func:`grouped` (mean ± sd over its runs; rates in %) and, below
    each, its reference figures: the shape of Table 1 and 2 in docs/results."""
    rows = []
    shown = [m for m in RATES + RATIOS if m in set(stats["metric"])]
    sets = ["overrides"] if "overrides" in stats and stats["overrides"].astype(bool).any() else []
    for group, part in stats[stats["metric"].isin(shown)].groupby("group", sort=False):
        by = part.set_index("metric")
        ov = {"overrides": part["overrides"].iloc[0]} if sets else {}
        n = int(by["n"].max())

        def cell(m: str) -> str:
            if m not in by.index or pd.isna(by.at[m, "mean"]):
                return ""
            scale, digits = (100, 2) if m in RATES else (1, 3)
            spread = "" if n < 2 or pd.isna(by.at[m, "sd"]) else f" ± {scale * by.at[m, 'sd']:.{digits}f}"
            return f"{scale * by.at[m, 'mean']:.{digits}f}{spread}"

        rows.append({"": f"{group} (n = {n})", **ov, **{m: cell(m) for m in shown}})
        if by["reference"].notna().any():
            ref = {
                m: f"{100 * by.at[m, 'reference']:.3g}"
                for m in shown
                if m in by.index and pd.notna(by.at[m, "reference"])
            }
            rows.append({"": "  dissertation", **dict.fromkeys(sets, ""), **{m: ref.get(m, "") for m in shown}})
    return pd.DataFrame(rows, columns=["", *sets, *shown]).rename(columns=lambda c: f"{c} %" if c in RATES else c)


def studies(db: str | Engine = DEFAULT_URL) -> pd.DataFrame:
    """One row per study: name, description, number of runs, how many finished."""
    with engine_for(db) as engine, Session(engine) as session:
        records = [
            {
                "study": s.name,
                "description": s.description,
                "runs": len(s.runs),
                "finished": sum(r.status == "finished" for r in s.runs),
            }
            for s in session.scalars(select(StudyRow).order_by(StudyRow.name).options(selectinload(StudyRow.runs)))
        ]
    return pd.DataFrame(records, columns=["study", "description", "runs", "finished"])


def run_config(
    run: str, db: str | Engine = DEFAULT_URL, *, study: str | None = None
) -> tuple[str, str | None, dict[str, Any]]:
    """(key, label, resolved config) of the one finished run whose key starts with ``run``
    (in ``study``, if given)."""
    with engine_for(db) as engine, Session(engine) as session:
        query = select(RunRow).join(StudyRow).where(RunRow.key.startswith(run), RunRow.status == "finished")
        rows = list(session.scalars(query if study is None else query.where(StudyRow.name == study)))
        keys = sorted({r.key for r in rows})
        if len(keys) != 1:
            raise KeyError(
                f"run {run!r}: {len(keys)} finished runs match in {shown_db(db)}"
                + (f" study {study!r}" if study else "")
                + (f" ({', '.join(keys[:5])})" if keys else "")
            )
        return rows[0].key, rows[0].label, json.loads(rows[0].config)


def run_spec(run: str, db: str | Engine = DEFAULT_URL, *, study: str | None = None) -> RunSpec:
    """The :class:`RunSpec` of the one finished run whose key starts with ``run``, rebuilt
    from its stored config and code ids, so that its key is the stored one."""
    with engine_for(db) as engine, Session(engine) as session:
        key, _, _ = run_config(run, engine, study=study)
        row = session.scalars(select(RunRow).where(RunRow.key == key, RunRow.status == "finished")).first()
        assert row is not None  # run_config found this finished run
        code = run_provenance(session, row).get("code", {})
        spec = RunSpec.from_resolved(json.loads(row.config), row.label, code)
    if spec.key != key:
        raise KeyError(f"run {key}: its stored config and code give key {spec.key} (recorded by another callosum)")
    return spec


def artifacts(
    run: str, db: str | Engine = DEFAULT_URL, *, name: str | None = None, study: str | None = None
) -> list[Path]:
    """Paths of a run's artifacts (``run`` may be a unique key prefix), optionally by name
    and study, absolute: stored relative to a SQLite database's folder (or absolute), they
    read the same from any working directory. Unverified: :func:`artifact` checks the file
    against its checksum."""
    with engine_for(db) as engine, Session(engine) as session:
        resolve = path_resolver(engine)
        query = select(ArtifactRow.path).join(RunRow).join(StudyRow).where(RunRow.key.startswith(run))
        if name is not None:
            query = query.where(ArtifactRow.name == name)
        if study is not None:
            query = query.where(StudyRow.name == study)
        return [resolve(p) for p in session.scalars(query)]


def artifact(run: str, name: str, db: str | Engine = DEFAULT_URL, *, study: str | None = None) -> Path:
    """The path of run ``run``'s artifact ``name``, verified against the checksum stored
    with it, so that a changed or damaged file is never used. A run key in several
    studies needs ``study``. Raises KeyError (no such artifact, or ambiguous),
    FileNotFoundError, or ValueError (checksum mismatch), each naming run and file."""
    with engine_for(db) as engine, Session(engine) as session:
        resolve = path_resolver(engine)
        query = (
            select(ArtifactRow, StudyRow.name, StudyRow.path, RunRow.key)
            .join(RunRow, ArtifactRow.run_id == RunRow.id)
            .join(StudyRow)
            .where(RunRow.key.startswith(run), ArtifactRow.name == name)
        )
        rows = session.execute(query if study is None else query.where(StudyRow.name == study)).all()
    if not rows:
        raise KeyError(
            f"run {run!r}{f' of study {study!r}' if study else ''} has no {name!r} artifact in {shown_db(db)}"
        )
    if len(rows) > 1:
        studies = ", ".join(sorted({s for _, s, _, _ in rows}))
        raise KeyError(f"run {run!r} has a {name!r} artifact in several studies ({studies}): choose one with --study")
    row, _, study_path, key = rows[0]
    path = resolve(row.path)
    rebuild = f"rebuild it with: callosum run {study_path} --rebuild {key[:12]}"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: the {name} artifact of run {run!r} is missing; {rebuild}")
    found = file_sha256(path)
    if found != row.sha256:
        raise ValueError(
            f"{path}: checksum mismatch, the file changed after run {run!r} recorded it "
            f"(sha256 {found[:12]}…, recorded {row.sha256[:12]}…); {rebuild}"
        )
    return path


def _params(rows: list[RunRow]) -> dict[str, dict[str, Any]]:
    """Each run's params by key, from its config JSON; ``seed`` is a run column already."""
    out = {}
    for r in rows:
        params = {k: _hashable(v) for k, v in flatten(json.loads(r.config)).items()}
        params.pop("seed", None)
        out[r.key] = params
    return out


def _hashable(value: Any) -> Any:
    """Lists (JSON arrays) as tuples, all the way down: a frame's cells can be grouped on."""
    if isinstance(value, list):
        return tuple(_hashable(v) for v in value)
    if isinstance(value, dict):
        return json.dumps(value, sort_keys=True)
    return value


def _param_columns(params: dict[str, dict[str, Any]]) -> list[str]:
    return list(dict.fromkeys(k for p in params.values() for k in p))


def _run_record(study: str, r: RunRow) -> dict[str, Any]:
    return {"study": study, "run": r.key, "label": r.label, "status": r.status, "seed": r.seed}


def probes(
    study: str,
    probe: str | None = None,
    db: str | Engine = DEFAULT_URL,
    keys: Iterable[str] | None = None,
    names: Iterable[str] | None = None,
) -> pd.DataFrame:
    """Tidy probe results of the study's current runs: ``study, run, label``, then
    ``probe, probe_key, unit, layer, side, condition, step, name, value`` (finished
    probe runs only; optionally one probe, only these probe ``keys``, only these
    quantities ``names``)."""
    labels = {r.key: r.label for r in _rows(study, db, load_metrics=False)[0]}
    with engine_for(db) as engine:
        tidy = probe_frame(engine, labels, probe, keys, names)
    tidy.insert(0, "study", study)
    tidy.insert(2, "label", tidy["run"].map(labels))
    return tidy
