"""One progress-bar style for every long loop (planning, runs, datasets)."""

from __future__ import annotations

import sys
from contextlib import contextmanager
from typing import Iterator

from rich.console import Console
from rich.progress import (
    BarColumn, MofNCompleteColumn, Progress, TaskID, TextColumn, TimeElapsedColumn, TimeRemainingColumn,
)

console = Console(stderr=True)


class Bar:
    """``bar(k)`` advances by k; ``bar.note(text)`` shows a status (e.g. the loss)."""

    def __init__(self, progress: Progress, task: TaskID) -> None:
        self._progress, self._task = progress, task

    def __call__(self, k: int) -> None:
        self._progress.advance(self._task, k)

    def note(self, text: str) -> None:
        self._progress.update(self._task, note=text)


@contextmanager
def progress_bar(total: int, description: str) -> Iterator[Bar]:
    """Yield a :class:`Bar`; it draws on stderr only when that is a terminal."""
    with Progress(
        TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
        TimeElapsedColumn(), TimeRemainingColumn(), TextColumn("{task.fields[note]}"),
        console=console, disable=not sys.stderr.isatty(), transient=False,
    ) as progress:
        yield Bar(progress, progress.add_task(description, total=total, note=""))
