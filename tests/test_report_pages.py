"""``callosum report pages``: a results page's command blocks printed afresh from a
results database, ``--check`` naming a stale page without writing, a failing block
left as it was and named."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from callosum.framework.cli import app

STUDY = """\
name = "pages-demo"
[defaults]
body = { name = "two-arm-planar" }
task = { name = "posture-to-posture" }
evaluation = { n = 40, record = 0 }
[[runs]]
label = "straight line"
planner = { name = "straight-line" }
"""

PAGE = """\
# A page

Prose stays as written.

<!-- callosum results pages-demo --wide -->
```text
typed by hand: 99.99 %
```
<!-- /callosum -->

The end.
"""


@pytest.fixture(scope="module")
def db(tmp_path_factory):
    from callosum.framework.runner import run_study
    from callosum.framework.study import load_study

    folder = tmp_path_factory.mktemp("pages")
    (folder / "pages-demo.toml").write_text(STUDY)
    url = f"sqlite:///{folder / 'results.db'}"
    assert run_study(load_study(folder / "pages-demo.toml"), url, folder / "runs")["finished"] == 1
    return url


def pages(*args: str):
    return CliRunner().invoke(app, ["report", "pages", *args])


def test_a_block_is_printed_afresh_by_its_command_and_the_prose_is_kept(db, tmp_path):
    page = tmp_path / "demo.md"
    page.write_text(PAGE)
    done = pages(str(page), "--db", db)
    assert done.exit_code == 0, done.output
    text = page.read_text()
    assert "typed by hand" not in text and "Prose stays as written." in text and text.endswith("The end.\n")
    wide = CliRunner().invoke(app, ["results", "pages-demo", "--wide", "--db", db], env={"COLUMNS": "250"})
    assert wide.stdout.strip().splitlines()[1].rstrip() in text  # the command's own table
    assert "straight line" in text
    again = pages(str(page), "--db", db, "--check")
    assert again.exit_code == 0 and "up to date" in again.stdout


def test_check_names_a_stale_page_and_writes_nothing(db, tmp_path):
    page = tmp_path / "stale.md"
    page.write_text(PAGE)
    done = pages(str(page), "--db", db, "--check")
    assert done.exit_code == 2 and page.read_text() == PAGE
    assert "differ from what their commands print now" in done.stderr and str(page) in done.stderr


def test_a_failing_block_is_left_as_it_was_and_named(db, tmp_path):
    page = tmp_path / "broken.md"
    page.write_text(PAGE.replace("results pages-demo", "results no-such-study"))
    done = pages(str(page), "--db", db)
    assert done.exit_code == 2
    assert page.read_text() == PAGE.replace("results pages-demo", "results no-such-study")
    assert "`callosum results no-such-study --wide` exited" in done.stderr and "Traceback" not in done.output
