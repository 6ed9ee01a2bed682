"""One progress-bar style for every long loop (planning, runs, datasets), and the stage
lines that say what a run is waiting on.

On a terminal, a rich bar on stderr. Off a terminal (a log file, a batch job, a pipe),
a plain line on stderr every :data:`PERIOD_S` seconds (``$CALLOSUM_PROGRESS_S``), e.g.
``training: 12/30 (40%), 1m05s elapsed, about 1m38s left; train 0.012  val 0.015``, and
one when a phase that lasted that long ends (shorter ones stay quiet).

Within :func:`running` (the worker computing one run) every line names the run, and
:class:`stage` announces each stage the moment it starts (``run 2c61c9bc1ab12fb9 nf1:
planning 500 problems with nf1…``), as does a numba compile inside it: a kernel's first
use on a machine (later processes load it from numba's on-disk cache).
"""

from __future__ import annotations

import os
import sys
import time
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass
from typing import Any, Iterator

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
DOING = "…"  # the end of a line that says what is being done now (a stage, a compile)


@dataclass
class _Run:
    """The run being computed in this thread: its name, its stage, and whether a numba
    compile in that stage was announced."""

    name: str
    stage: str = ""
    compiling: bool = False


_RUN: ContextVar[_Run | None] = ContextVar("callosum_run", default=None)


def say(text: str) -> None:
    """One progress line on stderr, now: plain text, never wrapped. What a command is doing
    now ends with "…" (:data:`DOING`), so a reader (or a test) can tell it from a result."""
    console.print(text, markup=False, highlight=False, soft_wrap=True)


def _named(text: str) -> str:
    run = _RUN.get()
    return f"{run.name}: {text}" if run is not None and run.name else text


@contextmanager
def running(name: str) -> Iterator[None]:
    """Within: :class:`stage` and progress lines name this run (``run <key> <label>``)."""
    _listen_for_compiles()
    token = _RUN.set(_Run(name))
    try:
        yield
    finally:
        _RUN.reset(token)


class stage:
    """Announce a stage the user waits on as it starts: ``stage("scoring 500 trajectories")``
    says ``<run>: scoring 500 trajectories…`` at once, and within :func:`running` makes it
    the run's current stage (what a numba compile is announced for). As a context manager
    the stage is nested: the enclosing one is current again after it (a map built in the
    middle of planning); outside any run, compiles within it are announced too."""

    def __init__(self, text: str) -> None:
        _listen_for_compiles()
        self.text, self.run = text, _RUN.get()
        self.outer = self.run.stage if self.run is not None else ""
        if self.run is not None:
            self.run.stage, self.run.compiling = text, False
        say(_named(f"{text}{DOING}"))

    def __enter__(self) -> "stage":
        if self.run is None:  # outside a run: this block only
            self.token = _RUN.set(_Run("", self.text))
        return self

    def __exit__(self, *exc_info: object) -> None:
        if self.run is None:
            _RUN.reset(self.token)
        else:  # the enclosing stage again: a compile in it is announced (again), for it
            self.run.stage, self.run.compiling = self.outer, False


_listening = False


def _listen_for_compiles() -> None:
    """Once per process: have numba announce a compile (a cache miss) in the current
    stage, once per stage, naming the run."""
    global _listening
    if _listening:
        return
    _listening = True
    try:
        from numba.core import event
    except ImportError:  # pragma: no cover - numba is a dependency
        return

    class Announce(event.Listener):
        def on_start(self, ev: Any) -> None:
            run = _RUN.get()
            if run is None or run.compiling:
                return
            run.compiling = True
            where = f" for {run.stage.split(' (')[0]}" if run.stage else ""  # its details left out
            why = "their first use on this machine; cached on disk after"
            say(_named(f"compiling numba kernels{where} ({why}){DOING}"))

        def on_end(self, ev: Any) -> None:
            pass

    event.register("numba:compile", Announce())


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
        self.total, self.description, self.period = total, _named(description), period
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
        yield Bar(progress, progress.add_task(_named(description), total=total, note=""))
