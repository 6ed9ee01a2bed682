"""Architecture builders that name their blocks: the names match the networks they build,
a study's ``evaluation.lesion`` is checked against them without building a network, and
a builder that names none still gets its lesions checked on a built network."""

from __future__ import annotations

import pytest

from callosum.framework.components import Component
from callosum.framework.contracts import NamedBlocksBuilder
from callosum.framework.plugins import Registry, registry
from callosum.framework.study import StudyError, parse_study
from callosum.framework.testing import ContractError, check_component
from callosum.plugins.architectures.feedforward import FeedForwardBuilder, FeedForwardConfig
from helpers import two_arm

BUILTIN_ARCHITECTURES = ["feedforward", "recurrent", "partially-segregated", "fully-segregated"]
TASKS = ["posture-to-posture", "visual-target", "dual"]

STUDY = """\
name = "s"
[[runs]]
body = { name = "two-arm-planar" }
task = { name = "posture-to-posture" }
planner = { name = "nf1" }
architecture = { name = "fake" }
evaluation = { lesion = ["input->h1", "nope"] }
"""


class Unbuildable(FeedForwardBuilder):
    """Names its blocks; building a network is an error (the check must not need one)."""

    def build(self, *args: object) -> None:
        raise AssertionError("a study check built a network")

    def block_names(self) -> list[str]:
        return ["input->h1", "h1->out"]


class Unnamed:
    """A third-party style builder with ``build`` only."""

    def __init__(self, config: FeedForwardConfig) -> None:
        self.inner = FeedForwardBuilder(config)

    def build(self, *args: object) -> object:
        return self.inner.build(*args)


class Misnamed(FeedForwardBuilder):
    def block_names(self) -> list[str]:
        return list(reversed(super().block_names()))


def _with(factory: type) -> Registry:
    """The installed components plus architecture ``fake`` made by ``factory``."""
    reg = Registry(entries=dict(registry().entries))
    reg.add("architecture", Component("fake", factory, FeedForwardConfig, "a fake"), "tests")
    return reg


def _lesion_errors(reg: Registry) -> list[str]:
    with pytest.raises(StudyError) as info:
        parse_study(STUDY, "s.toml", reg)
    return info.value.messages


@pytest.mark.parametrize("task", TASKS)
@pytest.mark.parametrize("name", BUILTIN_ARCHITECTURES)
def test_builtin_block_names_are_the_built_networks_blocks(name, task):
    builder = registry().get("architecture", name).build()
    assert isinstance(builder, NamedBlocksBuilder)
    built_task = registry().get("task", task).build(None, two_arm())
    assert list(builder.block_names()) == list(builder.build(built_task.n_inputs, 4, built_task, 1.0).blocks)


def test_lesion_is_checked_against_the_declared_names_without_a_network():
    assert _lesion_errors(_with(Unbuildable)) == [
        "s.toml:7: runs.0.evaluation.lesion: architecture 'fake' has no block 'nope' "
        "(blocks: input->h1, h1->out) (got 'nope')"
    ]


def test_a_builder_without_block_names_has_a_network_built_to_check():
    assert _lesion_errors(_with(Unnamed)) == [
        "s.toml:7: runs.0.evaluation.lesion: architecture 'fake' has no block 'nope' "
        "(blocks: input->h1, input->h2, input->out, h1->h2, h1->out, h2->out) (got 'nope')"
    ]


def test_checker_reports_block_names_that_disagree_with_the_network():
    with pytest.raises(ContractError, match=r"block_names\(\) gives \['h2->out', .*the built network's blocks are"):
        check_component("architecture", Component("misnamed", Misnamed, FeedForwardConfig, "a fake"))
