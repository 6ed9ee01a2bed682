"""The ``callosum`` command line: the app (the ``callosum`` entry point), and the commands
that check, run and compute (``plugins``, ``validate``, ``run``, ``plan``, ``evaluate``,
``probe``). Those that read results are in :mod:`callosum.framework.cli_results`,
``report`` (the reports of :mod:`callosum.framework.reports`) in
:mod:`callosum.framework.cli_report`, the housekeeping ones (``cache``, ``export``,
``serve``) in :mod:`callosum.framework.cli_tools`; what they all share in
:mod:`callosum.framework.cli_shared`. Each is registered here, in
the order ``callosum --help`` lists them."""

from __future__ import annotations

import inspect
import signal
from pathlib import Path
from typing import Any, Optional

import numpy as np
import typer

from callosum.framework import cli_report, cli_results, cli_tools, cli_tune, hookspecs
from callosum.framework.cli_shared import DEFAULT_DB, err, fail, fail_db, out, print_table, shown_url
from callosum.framework.plugins import HOOKS, PluginError, check_plugins, registry
from callosum.framework.store.errors import DatabaseError
from callosum.framework.store.paths import DEFAULT_ARTIFACTS
from callosum.framework.study import StudyError, load_study

app = typer.Typer(help="Build, train and dissect models of bilateral motor coordination.", no_args_is_help=True)
app.add_typer(cli_tools.cache_app, name="cache")
app.command("serve")(cli_tools.serve)
app.add_typer(cli_tools.export_app, name="export")
app.command("publish")(cli_tools.publish)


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
            fail(str(exc))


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
        return load_study(path, overrides=sets or (), trust_scheduler=trust_scheduler, check_baselines=_baselines)
    except StudyError as exc:
        fail(str(exc))


def _baselines(baselines: Any) -> Any:
    """A study's baselines checked against the reference bundle (the store and pandas
    loaded only for a study that names baselines)."""
    from callosum.framework.store.sources import baseline_problems

    return baseline_problems(baselines)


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
        fail(str(exc))
    entries = sorted(reg.entries.items())
    if name is not None:
        entries = [(k, e) for k, e in entries if k[1] == name]
        if not entries:
            names = sorted({n for _, n in reg.entries})
            close = difflib.get_close_matches(name, names, n=3)
            hint = f"; did you mean {', '.join(close)}?" if close else ""
            fail(f"no component named {name!r}{hint} (`callosum plugins` lists them)")
    rows = [(kind, n, e.provider, e.component.summary) for (kind, n), e in entries]
    print_table(pd.DataFrame(rows, columns=["kind", "name", "provider", "summary"]))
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
                print_table(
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
            print_table(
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

    from callosum.framework.progress import say

    # said before the plugins load (torch, numba: a second or more), then each stage as it starts
    say(f"{study}: loading the study and its plugins…")
    s = _study_or_exit(study, sets, trust_scheduler)
    say(f"study {s.name!r}: {len(s.runs)} run{'s' if len(s.runs) != 1 else ''} (results in {shown_url(db)})…")
    from callosum.framework.runner import rebuild_keys, run_study  # rerun, pandas: after the first lines
    from callosum.framework.store.cache import refreshing

    try:
        again = rebuild_keys(s, rebuild)
    except ValueError as exc:
        fail(f"{study}: {exc}")
    signal.signal(signal.SIGTERM, _terminate)  # `kill` stops a study like Ctrl-C: workers too
    try:
        with refreshing() if no_cache else nullcontext():
            counts = run_study(s, db, artifacts, rebuild=again)
    except PluginError as exc:  # exit 1 for a scheduler that does not answer (it may later)
        fail(f"{study}: {exc}", getattr(exc, "exit_code", 2))
    except DatabaseError as exc:
        fail_db(db, exc)
    except KeyboardInterrupt as exc:  # 128 + the signal, as shells report it
        code = 128 + (exc.args[0] if exc.args else signal.SIGINT)
        fail("interrupted: finished runs are saved; the run in progress was not recorded", code)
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


app.command()(cli_tune.tune)
app.command()(cli_results.results)
app.command()(cli_results.show)
app.command()(cli_results.diff)
app.add_typer(cli_report.report_app, name="report")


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
        fail("give exactly one of --n N (with --seed) or --problems FILE.npz")
    try:
        check_writable(out_path)  # before planning, not after it
    except OSError as exc:
        fail(f"--out {exc}")
    try:
        reg = registry()
        body_obj = reg.get("body", body).build()
        task_obj = reg.get("task", task).build(None, body_obj)
        planner_obj = reg.get("planner", planner).build()
        if problems is not None:
            probs = read_problems(task_obj, body_obj, problems)
        else:
            probs = task_obj.sample(body_obj, n, np.random.default_rng(seed))
    except ValueError as exc:  # read_problems names the file
        fail(str(exc))
    except (PluginError, OSError) as exc:
        fail(f"plan: {exc}")
    arrays = plan_and_score(body_obj, task_obj, planner_obj, probs)
    write_npz(out_path, arrays)
    _say_counts(out_path, arrays)


def _say_counts(path: Path, arrays: dict, whose: str = "") -> None:
    counts = {k: int(np.sum(arrays["outcome"] == k)) for k in np.unique(arrays["outcome"])}
    shown = ", ".join(f"{k} {v}" for k, v in counts.items())
    out.print(f"{path}: {len(arrays['lengths'])} trajectories{whose}, {shown}", markup=False, highlight=False)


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

    from callosum.framework.store.sources import run_source

    try:
        check_writable(out_path)
        source = run_source(run_key, db, study)  # your database's, else a reference run
        key, label, config = R.run_config(run_key, db=source.db, study=study)
        spec = RunSpec.from_resolved(config, label)
        if spec.architecture is None:
            assert spec.planner is not None  # a run without a network is a planner's run
            fail(f"run {key} trained no network (it evaluated planner {spec.planner.name!r})")
        weights = R.artifact(key, "weights", db=source.db, study=study)
        body, task = spec.component("body"), spec.component("task")
        net = scored_network(spec, body, task, weights=weights)
        probs = read_problems(task, body, problems)
        if net.chain:  # scored as the run was: chains of problems, whole chains only
            require_chained(body, task, probs, f"{problems}: run {key}'s evaluation.chain")
            if len(probs["start"]) < net.chain:
                raise ValueError(f"{problems}: run {key} drives chains of {net.chain} problems; the file has fewer")
    except DatabaseError as exc:
        fail_db(db, exc)
    except (KeyError, OSError, ValueError, PluginError) as exc:
        fail(str(exc.args[0]) if exc.args else str(exc))
    # the run's own budget rule (DESIGN §7): its planner's steps on each problem, scaled
    ev = score_network(net, probs, keep_trajectories=True)
    assert ev.trajectories is not None  # kept
    driven = as_problems({k: np.asarray(v)[: len(ev.steps)] for k, v in problem_arrays(probs).items()})
    arrays = trajectory_arrays(body, task, driven, ev.trajectories, ev.scores)
    write_npz(out_path, arrays)
    _say_counts(out_path, arrays, f" (run {key[:8]} [reference])" if source.reference else "")


app.command()(cli_results.view)
app.command()(cli_results.plot)


@app.command()
def probe(
    run_key: str = typer.Argument(..., help="A finished network run's key (or a unique prefix)."),
    name: str = typer.Argument(..., help="Probe name (`callosum plugins` lists them)."),
    sets: list[str] = typer.Option([], "--set", help="Probe config key=value (a TOML value; dotted keys nest)."),
    db: str = typer.Option(DEFAULT_DB, "--db", help="SQLAlchemy URL of the results database."),
    study: Optional[str] = typer.Option(None, "--study", help="The study of the run (a key in several studies)."),
) -> None:
    """Run one probe on an existing run; done once per (run, probe config). A reference
    run (one your database lacks, from the bundle) is probed too: its results go to your
    database, its files under runs/reference/."""
    from callosum.framework.probes.run import ProbeUsageError, probe_once

    try:
        ok = probe_once(run_key, name, sets, db, say=lambda m: out.print(m, markup=False), study=study)
    except (ProbeUsageError, KeyError, FileNotFoundError, ValueError) as exc:  # ValueError: a changed weights file
        fail(str(exc.args[0]) if exc.args else str(exc))
    except DatabaseError as exc:
        fail_db(db, exc)
    if not ok:
        raise typer.Exit(1)
