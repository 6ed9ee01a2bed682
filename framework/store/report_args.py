"""Arguments of the scripts under ``reports/`` that re-examine one label's runs of a study."""

from __future__ import annotations

import argparse

from callosum.framework.store import results


def labelled_runs(description: str, *, study: str, label: str) -> tuple[argparse.Namespace, list[str]]:
    """Parse ``--study --label --n --db`` (these defaults; n = 3000 tasks) and return them
    with the label's finished run keys; no such runs exit with one line naming the labels."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--study", default=study)
    parser.add_argument("--label", default=label)
    parser.add_argument("--n", type=int, default=3000)
    parser.add_argument("--db", default="sqlite:///results.db")
    args = parser.parse_args()
    try:
        return args, results.labelled(args.study, args.label, db=args.db)
    except LookupError as error:
        raise SystemExit(str(error)) from None
