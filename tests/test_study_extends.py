"""Study files that extend another (``extends = "PATH"``): what they inherit, how their
``[defaults]`` and ``[[runs]]`` compose over the base's, ``runs_only``, errors named in
the file that writes the value, and one located line for an extension that cannot be
read (missing, not a string, not TOML, a cycle)."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest
from pydantic import Field
from typer.testing import CliRunner

from callosum.framework.components import Component, ComponentConfig
from callosum.framework.plugins import Registry
from callosum.framework.study import StudyError, load_study


class ArmConfig(ComponentConfig):
    length: float = Field(1.0, gt=0)


class ReachConfig(ComponentConfig):
    targets: int = 4


class NF1Config(ComponentConfig):
    eta: float = Field(1.0, gt=0)
    resolution: int = 32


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


BASE = """
    # the base study
    name = "base"
    description = "the base"
    seed = 3
    [executor]
    name = "local"
    workers = 2
    [defaults]
    body = { name = "arm", length = 2.0 }
    task = { name = "reach" }
    planner = { name = "nf1", eta = 0.5 }
    evaluation = { n = 100, record = 0 }
    [[runs]]
    label = "nf1"
    [[runs]]
    label = "line"
    planner = { name = "straight-line" }
    [[runs]]
    label = "nf1 fine"
    planner = { resolution = 64 }
    [sweep]
    "evaluation.n" = [100, 200]
    [reference."nf1"]
    reached = 0.99
    """


def write(folder: Path, name: str, text: str) -> Path:
    path = folder / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(textwrap.dedent(text).lstrip("\n"))
    return path


def flat(study) -> list[tuple[str | None, int, str]]:
    return [(r.label, r.evaluation.n, r.key) for r in study.runs]


def refused(path: Path, reg: Registry) -> list[str]:
    with pytest.raises(StudyError) as info:
        load_study(path, reg)
    return info.value.messages


# ------------------------------------------------------------------ what is inherited


def test_an_extension_with_only_a_name_has_the_base_runs_and_settings(tmp_path, reg):
    base = load_study(write(tmp_path, "tables/base.toml", BASE), reg)
    child = load_study(write(tmp_path, "searches/child.toml", 'name = "child"\nextends = "../tables/base.toml"\n'), reg)
    assert child.name == "child" and child.path == tmp_path / "searches/child.toml"
    assert (child.description, child.executor, child.reference) == (base.description, base.executor, base.reference)
    assert flat(child) == flat(base) and len(child.runs) == 6  # the sweep too
    assert {r.seed for r in child.runs} == {3}


def test_top_level_keys_replace_the_bases_whole(tmp_path, reg):
    write(tmp_path, "base.toml", BASE)
    child = load_study(
        write(
            tmp_path,
            "child.toml",
            """
            name = "child"
            extends = "base.toml"
            description = "mine"
            seed = 5
            sweep = {}
            [executor]
            name = "local"
            """,
        ),
        reg,
    )
    assert child.description == "mine" and child.executor.params == {"workers": 1}  # not merged: replaced
    assert [(r.label, r.seed, r.evaluation.n) for r in child.runs] == [
        ("nf1", 5, 100),
        ("line", 5, 100),
        ("nf1 fine", 5, 100),
    ]


def test_defaults_merge_key_by_key_and_a_renamed_component_replaces_the_table(tmp_path, reg):
    write(tmp_path, "base.toml", BASE)
    path = write(
        tmp_path,
        "child.toml",
        """
        name = "child"
        extends = "base.toml"
        sweep = {}
        [defaults]
        body = { length = 3.0 }
        evaluation = { n = 50 }
        """,
    )
    runs = {r.label: r for r in load_study(path, reg).runs}
    assert runs["nf1"].body.params == {"length": 3.0} and runs["nf1"].evaluation.n == 50
    assert runs["nf1"].evaluation.record == 0 and runs["nf1"].planner.params["eta"] == 0.5  # the rest is the base's
    assert runs["nf1 fine"].planner.params == {"eta": 0.5, "resolution": 64}
    renamed = write(
        tmp_path, "renamed.toml", 'name = "r"\nextends = "base.toml"\n[defaults]\nbody = { name = "arm" }\n'
    )
    assert {r.body.params["length"] for r in load_study(renamed, reg).runs} == {2.0}  # the same name: merged
    other = write(
        tmp_path,
        "other.toml",
        'name = "o"\nextends = "base.toml"\nruns_only = ["nf1"]\n[defaults]\nplanner = { name = "straight-line" }\n',
    )
    planners = {r.planner.name: r.planner.params for r in load_study(other, reg).runs}
    assert planners == {"straight-line": {"steps": 50}}  # no eta carried over


def test_runs_override_the_base_runs_of_their_label_in_place_or_are_added(tmp_path, reg):
    write(tmp_path, "base.toml", BASE)
    path = write(
        tmp_path,
        "child.toml",
        """
        name = "child"
        extends = "base.toml"
        sweep = {}
        [[runs]]
        label = "new"
        planner = { name = "straight-line", steps = 9 }
        [[runs]]
        label = "line"
        planner = { steps = 7 }
        evaluation = { record = 2 }
        """,
    )
    runs = load_study(path, reg).runs
    assert [r.label for r in runs] == ["nf1", "line", "nf1 fine", "new"]
    assert runs[1].planner.params == {"steps": 7} and (runs[1].evaluation.n, runs[1].evaluation.record) == (100, 2)
    assert runs[3].planner.params == {"steps": 9} and runs[3].body.params == {"length": 2.0}  # over the defaults


def test_runs_only_keeps_the_named_base_runs_and_those_overridden_in_the_bases_order(tmp_path, reg):
    write(tmp_path, "base.toml", BASE)
    path = write(
        tmp_path,
        "child.toml",
        """
        name = "child"
        extends = "base.toml"
        runs_only = ["nf1 fine"]
        sweep = {}
        [[runs]]
        label = "added"
        [[runs]]
        label = "nf1"
        evaluation = { n = 7 }
        """,
    )
    assert [(r.label, r.evaluation.n) for r in load_study(path, reg).runs] == [
        ("nf1", 7),
        ("nf1 fine", 100),
        ("added", 100),
    ]
    none = write(
        tmp_path, "none.toml", 'name = "n"\nextends = "base.toml"\nruns_only = []\nsweep = {}\n[[runs]]\nlabel = "x"\n'
    )
    assert [r.label for r in load_study(none, reg).runs] == ["x"]


def test_a_chain_of_extensions_each_relative_to_its_own_file(tmp_path, reg):
    write(tmp_path, "a/base.toml", BASE)
    write(tmp_path, "b/middle.toml", 'extends = "../a/base.toml"\nruns_only = ["line"]\n[defaults]\nseed = 1\n')
    top = write(tmp_path, "c/d/top.toml", 'name = "top"\nextends = "../../b/middle.toml"\nsweep = {}\n')
    study = load_study(top, reg)
    assert [(r.label, r.seed) for r in study.runs] == [("line", 1)]  # the middle file needs no name of its own


def test_runs_of_one_label_are_each_overridden_and_a_base_without_runs_takes_the_files(tmp_path, reg):
    write(
        tmp_path,
        "template.toml",
        '[defaults]\nbody = { name = "arm" }\ntask = { name = "reach" }\nplanner = { name = "nf1" }\n',
    )
    twice = '[[runs]]\nlabel = "a"\nseed = 1\n[[runs]]\nlabel = "a"\nseed = 2\n'
    base = write(tmp_path, "base.toml", 'name = "b"\nextends = "template.toml"\n' + twice)
    assert [(r.label, r.seed) for r in load_study(base, reg).runs] == [("a", 1), ("a", 2)]
    child = write(
        tmp_path, "child.toml", 'name = "c"\nextends = "base.toml"\n[[runs]]\nlabel = "a"\nplanner = { eta = 2.0 }\n'
    )
    assert [(r.seed, r.planner.params["eta"]) for r in load_study(child, reg).runs] == [(1, 2.0), (2, 2.0)]


def test_an_override_from_the_command_line_applies_to_inherited_runs(tmp_path, reg):
    write(tmp_path, "base.toml", BASE)
    path = write(tmp_path, "child.toml", 'name = "c"\nextends = "base.toml"\nsweep = {}\n')
    assert {r.evaluation.n for r in load_study(path, reg, overrides=["evaluation.n=9"]).runs} == {9}


@pytest.mark.parametrize(
    "search, table, labels",
    [
        ("table2_visual", "table2", ["visual target (Fig. 14)"]),
        ("table2_dual_task", "table2", ["dual task (visual target) (Fig. 17)", "dual task (self-touching) (Fig. 17)"]),
        ("table1_p2p", "table1", ["posture-to-posture"]),
    ],
)
def test_a_search_runs_its_table_recipe_on_the_tune_stream(search, table, labels):
    """A real search (studies/searches/) that extends a table trains that table's runs as
    they stand: its runs' keys are the table's runs' with only the search's seeds and
    tune-stream evaluation set over them, so a trial that keeps a value keeps the recipe."""
    root = Path(__file__).resolve().parent.parent / "studies"
    found = load_study(root / "searches" / f"{search}.toml")
    assert [r.label for r in found.runs if r.label not in labels] == []
    for seed in sorted({r.seed for r in found.runs}):
        sets = [f"seed={seed}", "evaluation.n=10000", "evaluation.record=0", 'evaluation.stream="tune"']
        base = {r.label: r.key for r in load_study(root / "tables" / f"{table}.toml", overrides=sets).runs}
        mine = {r.label: r.key for r in found.runs if r.seed == seed}
        assert mine == {label: base[label] for label in labels}, seed


# ------------------------------------------------------------------ errors


def test_errors_are_named_in_the_file_that_writes_the_value(tmp_path, reg):
    write(tmp_path, "tables/base.toml", BASE.replace("eta = 0.5", "eta = -1.0"))
    path = write(
        tmp_path,
        "searches/child.toml",
        """
        name = "child"
        extends = "../tables/base.toml"
        sweep = {}
        [[runs]]
        label = "line"
        planner = { steps = 0 }
        """,
    )
    assert refused(path, reg) == [
        f"{tmp_path}/searches/child.toml:6: runs.0.planner.steps: Input should be greater than 0 (got 0)",
        f"{tmp_path}/tables/base.toml:11: defaults.planner.eta: Input should be greater than 0 (got -1.0)",
    ]


@pytest.mark.parametrize(
    "extends, files, needle",
    [
        ('"nowhere.toml"', {}, "extends: no study file {d}/nowhere.toml"),
        ("5", {}, "extends: expected the path of the study file this one extends, relative to this file (got 5)"),
        ('""', {}, "extends: expected the path of the study file this one extends"),
        ('"bad.toml"', {"bad.toml": 'name = "b"\n[x\n'}, "extends: {d}/bad.toml is not valid TOML: "),
        ('"."', {}, "extends: cannot read {d}: "),
        ('"child.toml"', {}, "extends: a cycle: {d}/child.toml -> {d}/child.toml"),
    ],
)
def test_an_extension_that_cannot_be_read_is_one_located_line(tmp_path, reg, extends, files, needle):
    for name, text in files.items():
        write(tmp_path, name, text)
    path = write(tmp_path, "child.toml", f'name = "c"\n\nextends = {extends}\n[defaults]\nbody = 3\n')
    (line,) = refused(path, reg)  # only that line: not the problems a missing base would cause
    assert line.startswith(f"{tmp_path}/child.toml:3: ") and needle.format(d=tmp_path) in line, line


def test_a_cycle_is_named_at_the_file_that_closes_it(tmp_path, reg):
    write(tmp_path, "a.toml", 'name = "a"\nextends = "b.toml"\n')
    write(tmp_path, "b.toml", '# b\nextends = "a.toml"\n')
    assert refused(tmp_path / "a.toml", reg) == [
        f"{tmp_path}/b.toml:2: extends: a cycle: {tmp_path}/a.toml -> {tmp_path}/b.toml -> {tmp_path}/a.toml"
    ]


def test_runs_only_names_labels_of_the_base(tmp_path, reg):
    write(tmp_path, "base.toml", BASE)
    path = write(tmp_path, "child.toml", 'name = "c"\nextends = "base.toml"\nruns_only = ["line", "nf1 fin"]\n')
    assert refused(path, reg) == [
        f"{tmp_path}/child.toml:3: runs_only.1: {tmp_path}/base.toml has no run of this label "
        "(did you mean 'nf1 fine', 'nf1'?) (got 'nf1 fin')"
    ]
    bad = write(tmp_path, "bad.toml", 'name = "c"\nextends = "base.toml"\nruns_only = "line"\n')
    assert refused(bad, reg) == [
        f"{tmp_path}/bad.toml:3: runs_only: expected a list of labels of {tmp_path}/base.toml's runs (got 'line')"
    ]
    alone = write(tmp_path, "alone.toml", 'runs_only = ["nf1"]\n' + BASE)
    assert refused(alone, reg) == [
        f"{tmp_path}/alone.toml:1: runs_only: picks runs of the study that 'extends' names, and this file extends none"
    ]


def test_an_extending_study_needs_its_own_name_and_a_misspelt_extends_is_pointed_at(tmp_path, reg):
    write(tmp_path, "base.toml", BASE)
    nameless = write(tmp_path, "nameless.toml", '\nextends = "base.toml"\n')
    assert refused(nameless, reg) == [f"{tmp_path}/nameless.toml:1: name: Field required"]
    typo = write(tmp_path, "typo.toml", 'name = "t"\nextend = "base.toml"\n')
    (line,) = [m for m in refused(typo, reg) if "extend:" in m]
    assert "typo.toml:2: extend: Extra inputs are not permitted; allowed keys: extends, " in line


def test_validate_prints_one_line_and_exits_2(tmp_path, monkeypatch):
    from callosum.framework.cli import app

    monkeypatch.chdir(tmp_path)
    write(tmp_path, "s.toml", 'name = "s"\nextends = "../missing.toml"\n')
    out = CliRunner().invoke(app, ["validate", "s.toml"])
    assert out.exit_code == 2 and out.output.strip().splitlines() == [
        "s.toml:2: extends: no study file ../missing.toml"
    ], out.output
