"""The results pages regenerated from a results database: every block of a page that a
command prints is printed again by that command, so no number on the page is typed by
hand.

A block is an HTML comment naming the command, the command's output in a fenced block,
and a closing comment:

    <!-- callosum results table1 --wide -->
    ```text
    … what `callosum results table1 --wide` printed …
    ```
    <!-- /callosum -->

    callosum report pages                     # docs/results/*.md, from results.db
    callosum report pages --db URL --check    # exit 1 naming the stale pages, writing nothing

``--db`` is passed on to every command of a block (each command takes it). A page is
rewritten atomically and only when a block changed; a block whose command fails is left
as it was and named, and the report then exits non-zero.
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from callosum.framework.reports import ReportError
from callosum.framework.store.atomic import atomic_path

BLOCK = re.compile(r"<!-- callosum (?P<command>[^\n]*?) -->\n(?P<body>.*?)<!-- /callosum -->", re.S)
WIDTH = 250  # columns the commands print for (wide tables stay on one line)
CLI = "import sys; from callosum.framework.cli import app; sys.argv[0] = 'callosum'; app()"


@dataclass(frozen=True)
class Printed:
    """A command's output as a page shows it, or why it failed."""

    text: str
    error: str | None = None


def printed(command: str, db: str | None) -> Printed:
    """``callosum COMMAND`` run in a fresh process (its stdout), with ``--db`` when given:
    as a reader would run it, and without this process's state."""
    args = shlex.split(command) + (["--db", db] if db else [])
    env = os.environ | {"COLUMNS": str(WIDTH), "NO_COLOR": "1", "TERM": "dumb"}
    done = subprocess.run([sys.executable, "-c", CLI, *args], capture_output=True, text=True, env=env)
    if done.returncode != 0:
        said = ((done.stderr or done.stdout).strip().splitlines() or ["no output"])[-1]
        return Printed("", f"`callosum {command}` exited {done.returncode}: {said}")
    lines = [line.rstrip() for line in done.stdout.strip("\n").splitlines()]
    return Printed("\n".join(lines))


def regenerate(text: str, db: str | None) -> tuple[str, list[str]]:
    """``text`` with every block's output printed afresh, and the failed blocks' reasons."""
    failed: list[str] = []

    def block(match: re.Match[str]) -> str:
        command = match["command"].strip()
        out = printed(command, db)
        if out.error is not None:
            failed.append(out.error)
            return match[0]
        return f"<!-- callosum {command} -->\n```text\n{out.text}\n```\n<!-- /callosum -->"

    return BLOCK.sub(block, text), failed


def run(args: argparse.Namespace) -> None:
    pages = [Path(p) for p in args.pages] or sorted(Path(args.docs).glob("*.md"))
    if not pages:
        raise ReportError(f"no pages: {args.docs} holds no .md file")
    stale, failures = [], []
    for page in pages:
        try:
            text = page.read_text(encoding="utf-8")
        except OSError as exc:
            raise ReportError(f"{page}: {exc.strerror or exc}") from None
        new, failed = regenerate(text, args.db)
        failures += [f"{page}: {why}" for why in failed]
        blocks = len(BLOCK.findall(text))
        if new == text:
            print(f"{page}: {blocks} block{'s' * (blocks != 1)}, up to date")
            continue
        stale.append(page)
        if args.check:
            print(f"{page}: stale")
            continue
        with atomic_path(page) as tmp:
            tmp.write_text(new, encoding="utf-8")
        print(f"{page}: {blocks} block{'s' * (blocks != 1)} regenerated")
    if failures:
        raise ReportError("; ".join(failures))
    if args.check and stale:
        raise ReportError(
            f"{len(stale)} page(s) differ from what their commands print now: {', '.join(map(str, stale))}"
        )
