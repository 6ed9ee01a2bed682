"""The ``callosum`` command line."""

from __future__ import annotations

import inspect
import signal
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any, Optional

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from callosum.framework import cli_tools, hookspecs
from callosum.framework.store.db import DEFAULT_ARTIFACTS, DEFAULT_URL, DatabaseError
from callosum.framework.plugins import HOOKS, PluginError, check_plugins, registry
from callosum.framework.study import StudyError, load_study

app = typer.Typer(help="Build, train and dissect models of bilateral motor coordination.", no_args_is_help=True)
app.add_typer(cli_tools.cache_app, name="cache")
app.command("serve")(cli_tools.serve)
app.add_typer(cli_tools.export_app, name="export")
out = Console()
err = Console(stderr=True)
DEFAULT_DB = DEFAULT_URL  # the store's one default, shown in every --db help


def _fail(message: str, code: int = 2) -> None:
    err.print(message, markup=False, highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def _version(value: bool) -> None:
    if value:
        from importlib.metadata import version

        out.print(f"callosum {version('callosum')}", markup=False, highlight=False)
        raise typer.Exit()


@app.callback()
def main(
    ctx: typer.Context,
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
) -> None:
    """Build, train and dissect models of bilateral motor coordination."""
    if ctx.invoked_subcommand != "plugins":  # which lists what did load, then the same lines
        try:
            check_plugins()
        except PluginError as exc:
            _fail(str(exc))


SET_HELP = (
    "Override KEY=VALUE in every run (a TOML value; dotted keys), validated like the file; "
    "repeatable. training.*/rollout.* apply to network runs only."
)


TRUST_HELP = (
    "Use the study's dask scheduler although its address is not loopback: the driver exchanges "
    "pickles with that host, which can then run code here (the study's trusted = true says the same)."
)


def _study_or_exit(path: Path, sets: list[str] | None = None, trust_scheduler: bool = False):
    try:
        return load_study(path, overrides=sets or (), trust_scheduler=trust_scheduler)
    except StudyError as exc:
        _fail(str(exc))


@app.command()
def plugins(
    name: Optional[str] = typer.Argument(None, help="One component's name: its config fields."),
    docs: bool = typer.Option(False, "--docs", help="Also each component's config fields and the hook reference."),
) -> None:
    """List every component: kind, name, provider and summary (NAME: one component's config)."""
    import difflib

    import pandas as pd

    try:
        reg = registry()
    except PluginError as exc:  # a duplicate: no registry to list
        _fail(str(exc))
    entries = sorted(reg.entries.items())
    if name is not None:
        entries = [(k, e) for k, e in entries if k[1] == name]
        if not entries:
            names = sorted({n for _, n in reg.entries})
            close = difflib.get_close_matches(name, names, n=3)
            hint = f"; did you mean {', '.join(close)}?" if close else ""
            _fail(f"no component named {name!r}{hint} (`callosum plugins` lists them)")
    rows = [(kind, n, e.provider, e.component.summary) for (kind, n), e in entries]
    _print_table(pd.DataFrame(rows, columns=["kind", "name", "provider", "summary"]))
    for line in reg.failure_lines():
        err.print(line, markup=False, highlight=False, soft_wrap=True)
    if docs or name is not None:
        from rich.markup import escape

        from callosum.framework.plugin_docs import component_rows, config_fields, summary_of

        for (kind, n), e in entries:
            out.print(f"\n[bold]{kind} {n}[/bold] ({e.provider}): {escape(e.component.summary)}", soft_wrap=True)
            if about := summary_of(e.component.config):
                out.print(about, markup=False)
            fields = config_fields(e.component.config)
            if fields:
                _print_table(
                    pd.DataFrame(component_rows(fields), columns=["field", "type", "default", "bounds", "description"])
                )
            else:
                out.print("no config fields", markup=False)
    if docs:
        from callosum.framework.configs import RolloutConfig, TrainingConfig
        from callosum.framework.study import EvaluationConfig

        for table, model in (
            ("training", TrainingConfig),
            ("rollout", RolloutConfig),
            ("evaluation", EvaluationConfig),
        ):
            out.print(f"\n[bold]run table {table}[/bold]: {escape(summary_of(model))}", soft_wrap=True)
            _print_table(
                pd.DataFrame(
                    component_rows(config_fields(model)), columns=["field", "type", "default", "bounds", "description"]
                )
            )
        for kind, hook in HOOKS.items():
            out.print(f"\n[bold]{hook}[/bold] ({kind})")
            out.print(inspect.getdoc(getattr(hookspecs, hook)), markup=False)
    if reg.failures:
        raise typer.Exit(2)


@app.command()
def validate(
    study: Path = typer.Argument(..., help="Study file (TOML)."),
    sets: list[str] = typer.Option([], "--set", help=SET_HELP),
    trust_scheduler: bool = typer.Option(False, "--trust-scheduler", help=TRUST_HELP),
) -> None:
    """Check a study file without running it (exit 2 on errors)."""
    s = _study_or_exit(study, sets, trust_scheduler)
    out.print(f"{study}: ok, study {s.name!r} with {len(s.runs)} run(s)")
    for spec in s.runs:
        out.print(f"  {spec.key}  seed {spec.seed}  {spec.label or ''}", markup=False)


@app.command()
def run(
    study: Path = typer.Argument(..., help="Study file (TOML)."),
    db: str = typer.Option(DEFAULT_DB, "--db", help="SQLAlchemy URL of the results database."),
    artifacts: Path = typer.Option(DEFAULT_ARTIFACTS, "--artifacts", help="Folder for recordings and weights."),
    sets: list[str] = typer.Option([], "--set", help=SET_HELP),
    no_cache: bool = typer.Option(False, "--no-cache", help="Rebuild maps, teacher sets and networks cached before."),
    rebuild: list[str] = typer.Option(
        [],
        "--rebuild",
        metavar="RUN",
        help="Compute this finished run again (a key or unique prefix; repeatable), its network from the "
        "cache if that verifies: a corrupt or deleted artifact is rebuilt, and the recorded result is "
        "replaced only by an identical one.",
    ),
    trust_scheduler: bool = typer.Option(False, "--trust-scheduler", help=TRUST_HELP),
) -> None:
    """Run every unfinished run of a study and write its results to the database."""
    from contextlib import nullcontext

    from callosum.framework.runner import rebuild_keys, run_study
    from callosum.framework.store.cache import refreshing

    s = _study_or_exit(study, sets, trust_scheduler)
    try:
        again = rebuild_keys(s, rebuild)
    except ValueError as exc:
        _fail(f"{study}: {exc}")
    signal.signal(signal.SIGTERM, _terminate)  # `kill` stops a study like Ctrl-C: workers too
    try:
        with refreshing() if no_cache else nullcontext():
            counts = run_study(s, db, artifacts, rebuild=again)
    except PluginError as exc:  # exit 1 for a scheduler that does not answer (it may later)
        _fail(f"{study}: {exc}", getattr(exc, "exit_code", 2))
    except DatabaseError as exc:
        _fail(f"--db {db}: {exc}", exc.exit_code)
    except KeyboardInterrupt as exc:  # 128 + the signal, as shells report it
        code = 128 + (exc.args[0] if exc.args else signal.SIGINT)
        _fail("interrupted: finished runs are saved; the run in progress was not recorded", code)
    elsewhere = f", {counts['elsewhere']} run by another driver" if counts["elsewhere"] else ""
    rebuilt = f" ({counts['rebuilt']} rebuilt)" if counts.get("rebuilt") else ""
    out.print(
        f"study {s.name!r}: {counts['finished']} finished{rebuilt}, {counts['failed']} failed, "
        f"{counts['skipped']} already done{elsewhere}"
    )
    if counts["failed"]:
        raise typer.Exit(1)


def _terminate(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(signum)


@app.command()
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
            _print_table(R.studies(db))
        elif failed:
            frame = R.runs(study, db=db)
            frame = frame[frame["status"] == "failed"]
            if frame.empty:
                out.print(f"study {study!r}: no failed runs", markup=False)
                return
            last = frame["error"].fillna("").map(lambda e: (e.rstrip().splitlines() or [""])[-1])
            _print_table(frame[["run", "label", "seed"]].assign(run=frame["run"].str[:8], error=last))
            out.print("full errors: callosum show RUN", markup=False)
        elif csv:
            sys.stdout.write(R.metrics(study, db=db, retired=retired).to_csv(index=False))
        else:
            stats = R.grouped(study, db=db, retired=retired)
            if not runs and (stats["n"].max() > 1 or stats["reference"].notna().any()):
                _print_table(R.outcome_table(stats))
            else:
                frame = R.summary(study, db=db, retired=retired)
                keep = [c for c in frame.columns if params or c in ("run", "label") or c in set(stats["metric"])]
                _print_table(frame[keep].assign(run=frame["run"].str[:8]))
            left, total = R.unfinished(study, db=db)
            if left and not retired:
                out.print(
                    f"{left} of the study file's {total} runs have not finished (callosum run <file> runs them; "
                    "--retired also shows earlier runs)",
                    markup=False,
                )
    except DatabaseError as exc:
        _fail(f"--db {db}: {exc}", exc.exit_code)
    except (KeyError, FileNotFoundError) as exc:
        _fail(str(exc.args[0]))


@app.command()
def show(
    run_key: str = typer.Argument(..., help="Run key (or a unique prefix)."),
    db: str = typer.Option(DEFAULT_DB, "--db", help="SQLAlchemy URL of the results database."),
    study: Optional[str] = typer.Option(None, "--study", help="The study of the run (a key in several studies)."),
) -> None:
    """One run in full: label, status, resolved config, metrics, artifacts, the error of a failed run."""
    from callosum.framework.store.inspection import describe_run, run_record

    try:
        rec = run_record(run_key, db=db, study=study)
    except DatabaseError as exc:
        _fail(f"--db {db}: {exc}", exc.exit_code)
    except (KeyError, FileNotFoundError) as exc:
        _fail(str(exc.args[0]))
    for line in describe_run(rec):
        out.print(line, markup=False, highlight=False, soft_wrap=True)


@app.command()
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
        _fail(f"--db {db}: {exc}", exc.exit_code)
    except (KeyError, FileNotFoundError) as exc:
        _fail(str(exc.args[0]))
    ka, kb = a.key[:8], b.key[:8]
    out.print(
        f"{ka} {a.label or ''} ({a.study}, {a.status})  vs  {kb} {b.label or ''} ({b.study}, {b.status})",
        markup=False,
        highlight=False,
    )
    config = config_diff(a, b) + ([("seed", a.seed, b.seed)] if a.seed != b.seed and "seed" not in a.config else [])
    if config:
        _print_table(pd.DataFrame([(k, str(va), str(vb)) for k, va, vb in config], columns=["config", ka, kb]))
    else:
        out.print("config: identical", markup=False)
    metrics = metric_diff(a, b, all_metrics=all_metrics)
    if metrics:
        _print_table(pd.DataFrame(metrics, columns=["metric", ka, kb, "difference"]))
    else:
        out.print("metrics: identical", markup=False)


def _print_table(frame) -> None:
    from rich.markup import escape  # cells are text: "[32, 32]" is no markup tag

    cells = [[f"{v:.4g}" if isinstance(v, float) else str(v) for v in row] for row in frame.itertuples(index=False)]
    table = Table(*[escape(str(c)) for c in frame.columns])
    for row in cells:
        table.add_row(*map(escape, row))
    # never squeeze columns into ellipses: a results table is read, and pasted into docs
    widths = [max([len(str(c))] + [len(r[i]) for r in cells]) + 3 for i, c in enumerate(frame.columns)]
    Console(width=max(out.width, sum(widths) + 1)).print(table)


@app.command()
def plan(
    task: str = typer.Option(..., "--task", help="Task plugin name."),
    planner: str = typer.Option(..., "--planner", help="Planner plugin name."),
    out_path: Path = typer.Option(..., "--out", help="Output .npz file."),
    n: Optional[int] = typer.Option(None, "--n", min=1, help="Sample this many problems..."),
    seed: int = typer.Option(0, "--seed", help="...with this seed."),
    problems: Optional[Path] = typer.Option(None, "--problems", help="Or read problems from an .npz file."),
    body: str = typer.Option("two-arm-planar", "--body", help="Body plugin name."),
) -> None:
    """Plan teacher trajectories and score them; write them to an .npz file."""
    from callosum.framework.store.atomic import check_writable
    from callosum.framework.plan.teacher import plan_and_score, read_problems, write_npz

    if (n is None) == (problems is None):
        _fail("give exactly one of --n N (with --seed) or --problems FILE.npz")
    try:
        check_writable(out_path)  # before planning, not after it
    except OSError as exc:
        _fail(f"--out {exc}")
    try:
        reg = registry()
        body_obj = reg.get("body", body).build()
        task_obj = reg.get("task", task).build()
        planner_obj = reg.get("planner", planner).build()
        if problems is not None:
            probs = read_problems(task_obj, body_obj, problems)
        else:
            probs = task_obj.sample(body_obj, n, np.random.default_rng(seed))
    except ValueError as exc:  # read_problems names the file
        _fail(str(exc))
    except (PluginError, OSError) as exc:
        _fail(f"plan: {exc}")
    arrays = plan_and_score(body_obj, task_obj, planner_obj, probs)
    write_npz(out_path, arrays)
    _say_counts(out_path, arrays)


def _say_counts(path: Path, arrays: dict) -> None:
    counts = {k: int(np.sum(arrays["outcome"] == k)) for k in np.unique(arrays["outcome"])}
    out.print(f"{path}: {len(arrays['lengths'])} trajectories, " + ", ".join(f"{k} {v}" for k, v in counts.items()))


@app.command()
def evaluate(
    run_key: str = typer.Argument(..., help="A trained run's key (or a unique prefix)."),
    problems: Path = typer.Option(..., "--problems", help="Problems .npz (same format as `callosum plan`)."),
    out_path: Path = typer.Option(..., "--out", help="Output .npz file (same format as `callosum plan`)."),
    db: str = typer.Option(DEFAULT_DB, "--db", help="SQLAlchemy URL of the results database."),
    study: Optional[str] = typer.Option(None, "--study", help="The study of the run (a key in several studies)."),
) -> None:
    """Drive the body with a trained run's network on your problems, and score it exactly
    as the run scored its own: its per-task step budget, settle steps, lesions, chained if
    it was (then the problems must chain; only whole chains are driven)."""
    from callosum.framework.store import results as R
    from callosum.framework.contracts import as_problems, problem_arrays
    from callosum.framework.drive.protocol import require_chained
    from callosum.framework.drive.scored import score_network, scored_network
    from callosum.framework.study import RunSpec
    from callosum.framework.store.atomic import check_writable
    from callosum.framework.plan.teacher import read_problems, trajectory_arrays, write_npz

    try:
        check_writable(out_path)
        key, label, config = R.run_config(run_key, db=db, study=study)
        spec = RunSpec.from_resolved(config, label)
        if spec.architecture is None:
            assert spec.planner is not None  # a run without a network is a planner's run
            _fail(f"run {key} trained no network (it evaluated planner {spec.planner.name!r})")
        weights = R.artifact(key, "weights", db=db, study=study)
        body, task = spec.component("body"), spec.component("task")
        net = scored_network(spec, body, task, weights=weights)
        probs = read_problems(task, body, problems)
        if net.chain:  # scored as the run was: chains of problems, whole chains only
            require_chained(body, task, probs, f"{problems}: run {key}'s evaluation.chain")
            if len(probs["start"]) < net.chain:
                raise ValueError(f"{problems}: run {key} drives chains of {net.chain} problems; the file has fewer")
    except DatabaseError as exc:
        _fail(f"--db {db}: {exc}", exc.exit_code)
    except (KeyError, OSError, ValueError, PluginError) as exc:
        _fail(str(exc.args[0]) if exc.args else str(exc))
    # the run's own budget rule (DESIGN §7): its planner's steps on each problem, scaled
    ev = score_network(net, probs, keep_trajectories=True)
    assert ev.trajectories is not None  # kept
    driven = as_problems({k: np.asarray(v)[: len(ev.steps)] for k, v in problem_arrays(probs).items()})
    arrays = trajectory_arrays(body, task, driven, ev.trajectories, ev.scores)
    write_npz(out_path, arrays)
    _say_counts(out_path, arrays)


@app.command()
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
        _fail(f"--db {db}: {exc}", exc.exit_code)
    except (KeyError, OSError, ValueError) as exc:
        _fail(str(exc.args[0]))
    viewer = shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")
    raise typer.Exit(subprocess.call([viewer, str(path)]))


@app.command()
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
        _fail(str(exc))
    except DatabaseError as exc:
        _fail(f"--db {db}: {exc}", exc.exit_code)
    out.print(f"{path}: {kind} of {target}", markup=False, highlight=False)


@app.command()
def probe(
    run_key: str = typer.Argument(..., help="A finished network run's key (or a unique prefix)."),
    name: str = typer.Argument(..., help="Probe name (`callosum plugins` lists them)."),
    sets: list[str] = typer.Option([], "--set", help="Probe config key=value (a TOML value; dotted keys nest)."),
    db: str = typer.Option(DEFAULT_DB, "--db", help="SQLAlchemy URL of the results database."),
) -> None:
    """Run one probe on an existing run; done once per (run, probe config)."""
    from callosum.framework.probes.run import ProbeUsageError, probe_once

    try:
        ok = probe_once(run_key, name, sets, db, say=lambda m: out.print(m, markup=False))
    except (ProbeUsageError, KeyError, FileNotFoundError) as exc:
        _fail(str(exc.args[0]) if exc.args else str(exc))
    if not ok:
        raise typer.Exit(1)
