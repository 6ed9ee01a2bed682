"""One progress-bar style for every long loop (planning, runs, datasets).

On a terminal, a rich bar on stderr. Off a terminal (a log file, a batch job, a pipe),
a plain line on stderr every :data:`PERIOD_S` seconds (``$CALLOSUM_PROGRESS_S``), e.g.
``training: 12/30 (40%), 1m05s elapsed, about 1m38s left; train 0.012  val 0.015``, and
one when a phase that lasted that long ends (shorter ones stay quiet).
"""

from __future__ import annotations

import os
import sys
import time
from contextlib import contextmanager
from typing import Iterator

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

console = Console(stderr=True)
PERIOD_S = 5.0


class Bar:
    """``bar(k)`` advances by k; ``bar.note(text)`` shows a status (e.g. the loss)."""

    def __init__(self, progress: Progress, task: TaskID) -> None:
        self._progress, self._task = progress, task

    def __call__(self, k: int) -> None:
        self._progress.advance(self._task, k)

    def note(self, text: str) -> None:
        self._progress.update(self._task, note=text)


class LogBar:
    """A :class:`Bar` for logs: a plain line every ``period`` seconds, and at the end."""

    def __init__(self, total: int, description: str, period: float) -> None:
        self.total, self.description, self.period = total, description, period
        self.done, self.text = 0, ""
        self.start = self.last = time.monotonic()

    def __call__(self, k: int) -> None:
        self.done += k
        if time.monotonic() - self.last >= self.period:
            self.say()

    def note(self, text: str) -> None:
        self.text = text

    def say(self, end: bool = False) -> None:
        now = time.monotonic()
        self.last, elapsed = now, now - self.start
        share = f" ({100 * self.done / self.total:.0f}%)" if self.total else ""
        left = ""
        if not end and 0 < self.done < self.total:
            left = f", about {_clock(elapsed * (self.total - self.done) / self.done)} left"
        status = f"; {self.text}" if self.text else ""
        verb = "done, " if end else ""
        sys.stderr.write(
            f"{self.description}: {self.done}/{self.total}{share}, {verb}{_clock(elapsed)} elapsed{left}{status}\n"
        )
        sys.stderr.flush()


def _clock(seconds: float) -> str:
    s = int(round(seconds))
    return (
        f"{s // 3600}h{s % 3600 // 60:02d}m{s % 60:02d}s"
        if s >= 3600
        else (f"{s // 60}m{s % 60:02d}s" if s >= 60 else f"{s}s")
    )


def _period() -> float:
    try:
        return float(os.environ.get("CALLOSUM_PROGRESS_S", PERIOD_S))
    except ValueError:
        return PERIOD_S


@contextmanager
def progress_bar(total: int, description: str) -> Iterator[Bar | LogBar]:
    """Yield a :class:`Bar` drawing on stderr when that is a terminal, else a
    :class:`LogBar` printing a plain line every few seconds."""
    if not sys.stderr.isatty():
        bar = LogBar(total, description, _period())
        yield bar
        if time.monotonic() - bar.start >= bar.period:  # a phase too short for a line stays quiet
            bar.say(end=True)
        return
    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        TextColumn("{task.fields[note]}"),
        console=console,
        transient=False,
    ) as progress:
        yield Bar(progress, progress.add_task(description, total=total, note=""))
