"""``callosum report``: with no NAME it lists every report of the registry with its
summary; an unknown NAME, a report's usage error and a report that cannot run are each
one line on stderr (exit 2); each report's ``--help`` is its module's docstring and
options, shown without importing the module."""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from callosum.framework import reports
from callosum.framework.cli import app
from callosum.framework.reports import REPORTS


def invoke(*args: str):
    return CliRunner().invoke(app, ["report", *args], env={"COLUMNS": "100"})


def test_no_name_lists_every_report_with_its_summary():
    done = invoke()
    assert done.exit_code == 0, done.output
    assert len(REPORTS) == 11
    for report in REPORTS.values():
        assert report.name == report.name.lower() and "_" not in report.name
        row = next(line for line in done.stdout.splitlines() if f" {report.name} " in line)
        assert report.summary in row  # one line each: it fits a 100-column terminal


def test_an_unknown_name_is_one_line():
    done = invoke("bilateral_search", "--study", "x")
    assert done.exit_code == 2 and done.stdout == ""
    assert done.stderr.splitlines() == [
        "no report named 'bilateral_search'; did you mean bilateral-search? (`callosum report` lists them)"
    ]
    assert invoke("nothing").stderr == "no report named 'nothing' (`callosum report` lists them)\n"


@pytest.mark.parametrize("name", list(REPORTS))
def test_each_report_has_its_help_and_its_module(name):
    done = invoke(name, "--help")
    assert done.exit_code == 0, done.output
    assert done.stdout.startswith(f"usage: callosum report {name} ")
    module = importlib.import_module(f"callosum.framework.reports.{REPORTS[name].module}")
    assert module.__doc__.strip().splitlines()[0] in done.stdout and callable(module.run)
    for arg in REPORTS[name].args:
        assert arg.flags[0] in done.stdout


def test_help_and_usage_errors_load_no_report_module():
    """A report's module (torch, pandas) is imported only to run it."""
    code = (
        "import sys\nfrom typer.testing import CliRunner\nfrom callosum.framework.cli import app\n"
        "r = CliRunner()\nassert r.invoke(app, ['report', 'contacts', '--help']).exit_code == 0\n"
        "assert r.invoke(app, ['report', 'contacts', '--n', 'many']).exit_code == 2\n"
        "print(sorted(m for m in sys.modules if m.startswith('callosum.framework.reports.') or m in ('torch', 'pandas')))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def test_a_usage_error_is_argparses_usage_and_one_line():
    done = invoke("stopped-short", "--n", "many")
    assert done.exit_code == 2 and done.stdout == ""
    assert (
        done.stderr.splitlines()[-1] == "callosum report stopped-short: error: argument --n: invalid int value: 'many'"
    )


def test_a_report_that_cannot_run_is_one_line(tmp_path):
    missing = f"sqlite:///{tmp_path / 'none.db'}"
    done = invoke("stopped-short", "--db", missing)
    assert done.exit_code == 2 and done.stdout == ""
    assert done.stderr.splitlines() == [f"--db {missing}: no results database at {tmp_path / 'none.db'}"]

    from callosum.framework.store.engines import connect

    url = f"sqlite:///{tmp_path / 'empty.db'}"
    connect(url).dispose()  # a database with no studies
    for args in (("modular-gate", "--study", "nope"), ("stopped-short", "--study", "nope")):
        done = invoke(*args, "--db", url)
        assert done.exit_code == 2 and done.stdout == ""
        assert done.stderr.splitlines() == [f"no study 'nope' in {url}; known: none"], args


def test_the_registry_parses_each_reports_defaults():
    args = reports.parse_args("idle-arm", [])
    assert (args.study, args.label, args.n, args.db) == (
        "table2",
        "visual target (Fig. 14)",
        3000,
        reports.DB.settings["default"],
    )
    assert reports.parse_args("bodies", ["--studies", "a", "b"]).studies == ["a", "b"]
    assert reports.parse_args("claims", []).study == "probes"
