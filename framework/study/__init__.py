"""Study files: TOML validated by pydantic, expanded to fully resolved runs (DESIGN §10).

A study names components and their params, seeds and evaluation sizes; ``[defaults]`` is
deep-merged under every ``[[runs]]`` entry and ``[sweep]`` (dotted run keys → lists) expands
each run to the cartesian product. Every problem in a file is reported at once, each as
``FILE:LINE: dotted.key: message (got VALUE)``, the key and line being where the offending
value is written: a run's own table, ``[defaults]``, the top-level ``seed`` or the sweep key.

One job per module: :mod:`.spec` the resolved values, :mod:`.expand` defaults, sweeps,
overrides and where each value came from, :mod:`.checks` the checks against the plugins,
:mod:`.errors` the messages, :mod:`.toml_lines` the lines they name, :mod:`.names` study
names, labels and artifact folders, :mod:`.tune` a recipe search's ``[tune]`` table,
:mod:`.load` the reading that ties them together.
"""

from callosum.framework.study.errors import StudyError
from callosum.framework.study.load import load_study, parse_study, study_header
from callosum.framework.study.spec import COMPONENT_FIELDS, ComponentRef, EvaluationConfig, RecipeRef, RunSpec, Study
from callosum.framework.study.tune import Range, TuneSpec
from callosum.framework.study.toml_lines import locate_line

__all__ = [
    "COMPONENT_FIELDS",
    "ComponentRef",
    "EvaluationConfig",
    "Range",
    "RecipeRef",
    "RunSpec",
    "Study",
    "StudyError",
    "TuneSpec",
    "load_study",
    "locate_line",
    "parse_study",
    "study_header",
]
