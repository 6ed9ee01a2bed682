"""``callosum tune STUDY --best``: the best trial's values as TOML, to paste into a table.

The lines are those of a ``[[runs]]`` entry: a ``recipe`` line that cites the trial (the
run's :class:`~callosum.framework.study.RecipeRef`: recorded in its provenance, never part
of its key) and one dotted key per range::

    # table1_p2p: trial 7, the best of 12 complete trials (reached 0.9812, maximize) on the tune stream
    recipe = { tune = "table1_p2p", trial = 7 }
    training.loss_floor = 10.0
    training.relabel.rounds = 4

Paste them into the table's run (merging a dotted key into an inline table the run
already writes, ``training = { … }``, by hand), and the table says which trial its
recipe came from; the search's own runs stay in the results database under the search's
name, ``callosum results STUDY`` lists them.
"""

from __future__ import annotations

from typing import Any

from callosum.framework.study import Study
from callosum.framework.tune.search import optuna_study, tuned
from callosum.framework.tune.storage import TuneError
from callosum.framework.tune.trials import toml_value


def best_trial(study: Study, db_url: str, storage: str | None = None) -> tuple[Any, int]:
    """The best complete trial of ``study``'s search and how many are complete."""
    import optuna

    search = optuna_study(study, db_url, storage, create=False)
    complete = search.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
    if not complete:
        raise TuneError(
            f"{study.path}: no complete trial of {study.name!r} yet (callosum tune {study.path} --trials N)"
        )
    return search.best_trial, len(complete)


def best_toml(study: Study, db_url: str, storage: str | None = None) -> str:
    """The lines of :mod:`this module <.best>`'s docstring for ``study``'s best trial."""
    spec = tuned(study)
    best, complete = best_trial(study, db_url, storage)
    lines = [
        f"# {study.name}: trial {best.number}, the best of {complete} complete trials "
        f"({spec.metric} {best.value:.6g}, {spec.direction}) on the tune stream",
        f"recipe = {{ tune = {toml_value(study.name)}, trial = {best.number} }}",
    ]
    lines += [f"{key} = {toml_value(best.params[key])}" for key in spec.space if key in best.params]
    return "\n".join(lines) + "\n"
