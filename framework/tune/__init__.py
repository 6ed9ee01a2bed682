"""Recipe searches as optuna studies (``callosum tune STUDY``).

A study file's ``[tune]`` table (:mod:`callosum.framework.study.tune`) declares what to
optimise and the ranges to search; :mod:`.search` runs its trials through the ordinary
runner, on the tune stream only; :mod:`.storage` keeps the optuna study beside the
results database; :mod:`.trials` turns a trial's values into runs; :mod:`.best` prints
the best trial as the TOML lines a table's run pastes, citing the trial it came from.
"""

from callosum.framework.tune.best import best_toml, best_trial
from callosum.framework.tune.search import TrialResult, run_trials
from callosum.framework.tune.storage import TuneError, journal_path, open_storage

__all__ = ["TrialResult", "TuneError", "best_toml", "best_trial", "journal_path", "open_storage", "run_trials"]
