"""Progress off a terminal: a plain line every few seconds; a terminal keeps its bar."""

from __future__ import annotations

import io

from callosum.framework import progress


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_off_a_terminal_a_line_every_period(monkeypatch, capsys) -> None:
    clock = Clock()
    monkeypatch.setattr(progress.time, "monotonic", clock)
    monkeypatch.setenv("CALLOSUM_PROGRESS_S", "5")
    with progress.progress_bar(30, "training") as bar:
        assert isinstance(bar, progress.LogBar)
        for epoch in range(30):
            clock.t += 1.0  # an epoch a second: a line every 5 epochs
            bar(1)
            bar.note(f"train {1 / (epoch + 1):.3g}  val 0.5")
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 7 and lines[0] == "training: 5/30 (17%), 5s elapsed, about 25s left; train 0.25  val 0.5"
    assert lines[-2].startswith("training: 30/30 (100%), 30s elapsed; train")
    assert lines[-1] == "training: 30/30 (100%), done, 30s elapsed; train 0.0333  val 0.5"


def test_a_short_phase_prints_nothing(monkeypatch, capsys) -> None:
    monkeypatch.setattr(progress.time, "monotonic", Clock())
    with progress.progress_bar(10, "planning") as bar:
        bar(10)
    assert capsys.readouterr().err == ""


def test_long_runs_read_in_minutes_and_hours() -> None:
    assert [progress._clock(s) for s in (4.4, 65, 3725)] == ["4s", "1m05s", "1h02m05s"]


def test_a_terminal_keeps_the_rich_bar(monkeypatch) -> None:
    tty = io.StringIO()
    tty.isatty = lambda: True  # type: ignore[method-assign]
    monkeypatch.setattr(progress.sys, "stderr", tty)
    monkeypatch.setattr(progress, "console", progress.Console(file=tty, force_terminal=True, width=80))
    with progress.progress_bar(3, "planning") as bar:
        assert isinstance(bar, progress.Bar)
        bar(3)
    assert "planning" in tty.getvalue() and "3/3" in tty.getvalue()
