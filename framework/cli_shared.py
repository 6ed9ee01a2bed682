"""What every command of the ``callosum`` command line shares: its consoles, the one-line
exit (:func:`fail`), the table printer and the help of the common options. The app is
:mod:`callosum.framework.cli`; its commands live there, in
:mod:`callosum.framework.cli_results` and in :mod:`callosum.framework.cli_tools`."""

from __future__ import annotations

from typing import Any, NoReturn

import typer
from rich.console import Console
from rich.table import Table

from callosum.framework.store.engines import DEFAULT_URL

out = Console()
err = Console(stderr=True)
DEFAULT_DB = DEFAULT_URL  # the store's one default, shown in every --db help
DB_HELP = "SQLAlchemy URL of the results database."


def fail(message: str, code: int = 2) -> NoReturn:
    """Say ``message`` on stderr, as it is (no markup, no wrapping), and exit with ``code``."""
    err.print(message, markup=False, highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def print_table(frame: Any) -> None:
    """A DataFrame as a rich table on stdout, every column at its full width."""
    from rich.markup import escape  # cells are text: "[32, 32]" is no markup tag

    cells = [[f"{v:.4g}" if isinstance(v, float) else str(v) for v in row] for row in frame.itertuples(index=False)]
    table = Table(*[escape(str(c)) for c in frame.columns])
    for row in cells:
        table.add_row(*map(escape, row))
    # never squeeze columns into ellipses: a results table is read, and pasted into docs
    widths = [max([len(str(c))] + [len(r[i]) for r in cells]) + 3 for i, c in enumerate(frame.columns)]
    Console(width=max(out.width, sum(widths) + 1)).print(table)
