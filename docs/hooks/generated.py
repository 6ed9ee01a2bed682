"""mkdocs hooks (``hooks:`` in mkdocs.yml): the reference pages that are generated from
the code at build time, so that they cannot drift from it.

A page asks for a generated part with a marker line; :func:`on_page_markdown` replaces
it:

- ``<!-- generated: cli -->`` (``reference/cli.md``): ``callosum --help`` and the
  ``--help`` of every command and subcommand, as the command line prints them (Typer's
  plain formatter, ``TYPER_USE_RICH=0``), run in a subprocess of the docs' Python.
- ``<!-- generated: components -->`` (``reference/components.md``): every built-in
  component's config fields and the run tables' (``training``, ``rollout``,
  ``evaluation``), read from their pydantic models by
  :mod:`callosum.framework.plugin_docs`, the same code as ``callosum plugins --docs``.

Nothing here is part of the package; ``tests/test_docs_site.py`` checks the markers'
pages are in the nav.
"""

from __future__ import annotations

import functools
import html
import json
import os
import re
import subprocess
import sys
from typing import Any, Callable

CLI_MARKER = "<!-- generated: cli -->"
COMPONENTS_MARKER = "<!-- generated: components -->"

# Runs in a fresh interpreter: Typer reads TYPER_USE_RICH when it is first imported, and
# the docs build may have imported it already.
_HELP_SCRIPT = r"""
import json, os, sys
os.environ["TYPER_USE_RICH"] = "0"
os.environ["COLUMNS"] = "100"
import typer.main
from typer.testing import CliRunner
from callosum.framework.cli import app

def walk(command, path):
    yield path
    for name, sub in (getattr(command, "commands", None) or {}).items():
        if not getattr(sub, "hidden", False):
            yield from walk(sub, path + [name])

runner = CliRunner()
pages = []
for path in walk(typer.main.get_command(app), []):
    result = runner.invoke(app, path + ["--help"], prog_name="callosum", env={"COLUMNS": "100"})
    if result.exit_code != 0:
        sys.exit(f"callosum {' '.join(path)} --help exited {result.exit_code}: {result.output}")
    pages.append({"path": path, "help": result.output})
print(json.dumps(pages))
"""


@functools.cache
def cli_reference() -> str:
    """Every command's ``--help``, one section each, in the order ``--help`` lists them."""
    env = dict(os.environ, TYPER_USE_RICH="0", COLUMNS="100", NO_COLOR="1")
    done = subprocess.run(
        [sys.executable, "-c", _HELP_SCRIPT], capture_output=True, text=True, env=env, check=False, timeout=300
    )
    if done.returncode != 0:
        raise RuntimeError(f"the CLI reference could not be generated:\n{done.stderr}")
    out = []
    for page in json.loads(done.stdout):
        path = page["path"]
        level = "#" * min(2 + max(len(path) - 1, 0), 4)
        out += [f"{level} `callosum{''.join(' ' + p for p in path)}`", "", "```text", page["help"].rstrip(), "```", ""]
    return "\n".join(out)


def _cell(text: str) -> str:
    """Prose for one markdown table cell: one line; outside code spans, pipes, asterisks
    and angle brackets escaped (``<name>`` would be read as an HTML tag)."""
    parts = re.split(r"(`[^`]*`)", " ".join(str(text).split()))
    for i in range(0, len(parts), 2):  # the prose between code spans
        parts[i] = html.escape(parts[i], quote=False).replace("*", "\\*").replace("|", "\\|")
    return "".join(parts)


def _code(text: str) -> str:
    """A code cell: Python-Markdown's tables leave a pipe inside a code span alone (an
    escaped one would show its backslash)."""
    return f"`{' '.join(str(text).split())}`" if text else ""


def _fields_table(model: Any) -> list[str]:
    from callosum.framework.plugin_docs import component_rows, config_fields

    rows = component_rows(config_fields(model))
    if not rows:
        return ["No config fields.", ""]
    out = ["| field | type | default | bounds | description |", "|---|---|---|---|---|"]
    for name, type_, default, bounds, description in rows:
        out.append(f"| {_code(name)} | {_code(type_)} | {_code(default)} | {_cell(bounds)} | {_cell(description)} |")
    return out + [""]


@functools.cache
def components_reference() -> str:
    """Every built-in component (providers under ``callosum.plugins``), by kind, with its
    config fields; then the run tables."""
    from callosum.framework.components import KINDS
    from callosum.framework.configs import RolloutConfig, TrainingConfig
    from callosum.framework.plugin_docs import summary_of
    from callosum.framework.plugins import registry
    from callosum.framework.study import EvaluationConfig

    reg = registry()
    entries = sorted(reg.entries.items())
    out: list[str] = []
    for kind in KINDS:
        built_in = [(name, e) for (k, name), e in entries if k == kind and e.provider.startswith("callosum.plugins")]
        out += [f"## {TITLES.get(kind, kind.capitalize() + 's')}", ""]
        if not built_in:
            out += ["None built in: plugins provide them (`callosum plugins` lists the installed ones).", ""]
        for name, entry in built_in:
            out += [f"### `{name}`", "", f"{_cell(entry.component.summary)} (`{entry.provider}`)", ""]
            if about := summary_of(entry.component.config):
                out += [_cell(about), ""]
            out += _fields_table(entry.component.config)
    out += ["## Run tables", ""]
    for table, model in (("training", TrainingConfig), ("rollout", RolloutConfig), ("evaluation", EvaluationConfig)):
        out += [f"### `{table}`", ""]
        if about := summary_of(model):
            out += [_cell(about), ""]
        out += _fields_table(model)
    return "\n".join(out)


TITLES = {
    "body": "Bodies",
    "task": "Tasks",
    "planner": "Planners",
    "architecture": "Architectures",
    "probe": "Probes",
    "executor": "Executors",
    "trainer": "Trainers",
}

GENERATORS: dict[str, Callable[[], str]] = {CLI_MARKER: cli_reference, COMPONENTS_MARKER: components_reference}


def on_page_markdown(markdown: str, page: Any, config: Any, files: Any) -> str:
    for marker, generate in GENERATORS.items():
        if marker in markdown:
            markdown = markdown.replace(marker, generate())
    return markdown
