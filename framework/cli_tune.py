"""``callosum tune STUDY``: a recipe search, as an optuna study (:mod:`callosum.framework.tune`)."""

from __future__ import annotations

import signal
from pathlib import Path
from typing import Any, Optional

import typer

from callosum.framework.cli_shared import DB_HELP, DEFAULT_DB, fail, fail_db, out, shown_url
from callosum.framework.plugins import PluginError
from callosum.framework.store.errors import DatabaseError
from callosum.framework.store.paths import DEFAULT_ARTIFACTS
from callosum.framework.study import StudyError, load_study


def tune(
    study: Path = typer.Argument(..., help="Study file (TOML) with a [tune] table."),
    trials: Optional[int] = typer.Option(None, "--trials", min=1, help="Run this many more trials."),
    best: bool = typer.Option(False, "--best", help="Print the best trial's values as TOML for a table's run."),
    db: str = typer.Option(DEFAULT_DB, "--db", help=DB_HELP),
    artifacts: Path = typer.Option(DEFAULT_ARTIFACTS, "--artifacts", help="Folder for recordings and weights."),
    storage: Optional[str] = typer.Option(
        None,
        "--storage",
        help="The optuna study's storage (a URL optuna takes, or a journal file); by default beside --db: "
        "a journal file beside a SQLite database, schema 'optuna' of a PostgreSQL one.",
    ),
) -> None:
    """Search a study's declared ranges ([tune]) on the tune stream: each trial is the study's
    runs with the trial's values, run and recorded like any run; --best prints the best."""
    from callosum.framework.progress import say

    if (trials is None) == (not best):
        fail("give --trials N (run N more trials) or --best (print the best trial)")
    say(f"{study}: loading the study and its plugins…")
    try:
        s = load_study(study)
    except StudyError as exc:
        fail(str(exc))
    from callosum.framework.tune import TuneError, best_toml, run_trials  # optuna: after the first lines

    signal.signal(signal.SIGTERM, _terminate)
    try:
        if best:
            typer.echo(best_toml(s, db, storage), nl=False)  # never wrapped: it is pasted as TOML
            return
        assert trials is not None
        say(f"study {s.name!r}: {trials} trial{'s' if trials != 1 else ''} (results in {shown_url(db)})…")
        done = run_trials(s, db, trials, artifacts, storage, say=lambda m: out.print(m, markup=False, highlight=False))
    except (StudyError, TuneError) as exc:
        fail(str(exc), getattr(exc, "exit_code", 2))
    except PluginError as exc:
        fail(f"{study}: {exc}", getattr(exc, "exit_code", 2))
    except DatabaseError as exc:
        fail_db(db, exc)
    except KeyboardInterrupt as exc:
        code = 128 + (exc.args[0] if exc.args else signal.SIGINT)
        fail("interrupted: finished trials are saved; the trial in progress is told failed", code)
    failed = sum(t.value is None for t in done)
    out.print(
        f"study {s.name!r}: {len(done) - failed} trial(s) complete, {failed} failed (callosum tune {study} --best)"
    )
    if failed == len(done):
        raise typer.Exit(1)


def _terminate(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(signum)
