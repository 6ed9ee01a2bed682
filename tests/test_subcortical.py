"""``segregated-subcortical``: the fully segregated net plus a narrow thalamic route;
its wiring, the segregation it keeps, the route's delay, and what each lesion cuts."""

from __future__ import annotations

import pytest
import torch

from callosum.framework.study import parse_study
from callosum.plugins.architectures.subcortical import COMMISSURE, SUBCORTICAL_IN
from helpers import build


@pytest.fixture(scope="module")
def visual():
    return build("task", "visual-target", {"targets": "one-or-two"})


def net(task, **params):
    torch.manual_seed(0)
    return build("architecture", "segregated-subcortical", params).build(task.n_inputs, 4, task, 1.0)


@pytest.mark.parametrize("k, delay", [(2, 0), (4, 0), (8, 2)])
def test_blocks_layers_and_parameters(visual, k, delay):
    model = net(visual, k=k, delay=delay)
    route = ["thalamus", *(f"relay{i}" for i in range(1, delay + 1))]
    expected = {
        "input_left->left",
        "input_right->right",
        "left->left",
        "right->right",
        *COMMISSURE,
        *SUBCORTICAL_IN,
        "left->out_left",
        "right->out_right",
        *(f"{a}->{b}" for a, b in zip(route[:-1], route[1:])),
        f"{route[-1]}->left",
        f"{route[-1]}->right",
    }
    assert set(model.blocks) == expected
    fig16 = build("architecture", "fully-segregated").build(visual.n_inputs, 4, visual, 1.0)
    # into the thalamus from both hemispheres and back out to both, its bias, each relay
    extra = 4 * 16 * k + k + delay * (k * k + k)
    assert model.n_parameters() == fig16.n_parameters() + extra
    x = torch.rand(6, 3, visual.n_inputs)
    out, hs = model.run(x, model.initial_state(3))
    _, _, hidden = model.step(x[0], model.initial_state(3))
    assert list(hidden) == ["left", "right", *route] and hidden["thalamus"].shape == (3, k)
    h = model.initial_state(3)
    for t in range(6):
        o, h, _ = model.step(x[t], h)
    torch.testing.assert_close(o, out[-1])
    # the route has no input of its own and drives no arm
    assert not any(b.startswith("input") and b.endswith(tuple(route)) for b in model.blocks)
    assert not any(b.startswith(tuple(route)) and "out" in b for b in model.blocks)


def _first_crossing(model, visual, source: str, arm: slice, steps: int = 10) -> int | None:
    """The first output step at which changing ``source``'s inputs at step 0 moves ``arm``."""
    units = list(visual.input_sides[source])
    x = torch.rand(steps, 4, visual.n_inputs)
    y = x.clone()
    y[0][:, units] += 1.0
    with torch.no_grad():
        a = model.run(x, model.initial_state(4))[0][..., arm]
        b = model.run(y, model.initial_state(4))[0][..., arm]
    moved = [t for t in range(steps) if (a[t] - b[t]).abs().max() > 0]
    return moved[0] if moved else None


@pytest.mark.parametrize("delay", [0, 1, 3])
def test_the_commissure_crosses_in_one_step_the_route_in_two_plus_its_delay(visual, delay):
    model = net(visual, k=4, delay=delay)
    left_arm, right_arm = slice(0, 2), slice(2, 4)
    assert _first_crossing(model, visual, "left", left_arm) == 0  # own side: at once
    assert _first_crossing(model, visual, "right", left_arm) == 1  # through the commissure
    for block in COMMISSURE:
        model.lesion(block)
    # commissure cut, the subcortical route intact: the other side still arrives, later
    assert _first_crossing(model, visual, "right", left_arm) == 2 + delay
    assert _first_crossing(model, visual, "left", right_arm) == 2 + delay
    for block in SUBCORTICAL_IN:
        model.lesion(block)
    # both cut: the hemispheres are fully segregated, each arm sees only its own inputs
    assert _first_crossing(model, visual, "right", left_arm) is None
    assert _first_crossing(model, visual, "left", right_arm) is None
    assert _first_crossing(model, visual, "left", left_arm) == 0


def test_cutting_the_route_alone_leaves_the_commissure(visual):
    model = net(visual, k=2)
    for block in SUBCORTICAL_IN:
        model.lesion(block)
    assert _first_crossing(model, visual, "right", slice(0, 2)) == 1


def test_without_a_commissure_the_route_is_the_only_crossing(visual):
    model = net(visual, k=4, commissure=False)
    assert not set(COMMISSURE) & set(model.blocks) and set(SUBCORTICAL_IN) <= set(model.blocks)
    assert _first_crossing(model, visual, "right", slice(0, 2)) == 2
    for block in SUBCORTICAL_IN:
        model.lesion(block)
    assert _first_crossing(model, visual, "right", slice(0, 2)) is None


def test_each_side_drives_only_its_own_arm(visual):
    model = net(visual, k=4)
    x = torch.rand(5, 4, visual.n_inputs)
    out, _ = model.run(x, model.initial_state(4))
    model.zero_grad()
    out[..., :2].sum().backward()
    assert model.blocks["right->out_right"].weight.grad.abs().sum() == 0
    assert model.blocks["left->out_left"].weight.grad.abs().sum() > 0
    assert model.blocks["thalamus->left"].weight.grad.abs().sum() > 0  # the route learns from the error


def test_the_study_lesions_name_real_blocks():
    text = """
name = "s"
[defaults]
body = { name = "two-arm-planar" }
task = { name = "visual-target", targets = "one-or-two" }
planner = { name = "nf1" }
[[runs]]
architecture = { name = "segregated-subcortical", k = 2, delay = 1 }
evaluation = { lesion = ["left->right", "right->left", "left->thalamus", "right->thalamus"] }
"""
    study = parse_study(text, "s.toml")
    assert study.runs[0].training.sequence is not None  # recurrent: trained through time
    with pytest.raises(Exception, match="has no block 'thalamus->left'"):
        parse_study(text.replace('"right->thalamus"', '"thalamus->left"'), "s.toml")
