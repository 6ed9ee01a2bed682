"""A study's ``[tune]`` table: the recipe search that ``callosum tune STUDY`` runs.

The study's runs (after ``extends``, ``runs_only``, ``[defaults]`` and ``[sweep]``) are
one trial's runs; each trial sets every range of ``[tune.space]`` in every run, as
``--set`` would, and scores the mean of ``metric`` over the runs ``runs`` names (all of
them by default)::

    [tune]
    metric = "reached"          # a metric every scored run records (default "reached")
    direction = "maximize"      # or "minimize"
    runs = ["posture-to-posture"]   # labels whose metric the objective averages (default: all)

    [tune.space]
    training.lr = { low = 1e-3, high = 3e-2, log = true }   # floats (log: sampled in log space)
    training.epochs = { low = 30, high = 60, step = 5 }     # ints: low and high both integers
    planner.name = { choices = ["nf1", "nf1-clear"] }        # one of a list

A range's key is a dotted run key (bare, ``training.lr``, or quoted, ``"training.lr"``),
as in ``[sweep]``. A search varies how a run is trained, never how it is scored or named
(``evaluation``, ``seed``, ``label``, ``probes``, ``recipe`` are refused), and it is scored
on the tune stream only: a study with a ``[tune]`` table whose run evaluates on the test
stream is refused, one line at the value that sets it (or at ``[tune]`` when the stream is
the default), so that a recipe is never chosen on the problems it is reported on.
Every problem is one located line, like the rest of the study file's.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictFloat, StrictInt, ValidationError, model_validator
from pydantic_core import PydanticCustomError

from callosum.framework.study.errors import MISSING, Errors, Loc, validation_problems
from callosum.framework.study.toml_lines import Keys

RANGE_KEYS = frozenset({"low", "high", "step", "log", "choices"})
"""The keys of one range: a table with any of them is a range, not a table of ranges."""

UNTUNED = ("evaluation", "seed", "label", "probes", "probe_nulls", "recipe")
"""Run keys a search never varies: how a run is scored, seeded or named, not its recipe."""

Number = StrictInt | StrictFloat
Choice = str | StrictInt | StrictFloat | bool


class Range(BaseModel):
    """One dimension of the search: ``low``..``high`` (ints when both are ints; ``log``:
    sampled in log space; ``step``: on a grid from ``low``), or one of ``choices``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    low: Number | None = None
    high: Number | None = None
    step: Number | None = Field(None, gt=0)
    log: bool = False
    choices: list[Choice] | None = Field(None, min_length=1)

    @model_validator(mode="after")
    def _shape(self) -> "Range":
        if self.choices is not None:
            if self.low is not None or self.high is not None or self.step is not None or self.log:
                raise PydanticCustomError("range", "a range gives either choices or low and high, not both")
            if len(set(map(repr, self.choices))) != len(self.choices):
                raise PydanticCustomError("range", "choices repeat a value")
            return self
        if self.low is None or self.high is None:
            raise PydanticCustomError("range", "a range needs low and high, or choices")
        if not self.low < self.high:
            raise PydanticCustomError("range", "low must be below high")
        if self.log and self.low <= 0:
            raise PydanticCustomError("range", "a log range needs low > 0")
        if self.log and self.step is not None:
            raise PydanticCustomError("range", "a log range takes no step")
        if self.integer and self.step is not None and not isinstance(self.step, int):
            raise PydanticCustomError("range", "an integer range (low and high ints) takes an integer step")
        return self

    @property
    def integer(self) -> bool:
        """An integer range: ``low`` and ``high`` are both written as integers."""
        return isinstance(self.low, int) and isinstance(self.high, int)

    def bounds(self) -> list[Any]:
        """The values at the edges of the range (every choice): what the study is checked at."""
        if self.choices is not None:
            return list(self.choices)
        return [self.low, self.high]


class _TuneTable(BaseModel):
    """The ``[tune]`` table as written; ``space`` is validated range by range."""

    model_config = ConfigDict(extra="forbid")

    metric: str = Field("reached", min_length=1, description="the metric the search optimises")
    direction: Literal["maximize", "minimize"] = "maximize"
    runs: list[str] = Field(
        default_factory=list, description="labels of the runs whose metric the objective averages (default: every run)"
    )
    space: dict[str, Any] = Field(description="the ranges: dotted run keys -> { low, high, log, step } or { choices }")


class TuneSpec(BaseModel):
    """A validated ``[tune]`` table: what to optimise, and the ranges by dotted run key."""

    model_config = ConfigDict(frozen=True)

    metric: str
    direction: Literal["maximize", "minimize"]
    runs: tuple[str, ...] = ()
    space: dict[str, Range]
    where: dict[str, tuple[str, ...]] = {}  # each range's location in the file (its key as written)

    def scored(self, label: str | None) -> bool:
        """Whether the run of ``label`` counts in the objective."""
        return not self.runs or label in self.runs


def tune_spec(table: Any, errors: Errors) -> TuneSpec | None:
    """The ``[tune]`` table validated (None when it has problems, which go to ``errors``)."""
    if not isinstance(table, dict):
        return None  # the header reports a [tune] that is not a table
    try:
        top = _TuneTable.model_validate(table)
    except ValidationError as exc:
        errors.add_all(validation_problems(exc, _TuneTable), lambda loc: ("tune", *loc))
        return None
    space: dict[str, Range] = {}
    where: dict[str, tuple[str, ...]] = {}
    failed = False
    if not top.space:
        errors.at(("tune", "space"), "give at least one range to search")
        return None
    for parts, value in _ranges(top.space):
        origin: Loc = ("tune", "space", *parts)
        path = tuple(p for part in parts for p in part.split("."))
        if path[0] in UNTUNED:
            errors.add(
                origin,
                f"a search varies how a run is trained, not {', '.join(UNTUNED)}: "
                f"'{path[0]}' says how the run is scored, seeded or named",
                MISSING,
            )
            failed = True
            continue
        if not isinstance(value, dict):
            errors.add(
                origin, "expected a range: { low = …, high = … } (log, step optional) or { choices = [ … ] }", value
            )
            failed = True
            continue
        try:
            rng = Range.model_validate(value)
        except ValidationError as exc:
            errors.add_all(validation_problems(exc, Range), lambda loc: (*origin, *loc))
            failed = True
            continue
        key = ".".join(path)
        if key in space:
            errors.at(origin, f"{key} is given twice")
            failed = True
            continue
        space[key], where[key] = rng, tuple(map(str, origin))
    if failed:
        return None
    return TuneSpec(metric=top.metric, direction=top.direction, runs=tuple(top.runs), space=space, where=where)


def _ranges(table: dict[str, Any], prefix: Keys = ()) -> Iterator[tuple[Keys, Any]]:
    """Each range of ``[tune.space]`` with its key parts as written; a table holding no
    range key is a table of ranges (``training = { lr = { … } }``)."""
    for key, value in table.items():
        parts = (*prefix, key)
        if isinstance(value, dict) and value and not (value.keys() & RANGE_KEYS):
            yield from _ranges(value, parts)
        else:
            yield parts, value


STREAM_RULE = "a study with a [tune] table is scored on the tune stream only (callosum tune refuses the test stream)"


def stream_problem(data: dict[str, Any], prov: dict[Keys, Loc]) -> tuple[Loc, str, Any] | None:
    """Why a merged run (``data``, its ``prov``) may not be part of a search: it evaluates
    on the test stream. Located at the value that says so, or at ``[tune]`` when the
    stream is the default."""
    evaluation = data.get("evaluation")
    stream = evaluation.get("stream", "test") if isinstance(evaluation, dict) else "test"
    if stream == "tune" or not isinstance(stream, str):
        return None  # the run model reports a stream that is no stream
    origin = prov.get(("evaluation", "stream"))
    if origin is not None:  # written: in the file, an extended one, a sweep or a --set
        return origin, STREAM_RULE, stream
    return ("tune",), f'{STREAM_RULE}: set evaluation = {{ stream = "tune" }} (the default is "test")', MISSING


def run_problems(spec: TuneSpec, labels: list[str | None], errors: Errors) -> None:
    """``tune.runs`` checked against the study's run labels."""
    known = [label for label in labels if label is not None]
    for n, label in enumerate(spec.runs):
        if label not in known:
            shown = ", ".join(map(repr, dict.fromkeys(known))) or "none"
            errors.add(("tune", "runs", n), f"no run of the study has this label (its labels: {shown})", label)
