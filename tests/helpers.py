"""Small builders several test modules share (imported as ``from helpers import …``)."""

from __future__ import annotations

from callosum.plugins.two_arm_planar.body import TwoArmPlanar, TwoArmPlanarConfig


def two_arm() -> TwoArmPlanar:
    """The default two-arm body (what a task is built for unless a test says otherwise)."""
    return TwoArmPlanar(TwoArmPlanarConfig())


def build(kind: str, name: str, params: dict | None = None):
    """The registered component ``name`` (``"name/variant"``: the part before the slash)
    of ``kind`` built from ``params``; a task for the default two-arm body."""
    from callosum.framework.plugins import registry

    context = (two_arm(),) if kind == "task" else ()
    return registry().get(kind, name.split("/")[0]).build(params or {}, *context)


def outcome_lines(output: str) -> list[str]:
    """A command's output without its progress lines: each of those says what it is doing
    now and ends with "…" (``progress.DOING``); what is left is what came of it."""
    from callosum.framework.progress import DOING

    return [line for line in output.strip().splitlines() if not line.endswith(DOING)]


def report(name: str, *args: str) -> str:
    """``callosum report NAME ARGS…``: what it prints on stdout (a failure fails the test
    with its output)."""
    from typer.testing import CliRunner

    from callosum.framework.cli import app

    done = CliRunner().invoke(app, ["report", name, *args])
    assert done.exit_code == 0, (done.output, done.exception)
    return done.stdout
