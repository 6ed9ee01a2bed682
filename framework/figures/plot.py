"""``callosum plot RUN|STUDY KIND --out F.png``: find what a figure KIND shows of a run or
a study in the results database, draw it and save it.

| KIND | of a run | of a study |
|---|---|---|
| ``trajectories`` | its first 8 rollouts, redone exactly | 4 rollouts of one run per label, a row each |
| ``outcomes`` | its outcome rates beside its label's reference | every label's (``callosum results STUDY``), a dot per run |
| ``curves`` | its learning curves | every network run's, coloured by label |
| ``cmap`` | its body's configuration-space map | the first run's body's |
| ``probes`` | every probe figure saved for it | every run's |

Every problem (an unknown name or kind, nothing to draw) is a :class:`PlotError`: one line.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

KINDS = ("trajectories", "outcomes", "curves", "cmap", "probes")
FORMATS = (".png", ".pdf", ".svg")
STUDY_SAMPLES = 4  # rollouts per label of a study


class PlotError(Exception):
    """Why a figure cannot be made, in one line."""


@dataclass(frozen=True)
class Run:
    key: str
    label: str | None
    config: dict[str, Any]


@dataclass(frozen=True)
class Named:
    """What RUN|STUDY named: a study and its finished runs (in the study's order), or
    one finished run (``run``) and the study it is in."""

    study: str
    runs: list[Run] = field(default_factory=list)
    run: Run | None = None
    reference: bool = False  # a study or run of the reference bundle

    @property
    def title(self) -> str:
        mark = ", reference" if self.reference else ""
        if self.run is None:
            return f"study {self.study}{mark}"
        return f"{self.run.label or 'run'} ({self.run.key[:8]}, {self.study}{mark})"


def resolve(name: str, db: Any, study: str | None = None) -> Named:
    """The study called ``name``, else the one run whose key starts with ``name`` (in
    ``study``, if given): the study's finished runs, or that run."""
    from callosum.framework.store import results as R
    from callosum.framework.store.inspection import run_record

    studies = list(R.studies(db)["study"])
    if name in studies and study in (None, name):
        frame = R.runs(name, db=db)
        finished = frame[frame["status"] == "finished"]
        if finished.empty:
            raise PlotError(f"study {name!r} has no finished runs")
        configs = {k: R.run_config(k, db=db, study=name)[2] for k in finished["run"]}
        return Named(name, [Run(k, lbl, configs[k]) for k, lbl in zip(finished["run"], finished["label"])])
    try:
        rec = run_record(name, db=db, study=study)
    except KeyError as exc:
        message = str(exc.args[0])
        if ": 0 runs match" in message:
            known = ", ".join(studies) or "none"
            where = f" study {study!r}" if study else ""
            raise PlotError(f"no study or run {name!r} in {db}{where} (studies: {known})") from None
        raise PlotError(message) from None
    if rec.status != "finished":
        raise PlotError(f"run {rec.key[:8]} ({rec.label or 'no label'}) is {rec.status}: nothing to plot")
    run = Run(rec.key, rec.label, rec.config)
    return Named(rec.study, [run], run)


def plot(name: str, kind: str, out: Path, db: Any, study: str | None = None) -> Path:
    """Draw figure ``kind`` of the run or study ``name`` into ``out`` (.png, .pdf, .svg)."""
    from callosum.framework.store.atomic import check_writable

    if kind not in KINDS:
        raise PlotError(f"unknown figure kind {kind!r}; kinds: {', '.join(KINDS)}")
    out = Path(out)
    if out.suffix.lower() not in FORMATS:
        raise PlotError(f"--out {out}: give a {', '.join(FORMATS)} file")
    try:
        check_writable(out)  # before any work, not after it
    except OSError as exc:
        raise PlotError(f"--out {exc}") from None
    named, source = _resolved(name, db, study)
    from callosum.framework.figures import save

    try:
        fig = _probes(named, source, also=db) if kind == "probes" and source is not db else DRAW[kind](named, source)
    except (KeyError, FileNotFoundError, ValueError) as exc:  # a missing or changed artifact, nothing to draw
        raise PlotError(str(exc.args[0]) if exc.args else str(exc)) from None
    return save(fig, out)


def _resolved(name: str, db: Any, study: str | None) -> tuple[Named, Any]:
    """What ``name`` names and the database it is in: the user's ``db``, else (a study or
    run only the reference bundle holds) the bundle's, the figure then marked reference."""
    from dataclasses import replace

    from callosum.framework.store.errors import MissingDatabase
    from callosum.framework.store.sources import has_study, run_source

    try:
        return resolve(name, db, study), db
    except (PlotError, MissingDatabase) as exc:
        from callosum.framework.store.bundle import load_bundle

        bundle = load_bundle()
        if bundle is None or not (has_study(bundle.engine, name) or run_source(name, db, study).reference):
            raise exc from None
        return replace(resolve(name, bundle.engine, study), reference=True), bundle.engine


def _trajectories(named: Named, db: Any) -> Any:
    from callosum.framework.figures.rollouts import redo
    from callosum.framework.figures.workspace import trajectories

    if named.run is not None:
        return trajectories([redo(named.run.key, db, named.study)], title=f"{named.title}: sample rollouts")
    firsts: dict[str | None, Run] = {}
    for r in named.runs:  # one run per label: its first
        firsts.setdefault(r.label, r)
    samples = [redo(r.key, db, named.study, k=STUDY_SAMPLES) for r in firsts.values()]
    return trajectories(samples, cols=STUDY_SAMPLES, title=f"{named.title}: sample rollouts, one run per label")


def _outcomes(named: Named, db: Any) -> Any:
    from callosum.framework.figures.outcomes import outcomes
    from callosum.framework.store import results as R

    stats = R.grouped(named.study, db=db)
    runs = R.run_values(named.study, db=db)  # a dot per run on its group's bar
    if named.run is not None:
        runs = None
        last = pd.DataFrame(_last_metrics(named.run.key, db, named.study), columns=["metric", "mean"])
        ref = stats[stats["label"] == named.run.label].drop_duplicates("metric").set_index("metric")["reference"]
        stats = last.assign(
            label=named.run.label,
            group=named.run.label or named.run.key[:8],
            n=1,
            sd=float("nan"),
            reference=last["metric"].map(ref),
        )
    try:
        return outcomes(stats, title=f"{named.title}: outcomes", runs=runs)
    except ValueError:
        raise PlotError(f"{named.title}: no outcome rates to show") from None


def _last_metrics(key: str, db: Any, study: str) -> list[tuple[str, float]]:
    from callosum.framework.store.inspection import run_record

    return list(run_record(key, db=db, study=study).last_metrics().items())


def _curves(named: Named, db: Any) -> Any:
    from callosum.framework.figures.curves import curves
    from callosum.framework.store import results as R

    frame = R.curves(named.study, db=db)
    if named.run is not None:
        frame = frame[frame["run"] == named.run.key]
    if frame.empty:
        raise PlotError(f"{named.title}: no learning curves (no network was trained)")
    return curves(frame, title=f"{named.title}: learning curves")


def _cmap(named: Named, db: Any) -> Any:
    from callosum.framework.figures.cmap import cmap_slices
    from callosum.framework.plan.cmaps import config_space_map
    from callosum.framework.study import RunSpec

    run = named.run or named.runs[0]
    spec = RunSpec.from_resolved(run.config, run.label)
    body = spec.component("body")
    planner = spec.component("planner") if spec.planner is not None else None
    resolution = int(getattr(getattr(planner, "config", None), "resolution", 32))
    return cmap_slices(body, config_space_map(body, resolution), title=f"{spec.body.name} ({named.title})")


def _probes(named: Named, db: Any, also: Any = None) -> Any:
    """Every probe figure saved for the runs, from ``db`` and (a reference run's, probed
    in the user's database) ``also``."""
    from callosum.framework.figures.montage import montage
    from callosum.framework.store.errors import MissingDatabase

    images = _probe_images(named, db)
    if also is not None:
        try:
            images += _probe_images(named, also)
        except MissingDatabase:
            pass
    if not images:
        raise PlotError(f"{named.title}: no probe figures (run a study with probes, or `callosum probe`)")
    return montage(images, title=f"{named.title}: probe figures")


def _probe_images(named: Named, db: Any) -> list[tuple[str, Path]]:
    from callosum.framework.probes import store
    from callosum.framework.store.paths import file_sha256
    from callosum.framework.store.reading import engine_for

    images = []
    with engine_for(db) as engine:
        done = store.probe_runs(engine, [r.key for r in named.runs])
        done = done[done["status"] == "finished"]
        labels = {r.key: r.label or r.key[:8] for r in named.runs}
        for run, probe, key in zip(done["run"], done["probe"], done["probe_key"]):
            for name, path, sha in store.artifacts(engine, run, key):
                if Path(path).suffix.lower() != ".png":
                    continue
                if not Path(path).is_file():
                    raise PlotError(f"{path}: the {name} figure of probe {probe} on run {run[:8]} is missing")
                if file_sha256(Path(path)) != sha:
                    raise PlotError(f"{path}: checksum mismatch, the file changed after probe {probe} recorded it")
                who = "" if named.run is not None else f"{labels[run]} · "
                images.append((f"{who}{probe}: {name}", Path(path)))
    return images


DRAW: dict[str, Callable[[Named, Any], Any]] = {
    "trajectories": _trajectories,
    "outcomes": _outcomes,
    "curves": _curves,
    "cmap": _cmap,
    "probes": _probes,
}
