"""Probe nulls: the untrained and shuffled control networks, and a study's ``probe_nulls``."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from callosum.framework.cli import app
from callosum.framework.learn.trained import build_network
from callosum.framework.probes.nulls import null_network, shuffled
from callosum.framework.store import results
from callosum.framework.study import StudyError, parse_study

STUDY = """\
name = "nulls"
seed = 3

[defaults]
body = { name = "two-arm-planar" }
task = { name = "posture-to-posture" }
planner = { name = "nf1" }
architecture = { name = "feedforward" }
training = { trajectories = 150, epochs = 2, patience = 2 }
evaluation = { n = 30, record = 0 }
probes = [{ name = "lesion", blocks = ["h1->out"], fractions = [0.0, 1.0], n = 20 }]
probe_nulls = ["untrained", "shuffled"]

[[runs]]
label = "ff"
"""


def spec_of(text: str = STUDY):
    return parse_study(text, Path("nulls.toml")).runs[0]


def test_shuffled_permutes_each_block_and_keeps_the_biases():
    spec = spec_of()
    body, task = spec.component("body"), spec.component("task")
    net = build_network(spec, body, task)
    out = shuffled(net, 7)
    for name, block in net.blocks.items():
        before, after = block.weight.detach().flatten(), out.blocks[name].weight.detach().flatten()
        assert torch.equal(before.sort().values, after.sort().values)  # the same weights …
        assert not torch.equal(before, after)  # … elsewhere
    for layer, bias in net.biases.items():
        assert torch.equal(bias, out.biases[layer])
    again = shuffled(net, 7)
    assert all(torch.equal(again.blocks[n].weight, out.blocks[n].weight) for n in net.blocks)
    assert not torch.equal(shuffled(net, 8).blocks["input->h1"].weight, out.blocks["input->h1"].weight)


def test_a_constant_block_is_its_own_shuffle():
    """Known answer: permuting equal weights changes nothing."""
    spec = spec_of()
    net = build_network(spec, spec.component("body"), spec.component("task"))
    with torch.no_grad():
        for i, block in enumerate(net.blocks.values()):
            block.weight.fill_(0.1 * (i + 1))
    out = shuffled(net, 0)
    x = torch.randn(5, spec.component("task").n_inputs)
    assert torch.equal(net(x), out(x))


def test_the_untrained_null_is_the_runs_initial_network_with_its_lesions():
    text = STUDY.replace(
        '[[runs]]\nlabel = "ff"', '[[runs]]\nlabel = "ff"\nevaluation = { n = 30, lesion = ["h1->out"] }'
    )
    spec = spec_of(text)
    body, task = spec.component("body"), spec.component("task")
    initial = build_network(spec, body, task)
    trained = build_network(spec, body, task)
    with torch.no_grad():
        for block in trained.blocks.values():
            block.weight.add_(1.0)
    null = null_network("untrained", spec, body, task, trained)
    assert torch.equal(null.blocks["input->h1"].weight, initial.blocks["input->h1"].weight)
    assert not null.blocks["h1->out"].weight.any()
    with pytest.raises(ValueError, match="unknown null"):
        null_network("random", spec, body, task, trained)


def test_probe_nulls_expand_every_probe_that_can_run_one():
    probes = spec_of().probes
    assert [(p.name, p.params["null"]) for p in probes] == [
        ("lesion", None),
        ("lesion", "untrained"),
        ("lesion", "shuffled"),
    ]
    explicit = STUDY.replace("n = 20 }]", 'n = 20, null = "shuffled" }]').replace(
        'probe_nulls = ["untrained", "shuffled"]', ""
    )
    assert [p.params["null"] for p in spec_of(explicit).probes] == ["shuffled"]


def test_a_bad_null_is_a_located_error():
    with pytest.raises(StudyError, match="probe_nulls"):
        parse_study(STUDY.replace('["untrained", "shuffled"]', '["random"]'), Path("nulls.toml"))
    with pytest.raises(StudyError, match="null"):
        parse_study(
            STUDY.replace("n = 20 }]", 'n = 20, null = "random" }]').replace("probe_nulls = [", "# ["),
            Path("nulls.toml"),
        )


def test_a_study_records_each_null_as_its_own_probe_config(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "s.toml").write_text(STUDY)
    done = CliRunner().invoke(app, ["run", "s.toml"])
    assert done.exit_code == 0, done.output
    rows = results.probes("nulls", db="sqlite:///results.db")
    assert rows["probe_key"].nunique() == 3
    outcome = rows[rows["unit"] == -1].groupby("probe_key")["value"].apply(lambda v: tuple(v.round(9)))
    assert len(outcome) == 3 and outcome.nunique() == 3  # three networks, not one probed thrice
