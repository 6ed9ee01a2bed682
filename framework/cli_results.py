"""The ``callosum`` commands that read the results database: ``results``, ``show``,
``diff``, ``view`` and ``plot`` (registered on the app by :mod:`callosum.framework.cli`)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path
from typing import Optional

import typer

from callosum.framework.cli_shared import DEFAULT_DB, fail, out, print_table
from callosum.framework.store.errors import DatabaseError


def results(
    study: Optional[str] = typer.Argument(None, help="Study name; omit to list studies."),
    db: str = typer.Option(DEFAULT_DB, "--db", help="SQLAlchemy URL of the results database."),
    csv: bool = typer.Option(False, "--csv", help="Print tidy CSV (one row per metric) instead of a table."),
    params: bool = typer.Option(False, "--params", help="Per-run table: also show the params that differ."),
    runs: bool = typer.Option(False, "--runs", help="One row per run even when labels repeat over seeds."),
    retired: bool = typer.Option(False, "--retired", help="Also runs since edited out of the study file."),
    failed: bool = typer.Option(False, "--failed", help="List the failed runs and the last line of each error."),
) -> None:
    """Print a study's results.

    Runs sharing a label (e.g. seeds) are summarised as mean ± sd of each outcome, beside
    the study's published reference figures; otherwise one row per run, one column per metric.
    Only the runs of the study file as last run, unless --retired.
    """
    from callosum.framework.store import results as R

    try:
        if study is None:
            print_table(R.studies(db))
        elif failed:
            frame = R.runs(study, db=db)
            frame = frame[frame["status"] == "failed"]
            if frame.empty:
                out.print(f"study {study!r}: no failed runs", markup=False)
                return
            last = frame["error"].fillna("").map(lambda e: (e.rstrip().splitlines() or [""])[-1])
            print_table(frame[["run", "label", "seed"]].assign(run=frame["run"].str[:8], error=last))
            out.print("full errors: callosum show RUN", markup=False)
        elif csv:
            sys.stdout.write(R.metrics(study, db=db, retired=retired).to_csv(index=False))
        else:
            stats = R.grouped(study, db=db, retired=retired)
            if not runs and (stats["n"].max() > 1 or stats["reference"].notna().any()):
                print_table(R.outcome_table(stats))
            else:
                frame = R.summary(study, db=db, retired=retired)
                keep = [c for c in frame.columns if params or c in ("run", "label") or c in set(stats["metric"])]
                print_table(frame[keep].assign(run=frame["run"].str[:8]))
            left, total = R.unfinished(study, db=db)
            if left and not retired:
                out.print(
                    f"{left} of the study file's {total} runs have not finished (callosum run <file> runs them; "
                    "--retired also shows earlier runs)",
                    markup=False,
                )
    except DatabaseError as exc:
        fail(f"--db {db}: {exc}", exc.exit_code)
    except (KeyError, FileNotFoundError) as exc:
        fail(str(exc.args[0]))


def show(
    run_key: str = typer.Argument(..., help="Run key (or a unique prefix)."),
    db: str = typer.Option(DEFAULT_DB, "--db", help="SQLAlchemy URL of the results database."),
    study: Optional[str] = typer.Option(None, "--study", help="The study of the run (a key in several studies)."),
) -> None:
    """One run in full: label, status, resolved config, metrics, artifacts, probes, the error of a failed run."""
    from callosum.framework.store.inspection import describe_run, run_record

    try:
        rec = run_record(run_key, db=db, study=study)
    except DatabaseError as exc:
        fail(f"--db {db}: {exc}", exc.exit_code)
    except (KeyError, FileNotFoundError) as exc:
        fail(str(exc.args[0]))
    from callosum.framework.probes.store import describe_probes
    from callosum.framework.store.engines import connect

    engine = connect(db, write=False)
    try:
        lines = describe_run(rec) + describe_probes(engine, rec.key)
    finally:
        engine.dispose()
    for line in lines:
        out.print(line, markup=False, highlight=False, soft_wrap=True)


def diff(
    run_a: str = typer.Argument(..., help="First run key (or a unique prefix)."),
    run_b: str = typer.Argument(..., help="Second run key (or a unique prefix)."),
    db: str = typer.Option(DEFAULT_DB, "--db", help="SQLAlchemy URL of the results database."),
    study: Optional[str] = typer.Option(None, "--study", help="The study of both runs (a key in several studies)."),
    all_metrics: bool = typer.Option(False, "--all", help="Every metric, not only those that differ."),
) -> None:
    """Two runs side by side: the config values and the metrics (at their last step) that differ."""
    import pandas as pd

    from callosum.framework.store.inspection import config_diff, metric_diff, run_record

    try:
        a, b = (run_record(k, db=db, study=study) for k in (run_a, run_b))
    except DatabaseError as exc:
        fail(f"--db {db}: {exc}", exc.exit_code)
    except (KeyError, FileNotFoundError) as exc:
        fail(str(exc.args[0]))
    ka, kb = a.key[:8], b.key[:8]
    out.print(
        f"{ka} {a.label or ''} ({a.study}, {a.status})  vs  {kb} {b.label or ''} ({b.study}, {b.status})",
        markup=False,
        highlight=False,
    )
    config = config_diff(a, b) + ([("seed", a.seed, b.seed)] if a.seed != b.seed and "seed" not in a.config else [])
    if config:
        print_table(pd.DataFrame([(k, str(va), str(vb)) for k, va, vb in config], columns=["config", ka, kb]))
    else:
        out.print("config: identical", markup=False)
    metrics = metric_diff(a, b, all_metrics=all_metrics)
    if metrics:
        print_table(pd.DataFrame(metrics, columns=["metric", ka, kb, "difference"]))
    else:
        out.print("metrics: identical", markup=False)


def view(
    run_key: str = typer.Argument(..., help="Run key (or a unique prefix)."),
    db: str = typer.Option(DEFAULT_DB, "--db", help="SQLAlchemy URL of the results database."),
    study: Optional[str] = typer.Option(None, "--study", help="The study of the run (a key in several studies)."),
) -> None:
    """Open a run's rerun recording in the rerun viewer."""
    from callosum.framework.store import results as R

    try:
        path = R.artifact(run_key, "rollouts", db=db, study=study)
    except DatabaseError as exc:
        fail(f"--db {db}: {exc}", exc.exit_code)
    except (KeyError, OSError, ValueError) as exc:
        fail(str(exc.args[0]))
    viewer = shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")
    raise typer.Exit(subprocess.call([viewer, str(path)]))


def plot(
    target: str = typer.Argument(..., help="A study name, or a finished run's key (or a unique prefix)."),
    kind: str = typer.Argument(..., help="trajectories, outcomes, curves, cmap or probes."),
    out_path: Path = typer.Option(..., "--out", help="Figure file to write (.png; also .pdf, .svg)."),
    db: str = typer.Option(DEFAULT_DB, "--db", help="SQLAlchemy URL of the results database."),
    study: Optional[str] = typer.Option(None, "--study", help="The study of the run (a key in several studies)."),
) -> None:
    """Draw a figure of a run or a study (see callosum.framework.figures.plot)."""
    from callosum.framework.figures.plot import PlotError, plot as draw

    try:
        path = draw(target, kind, out_path, db, study)
    except PlotError as exc:
        fail(str(exc))
    except DatabaseError as exc:
        fail(f"--db {db}: {exc}", exc.exit_code)
    out.print(f"{path}: {kind} of {target}", markup=False, highlight=False)
