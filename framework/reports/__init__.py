"""The reports of ``callosum report NAME [options]``: tables (and a few figures) that read
a study's results, or roll its networks out afresh, and print what the results pages
(docs/results/) quote.

One module per report, each with a ``run(args)`` that prints it; this package's
:data:`REPORTS` is their registry: for each NAME its one-line summary, its module and its
options (``argparse`` arguments, parsed here before the module is imported, so that
``callosum report`` lists the reports and ``callosum report NAME --help`` shows one
without loading torch or pandas). A report's ``--help`` is its module's docstring.

- :mod:`~callosum.framework.reports.bilateral_search`: ``bimanual`` probe classes per network
- :mod:`~callosum.framework.reports.bodies`: the one-arm and three-link studies side by side
- :mod:`~callosum.framework.reports.claims`: the dissertation's claims beside the probes' numbers
- :mod:`~callosum.framework.reports.contacts`: where networks first touch, against the teacher
- :mod:`~callosum.framework.reports.idle_arm`: the idle arm of visual-target failures
- :mod:`~callosum.framework.reports.jpca`: rotational dynamics (``jpca`` probe) across architectures
- :mod:`~callosum.framework.reports.loss_share`: a training's loss per kind of problem
- :mod:`~callosum.framework.reports.modular_gate`: the modular net's gate against clearance
- :mod:`~callosum.framework.reports.pages`: the results pages' command blocks, printed afresh
- :mod:`~callosum.framework.reports.stopped_short`: how far off stopped networks rest
- :mod:`~callosum.framework.reports.visual_to_touch`: somatotopic against visual fields

:mod:`~callosum.framework.reports.runs` holds what the reports that re-examine one
label's runs share. A report says why it cannot run by raising :class:`ReportError`: the
command prints its one line and exits 2.
"""

from __future__ import annotations

import argparse
import importlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from callosum.framework.store.engines import DEFAULT_URL


class ReportError(Exception):
    """Why a report cannot run, in one line (``callosum report`` prints it and exits 2)."""


@dataclass(frozen=True)
class Arg:
    """One argument of a report: ``argparse``'s ``add_argument(*flags, **settings)``."""

    flags: tuple[str, ...]
    settings: dict[str, Any] = field(default_factory=dict)


def arg(*flags: str, **settings: Any) -> Arg:
    return Arg(flags, settings)


@dataclass(frozen=True)
class Report:
    """A report: its NAME, one-line summary, the module (under this package) whose
    ``run(args)`` prints it, and its arguments."""

    name: str
    summary: str
    module: str
    args: tuple[Arg, ...]


DB = arg("--db", default=DEFAULT_URL, help="SQLAlchemy URL of the results database.")
N = arg("--n", type=int, default=3000, help="Roll each network out on this many tune-stream tasks (seed 7).")


def study(default: str) -> Arg:
    return arg("--study", default=default, help="The study (its name in the database).")


def labelled(name: str, label: str) -> tuple[Arg, ...]:
    """The arguments of a report that re-examines one label's runs of a study (these defaults)."""
    return (
        study(name),
        arg("--label", default=label, help="Its runs with this label (one per seed)."),
        N,
        DB,
    )


def figure(what: str) -> Arg:
    return arg("--figure", metavar="PNG", help=f"Write {what} to this PNG.")


REPORTS: dict[str, Report] = {
    r.name: r
    for r in (
        Report(
            "bilateral-search",
            "Bimanual probe classes of each network, beside its reached rate.",
            "bilateral_search",
            (DB, study("bilateral_search"), figure("the units per class per network")),
        ),
        Report(
            "bodies",
            "Outcome rates and posture fields of the one-arm and three-link studies.",
            "bodies",
            (arg("--studies", nargs="+", default=["one-arm", "three-link"], metavar="STUDY", help="The studies."), DB),
        ),
        Report(
            "claims",
            "The dissertation's claims about its units, beside what the probes measure.",
            "claims",
            (
                arg("study", nargs="?", default="probes", help="The probe study."),
                DB,
                arg(
                    "--file",
                    type=Path,
                    default=None,
                    help="The study file (default: studies/**/STUDY.toml, where there is one).",
                ),
            ),
        ),
        Report(
            "contacts",
            "Where networks first collide on their trials, against the teacher.",
            "contacts",
            labelled("table2", "dual task (visual target) (Fig. 19)"),
        ),
        Report(
            "idle-arm",
            "Why visual-target networks fail one-target trials: the idle arm.",
            "idle_arm",
            labelled("table2", "visual target (Fig. 14)"),
        ),
        Report(
            "jpca",
            "Rotational dynamics (jPCA) of feedforward, recurrent and segregated nets.",
            "jpca",
            (
                arg(
                    "--nets",
                    nargs="+",
                    default=None,
                    metavar="STUDY:LABEL",
                    help="The networks (default: Table 1's feedforward p2p net, Table 2's Figs. 13-16 nets).",
                ),
                arg("--seed-index", type=int, default=0, help="Which of each label's finished runs (0: the first)."),
                arg("--set", action="append", metavar="KEY=VALUE", help="jpca probe config (as `callosum probe`)."),
                DB,
            ),
        ),
        Report(
            "loss-share",
            "How a study's training splits its loss between kinds of problems.",
            "loss_share",
            (
                arg("study", help="The study file (TOML)."),
                arg("--label", help="Only the runs with this label."),
            ),
        ),
        Report(
            "modular-gate",
            "The modular net's gate weight against the body's clearance, per network.",
            "modular_gate",
            (DB, study("modular"), figure("the binned gate-against-clearance curves")),
        ),
        Report(
            "pages",
            "The results pages' command blocks printed afresh from a results database.",
            "pages",
            (
                arg("pages", nargs="*", help="The pages (default: every .md file of --docs)."),
                arg("--docs", default="docs/results", help="The folder of results pages."),
                arg("--db", default=None, help="SQLAlchemy URL passed to every block's command (default: theirs)."),
                arg("--check", action="store_true", help="Write nothing; exit 1 if a page would change."),
            ),
        ),
        Report(
            "stopped-short",
            "How far from the goal networks come to rest when scored stopped.",
            "stopped_short",
            labelled("table1", "posture-to-posture"),
        ),
        Report(
            "visual-to-touch",
            "Somatotopic and visual fields per network, beside its reached rate.",
            "visual_to_touch",
            (DB, study("visual_to_touch"), figure("the coherence histograms")),
        ),
    )
}
"""Every report by NAME, in the order ``callosum report`` lists them."""


def about(report: Report) -> str:
    """The report module's docstring, read from its file (the module is not imported)."""
    import ast

    path = Path(__file__).with_name(f"{report.module}.py")
    return ast.get_docstring(ast.parse(path.read_text(encoding="utf-8"))) or report.summary


class _Help(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    """The docstring as written, each option's default after its help."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        return action.help if action.default is None else super()._get_help_string(action)


def parser(name: str) -> argparse.ArgumentParser:
    """The argument parser of report ``name`` (``callosum report NAME``)."""
    report = REPORTS[name]
    found = argparse.ArgumentParser(
        prog=f"callosum report {name}",
        description=about(report),
        formatter_class=_Help,
    )
    for a in report.args:
        found.add_argument(*a.flags, **a.settings)
    return found


def parse_args(name: str, argv: Sequence[str]) -> argparse.Namespace:
    """``argv`` parsed for report ``name`` (``--help`` and a usage error exit as argparse
    does: 0, and 2 with the usage and one line on stderr)."""
    return parser(name).parse_args(list(argv))


def print_report(name: str, args: argparse.Namespace) -> None:
    """Import report ``name``'s module and print the report (on stdout)."""
    importlib.import_module(f"{__name__}.{REPORTS[name].module}").run(args)
