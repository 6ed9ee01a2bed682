"""Study files: expansion, run keys, error messages with the right lines, the locator."""

from __future__ import annotations

import textwrap

import pytest
from pydantic import Field

from callosum.framework.components import Component, ComponentConfig
from callosum.framework.plugins import Registry
from callosum.framework.study import RunSpec, StudyError, load_study, locate_line, parse_study


class ArmConfig(ComponentConfig):
    length: float = Field(1.0, gt=0)


class ReachConfig(ComponentConfig):
    targets: int = 4


class NF1Config(ComponentConfig):
    eta: float = Field(1.0, gt=0)


class LineConfig(ComponentConfig):
    steps: int = Field(50, gt=0)


class LocalConfig(ComponentConfig):
    workers: int = Field(1, ge=1)


@pytest.fixture
def reg() -> Registry:
    registry = Registry()
    for kind, name, config in [
        ("body", "arm", ArmConfig),
        ("task", "reach", ReachConfig),
        ("planner", "nf1", NF1Config),
        ("planner", "straight-line", LineConfig),
        ("executor", "local", LocalConfig),
    ]:
        registry.add(kind, Component(name, lambda cfg: cfg, config, "a fake"), "tests")
    return registry


def toml(text: str) -> str:
    return textwrap.dedent(text).lstrip("\n")


GOOD = toml("""
    name = "planner"
    description = "compare planners"
    seed = 7
    [executor]
    name = "local"
    workers = 2
    [defaults]
    body = { name = "arm" }
    task = { name = "reach", targets = 2 }
    evaluation = { n = 100 }
    [[runs]]
    label = "nf1"
    planner = { name = "nf1", eta = 1.0 }
    [[runs]]
    label = "line"
    planner = { name = "straight-line" }
    evaluation.record = 0
    [sweep]
    "seed" = [0, 1, 2]
    """)

BASE = toml("""
    name = "s"
    [defaults]
    body = { name = "arm" }
    task = { name = "reach" }
    """)


def errors(text: str, reg: Registry, path: str = "studies/x.toml") -> list[str]:
    with pytest.raises(StudyError) as info:
        parse_study(text, path, reg)
    assert str(info.value) == "\n".join(info.value.messages)
    return info.value.messages


# ----------------------------------------------------------------------- expansion


def test_valid_study_expands_defaults_runs_and_sweep(reg: Registry) -> None:
    study = parse_study(GOOD, "studies/tables/planner.toml", reg)
    assert study.name == "planner" and study.description == "compare planners"
    assert study.executor.name == "local" and study.executor.params == {"workers": 2}
    assert [(r.label, r.seed) for r in study.runs] == [
        ("nf1", 0),
        ("nf1", 1),
        ("nf1", 2),
        ("line", 0),
        ("line", 1),
        ("line", 2),
    ]
    first, line = study.runs[0], study.runs[3]
    assert first.resolved() == {
        "seed": 0,
        "body": {"name": "arm", "length": 1.0},
        "task": {"name": "reach", "targets": 2},
        "planner": {"name": "nf1", "eta": 1.0},
        "evaluation": {
            "n": 100,
            "record": 20,
            "stream": "test",
            "budget_factor": 2.0,
            "budget_margin": 20,
            "strict": True,
        },
    }
    assert line.planner.params == {"steps": 50}
    assert line.evaluation.n == 100 and line.evaluation.record == 0  # deep-merged
    assert len({r.key for r in study.runs}) == 6
    assert all(len(r.key) == 16 for r in study.runs)


def test_keys_are_stable_and_ignore_label(reg: Registry) -> None:
    keys = [r.key for r in parse_study(GOOD, "a.toml", reg).runs]
    relabelled = GOOD.replace('label = "nf1"', 'label = "renamed"')
    assert [r.key for r in parse_study(relabelled, "b.toml", reg).runs] == keys
    explicit = GOOD.replace('{ name = "nf1", eta = 1.0 }', '{ name = "nf1" }')
    assert [r.key for r in parse_study(explicit, "c.toml", reg).runs] == keys  # defaults filled
    changed = GOOD.replace("eta = 1.0", "eta = 2.0")
    assert [r.key for r in parse_study(changed, "d.toml", reg).runs][:3] != keys[:3]


def test_sweep_product_order_is_file_order(reg: Registry) -> None:
    text = BASE + toml("""
        planner = { name = "nf1" }
        [[runs]]
        label = "a"
        [[runs]]
        label = "b"
        evaluation.n = 5
        [sweep]
        seed = [0, 1]
        planner.eta = [0.5, 1.0, 2.0]
        """)
    runs = parse_study(text, "x.toml", reg).runs
    assert len(runs) == 2 * 2 * 3
    assert [(r.label, r.seed, r.planner.params["eta"]) for r in runs[:6]] == [
        ("a", 0, 0.5),
        ("a", 0, 1.0),
        ("a", 0, 2.0),
        ("a", 1, 0.5),
        ("a", 1, 1.0),
        ("a", 1, 2.0),
    ]
    assert runs[6].label == "b"


def test_no_runs_means_one_run_of_defaults(reg: Registry) -> None:
    study = parse_study(BASE, "x.toml", reg)
    assert len(study.runs) == 1
    run = study.runs[0]
    assert run.label is None and run.planner is None and run.seed == 0
    assert study.executor.name == "local" and study.executor.params == {"workers": 1}
    assert "planner" not in run.resolved()


def test_changing_component_name_replaces_default_params(reg: Registry) -> None:
    text = toml("""
        name = "s"
        [defaults]
        body = { name = "arm" }
        task = { name = "reach" }
        planner = { name = "nf1", eta = 3.0 }
        [[runs]]
        planner = { name = "straight-line" }
        [[runs]]
        planner = { steps = 1 }
        """)
    with pytest.raises(StudyError) as info:
        parse_study(text, "x.toml", reg)
    # the second run keeps the default name and merges: nf1 has no 'steps'
    assert info.value.messages == [
        "x.toml:9: runs.1.planner.steps: Extra inputs are not permitted; allowed keys: name, eta (got 1)"
    ]
    study = parse_study(text.replace("planner = { steps = 1 }", "planner = { eta = 2.0 }"), "x.toml", reg)
    assert [r.planner.table() for r in study.runs] == [
        {"name": "straight-line", "steps": 50},
        {"name": "nf1", "eta": 2.0},
    ]


def test_component_builds_from_params(reg: Registry) -> None:
    run = parse_study(GOOD, "x.toml", reg).runs[0]
    planner = run.component("planner", reg)
    assert isinstance(planner, NF1Config) and planner.eta == 1.0
    line = RunSpec.model_validate({**run.model_dump(), "planner": None})
    with pytest.raises(ValueError, match="no planner"):
        line.component("planner", reg)


def test_load_study_reads_a_file(reg: Registry, tmp_path) -> None:
    path = tmp_path / "planner.toml"
    path.write_text(GOOD)
    study = load_study(path, reg)
    assert study.path == path and len(study.runs) == 6


# ---------------------------------------------------------------------------- errors


def test_bad_value_in_a_run(reg: Registry) -> None:
    text = BASE + toml("""
        [[runs]]
        planner = { name = "nf1" }
        [[runs]]
        label = "x"
        planner = { name = "nf1", eta = -5 }
        """)
    assert errors(text, reg) == ["studies/x.toml:9: runs.1.planner.eta: Input should be greater than 0 (got -5)"]


def test_unknown_keys(reg: Registry) -> None:
    text = toml("""
        name = "s"
        colour = "red"
        [defaults]
        body = { name = "arm" }
        task = { name = "reach" }
        [[runs]]
        lable = "typo"
        evaluation = { n = 5, recrod = 1 }
        """)
    assert errors(text, reg) == [
        "studies/x.toml:2: colour: Extra inputs are not permitted; allowed keys: name, description, seed, "
        "executor, defaults, runs, sweep, reference, baselines, device, ensemble_seeds, tune (got 'red')",
        # the closest match first, then the table's other keys in their order
        "studies/x.toml:7: runs.0.lable: Extra inputs are not permitted; allowed keys: label, seed, body, task, "
        "planner, architecture, training, trainer, rollout, evaluation, probes, probe_nulls, recipe (got 'typo')",
        "studies/x.toml:8: runs.0.evaluation.recrod: Extra inputs are not permitted; allowed keys: record, n, "
        "subset, lesion, stream, budget_factor, budget_margin, strict, chain (got 1)",
    ]


def test_unknown_component(reg: Registry) -> None:
    text = BASE + toml("""
        [[runs]]
        planner = { name = "nf2" }
        """)
    assert errors(text, reg) == [
        "studies/x.toml:6: runs.0.planner.name: unknown planner 'nf2' (known: nf1, straight-line) (got 'nf2')"
    ]


def test_bad_component_params_and_missing_fields(reg: Registry) -> None:
    text = toml("""
        name = "s"
        [[runs]]
        task = { name = "reach", targets = "many" }

        [runs.body]
        name = "arm"
        length = 0
        [[runs]]
        body = { length = 2.0 }
        """)
    assert errors(text, reg) == [
        "studies/x.toml:3: runs.0.task.targets: Input should be a valid integer, "
        "unable to parse string as an integer (got 'many')",
        "studies/x.toml:7: runs.0.body.length: Input should be greater than 0 (got 0)",
        "studies/x.toml:8: runs.1.task: Field required",
        "studies/x.toml:9: runs.1.body.name: Field required",
    ]


def test_error_via_defaults_points_at_defaults(reg: Registry) -> None:
    text = toml("""
        name = "s"
        [defaults]
        body = { name = "arm", length = -1 }
        task = { name = "reach" }
        evaluation.n = 0
        [[runs]]
        label = "a"
        [[runs]]
        label = "b"
        evaluation = { n = 10 }
        """)
    # both runs inherit body.length, reported once; run b overrides evaluation.n
    assert errors(text, reg) == [
        "studies/x.toml:3: defaults.body.length: Input should be greater than 0 (got -1)",
        "studies/x.toml:5: defaults.evaluation.n: Input should be greater than 0 (got 0)",
    ]


def test_error_via_sweep_points_at_sweep_key(reg: Registry) -> None:
    text = BASE + toml("""
        [[runs]]
        planner = { name = "nf1" }
        [[runs]]
        planner = { name = "straight-line" }
        [sweep]
        seed = [0, 1]
        "planner.eta" = [1.0, -2.0]
        """)
    assert errors(text, reg) == [
        "studies/x.toml:11: sweep.planner.eta: Input should be greater than 0 (got -2.0)",
        "studies/x.toml:11: sweep.planner.eta: Extra inputs are not permitted; allowed keys: name, steps (got 1.0)",
        "studies/x.toml:11: sweep.planner.eta: Extra inputs are not permitted; allowed keys: name, steps (got -2.0)",
    ]


def test_sweep_values_must_be_nonempty_lists(reg: Registry) -> None:
    text = BASE + toml("""
        [sweep]
        seed = 3
        "evaluation.n" = []
        body.name.x = ["a"]
        """)
    assert errors(text, reg) == [
        "studies/x.toml:6: sweep.seed: Input should be a valid list (got 3)",
        "studies/x.toml:7: sweep.evaluation.n: List should have at least 1 item after validation, not 0",
        "studies/x.toml:8: sweep.body.name.x: cannot set a key inside a value that is not a table",
    ]


def test_top_level_errors(reg: Registry) -> None:
    text = toml("""
        name = "has space"
        seed = -1
        [executor]
        name = "dask"
        """)
    assert errors(text, reg) == [
        "studies/x.toml:1: name: a study name is 1 to 100 letters, digits, '_', '.' or '-', not starting "
        "with '.' or '-' (it names a folder under --artifacts) (got 'has space')",
        # no runs and no [defaults]: the one run of defaults lacks its components
        "studies/x.toml:1: defaults.body: Field required",
        "studies/x.toml:1: defaults.task: Field required",
        "studies/x.toml:2: seed: Input should be greater than or equal to 0 (got -1)",
        "studies/x.toml:4: executor.name: unknown executor 'dask' (known: local) (got 'dask')",
    ]


def test_syntax_error(reg: Registry) -> None:
    text = 'name = "s"\n[defaults]\nbody = { name = "arm"\n'
    [message] = errors(text, reg)
    assert message.startswith("studies/x.toml:3: syntax: ")
    assert "(at line 3, column" in message


def test_missing_file(reg: Registry, tmp_path) -> None:
    path = tmp_path / "nope.toml"
    with pytest.raises(StudyError) as info:
        load_study(path, reg)
    assert info.value.messages == [f"{path}: file not found"]


def test_duplicate_runs_name_both(reg: Registry) -> None:
    text = BASE + toml("""
        [[runs]]
        label = "a"
        [[runs]]
        label = "b"
        seed = 1
        [sweep]
        seed = [0, 1]
        """)
    # the sweep overrides run b's seed, so both runs expand to the same two configs
    messages = errors(text, reg)
    assert len(messages) == 2
    assert messages[0].startswith(
        "studies/x.toml:7: runs.1: duplicate run: runs.1 (seed=0) has the same resolved config as runs.0 (seed=0) (key "
    )


def test_multiple_errors_are_all_reported(reg: Registry) -> None:
    text = toml("""
        name = "s"
        extra = true
        [defaults]
        body = { name = "arm" }
        task = { name = "reach" }
        [[runs]]
        seed = -3
        [[runs]]
        planner = { name = "nf1", eta = 0 }
        evaluation = { n = 1.5 }
        """)
    assert errors(text, reg) == [
        "studies/x.toml:2: extra: Extra inputs are not permitted; allowed keys: executor, name, description, seed, "
        "defaults, runs, sweep, reference, baselines, device, ensemble_seeds, tune (got true)",
        "studies/x.toml:7: runs.0.seed: Input should be greater than or equal to 0 (got -3)",
        "studies/x.toml:9: runs.1.planner.eta: Input should be greater than 0 (got 0)",
        "studies/x.toml:10: runs.1.evaluation.n: Input should be a valid integer (got 1.5)",
    ]


# --------------------------------------------------------------------------- locator

LOCATOR = toml('''
    # a comment
    name = "x"   # trailing
    [defaults]
    body = { name = "arm", geom = { length = 2, width = 1 } }
    task.name = "reach"
    "quoted.key" = 1
    'literal' = 2
    doc = """
    [not_a_header]
    fake = 1
    """
    list = [
      [1, 2],
      { a = 1 },
    ]
    [[runs]]
    label = "a"
    [runs.planner]
    eta = 1
    [[runs]]
    label = "b"
    [[runs.probes]]
    name = "p"
    [[runs.probes]]
    name = "q"
    [ sweep ]
    "planner.eta" = [1, 2]
    ''')


@pytest.mark.parametrize(
    "path, line",
    [
        ("name", 2),
        ("defaults", 3),
        ("defaults.body", 4),
        ("defaults.body.geom.width", 4),
        ("defaults.task.name", 5),
        (("defaults", "quoted.key"), 6),
        ("defaults.literal", 7),
        ("defaults.doc", 8),
        ("not_a_header", 1),
        ("defaults.list.0", 13),
        ("defaults.list.1.a", 14),
        ("runs.0", 16),
        ("runs.0.label", 17),
        ("runs.0.planner.eta", 19),
        ("runs.0.planner.missing", 18),
        (("runs", 1, "label"), 21),
        ("runs.1.probes.0.name", 23),
        ("runs.1.probes.1", 24),
        ("runs.1.probes.1.name", 25),
        ("runs.2", 16),
        (("sweep", "planner.eta"), 27),
        ("sweep.planner.eta", 26),
        ("nothing.here", 1),
    ],
)
def test_locate_line(path, line) -> None:
    assert locate_line(LOCATOR, path) == line


def test_locate_line_survives_garbage() -> None:
    text = "= 1\n[ = ]\nkey = [ = ]\nok = 1\n"
    assert locate_line(text, "ok") == 4
