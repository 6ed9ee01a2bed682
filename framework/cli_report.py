"""``callosum report [NAME] [options]``: the reports of :mod:`callosum.framework.reports`
(registered on the app by :mod:`callosum.framework.cli`). With no NAME it lists them; a
report's options are its own (``callosum report NAME --help``), parsed by the report
package, which imports the report's module only when it runs."""

from __future__ import annotations

import difflib
from typing import Any, Callable

import typer
from typer.core import TyperGroup

from callosum.framework.cli_shared import err, fail, fail_db, fit_width, print_table, shown_url
from callosum.framework.reports import REPORTS


class Reports(TyperGroup):
    """The ``report`` group: an unknown NAME is one line (exit 2), not click's box."""

    def resolve_command(self, ctx: Any, args: list[str]) -> Any:  # typer's (vendored) click Context
        name = args[0] if args else None
        if name is not None and not name.startswith("-") and name not in self.commands:
            close = difflib.get_close_matches(name.replace("_", "-"), list(self.commands), n=3)
            hint = f"; did you mean {', '.join(close)}?" if close else ""
            fail(f"no report named {name!r}{hint} (`callosum report` lists them)")
        return super().resolve_command(ctx, args)


report_app = typer.Typer(cls=Reports, invoke_without_command=True)


@report_app.callback()
def report(ctx: typer.Context) -> None:
    """Print report NAME, a table of results the results pages quote; no NAME: list them.

    Each report has its own options: callosum report NAME --help."""
    if ctx.invoked_subcommand is None:
        import pandas as pd

        rows = [(r.name, r.summary) for r in REPORTS.values()]
        print_table(pd.DataFrame(rows, columns=["report", "summary"]), width=fit_width(), wrap=("summary",))


def _store_error(exc: KeyError) -> bool:
    """Did the results store raise this (a run or study not in the database: a sentence
    naming what there is), rather than the report's own code?"""
    tb = exc.__traceback__
    while tb is not None and tb.tb_next is not None:
        tb = tb.tb_next
    return tb is not None and str(tb.tb_frame.f_globals.get("__name__", "")).startswith("callosum.framework.store")


def _reference_db(args: Any) -> None:
    """Point a report at the reference bundle when your database (``--db``) holds none of
    the studies it reads and the bundle holds them all (a fresh clone: ``callosum report
    claims``), saying so on stderr."""
    from callosum.framework.store.bundle import load_bundle
    from callosum.framework.store.sources import has_study

    study, many = getattr(args, "study", None), getattr(args, "studies", None)
    studies = [study] if isinstance(study, str) else list(many or [])
    db = getattr(args, "db", None)
    if not isinstance(db, str) or not studies or any(has_study(db, s) for s in studies):
        return
    bundle = load_bundle()
    if bundle is None or not all(s in bundle.studies for s in studies):
        return
    args.db = bundle.engine
    err.print(
        f"[reference]: {', '.join(studies)} from {bundle.describe()}; {shown_url(db)} has none of them",
        markup=False,
        highlight=False,
        soft_wrap=True,
    )


def _command(name: str) -> Callable[[typer.Context], None]:
    def command(ctx: typer.Context) -> None:
        from callosum.framework.reports import ReportError, parse_args, print_report
        from callosum.framework.store.errors import DatabaseError

        args = parse_args(name, ctx.args)
        given = getattr(args, "db", "")
        try:
            _reference_db(args)
            print_report(name, args)
        except ReportError as exc:
            fail(str(exc))
        except DatabaseError as exc:
            fail_db(given, exc)
        except KeyError as exc:
            if not _store_error(exc):
                raise
            fail(str(exc.args[0]) if exc.args else str(exc))

    return command


for _report in REPORTS.values():
    report_app.command(
        _report.name,
        help=_report.summary,
        add_help_option=False,  # the report's own --help (argparse)
        context_settings={"ignore_unknown_options": True, "allow_extra_args": True},
    )(_command(_report.name))
