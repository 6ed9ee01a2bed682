"""``callosum serve``: the results database in `Datasette <https://datasette.io>`_, with
canned queries for the outcome tables beside their references and links to each run's
files (``pip install 'callosum[serve]'``).

The canned queries (Datasette metadata, built here) read what ``callosum results``
reads — the finished runs of each study file as last run, each metric's value at its
last step, learning curves left out — in SQL, so they work on a database that is still
being written:

- ``outcomes``: one row per (study, label): ``n`` runs, each outcome rate as ``mean ±
  sd`` in % (over seeds) beside the study's ``[reference]`` figure;
- ``outcome_metrics``: one row per (study, label, metric), every metric: n, mean, sd,
  reference;
- ``runs``: one row per run of any status, its outcomes, links to its recording and weights;
- ``artifacts`` and ``probe_artifacts``: every file with a link (probe figures too).

The database is served read-only (every connection Datasette opens on it is
``query_only``) and nothing else: under ``/files/`` only the files the database records
as artifacts (run and probe artifacts), looked up by their stored path, from the
database's folder, which is where relative artifact paths point (revision 0004). Any
other file there — a ``.env``, the database file itself, another study's leftovers — is
404; a file stored at an absolute path outside that folder is listed without a link.
Both come from a small Datasette plugin written into serve's temporary folder
(:data:`PLUGIN`), not from a static mount of the folder. Datasette needs a SQLite file:
for PostgreSQL, serve says so in one line.
"""

from __future__ import annotations

import json
import os
import shutil
import sqlite3
import tempfile
from pathlib import Path
from typing import Any

from callosum.framework.store.engines import pending_wal, read_only_file
from callosum.framework.store.results import CURVES, RATES, RATIOS

MOUNT = "files"
OUTCOMES = RATES + RATIOS
INSTALL = "callosum serve needs Datasette: pip install 'callosum[serve]' (or pip install 'datasette>=0.64')"
PLUGIN = """\
# Written by callosum serve: the database read-only, and under /files/ only recorded artifacts.
import json
from pathlib import Path

from datasette import hookimpl
from datasette.utils.asgi import Response, asgi_send_file

CONFIG = json.loads(%r)


@hookimpl
def prepare_connection(conn, database):
    if database == CONFIG["database"]:
        conn.execute("PRAGMA query_only = 1")


@hookimpl
def register_routes():
    return [(r"^/%s/(?P<path>.+)$", recorded_file)]


async def recorded_file(datasette, request, send):
    path = request.url_vars["path"]
    root = CONFIG["root"].rstrip("/")
    if ".." in Path(path).parts or path.startswith("/"):
        return Response.text("404: not a recorded artifact", status=404)
    sql = " UNION ALL ".join(f"SELECT 1 FROM {table} WHERE path IN (?, ?)" for table in CONFIG["tables"])
    found = await datasette.get_database(CONFIG["database"]).execute(
        sql + " LIMIT 1", [path, f"{root}/{path}"] * len(CONFIG["tables"])
    )
    full = Path(root) / path
    if not found.rows:
        return Response.text("404: not a recorded artifact", status=404)
    if not full.is_file():
        return Response.text("404: the recorded artifact is missing", status=404)
    await asgi_send_file(send, full)
"""


class ServeError(Exception):
    """Serving is impossible as asked: one line for the user (exit status 2)."""


def sqlite_file(url: str) -> Path:
    """The SQLite file ``url`` names, checked to hold callosum results (one line otherwise)."""
    from sqlalchemy import make_url

    from callosum.framework.store.engines import connect

    try:
        parsed = make_url(url)
    except Exception:
        parsed = None
    if parsed is not None:
        database = parsed.database or ""
        database = database[len("file:") :] if database.startswith("file:") else database
        if parsed.get_backend_name() != "sqlite" or database in ("", ":memory:"):
            raise ServeError(
                f"callosum serve needs a SQLite database file (got "
                f"{parsed.render_as_string(hide_password=True)}); read a server's results with "
                "`callosum results` or `callosum export mlflow`"
            )
    engine = connect(url, write=False)  # malformed, missing, not a database: DatabaseError
    engine.dispose()
    return Path(os.path.abspath(database))


def _quote(text: str) -> str:
    return "'" + text.replace("'", "''") + "'"


def _has_sqrt() -> bool:
    try:
        sqlite3.connect(":memory:").execute("SELECT sqrt(4)")
        return True
    except sqlite3.OperationalError:  # a SQLite built without its math functions
        return False


_CURRENT = f"""
current AS (
  SELECT r.id, r.key, r.label, r.status, r.seed, r.duration_s, s.name AS study, s.reference, c.position
  FROM runs r JOIN studies s ON s.id = r.study_id
  JOIN study_runs c ON c.study_id = r.study_id AND c.key = r.key
  WHERE (:study = '' OR s.name = :study)
),
last AS (
  SELECT m.id, m.run_id, m.name, m.value FROM metrics m
  WHERE m.name NOT IN ({", ".join(map(_quote, CURVES))})
    AND m.step = (SELECT MAX(m2.step) FROM metrics m2 WHERE m2.run_id = m.run_id AND m2.name = m.name)
)"""


def _reference(metric_sql: str) -> str:
    return (
        f"""json_extract(current.reference, '$."' || replace(current.label, '"', '') || '"."' || {metric_sql} || '"')"""
    )


def _sd(x: str, sqrt: bool) -> str:
    if not sqrt:
        return "NULL"
    return f"CASE WHEN COUNT({x}) > 1 THEN sqrt(MAX(0, (SUM({x} * {x}) - SUM({x}) * SUM({x}) / COUNT({x})) / (COUNT({x}) - 1))) END"


def outcomes_sql(sqrt: bool = True) -> str:
    """One row per (study, label): each outcome as ``mean ± sd`` (rates in %) and its reference."""
    columns = []
    for m in OUTCOMES:
        x = f"(CASE WHEN last.name = {_quote(m)} THEN last.value END)"
        scale, digits = (100, 2) if m in RATES else (1, 3)
        shown = f"{m} %" if m in RATES else m
        mean, sd = f"AVG({x})", _sd(x, sqrt)
        columns.append(
            f"""CASE WHEN {mean} IS NULL THEN NULL WHEN {sd} IS NULL THEN printf('%.{digits}f', {scale} * {mean})
            ELSE printf('%.{digits}f ± %.{digits}f', {scale} * {mean}, {scale} * {sd}) END AS "{shown}\""""
        )
        columns.append(f"""{scale} * {_reference(_quote(m))} AS "{shown} (reference)\"""")
    shown = ",\n  ".join(columns)
    return f"""WITH {_CURRENT}
SELECT current.study, current.label, COUNT(DISTINCT current.id) AS n,
  {shown}
FROM current LEFT JOIN last ON last.run_id = current.id
WHERE current.status = 'finished'
GROUP BY current.study, current.label
ORDER BY current.study, MIN(current.position)"""


def outcome_metrics_sql(sqrt: bool = True) -> str:
    """One row per (study, label, metric): n, mean, sd and the reference, every metric."""
    return f"""WITH {_CURRENT}
SELECT current.study, current.label, last.name AS metric, COUNT(last.value) AS n, AVG(last.value) AS mean,
  {_sd("last.value", sqrt)} AS sd, {_reference("last.name")} AS reference
FROM current JOIN last ON last.run_id = current.id
WHERE current.status = 'finished'
GROUP BY current.study, current.label, last.name
ORDER BY current.study, MIN(current.position), MIN(last.id)"""


def _link(path_sql: str, base: str, root: Path) -> str:
    """SQL for the URL of a stored path under the served folder, NULL when it is not under it."""
    prefix = str(root).rstrip("/") + "/"
    return (
        f"CASE WHEN substr({path_sql}, 1, 1) != '/' THEN {_quote(base)} || {path_sql} "
        f"WHEN substr({path_sql}, 1, {len(prefix)}) = {_quote(prefix)} "
        f"THEN {_quote(base)} || substr({path_sql}, {len(prefix) + 1}) END"
    )


def runs_sql(base: str, root: Path) -> str:
    values = ",\n  ".join(f"MAX(CASE WHEN last.name = {_quote(m)} THEN last.value END) AS {m}" for m in OUTCOMES)
    files = ",\n  ".join(
        f"(SELECT {_link('a.path', base, root)} FROM artifacts a WHERE a.run_id = current.id AND a.name = {_quote(n)})"
        f" AS {n}"
        for n in ("rollouts", "weights")
    )
    return f"""WITH {_CURRENT}
SELECT current.study, current.label, current.key AS run, current.status, current.seed, current.duration_s,
  {values},
  {files}
FROM current LEFT JOIN last ON last.run_id = current.id
GROUP BY current.id
ORDER BY current.study, current.position"""


def artifacts_sql(base: str, root: Path) -> str:
    return f"""SELECT s.name AS study, r.label, r.key AS run, a.name, a.bytes, a.path, {_link("a.path", base, root)} AS link
FROM artifacts a JOIN runs r ON r.id = a.run_id JOIN studies s ON s.id = r.study_id
WHERE (:study = '' OR s.name = :study)
ORDER BY s.name, r.id, a.name"""


def probe_artifacts_sql(base: str, root: Path) -> str:
    return f"""SELECT s.name AS study, r.label, p.run_key AS run, p.probe, p.key AS probe_key, a.name, a.bytes,
  {_link("a.path", base, root)} AS link
FROM probe_artifacts a JOIN probe_runs p ON p.id = a.probe_run_id
JOIN runs r ON r.key = p.run_key JOIN studies s ON s.id = r.study_id
WHERE (:study = '' OR s.name = :study)
ORDER BY s.name, r.id, p.probe, a.name"""


def metadata(database: Path, host: str, port: int, files_root: Path, has_probes: bool = True) -> dict[str, Any]:
    """Datasette metadata for ``database``: a title and the canned queries, each taking
    ``study`` (empty: every study); file links point at ``http://host:port/files/``."""
    shown_host = f"[{host}]" if ":" in host else host
    base = f"http://{shown_host}:{port}/{MOUNT}/"
    sqrt = _has_sqrt()
    queries: dict[str, Any] = {
        "outcomes": {
            "title": "Outcome tables beside their references",
            "description": "Finished runs of each study file as last run, grouped by label: each outcome "
            "as mean ± sd over the runs (rates in %), and the study's reference figure.",
            "sql": outcomes_sql(sqrt),
        },
        "outcome_metrics": {
            "title": "Every metric by label",
            "description": "One row per (study, label, metric): n, mean, sd, reference.",
            "sql": outcome_metrics_sql(sqrt),
        },
        "runs": {
            "title": "Runs",
            "description": "Every run of each study file as last run, any status: outcomes "
            "and links to its recording and weights.",
            "sql": runs_sql(base, files_root),
        },
        "artifacts": {
            "title": "Run artifacts",
            "description": "Every file a run recorded, with a link.",
            "sql": artifacts_sql(base, files_root),
        },
    }
    if has_probes:
        queries["probe_artifacts"] = {
            "title": "Probe figures and records",
            "description": "Every file a probe run wrote, with a link.",
            "sql": probe_artifacts_sql(base, files_root),
        }
    for query in queries.values():
        query["params"] = ["study"]
    return {
        "title": "callosum results",
        "description": f"{database.name}: studies, runs, metrics and artifacts",
        "databases": {database.stem: {"queries": queries}},
    }


def _inspect(url: str) -> tuple[Path, bool]:
    """(the folder relative artifact paths are read against, whether probe tables exist)."""
    from sqlalchemy import inspect

    from callosum.framework.store.engines import connect
    from callosum.framework.store.paths import artifact_base

    engine = connect(url, write=False)
    try:
        with engine.connect() as connection:
            probes = inspect(connection).has_table("probe_artifacts")
        return artifact_base(engine), probes
    finally:
        engine.dispose()


def datasette_args(url: str, host: str, port: int, folder: Path) -> list[str]:
    """The ``datasette serve`` arguments for ``url``, writing its metadata into ``folder``."""
    from importlib.metadata import version

    database = sqlite_file(url)
    root, has_probes = _inspect(url)
    meta = metadata(database, host, port, root, has_probes)
    major = int(version("datasette").split(".")[0])
    served = database
    if read_only_file(database) and pending_wal(database):  # immutable would ignore the -wal's transactions
        served = _checkpointed_copy(database, folder)
    args = ["serve", str(served), "--host", host, "--port", str(port)]
    plugins = folder / "plugins"  # the read-only database and its recorded files, nothing else (PLUGIN)
    plugins.mkdir(exist_ok=True)
    tables = ["artifacts", "probe_artifacts"] if has_probes else ["artifacts"]
    config = json.dumps({"database": database.stem, "root": str(root), "tables": tables})
    (plugins / "callosum_files.py").write_text(PLUGIN % (config, MOUNT))
    args += ["--plugins-dir", str(plugins)]
    if major >= 1:  # Datasette 1.0 reads canned queries from its configuration file
        (folder / "datasette.json").write_text(json.dumps({"databases": meta.pop("databases")}))
        args += ["--config", str(folder / "datasette.json")]
    (folder / "metadata.json").write_text(json.dumps(meta))
    args += ["--metadata", str(folder / "metadata.json")]
    if served != database or read_only_file(database):  # read-only: immutable (no -shm file needed)
        args += ["--immutable", str(served)]
        args.remove(str(served))
    return args


def _checkpointed_copy(database: Path, folder: Path) -> Path:
    """A copy of a read-only ``database`` with its ``-wal`` applied, under ``folder`` with
    the same file name (Datasette names the database after it): every committed
    transaction is served, though the original cannot be written."""
    copy = folder / "database" / database.name
    copy.parent.mkdir(parents=True, exist_ok=True)
    for suffix in ("", "-wal"):
        shutil.copyfile(database.with_name(database.name + suffix), copy.with_name(copy.name + suffix))
    connection = sqlite3.connect(copy)
    try:
        connection.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        connection.execute("PRAGMA journal_mode=DELETE")
    finally:
        connection.close()
    return copy


def serve(url: str, host: str = "127.0.0.1", port: int = 8001, say: Any = print) -> int:
    """Run Datasette on ``url``'s SQLite file until interrupted; returns its exit status."""
    try:
        from datasette.cli import cli
    except ImportError:
        raise ServeError(INSTALL) from None
    with tempfile.TemporaryDirectory(prefix="callosum-serve-") as folder:
        args = datasette_args(url, host, port, Path(folder))
        name = sqlite_file(url).stem
        shown = f"[{host}]" if ":" in host else host
        say(
            f"serving {url} at http://{shown}:{port}/{name} (canned queries: "
            f"http://{shown}:{port}/{name}/outcomes, /runs, /artifacts); Ctrl-C stops"
        )
        try:
            cli.main(args, prog_name="datasette", standalone_mode=False)
        except KeyboardInterrupt:
            return 130
        except SystemExit as stop:
            return int(stop.code or 0)
    return 0
