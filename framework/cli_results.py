"""The ``callosum`` commands that read the results database: ``results``, ``show``,
``diff``, ``view`` and ``plot`` (registered on the app by :mod:`callosum.framework.cli`)."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any, Optional
from urllib.parse import quote

import typer
from rich.console import Console

from callosum.framework.cli_shared import (
    DEFAULT_DB,
    column_widths,
    err,
    fail,
    fail_db,
    fit_width,
    out,
    print_table,
    shown_url,
)
from callosum.framework.store.errors import DatabaseError


DEFAULT_COLUMNS = ("reached", "colliding", "stopped", "path_ratio")
"""The outcomes ``callosum results`` shows by default (those a study has): with the
labels, they fit a 100-column terminal; ``--wide`` shows every column, ``--columns`` chooses."""
COLUMNS_HELP = (
    "Comma-separated columns to show beside the labels: metric names (reached,colliding,...) or, per run, params "
    "that differ. Default: " + ",".join(DEFAULT_COLUMNS) + " (a study without them: its first metrics that fit)."
)


REFERENCE_HELP = (
    "Also read the reference bundle (default): a study your database lacks, or a study's baselines, "
    "are shown from it, each row marked [reference]; --no-reference reads your database only."
)


def results(
    study: Optional[str] = typer.Argument(None, help="Study name; omit to list studies."),
    db: str = typer.Option(DEFAULT_DB, "--db", help="SQLAlchemy URL of the results database."),
    csv: bool = typer.Option(False, "--csv", help="Print tidy CSV (one row per metric) instead of a table."),
    params: bool = typer.Option(False, "--params", help="Per-run table: also show the params that differ."),
    runs: bool = typer.Option(False, "--runs", help="One row per run even when labels repeat over seeds."),
    retired: bool = typer.Option(False, "--retired", help="Also runs since edited out of the study file."),
    failed: bool = typer.Option(False, "--failed", help="List the failed runs and the last line of each error."),
    columns: Optional[str] = typer.Option(None, "--columns", metavar="NAME,...", help=COLUMNS_HELP),
    wide: bool = typer.Option(False, "--wide", help="Every column, each at its full width (wider than a terminal)."),
    reference: bool = typer.Option(True, "--reference/--no-reference", help=REFERENCE_HELP),
) -> None:
    """Print a study's results.

    Runs sharing a label (e.g. seeds) are summarised as mean ± sd of each outcome, beside
    the study's published reference figures; otherwise one row per run, one column per metric.
    Only the runs of the study file as last run, unless --retired; a run of the file with
    --set KEY=VALUE is shown beside the file's own, its column `overrides` naming them.
    The table fits the terminal (100 columns off one): the outcomes reached, colliding,
    stopped and path_ratio; --wide for every column, --columns to choose. A study your
    database lacks is read from the reference bundle shipped with callosum, and a study
    file's baselines (baselines = ["table1"]) are shown below its own rows; reference
    rows are marked [reference].
    """
    from callosum.framework.store import results as R
    from callosum.framework.store import sources as S

    chosen = [c.strip() for c in columns.split(",") if c.strip()] if columns is not None else None
    try:
        if study is None:
            print_table(S.studies(db) if reference else R.studies(db))
            return
        parts = S.result_parts(study, db) if reference else [S.Part(study, S.Source(db))]
        first = parts[0].source.db
        if failed:
            frame = R.runs(study, db=first)
            frame = frame[frame["status"] == "failed"]
            if frame.empty:
                out.print(f"study {study!r}: no failed runs", markup=False)
                return
            last = frame["error"].fillna("").map(lambda e: (e.rstrip().splitlines() or [""])[-1])
            print_table(frame[["run", "label", "seed"]].assign(run=frame["run"].str[:8], error=last))
            out.print("full errors: callosum show RUN", markup=False)
        elif csv:
            sys.stdout.write(S.metrics(parts, retired=retired).to_csv(index=False))
        else:
            stats = S.grouped(parts, retired=retired)
            table = R.outcome_table(stats)
            keys = [c for c in ("", "overrides") if c in table.columns]
            outcomes = {c.removesuffix(" %"): c for c in table.columns if c not in keys}
            if not runs and outcomes and (stats["n"].max() > 1 or stats["reference"].notna().any()):
                _show(table, keys, outcomes, chosen, wide)
            else:  # one row per run (also for a study whose metrics are no outcomes the table knows)
                frame = S.summary(parts, retired=retired)
                metrics = [c for c in frame.columns if c in set(stats["metric"])]
                keys = [c for c in ("run", "label", "overrides") if c in frame.columns]
                rest = [c for c in frame.columns if c not in keys and c not in metrics]  # the params that differ
                keys += rest if params and chosen is None else []
                names = {c: c for c in metrics + (rest if chosen is not None else [])}
                _show(frame.assign(run=frame["run"].str[:8]), keys, names, chosen, wide)
            left, total = (0, 0) if parts[0].source.reference else R.unfinished(study, db=db)
            if left and not retired:
                out.print(
                    f"{left} of the study file's {total} runs have not finished (callosum run <file> runs them; "
                    "--retired also shows earlier runs)",
                    markup=False,
                )
            for line in S.reference_notes(study, db, parts):
                Console(width=fit_width()).print(line, markup=False, highlight=False)
    except DatabaseError as exc:
        fail_db(db, exc)
    except (KeyError, FileNotFoundError) as exc:
        fail(str(exc.args[0]))


def _show(frame: Any, keys: list[str], names: dict[str, str], chosen: list[str] | None, wide: bool) -> None:
    """``frame``'s ``keys`` columns and the value columns chosen (``names``: the name a
    user gives → the column): ``chosen``, else all with ``wide``, else the default set
    (:data:`DEFAULT_COLUMNS`, or as many as fit); fitted to the terminal unless ``wide``."""
    if chosen is not None:
        unknown = [c for c in chosen if c not in names]
        if unknown:
            fail(f"--columns: no column {', '.join(map(repr, unknown))} (columns: {', '.join(names)})")
        shown = [names[c] for c in chosen]
    elif wide:
        shown = list(names.values())
    else:
        shown = [names[c] for c in DEFAULT_COLUMNS if c in names] or _fitting(frame, keys, list(names.values()))
    print_table(frame[keys + shown], width=None if wide else fit_width(), wrap=[k for k in keys if k != "run"])
    if chosen is None and not wide and len(shown) < len(names):
        others = [n for n, c in names.items() if c not in shown]
        more = f", and {len(others) - 6} more" if len(others) > 6 else ""
        note = (
            f"{len(shown)} of {len(names)} columns; --wide shows all, --columns NAME,... chooses "
            f"(also: {', '.join(others[:6])}{more})"
        )
        Console(width=fit_width()).print(note, markup=False, highlight=False)  # wrapped as the table


def _fitting(frame: Any, keys: list[str], candidates: list[str]) -> list[str]:
    """The first of ``candidates`` that fit the terminal beside ``keys`` (a text column
    counted at 30 characters at most: it wraps)."""
    widths = dict(zip(frame.columns, column_widths(frame)))
    used = 1 + sum(min(widths[k], 33) if k != "run" else widths[k] for k in keys)
    shown: list[str] = []
    for c in candidates:
        if used + widths[c] > fit_width():
            break
        shown.append(c)
        used += widths[c]
    return shown or candidates[:1]


def show(
    run_key: str = typer.Argument(..., help="Run key (or a unique prefix)."),
    db: str = typer.Option(DEFAULT_DB, "--db", help="SQLAlchemy URL of the results database."),
    study: Optional[str] = typer.Option(None, "--study", help="The study of the run (a key in several studies)."),
) -> None:
    """One run in full: label, status, resolved config, metrics, artifacts, probes, the error of a failed run
    (a run your database lacks, from the reference bundle: marked [reference])."""
    from callosum.framework.probes.store import describe_probes
    from callosum.framework.store.inspection import describe_run, run_record
    from callosum.framework.store.reading import engine_for
    from callosum.framework.store.sources import run_source

    try:
        source = run_source(run_key, db, study)
        rec = run_record(run_key, db=source.db, study=study)
        lines = describe_run(rec)
        with engine_for(source.db) as engine:
            probes = describe_probes(engine, rec.key)
        if source.bundle is not None:
            lines[0] += "  [reference]"
            lines.insert(1, f"source    {source.bundle.describe()}, shipped with callosum")
            probes += _own_probes(db, rec.key)
    except DatabaseError as exc:
        fail_db(db, exc)
    except (KeyError, FileNotFoundError) as exc:
        fail(str(exc.args[0]))
    for line in lines + probes:
        out.print(line, markup=False, highlight=False, soft_wrap=True)


def _own_probes(db: str, key: str) -> list[str]:
    """``callosum show``'s lines for the probes your database holds on reference run ``key``."""
    from callosum.framework.probes.store import describe_probes
    from callosum.framework.store.errors import MissingDatabase
    from callosum.framework.store.reading import engine_for

    try:
        with engine_for(db) as engine:
            lines = describe_probes(engine, key)
    except MissingDatabase:
        return []
    return lines[:1] + [f"probes run here, in {shown_url(db)}:"] + lines[2:] if lines else []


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
        fail_db(db, exc)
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
    web: Optional[bool] = typer.Option(
        None, "--web/--native", help="Serve the web viewer (default without a display) or open the native one."
    ),
    port: int = typer.Option(0, "--port", min=0, max=65535, help="The web viewer's port (0: a free one)."),
) -> None:
    """Open a run's rerun recording in the rerun viewer; on a machine without a display,
    serve the rerun web viewer on loopback (127.0.0.1) and print its address. A reference
    run's recording (the bundle ships none) is made again, once, in the cache."""
    from callosum.framework.store import results as R
    from callosum.framework.store.sources import run_source

    try:
        source = run_source(run_key, db, study)
        if source.bundle is not None:
            path = _reference_recording(run_key, source.db, study)
        else:
            path = R.artifact(run_key, "rollouts", db=db, study=study)
    except DatabaseError as exc:
        fail_db(db, exc)
    except (KeyError, OSError, ValueError) as exc:
        fail(str(exc.args[0]))
    viewer = shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")
    if not (has_display() if web is None else not web):
        raise typer.Exit(_serve_web(viewer, path, run_key, port))
    raise typer.Exit(subprocess.call([viewer, str(path)]))


def _reference_recording(run_key: str, db: Any, study: Optional[str]) -> Path:
    """A reference run's recording, redone from its weights into the cache the first time."""
    from callosum.framework.figures.rerecord import recording_again
    from callosum.framework.store.cache import cache_dir

    folder = cache_dir() / "reference" / "recordings"
    err.print(
        f"run {run_key}: a reference run (the bundle ships no recordings); its rollouts, redone, are in {folder}",
        markup=False,
        highlight=False,
        soft_wrap=True,
    )
    return recording_again(run_key, db, folder, study)


def has_display() -> bool:
    """Whether a native window can open here: always on macOS and Windows, on other
    systems only with an X11 or Wayland display (not over plain ssh, not in a container)."""
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _serve_web(viewer: str, path: Path, run_key: str, port: int) -> int:
    """``rerun --serve-web`` bound to loopback (the web viewer on ``port``, its gRPC data
    server on a free port), the address printed first; until Ctrl-C."""
    web, grpc = port or _free_port(), _free_port()
    data = quote(f"rerun+http://127.0.0.1:{grpc}/proxy", safe="")
    out.print(
        f"run {run_key}: rerun web viewer at http://127.0.0.1:{web}/?url={data}\n"
        f"(loopback only; from another machine: ssh -L {web}:127.0.0.1:{web} -L {grpc}:127.0.0.1:{grpc} HOST, "
        "then open that address there; Ctrl-C stops)",
        markup=False,
        highlight=False,
        soft_wrap=True,
    )
    command = [viewer, "--serve-web", "--bind", "127.0.0.1", "--web-viewer-port", str(web), "--port", str(grpc)]
    env = {**os.environ, "RUST_LOG": os.environ.get("RUST_LOG", "warn")}  # its own address lines: said above
    try:
        return subprocess.call([*command, str(path)], env=env)
    except KeyboardInterrupt:
        return 0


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
        fail_db(db, exc)
    out.print(f"{path}: {kind} of {target}", markup=False, highlight=False)
