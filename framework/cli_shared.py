"""What every command of the ``callosum`` command line shares: its consoles, the one-line
exit (:func:`fail`), the table printer and the help of the common options. The app is
:mod:`callosum.framework.cli`; its commands live there, in
:mod:`callosum.framework.cli_results` and in :mod:`callosum.framework.cli_tools`."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any, NoReturn

import typer
from rich.console import Console
from rich.table import Column, Table

from callosum.framework.store.engines import DEFAULT_URL

out = Console()
err = Console(stderr=True)
DEFAULT_DB = DEFAULT_URL  # the store's one default, shown in every --db help
DB_HELP = "SQLAlchemy URL of the results database."


def fail(message: str, code: int = 2) -> NoReturn:
    """Say ``message`` on stderr, as it is (no markup, no wrapping), and exit with ``code``."""
    err.print(message, markup=False, highlight=False, soft_wrap=True)
    raise typer.Exit(code)


FIT_WIDTH = 100  # what a table fits off a terminal (piped, in tests): a 100-column terminal


def shown_url(url: str) -> str:
    """A database URL as a line shows it: no password."""
    from sqlalchemy import make_url
    from sqlalchemy.exc import ArgumentError

    from callosum.framework.store.errors import shown_url as hidden

    try:
        return hidden(make_url(url))
    except ArgumentError:
        return url  # not a URL: connecting says so


def fail_db(db: str, exc: Any) -> NoReturn:
    """The one line of a database that failed (``exc``: a DatabaseError), its password hidden;
    the reference bundle's own (a BundleError) names its file, not ``--db``."""
    from callosum.framework.store.bundle import BundleError

    if isinstance(exc, BundleError):
        fail(str(exc), exc.exit_code)
    fail(f"--db {shown_url(db)}: {exc}", exc.exit_code)


def fit_width() -> int:
    """The width a fitted table fits: the terminal's, else :data:`FIT_WIDTH`."""
    return out.width if out.is_terminal else FIT_WIDTH


def cell_texts(frame: Any) -> list[list[str]]:
    """Each cell as printed: floats to 4 significant figures, the rest as text."""
    return [[f"{v:.4g}" if isinstance(v, float) else str(v) for v in row] for row in frame.itertuples(index=False)]


def column_widths(frame: Any) -> list[int]:
    """Each column's printed width: its longest cell or header, with the table's padding."""
    cells = cell_texts(frame)
    return [max([len(str(c))] + [len(r[i]) for r in cells]) + 3 for i, c in enumerate(frame.columns)]


def print_table(frame: Any, width: int | None = None, wrap: Iterable[str] = ()) -> None:
    """A DataFrame as a rich table on stdout: every column at its full width, or, given
    ``width``, fitted to it, the ``wrap`` columns (text: labels) wrapped over lines and
    the others whole (numbers are never cut)."""
    from rich.markup import escape  # cells are text: "[32, 32]" is no markup tag

    cells = cell_texts(frame)
    widths = column_widths(frame)
    folded = set(wrap) if width is not None else set()
    columns = [
        Column(escape(str(c)), overflow="fold")
        if c in folded
        else Column(escape(str(c)), no_wrap=True, min_width=w - 3)
        for c, w in zip(frame.columns, widths)
    ]
    table = Table(*columns)
    for row in cells:
        table.add_row(*map(escape, row))
    # never squeeze columns into ellipses: a results table is read, and pasted into docs
    Console(width=max(out.width, sum(widths) + 1) if width is None else width).print(table)
