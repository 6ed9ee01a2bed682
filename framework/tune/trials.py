"""One trial's runs: the study's runs with the trial's values set in each, as ``--set``
would set them, each labelled ``trial N: LABEL``. A trial's runs are ordinary runs: keyed
by their resolved config, so a trial that repeats another's values repeats its keys, and
its networks come from the cache.

Before the first trial, :func:`check_space` resolves the study at every range's edges
(``low``, ``high``, each choice), so that a range the runs cannot take (an lr below 0, a
key no run has) is one located line at the range, not a failed trial an hour in.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any

from callosum.framework.study import Study, StudyError, parse_study
from callosum.framework.study.errors import Errors
from callosum.framework.study.load import compose

TRIAL_LABEL = "trial {number}: {label}"  # a trial's run's label in the results database


def toml_value(value: Any) -> str:
    """``value`` written as a TOML value (a ``--set`` pair's right side, a line of ``--best``)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    return json.dumps(value)  # a string: JSON's quoting is TOML's basic string


def overrides(params: dict[str, Any]) -> list[str]:
    """A trial's values as ``--set`` pairs, in the order of the space."""
    return [f"{key}={toml_value(value)}" for key, value in params.items()]


def _text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise StudyError([f"{path}: cannot read: {exc}"]) from None


def trial_study(study: Study, number: int, params: dict[str, Any]) -> Study:
    """Trial ``number``'s runs: ``study`` (its file read again) with ``params`` set in every
    run, each run labelled :data:`TRIAL_LABEL`; raises :class:`StudyError`."""
    found = parse_study(_text(study.path), study.path, overrides=overrides(params))
    runs = [spec.model_copy(update={"label": trial_label(number, spec.label)}) for spec in found.runs]
    return found.model_copy(update={"runs": runs})


def trial_label(number: int, label: str | None) -> str:
    return TRIAL_LABEL.format(number=number, label=label or "")


def untrial_label(label: str | None) -> str | None:
    """A trial run's label as the study file writes it (``trial 3: p2p`` -> ``p2p``)."""
    if label is None or not label.startswith("trial "):
        return label
    head, sep, rest = label.partition(": ")
    return rest if sep and head.removeprefix("trial ").isdigit() else label


def check_space(study: Study) -> None:
    """Resolve the study with each range at its edges; raises :class:`StudyError`, every
    problem located at the range (``tune.space.training.lr``) that gives the value."""
    spec = study.tune
    assert spec is not None
    text = _text(study.path)
    errors = Errors(str(study.path), text)
    compose(tomllib.loads(text), study.path, errors)  # where each key of the [tune] table is written
    for key, rng in spec.space.items():
        for n, value in enumerate(rng.bounds()):
            pair = f"{key}={toml_value(value)}"
            edge = ("choices", n) if rng.choices is not None else (("low",) if n == 0 else ("high",))
            try:
                parse_study(text, study.path, overrides=[pair])
            except StudyError as exc:
                for message in exc.messages:
                    said = message.removeprefix(f"--set {pair}: ")
                    errors.at((*spec.where[key], *edge), f"{said} (the runs with {pair})" if said == message else said)
    if errors.messages:
        raise StudyError(errors.messages)
