"""A row cut in parts (a study's ``ensemble_seeds``, issue 31): each part trains as one
ensemble under its own lock, so two workers can share one row; the runner hands out
every row's first part before any row's second; and a seed's metrics are the same, bit
for bit, in a part as in the whole row."""

from __future__ import annotations

import pytest

from callosum.framework.learn.ensemble_runs import ensemble_key, equal_parts, seed_rows
from callosum.framework.runner import RunQueue, trainings_first
from callosum.framework.study import StudyError, parse_study
from helpers import ROW

STUDY = """
name = "parts"
ensemble_seeds = 2
[defaults]
body = { name = "two-arm-planar" }
task = { name = "posture-to-posture" }
planner = { name = "nf1" }
[[runs]]
label = "a"
architecture = { name = "feedforward" }
[[runs]]
label = "a, lesioned"
architecture = { name = "feedforward" }
evaluation = { lesion = ["h1->out"] }
[[runs]]
label = "b"
architecture = { name = "feedforward" }
training = { epochs = 2 }
[[runs]]
label = "planner"
[sweep]
seed = [0, 1, 2, 3]
"""


@pytest.mark.parametrize(
    "n, most, sizes",
    [
        (6, 3, [3, 3]),
        (6, 4, [3, 3]),
        (6, 2, [2, 2, 2]),
        (5, 2, [1, 2, 2]),
        (7, 3, [2, 2, 3]),
        (6, None, [6]),
        (2, 6, [2]),
    ],
)
def test_a_row_is_cut_in_order_into_the_fewest_near_equal_parts(n, most, sizes):
    parts = equal_parts(tuple(range(n)), most)  # type: ignore[arg-type]
    assert [len(p) for p in parts] == sizes
    assert [i for p in parts for i in p] == list(range(n))


def _seeds(study, rows):
    return {(s.label, s.seed): [r.seed for r in rows[s.key]] for s in study.runs if s.key in rows}


def test_a_studys_rows_are_cut_into_parts_of_at_most_ensemble_seeds():
    study = parse_study(STUDY, "parts.toml")
    assert study.ensemble_seeds == 2
    rows = seed_rows(study.runs, study.ensemble_seeds)
    got = _seeds(study, rows)
    assert got[("a", 0)] == got[("a", 1)] == [0, 1] and got[("a", 2)] == got[("a", 3)] == [2, 3]
    assert got[("a, lesioned", 2)] == [2, 3]  # a lesion waits on its seed's part
    assert got[("b", 3)] == [2, 3] and ("planner", 0) not in got
    whole = _seeds(study, seed_rows(study.runs))
    assert whole[("a", 2)] == [0, 1, 2, 3]
    key = {s.seed: ensemble_key(rows[s.key]) for s in study.runs if s.label == "a"}
    assert key[0] == key[1] != key[2] == key[3]  # each part its own lock
    assert ensemble_key(seed_rows(study.runs)[study.runs[0].key]) not in key.values()
    one = seed_rows(study.runs, 1)
    assert all(len(one[s.key]) == 1 for s in study.runs if s.architecture is not None)
    assert len({ensemble_key(one[s.key]) for s in study.runs if s.label == "a"}) == 4


def test_every_rows_first_part_is_handed_out_before_any_rows_second():
    """Two workers: a's first part and b's first part train side by side (a's second
    would wait on a's teacher set), then the second parts, then the planner runs, then
    the runs waiting on trained networks."""
    study = parse_study(STUDY, "parts.toml")
    rows = seed_rows(study.runs, study.ensemble_seeds)
    order = [(s.label, s.seed) for s in trainings_first(study.runs, rows)]
    assert order[:4] == [("a", 0), ("b", 0), ("a", 2), ("b", 2)]
    assert order[4:8] == [("planner", seed) for seed in range(4)]
    assert sorted(order[8:]) == sorted(set((s.label, s.seed) for s in study.runs) - set(order[:8]))
    queue = RunQueue(study.runs, rows)
    first = queue.take()
    assert first is not None and (first.label, first.seed) == ("a", 0)
    queue.started(first)
    nxt = [queue.take() for _ in range(3)]
    assert [(s.label, s.seed) for s in nxt if s is not None] == [("b", 0), ("a", 2), ("b", 2)]  # a's other part is free
    alone = [(s.label, s.seed) for s in trainings_first(study.runs, seed_rows(study.runs, 1))]
    assert alone[:8] == [(label, seed) for seed in range(4) for label in "ab"]  # each seed its own part
    whole = [(s.label, s.seed) for s in trainings_first(study.runs, seed_rows(study.runs))]
    assert whole[:2] == [("a", 0), ("b", 0)] and whole[2:6] == [("planner", seed) for seed in range(4)]


@pytest.mark.parametrize("value, said", [("0", "greater than or equal to 1"), ('"2"', "valid integer")])
def test_an_impossible_ensemble_size_is_one_line_naming_the_field(value, said):
    with pytest.raises(StudyError) as caught:
        parse_study(STUDY.replace("ensemble_seeds = 2", f"ensemble_seeds = {value}"), "parts.toml")
    (line,) = str(caught.value).splitlines()
    assert line.startswith("parts.toml:3: ensemble_seeds:") and said in line


def test_a_seed_trained_in_a_part_is_the_seed_trained_in_the_whole_row(tmp_path, monkeypatch):
    """Through the runner, three seeds with a relabelling round: the whole row trains as
    one ensemble; cut at most 2 a row it trains as seed 0 alone and seeds 1–2 together;
    every metric of every seed is the same, bit for bit."""
    import callosum.framework.learn.ensemble as ensemble
    from callosum.framework.store.results import metrics
    from callosum.framework.study import load_study

    relabel = "average = 0.9, relabel = { rounds = 1, problems = 50, epochs = 1 }"
    text = (
        ROW.replace('name = "row"', 'name = "whole"').replace("average = 0.9", relabel).replace("[0, 1]", "[0, 1, 2]")
    )
    (tmp_path / "whole.toml").write_text(text)
    (tmp_path / "cut.toml").write_text(text.replace('name = "whole"', 'name = "cut"\nensemble_seeds = 2'))
    calls: list[list[int]] = []
    real = ensemble.train_pairs_ensemble
    monkeypatch.setattr(ensemble, "train_pairs_ensemble", lambda *a, **k: calls.append(list(a[3])) or real(*a, **k))
    url = f"sqlite:///{tmp_path / 'results.db'}"
    from callosum.framework.runner import run_study
    from callosum.framework.seeds import training_seed

    for name in ("whole", "cut"):
        monkeypatch.setenv("CALLOSUM_CACHE", str(tmp_path / f"cache-{name}"))  # each trains anew
        assert run_study(load_study(tmp_path / f"{name}.toml"), url, tmp_path / "runs")["finished"] == 3
    seed = [training_seed(s) for s in range(3)]
    assert calls == [seed, [seed[0]], seed[1:]]
    timing = ["train_seconds", "samples_per_s", "evaluation_seconds", "rollouts_per_s"]
    frames = [metrics(name, url) for name in ("whole", "cut")]
    kept = [f[~f.name.isin(timing)].set_index(["seed", "name", "step"])["value"].sort_index() for f in frames]
    assert len(kept[0]) > 60 and set(kept[0].index.get_level_values("seed")) == {0, 1, 2}
    assert kept[0].equals(kept[1])
