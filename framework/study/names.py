"""Study names and run labels, checked the same way whatever the database, and the
folders a run's artifacts go to.

A study name is one path component of letters, digits, ``_``, ``.`` and ``-``, not
starting with ``.`` or ``-`` (so never ``.``, ``..`` or a hidden folder), at most :data:`NAME_MAX` characters (well inside a file name's 255
bytes and the database's 200-character column). A label is a display name: at most
:data:`LABEL_MAX` characters (the database column; PostgreSQL refuses longer ones,
SQLite would store them), printable, no line breaks or control characters.

A run's folder is ``ARTIFACTS/study-HASH/KEY`` (:func:`run_folder`): built from hashes
only — the run's key below a folder named by a hash of the study's name — never from a
name, so no name, checked or not (a :class:`Study` built in code is never checked),
reaches outside ``ARTIFACTS`` or past a file-name limit. Two studies that share a run
(the probe study repeats the tables' trainings) keep their own copies of its files.
``callosum show RUN`` prints where a run's files are.

A study's baselines (``baselines = ["table1", "table1:posture-to-posture"]``) name runs of
the reference bundle shown beside its own: a reference study, or one label of it, after a
colon (:class:`Baseline`; a study name has no colon, a label may).
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass
from pathlib import Path

NAME_MAX = 100
LABEL_MAX = 200
NAME_RULE = (
    f"a study name is 1 to {NAME_MAX} letters, digits, '_', '.' or '-', not starting with '.' "
    "or '-' (it names a folder under --artifacts)"
)
_NAME = re.compile(rf"[A-Za-z0-9_][A-Za-z0-9_.-]{{0,{NAME_MAX - 1}}}")
_KEY = re.compile(r"[0-9a-f]{1,64}")


def name_problem(name: str) -> str | None:
    """Why ``name`` is no study name, or None when it is one."""
    if _NAME.fullmatch(name):
        return None
    if len(name) > NAME_MAX:
        return f"{NAME_RULE}; this one has {len(name)} characters"
    return NAME_RULE


def label_problem(label: str) -> str | None:
    """Why ``label`` is no run label, or None when it is one."""
    if len(label) > LABEL_MAX:
        return f"a label has at most {LABEL_MAX} characters; this one has {len(label)}"
    if not label.isprintable():
        bad = next(c for c in label if not c.isprintable())
        return f"a label is one line of printable characters; this one holds {bad!r}"
    return None


def study_folder(name: str) -> str:
    """The folder of study ``name``'s runs: ``study-`` and a hash of the name."""
    return "study-" + hashlib.sha256(name.encode()).hexdigest()[:16]


def run_folder(artifacts: Path, study: str, key: str) -> Path:
    """``artifacts/study-HASH/KEY``: where run ``key`` of study ``study`` keeps its
    artifacts and checkpoints; always inside ``artifacts``."""
    if not _KEY.fullmatch(key):
        raise ValueError(f"run key {key!r} is no hexadecimal hash")
    return Path(artifacts) / study_folder(study) / key


BASELINE_RULE = "expected STUDY or STUDY:LABEL (a reference study, and optionally one label of its runs)"


@dataclass(frozen=True)
class Baseline:
    """A study's baseline: a reference study's runs (``"table1"``), or only those of one
    label (``"table1:posture-to-posture"``)."""

    study: str
    label: str | None = None

    @classmethod
    def parse(cls, text: str) -> Baseline:
        """The baseline ``text`` names; ValueError saying why it names none."""
        study, sep, label = text.partition(":")
        study, label = study.strip(), label.strip()
        if not study or (sep and not label):
            raise ValueError(BASELINE_RULE)
        problem = name_problem(study) or (label_problem(label) if label else None)
        if problem is not None:
            raise ValueError(f"{BASELINE_RULE}: {problem}")
        return cls(study, label or None)

    def __str__(self) -> str:
        return self.study if self.label is None else f"{self.study}:{self.label}"


def study_file(name: str, root: Path = Path("studies")) -> Path | None:
    """The study file of study ``name`` under ``root`` (``studies/**/NAME.toml``, the first
    in path order), or None: what a report or ``callosum publish`` reads a study's current
    probe configs from."""
    return next(iter(sorted(root.rglob(f"{name}.toml"))), None)
