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


def run_ok(args: list[str], env: dict[str, str], cwd):
    """``args`` run to completion; a non-zero exit fails the test with its output."""
    import subprocess

    done = subprocess.run(args, env=env, cwd=cwd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, f"{' '.join(args)} exited {done.returncode}:\n{done.stdout}\n{done.stderr}"
    return done


def pip_target_install(example, root):
    """An example package installed with pip into ``root/site`` from a copy of its source
    (the build writes into its source tree): (an environment that sees it, the copy, the
    site folder)."""
    import os
    import shutil
    import sys
    from pathlib import Path

    source = Path(shutil.copytree(example, root / "source"))
    site = root / "site"
    pip = [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation", "--no-index"]
    run_ok([*pip, "--target", str(site), str(source)], dict(os.environ), root)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(site), os.environ.get("PYTHONPATH")]))}
    return env, source, site


# a small row of the Table 1 p2p network, two seeds, for the ensemble tests
ROW = """
name = "row"
[defaults]
body = { name = "two-arm-planar" }
planner = { name = "nf1" }
evaluation = { n = 10 }
[[runs]]
label = "p2p"
task = { name = "posture-to-posture" }
architecture = { name = "feedforward" }
training = { trajectories = 300, dataset_seed = 4, epochs = 2, batch_size = 512, average = 0.9 }
[sweep]
seed = [0, 1]
"""
