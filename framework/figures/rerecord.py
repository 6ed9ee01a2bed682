"""A finished run's rerun recording made again: for the reference runs, whose bundle
ships no recordings (``callosum view`` on a reference run).

The run's first ``evaluation.record`` rollouts (8 when it recorded none) are redone
exactly (:func:`~callosum.framework.figures.rollouts.redo`: its own evaluation problems,
its saved and verified network, its step budgets) and written as the run would have
written them, less the hidden units' activations, to ``FOLDER/KEY.rrd``, once.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


def recording_again(run: str, db: Any, folder: Path, study: str | None = None) -> Path:
    """The recording of finished run ``run`` in ``db`` (an engine or URL), made in
    ``folder`` unless it is there already."""
    from callosum.framework.drive.recording import record_rollouts
    from callosum.framework.figures.rollouts import SAMPLES, redo
    from callosum.framework.store import results as R
    from callosum.framework.study import RunSpec

    key, label, config = R.run_config(run, db=db, study=study)
    target = Path(folder) / f"{key}.rrd"
    if target.is_file():
        return target
    spec = RunSpec.from_resolved(config, label)
    sample = redo(key, db, study, k=spec.evaluation.record or SAMPLES)
    finals = sample.postures[np.arange(len(sample)), sample.lengths - 1]
    goals = finals if sample.goals is None else np.where(np.isnan(sample.goals), finals, sample.goals)
    target.parent.mkdir(parents=True, exist_ok=True)
    return record_rollouts(
        target,
        sample.body,
        sample.postures,
        sample.lengths,
        goals,
        list(sample.outcomes),
        targets=sample.targets,
        run=key,
        label=label,
        config=config,
    )
