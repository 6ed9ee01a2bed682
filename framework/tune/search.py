"""``callosum tune STUDY --trials N``: N more trials of the study's search.

Each trial asks optuna for a value of every range (:mod:`optuna` samples them with TPE),
runs the trial's runs through the ordinary runner (:func:`~callosum.framework.runner.run_study`:
claimed, cached, recorded in the results database under the study's name, labelled
``trial N: LABEL``), and tells optuna the mean of the ``[tune]`` metric over the runs it
scores. A trial whose run fails (or scores NaN) is told failed and the search goes on.
After each trial the study's current runs are every trial's, so ``callosum results
STUDY`` lists them all.

Deterministic: the sampler of trial N is seeded from the study's ``seed`` and N (not
from the process), so a study searched from scratch twice proposes the same values, and
a resumed one goes on as it would have.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import optuna

from callosum.framework.runner import run_study
from callosum.framework.store import db
from callosum.framework.store.paths import DEFAULT_ARTIFACTS
from callosum.framework.study import Range, RunSpec, Study, StudyError, TuneSpec, study_header
from callosum.framework.study.toml_lines import locate_line
from callosum.framework.tune.storage import TuneError, open_storage
from callosum.framework.tune.trials import check_space, trial_study, untrial_label

_SAMPLER = 0x7E5E  # the purpose tag of the samplers' seeds (framework/seeds.py's scheme)
RUNS_ATTR = "runs"  # a trial's user attribute: the keys of its runs


@dataclass(frozen=True)
class TrialResult:
    """One trial this call ran: its number, values, objective (None: it failed) and why."""

    number: int
    params: dict[str, Any]
    value: float | None
    error: str | None = None


def tuned(study: Study) -> TuneSpec:
    """The study's ``[tune]`` table; :class:`TuneError` for a study without one."""
    if study.tune is None:
        raise TuneError(
            f"{study.path}: no [tune] table: nothing to search (docs/tutorials/tune-a-recipe.md says how to write one)"
        )
    return study.tune


def sampler_seed(seed: int, number: int) -> int:
    """The seed of trial ``number``'s sampler in a study of seed ``seed``."""
    return int(np.random.default_rng([seed, _SAMPLER, number]).integers(2**31))


class TrialSeeded(optuna.samplers.BaseSampler):
    """TPE, with each trial's draws seeded from (study seed, trial number): the number
    the storage hands out, so parallel workers draw differently, and a search resumed
    in a new process draws as one that never stopped."""

    def __init__(self, seed: int) -> None:
        self.seed = seed
        self._tpe: dict[int, optuna.samplers.TPESampler] = {}

    def _of(self, trial: Any) -> optuna.samplers.TPESampler:
        number = int(trial.number)
        if number not in self._tpe:
            self._tpe[number] = optuna.samplers.TPESampler(seed=sampler_seed(self.seed, number))
        return self._tpe[number]

    def infer_relative_search_space(self, study: Any, trial: Any) -> dict[str, Any]:
        return self._of(trial).infer_relative_search_space(study, trial)

    def sample_relative(self, study: Any, trial: Any, search_space: dict[str, Any]) -> dict[str, Any]:
        return self._of(trial).sample_relative(study, trial, search_space)

    def sample_independent(self, study: Any, trial: Any, param_name: str, param_distribution: Any) -> Any:
        return self._of(trial).sample_independent(study, trial, param_name, param_distribution)

    def before_trial(self, study: Any, trial: Any) -> None:
        self._of(trial).before_trial(study, trial)

    def after_trial(self, study: Any, trial: Any, state: Any, values: Any) -> None:
        self._of(trial).after_trial(study, trial, state, values)
        self._tpe.pop(int(trial.number), None)


def suggest(trial: optuna.Trial, key: str, rng: Range) -> Any:
    """Trial ``trial``'s value of range ``rng`` (named ``key``)."""
    if rng.choices is not None:
        return trial.suggest_categorical(key, rng.choices)
    assert rng.low is not None and rng.high is not None  # a range is choices or low..high
    if rng.integer:
        return trial.suggest_int(key, int(rng.low), int(rng.high), step=int(rng.step or 1), log=rng.log)
    return trial.suggest_float(key, float(rng.low), float(rng.high), step=rng.step, log=rng.log)


def optuna_study(study: Study, db_url: str, storage: str | None = None, *, create: bool = True) -> Any:
    """The optuna study of ``study``'s search, beside ``db_url`` (:mod:`.storage`)."""
    spec = tuned(study)
    where, shown = open_storage(db_url, study.name, storage)
    optuna.logging.set_verbosity(optuna.logging.WARNING)  # each trial is said in one line of ours
    sampler = TrialSeeded(study_header(study.path).seed)
    try:
        if not create:
            return optuna.load_study(study_name=study.name, storage=where, sampler=sampler)
        found = optuna.create_study(
            storage=where, study_name=study.name, direction=spec.direction, sampler=sampler, load_if_exists=True
        )
    except KeyError:
        raise TuneError(f"{shown}: no trials of {study.name!r} yet (callosum tune {study.path} --trials N)") from None
    if found.direction.name.lower() != spec.direction:
        raise TuneError(
            f"{study.path}:{locate_line(study.path.read_text(encoding='utf-8'), ('tune', 'direction'))}: "
            f"tune.direction: the search stored in {shown} maximises or minimises the other way "
            f"({found.direction.name.lower()}); name a new study to search the other way"
        )
    return found


def run_trials(
    study: Study,
    db_url: str,
    trials: int,
    artifacts: Path = DEFAULT_ARTIFACTS,
    storage: str | None = None,
    say: Callable[[str], None] = print,
) -> list[TrialResult]:
    """``trials`` more trials of ``study``'s search; raises :class:`TuneError`,
    :class:`StudyError` and the runner's errors."""
    spec = tuned(study)
    check_space(study)
    search = optuna_study(study, db_url, storage)
    done: list[TrialResult] = []
    known: dict[int, list[RunSpec]] = {}  # runs of each trial, by number
    for _ in range(trials):
        trial = search.ask()
        params = {key: suggest(trial, key, rng) for key, rng in spec.space.items()}
        try:
            runs = trial_study(study, trial.number, params)
        except StudyError as exc:  # the values of a range the edges allow, not this one: a failed trial
            search.tell(trial, state=optuna.trial.TrialState.FAIL)
            done.append(TrialResult(trial.number, params, None, exc.messages[0]))
            say(f"trial {trial.number}: failed ({exc.messages[0]})")
            continue
        known[trial.number] = runs.runs
        trial.set_user_attr(RUNS_ATTR, [r.key for r in runs.runs])
        try:
            run_study(runs, db_url, artifacts)
            value, error = objective(runs, spec, db_url)
        except BaseException:
            search.tell(trial, state=optuna.trial.TrialState.FAIL)  # interrupted: not left running
            raise
        finally:
            _register_all(study, search, known, db_url)
        if value is None:
            search.tell(trial, state=optuna.trial.TrialState.FAIL)
        else:
            search.tell(trial, value)
        done.append(TrialResult(trial.number, params, value, error))
        said = f"{spec.metric} {value:.6g}" if value is not None else f"failed ({error})"
        say(f"trial {trial.number}: {said} ({', '.join(f'{k}={v!r}' for k, v in params.items())})")
    return done


def objective(runs: Study, spec: TuneSpec, db_url: str) -> tuple[float | None, str | None]:
    """The mean of ``spec.metric`` (its last step) over the trial's scored runs, or None
    and why; :class:`TuneError`, located at ``tune.metric``, for a metric a finished run
    does not record."""
    engine = db.connect(db_url, write=False)
    values: list[float] = []
    try:
        for run in runs.runs:
            if not spec.scored(untrial_label(run.label)):
                continue
            metrics = db.finished_metrics(engine, runs.name, run.key)
            if metrics is None:
                return None, f"run {run.key[:8]} {run.label} did not finish"
            found = sorted((step, value) for name, step, value in metrics if name == spec.metric)
            if not found:
                line = locate_line(runs.path.read_text(encoding="utf-8"), ("tune", "metric"))
                names = ", ".join(sorted({name for name, _, _ in metrics}))
                raise TuneError(
                    f"{runs.path}:{line}: tune.metric: run {run.key[:8]} records no metric {spec.metric!r} "
                    f"(it records {names})"
                )
            values.append(float(found[-1][1]))
    finally:
        engine.dispose()
    mean = float(np.mean(values))
    return (None, f"{spec.metric} is NaN") if math.isnan(mean) else (mean, None)


def study_space(study: Study) -> list[str]:
    """The dotted run keys the study's search varies."""
    return list(tuned(study).space)


def _register_all(study: Study, search: Any, known: dict[int, list[RunSpec]], db_url: str) -> None:
    """Make every trial's runs (this call's and those stored before, by any worker) the
    study's current runs, in trial order."""
    runs: list[RunSpec] = []
    for trial in sorted(search.get_trials(deepcopy=False), key=lambda t: t.number):
        if trial.number not in known and set(study_space(study)) <= set(trial.params):  # all its values drawn
            try:
                known[trial.number] = trial_study(study, trial.number, dict(trial.params)).runs
            except StudyError:
                known[trial.number] = []  # a trial whose values no run could take ran nothing
        runs += known.get(trial.number, [])
    engine = db.connect(db_url)
    try:
        db.register_study(engine, study.model_copy(update={"runs": runs}))
    finally:
        engine.dispose()
