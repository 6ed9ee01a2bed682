"""What the reports that re-examine one label's runs of a study share (their arguments,
``--study --label --n --db``, are :func:`callosum.framework.reports.labelled`)."""

from __future__ import annotations

import argparse

from callosum.framework.reports import ReportError
from callosum.framework.store import results


def labelled_runs(args: argparse.Namespace) -> list[str]:
    """The finished run keys of ``args.label`` in ``args.study`` (one per seed); no such
    runs are a :class:`ReportError` naming the study's labels."""
    try:
        return results.labelled(args.study, args.label, db=args.db)
    except LookupError as error:
        raise ReportError(str(error.args[0]) if error.args else str(error)) from None
