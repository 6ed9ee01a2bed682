"""Housekeeping commands of the ``callosum`` command line: ``cache ls|clear``,
``export mlflow|parquet``, ``serve`` and ``publish`` (their logic lives in :mod:`callosum.framework.store`).
:mod:`callosum.framework.cli` mounts them."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from callosum.framework.cli_shared import DB_HELP, DEFAULT_DB, err, fail, fail_db, out, print_table
from callosum.framework.store.errors import DatabaseError

cache_app = typer.Typer(
    help="List or clear the on-disk cache (maps, teacher sets, trained networks).", no_args_is_help=True
)
export_app = typer.Typer(help="Export a study's runs to another tool.", no_args_is_help=True)


@cache_app.command("ls")
def cache_ls() -> None:
    """Every cache entry: kind, size, age and state (ok, partial: an interrupted build, or
    corrupt: a file fails its checksum), each entry's files verified
    (``$CALLOSUM_CACHE``, else the user's cache directory, e.g. ~/.cache/callosum)."""
    import pandas as pd

    from callosum.framework.store.cache import cache_dir, entries, human_age, human_bytes, problem

    directory = cache_dir()
    found = [e for e in entries(directory) if not e.only_lock]
    if not found:
        out.print(f"cache {directory}: empty", markup=False, highlight=False, soft_wrap=True)
        return
    problems = {e.stem: problem(e, directory) for e in found if e.complete}
    rows = [
        (
            e.stem,
            e.kind,
            human_bytes(e.bytes),
            human_age(e.age_s()),
            "partial" if not e.complete else "corrupt" if problems[e.stem] else "ok",
        )
        for e in found
    ]
    print_table(pd.DataFrame(rows, columns=["entry", "kind", "size", "age", "state"]))
    total = sum(e.bytes for e in found)
    out.print(
        f"cache {directory}: {len(found)} entries, {human_bytes(total)}", markup=False, highlight=False, soft_wrap=True
    )
    for stem, why in problems.items():
        if why:
            out.print(
                f"corrupt {stem}: {why}; rebuilt when next used (`callosum cache clear` removes it)",
                markup=False,
                highlight=False,
                soft_wrap=True,
            )


@cache_app.command("clear")
def cache_clear(
    older_than: Optional[str] = typer.Option(None, "--older-than", help="Only entries built longer ago, e.g. 7d, 12h."),
) -> None:
    """Remove cache entries (all, or those older than --older-than); prints what it freed."""
    from callosum.framework.store.cache import cache_dir, clear, human_bytes, parse_duration

    try:
        seconds = None if older_than is None else parse_duration(older_than)
    except ValueError as exc:
        fail(f"--older-than: {exc}")
    directory = cache_dir()
    removed, busy = clear(directory, seconds)
    shown = [e for e in removed if not e.only_lock]
    freed = sum(e.bytes for e in removed)
    kinds: dict[str, int] = {}
    for e in shown:
        kinds[e.kind] = kinds.get(e.kind, 0) + 1
    by_kind = f" ({', '.join(f'{k} {n}' for k, n in sorted(kinds.items()))})" if kinds else ""
    out.print(
        f"cache {directory}: removed {len(shown)} entries{by_kind}, freed {human_bytes(freed)}",
        markup=False,
        highlight=False,
        soft_wrap=True,
    )
    if busy:
        out.print(
            f"{len(busy)} entries in use by a running build were kept", markup=False, highlight=False, soft_wrap=True
        )


def serve(
    db: str = typer.Option(DEFAULT_DB, "--db", help=DB_HELP + " (a SQLite file)"),
    port: int = typer.Option(8001, "--port", min=0, max=65535, help="Port to listen on."),
    host: str = typer.Option("127.0.0.1", "--host", help="Address to listen on (loopback by default)."),
) -> None:
    """Open the results database in Datasette: outcome tables beside their references, runs, links to their files."""
    from callosum.framework.store.serve import ServeError, serve as run_serve

    try:
        code = run_serve(db, host, port, say=lambda m: err.print(m, markup=False, highlight=False, soft_wrap=True))
    except ServeError as exc:
        fail(str(exc))
    except DatabaseError as exc:
        fail_db(db, exc)
    raise typer.Exit(code)


@export_app.command("mlflow")
def export_mlflow(
    study: str = typer.Argument(..., help="Study name."),
    to: str = typer.Option(
        ...,
        "--to",
        help="MLflow tracking database: a SQLite file (e.g. mlflow.db, created if missing) or a tracking URI.",
    ),
    db: str = typer.Option(DEFAULT_DB, "--db", help=DB_HELP),
) -> None:
    """Write each run of a study as an MLflow run: params = resolved config, metrics, tags,
    its probe results as probe_results.parquet."""
    from callosum.framework.store.mlflow_export import ExportError, export

    try:
        experiment, n, replaced = export(study, to, db)
    except ExportError as exc:
        fail(str(exc))
    except DatabaseError as exc:
        fail_db(db, exc)
    except (KeyError, FileNotFoundError) as exc:
        fail(str(exc.args[0]))
    again = f" ({replaced} exported before, replaced)" if replaced else ""
    out.print(
        f"study {study!r}: {n} runs written to {to} as MLflow experiment {study!r} (id {experiment}){again}",
        markup=False,
        highlight=False,
        soft_wrap=True,
    )


def _arrow_safe(frame):
    """``frame`` with each column Arrow cannot type (a param that is a list in some runs,
    a number or missing in others) as JSON text; the others as they are."""
    import json
    import math

    import pyarrow as pa

    def text(value):
        if value is None or (isinstance(value, float) and math.isnan(value)):
            return None
        return value if isinstance(value, str) else json.dumps(value)

    out = frame.copy()
    for column in out.columns:
        if out[column].dtype == object:
            try:
                pa.array(out[column], from_pandas=True)
            except (pa.ArrowInvalid, pa.ArrowTypeError):
                out[column] = out[column].map(text)
    return out


PARQUET = ("runs", "metrics", "probe_results")  # the files `export parquet` writes, from the readers of these names


@export_app.command("parquet")
def export_parquet(
    study: str = typer.Argument(..., help="Study name."),
    to: Path = typer.Option(
        ..., "--to", help="Folder to write runs.parquet, metrics.parquet, probe_results.parquet in."
    ),
    db: str = typer.Option(DEFAULT_DB, "--db", help=DB_HELP),
) -> None:
    """Write a study's runs, metrics and probe results as Parquet files: the frames of
    callosum.runs, callosum.metrics and callosum.probe_results (pandas, polars, DuckDB read them)."""
    from callosum.framework.store import results as R

    try:
        frames = {
            "runs": R.runs(study, db=db),
            "metrics": R.metrics(study, db=db),
            "probe_results": R.probes(study, db=db),
        }
    except DatabaseError as exc:
        fail_db(db, exc)
    except (KeyError, FileNotFoundError) as exc:
        fail(str(exc.args[0]))
    try:
        to.mkdir(parents=True, exist_ok=True)
        for name in PARQUET:
            _arrow_safe(frames[name]).to_parquet(to / f"{name}.parquet", index=False)
    except (OSError, ImportError) as exc:  # ImportError: pandas without pyarrow (rerun-sdk brings it)
        fail(f"--to {to}: {exc}")
    counts = ", ".join(f"{name}.parquet ({len(frames[name])} rows)" for name in PARQUET)
    out.print(f"study {study!r} written to {to}: {counts}", markup=False, highlight=False, soft_wrap=True)


def study_probe_keys(study: str) -> set[str] | None:
    """The probe configs study ``study``'s file (``studies/**/STUDY.toml``) names now, by
    today's code: what of its probe results the bundle ships (None: no such file, all)."""
    from callosum.framework.reports.claims import study_configs
    from callosum.framework.study.names import study_file

    path = study_file(study)
    return None if path is None else set(study_configs(path)["probe_key"])


def publish(
    db: str = typer.Option(DEFAULT_DB, "--db", help=DB_HELP),
    studies: Optional[str] = typer.Option(
        None,
        "--studies",
        metavar="NAME,...",
        help="Comma-separated studies to publish. Default: the results pages' studies the database holds.",
    ),
    to: Path = typer.Option(Path("reference"), "--out", help="The bundle folder to rebuild (replaced whole)."),
) -> None:
    """Rebuild the reference bundle (reference/, shipped with callosum) from a results
    database: the studies' finished runs, metrics, probe results and provenance, and
    their networks' weights (never recordings, teacher sets or figures), with a manifest
    of sha256 checksums; at most 25 MB. Built beside --out and swapped in whole: a failure
    leaves the old bundle as it was. Of a study's probe results it ships those its study
    file (studies/**/NAME.toml, from this folder) names now. Run it after retraining the
    tables, then commit reference/."""
    from callosum.framework.store.publish import PublishError, publish as build

    names = None if studies is None else [s.strip() for s in studies.split(",") if s.strip()]
    if names is not None and not names:
        fail("--studies: name at least one study")
    try:
        done = build(db, to, names, probe_keys=study_probe_keys)
    except PublishError as exc:
        fail(str(exc))
    except DatabaseError as exc:
        fail_db(db, exc)
    except OSError as exc:
        fail(f"--out {to}: {exc.strerror or exc}")
    out.print(done.summary(), markup=False, highlight=False, soft_wrap=True)
    if done.missing:
        out.print(
            f"not in the database, left out: {', '.join(done.missing)}", markup=False, highlight=False, soft_wrap=True
        )
