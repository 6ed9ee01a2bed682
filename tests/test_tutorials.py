"""The tutorials (docs/tutorials/*.md), executed: each page's marked blocks run in order,
as a reader would run them, in a fresh folder of its own.

A marker is an HTML comment on the line before a fenced block, which the site does not
show:

- ``<!-- tutorial: run -->`` before a block with a ``title="PATH"`` (a study file, a
  module of a package): the block is written to PATH, folders made as needed;
- ``<!-- tutorial: run -->`` before a ``bash`` block: its lines run in one ``bash -euo
  pipefail``, with the environment's ``callosum``, ``python``, ``pytest`` and ``rerun``
  first on PATH. A block of nothing but plain ``callosum …`` lines (no shell syntax)
  runs in this process instead, each line through typer's ``CliRunner`` on the app the
  ``callosum`` script runs, in the page's folder: the same command, without the second
  or two each new process spends importing torch, numba and the plugins; once a page
  has installed a package, every block runs in bash. A block of ``pip install [-e]
  FOLDER`` lines installs each folder the tutorial wrote with
  :func:`helpers.pip_target_install`, into a folder of its own that the later blocks see
  (``PYTHONPATH``), never into the shared environment;
- ``<!-- tutorial: run -->`` before a ``python`` block without a title: it runs in a
  fresh ``python``;
- ``<!-- tutorial: run needs=postgres -->``: a block that reads ``$DB``, a PostgreSQL
  URL; it runs in :func:`test_the_postgresql_blocks_run`, against a fresh database on the
  server at ``$CALLOSUM_TEST_PG_URL`` (.ci/run starts one), with the page's files
  written first; that test skips without a server, and the page's own test leaves the
  block out;
- ``<!-- tutorial: output -->`` before a ``text`` block: what the reader should see;
  every line of it must be a line (spaces aside) of what the commands before it printed.

Nothing is shrunk here: a tutorial's studies are written small enough to run in seconds
in the tutorial itself. Blocks left unmarked (a viewer or a server that runs until it is
stopped, a SLURM cluster, placeholders such as ``RUN``) say so in their page. Caches go to
the session's ``$CALLOSUM_CACHE`` (conftest.py), and the reference bundle is off
(``CALLOSUM_REFERENCE=none``): a tutorial sees its own results only.
"""

from __future__ import annotations

import contextlib
import os
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import NoReturn

import pytest

from helpers import pip_target_install

ROOT = Path(__file__).resolve().parents[1]
TUTORIALS = ROOT / "docs" / "tutorials"
BIN = Path(sys.executable).parent  # the environment's scripts: callosum, pytest, rerun
TIMEOUT = 300  # seconds for one block (each takes a few)
MARKER = re.compile(r"<!--\s*tutorial:")
BLOCK = re.compile(
    r"^<!-- tutorial: (?P<verb>run|output)(?P<needs> needs=postgres)? -->\n\n?"
    r"(?P<fence>`{3,})(?P<lang>\w*)(?: title=\"(?P<title>[^\"]+)\")?[ \t]*\n(?P<text>.*?)^(?P=fence)[ \t]*$",
    re.M | re.S,
)
PIP = re.compile(r"pip install (?:-e )?(?P<folder>\S+)\s*(?:#.*)?")
SERVERS = re.compile(r"\bcallosum (?:view|serve)\b")  # they run until stopped
PLAIN = re.compile(r"callosum(?: [^$|&;<>`()\\]*)?")  # a callosum command and nothing of the shell's
IN_PROCESS = True  # False: every block in bash (slower by a second or two a command; same results)


@dataclass(frozen=True)
class Block:
    verb: str  # "run" or "output"
    lang: str
    title: str | None
    text: str
    postgres: bool
    line: int  # of the marker, in its page

    @property
    def where(self) -> str:
        return f"line {self.line}"


def blocks(page: Path) -> list[Block]:
    text = page.read_text()
    found = [
        Block(
            m["verb"],
            m["lang"],
            m["title"],
            m["text"],
            bool(m["needs"]),
            text.count("\n", 0, m.start()) + 1,
        )
        for m in BLOCK.finditer(text)
    ]
    markers = len(MARKER.findall(text))
    assert markers == len(found), f"{page.name}: {markers - len(found)} tutorial marker(s) not before a fenced block"
    return found


PAGES = sorted(p for p in TUTORIALS.glob("*.md") if p.name != "index.md")


def environment() -> dict[str, str]:
    env = {**os.environ, "PATH": os.pathsep.join([str(BIN), os.environ.get("PATH", "")]), "COLUMNS": "100"}
    for name in ("DISPLAY", "WAYLAND_DISPLAY"):  # headless, as in CI
        env.pop(name, None)
    return env


def shown(output: str) -> set[str]:
    return {" ".join(line.split()) for line in output.splitlines()}


class Reader:
    """Runs a page's blocks in ``folder``, keeping what they printed."""

    def __init__(self, page: Path, folder: Path, tmp_path_factory: pytest.TempPathFactory, env: dict[str, str]):
        self.page, self.folder, self.factory, self.env = page, folder, tmp_path_factory, env
        self.printed = ""
        self.installed = False  # a pip install of the page's: its package only bash's processes see

    def fail(self, block: Block, message: str) -> NoReturn:
        pytest.fail(f"{self.page.name}, {block.where}: {message}", pytrace=False)

    def write(self, block: Block) -> None:
        assert block.title is not None
        path = self.folder / block.title
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(block.text)

    def run(self, block: Block) -> None:
        if SERVERS.search(block.text):
            self.fail(block, "callosum view and callosum serve run until stopped: leave them unmarked")
        if block.lang == "python":
            args = [sys.executable, "-c", block.text]
        elif block.lang == "bash":
            lines = [line for line in block.text.splitlines() if line.strip() and not line.lstrip().startswith("#")]
            if lines and all(PIP.fullmatch(line.strip()) for line in lines):
                for line in lines:
                    self.install(block, PIP.fullmatch(line.strip())["folder"])  # type: ignore[index]
                return
            if IN_PROCESS and not self.installed and all(PLAIN.fullmatch(line.strip()) for line in lines):
                for line in lines:
                    self.invoke(block, shlex.split(line, comments=True)[1:])
                return
            args = ["bash", "-euo", "pipefail", "-c", block.text]
        else:
            self.fail(block, f"a marked block to run must be bash or python (or have a title), not {block.lang!r}")
        done = subprocess.run(args, cwd=self.folder, env=self.env, capture_output=True, text=True, timeout=TIMEOUT)
        self.printed += done.stdout + done.stderr
        if done.returncode:
            self.fail(block, f"exited {done.returncode}:\n{block.text}\n--- output:\n{done.stdout}\n{done.stderr}")

    def install(self, block: Block, folder: str) -> None:
        source = self.folder / folder
        if not (source / "pyproject.toml").is_file():
            self.fail(block, f"pip install {folder}: the tutorial wrote no package there")
        _, _, site = pip_target_install(source, self.factory.mktemp("site"))
        self.env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(site), self.env.get("PYTHONPATH")]))
        self.installed = True

    def invoke(self, block: Block, args: list[str]) -> None:
        from typer.testing import CliRunner

        from callosum.framework.cli import app

        changed = {k: v for k, v in self.env.items() if os.environ.get(k) != v}
        unset = {k: None for k in os.environ if k not in self.env}
        with contextlib.chdir(self.folder):
            done = CliRunner().invoke(app, args, env={**changed, **unset})
        self.printed += done.output
        if done.exit_code:
            line = shlex.join(["callosum", *args])
            self.fail(block, f"{line} exited {done.exit_code}:\n{done.output}\n{done.exception!r}")

    def expect(self, block: Block) -> None:
        printed = shown(self.printed)
        missing = [line for line in block.text.splitlines() if line.strip() and " ".join(line.split()) not in printed]
        if missing:
            self.fail(
                block, f"the page shows lines its commands did not print: {missing}\n--- printed:\n{self.printed}"
            )


def read(page: Path, tmp_path_factory: pytest.TempPathFactory, env: dict[str, str], *, postgres: bool) -> str:
    """Every block of ``page`` in order: the PostgreSQL blocks only (with the page's files)
    when ``postgres``, else every block but those. An output block goes with the block
    before it. Returns what the blocks printed."""
    reader = Reader(page, tmp_path_factory.mktemp(page.stem), tmp_path_factory, env)
    ran = False
    for block in blocks(page):
        if block.verb == "output":
            if ran:
                reader.expect(block)
        elif block.title is not None:
            reader.write(block)
        elif block.postgres == postgres:
            reader.run(block)
            ran = True
        else:
            ran = False
    return reader.printed


@pytest.mark.parametrize("page", PAGES, ids=[p.name for p in PAGES])
def test_the_tutorial_runs(page: Path, tmp_path_factory: pytest.TempPathFactory) -> None:
    read(page, tmp_path_factory, environment(), postgres=False)


POSTGRES_PAGES = [p for p in PAGES if any(b.postgres for b in blocks(p))]


@pytest.mark.parametrize("db_url", ["postgresql"], indirect=True)
@pytest.mark.parametrize("page", POSTGRES_PAGES, ids=[p.name for p in POSTGRES_PAGES])
def test_the_postgresql_blocks_run(page: Path, db_url: str, tmp_path_factory: pytest.TempPathFactory) -> None:
    read(page, tmp_path_factory, {**environment(), "DB": db_url}, postgres=True)


def test_every_tutorial_runs_something_and_is_linked() -> None:
    index = (TUTORIALS / "index.md").read_text()
    for page in PAGES:
        commands = [b for b in blocks(page) if b.verb == "run" and b.title is None and not b.postgres]
        assert commands, f"{page.name}: no marked block to run (<!-- tutorial: run --> before a bash or python block)"
        assert f"({page.name})" in index, f"docs/tutorials/index.md does not link {page.name}"


def test_the_marked_blocks_are_well_formed() -> None:
    for page in PAGES:
        for block in blocks(page):
            where = f"{page.name}, {block.where}"
            if block.verb == "output":
                assert block.lang == "text" and block.title is None and not block.postgres, where
            elif block.title is not None:
                path = Path(block.title)
                assert not path.is_absolute() and ".." not in path.parts, f"{where}: {block.title} leaves its folder"
            else:
                assert block.lang in ("bash", "python"), f"{where}: a block to run is bash or python"
                assert not SERVERS.search(block.text), f"{where}: callosum view and serve run until stopped"
                if block.postgres:
                    assert "$DB" in block.text, f"{where}: a PostgreSQL block names its database as $DB"
