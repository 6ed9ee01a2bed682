"""Task ``dual`` (§4.4): visual-target and self-touching trials, alternating, one network."""

from __future__ import annotations

from typing import Any, Mapping, TYPE_CHECKING

import numpy as np

from callosum.api import Component, ComponentConfig, hookimpl
from callosum.plugins.tasks.codes import posture_and_code
from callosum.plugins.tasks.problems import require_arrays
from callosum.plugins.tasks.self_touching import SelfTouching, SelfTouchingConfig
from callosum.plugins.tasks.visual_target import VisualTarget, VisualTargetConfig

if TYPE_CHECKING:
    from callosum.api import Body


class DualConfig(ComponentConfig):
    visual: VisualTargetConfig = VisualTargetConfig()
    touch: SelfTouchingConfig = SelfTouchingConfig()


class Dual:
    """Input: q (4) + visual-target code (32) + somatotopic code (16); the inactive
    task's units are 0. Even-numbered problems are visual-target trials, odd ones
    self-touching (``target_pos`` is NaN on visual rows, ``target_mask`` all False on
    touch rows), so any slice of a problem set mixes the two tasks evenly.
    """

    problem_keys = ("start", "targets", "target_mask", "target_pos")

    def __init__(self, config: DualConfig, body: Body) -> None:
        self.config = config
        self.touch = SelfTouching(config.touch, body)  # first: it names what the body lacks
        self.visual = VisualTarget(config.visual, body)
        j = self.n_joints = body.n_joints
        nv = self.visual.n_inputs - j
        self.n_inputs = j + nv + config.touch.units
        shift = lambda units: tuple(u + nv for u in units if u >= j)  # touch code after the visual code
        self.input_sides = {
            side: self.visual.input_sides[side] + shift(self.touch.input_sides[side])
            for side in self.visual.input_sides
        }

    @property
    def subsets(self) -> dict[str, Any]:
        """The two halves, each scorable alone (``evaluation.subset``)."""
        return {"visual": lambda p: ~self.is_touch(p), "touch": self.is_touch}

    @staticmethod
    def is_touch(problems: Mapping[str, np.ndarray]) -> np.ndarray:
        return np.isfinite(problems["target_pos"])

    def sample(self, body: Body, n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        touch = np.arange(n) % 2 == 1
        visual = self.visual.sample(body, n, rng)
        soma = self.touch.sample(body, n, rng)
        return {
            "start": np.where(touch[:, None], soma["start"], visual["start"]),
            "targets": np.where(touch[:, None, None], np.nan, visual["targets"]),
            "target_mask": visual["target_mask"] & ~touch[:, None],
            "target_pos": np.where(touch, soma["target_pos"], np.nan),
            "hold": np.zeros(n, dtype=np.int64),
        }

    def load_problems(self, arrays: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Visual-target arrays plus ``target_pos`` (NaN on visual rows)."""
        shapes = {**self.visual.shapes(), "target_pos": ()}
        problems = require_arrays(arrays, shapes, allow_nan=("targets", "target_pos"))
        problems["target_mask"] = problems["target_mask"].astype(bool)
        touch = self.is_touch(problems)
        if (problems["target_mask"][touch]).any():
            raise ValueError("a row with a finite target_pos (self-touching) must have no visual targets")
        return problems

    def goal_postures(self, body: Body, problems: Mapping[str, np.ndarray]) -> np.ndarray:
        goal = self.visual.goal_postures(body, problems)
        goal[self.is_touch(problems)] = np.nan
        return goal

    def reached(
        self, body: Body, q: np.ndarray, problems: Mapping[str, np.ndarray], strict: bool = False
    ) -> np.ndarray:
        return self._per_kind(q, problems, lambda task, qq, pp: task.reached(body, qq, pp, strict=strict), False)

    def holding(self, body: Body, q: np.ndarray, problems: Mapping[str, np.ndarray]) -> np.ndarray:
        """Visual rows: the visual task's idle-arm rule; touch rows hold trivially."""
        return self._per_kind(q, problems, lambda task, qq, pp: task.holding(body, qq, pp), True, touch_rule=False)

    def _per_kind(
        self, q: np.ndarray, problems: Mapping[str, np.ndarray], rule: Any, fill: bool, touch_rule: bool = True
    ) -> np.ndarray:
        """``rule(task, q, problems)`` on each kind's rows; rows without the rule get ``fill``."""
        touch = self.is_touch(problems)
        out = np.full(q.shape[:-1], fill, dtype=bool)
        if touch_rule and touch.any():
            out[touch] = rule(self.touch, q[touch], _rows(problems, touch))
        if (~touch).any():
            out[~touch] = rule(self.visual, q[~touch], _rows(problems, ~touch))
        return out

    def withheld(self, problems: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """No target of either task yet: all target units 0."""
        return self.touch.withheld(self.visual.withheld(problems))

    def encode(self, body: Body, q: np.ndarray, problems: Mapping[str, np.ndarray]) -> np.ndarray:
        visual = self.visual.target_code(body, problems["targets"], problems["target_mask"])
        soma = np.nan_to_num(self.touch.target_code(problems["target_pos"]))
        return posture_and_code(q, np.concatenate([visual, soma], -1), body)


def _rows(problems: Mapping[str, np.ndarray], rows: np.ndarray) -> dict[str, np.ndarray]:
    return {k: v[rows] for k, v in problems.items()}


@hookimpl
def callosum_tasks() -> list[Component]:
    return [
        Component(
            name="dual",
            factory=Dual,
            config=DualConfig,
            summary="Alternating visual-target and self-touching trials; 4 + 32 + 16 inputs.",
        )
    ]
