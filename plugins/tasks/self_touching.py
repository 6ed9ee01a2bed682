"""Task ``self-touching`` (DESIGN §3, §5): touch a somatotopic target with the other hand."""

from __future__ import annotations

from typing import Mapping, TYPE_CHECKING, cast

import numpy as np
from pydantic import Field

from callosum.api import Component, ComponentConfig, hookimpl
from callosum.plugins.tasks.codes import broadcast_rows, place_code_1d, posture_and_code
from callosum.plugins.tasks.problems import require_arrays
from callosum.plugins.tasks.sampling import HardSamplerConfig, sample_safe_postures

if TYPE_CHECKING:
    from callosum.api import Body, TouchBody


class SelfTouchingConfig(ComponentConfig):
    sampler: HardSamplerConfig = HardSamplerConfig()
    units: int = Field(16, ge=2, description="somatotopic place-code units along the surface")
    width: float | None = Field(None, gt=0, description="tuning width (arc units); default = unit spacing")
    arc_length: float = Field(
        7.0, gt=0, description="length of the surface that targets and place code span: the body's arc_length"
    )


class SelfTouching:
    """Input: current q (n_joints) + a Gaussian place code of the target's arc position.

    Targets are uniform in arc length over the body's reachable surface s ∈ [0,
    ``arc_length``] (two-arm-planar: [0, 7]). The place code's units sit at evenly spaced
    arc positions from end to end; the units nearer the left arm (s < ``arc_length``/2)
    count as left-side inputs for segregated networks. The code is fixed before any body
    is seen, so ``arc_length`` is configured and must equal the body's; the body must
    have a touch surface (``callosum.framework.contracts.TouchBody``).
    """

    problem_keys = ("start", "target_pos")

    def __init__(self, config: SelfTouchingConfig, body: Body) -> None:
        self.config = config
        arc = config.arc_length
        if len(body.effectors) != 2:
            raise ValueError(
                f"self-touching needs a body with two arms (one touches the other's side); this one has "
                f"{len(body.effectors)} effector(s)"
            )
        self.n_joints = j = body.n_joints
        self.centres = np.linspace(0.0, arc, config.units)
        self.width = config.width or float(self.centres[1] - self.centres[0])
        self.n_inputs = j + config.units
        code = np.arange(j, self.n_inputs)
        first, second = body.effectors  # the surface runs from the first arm's hand to the second's
        self.input_sides = {
            first.name: (*first.joints, *code[self.centres < arc / 2].tolist()),
            second.name: (*second.joints, *code[self.centres >= arc / 2].tolist()),
        }

    def _surface(self, body: Body) -> float:
        """The body's surface length, checked against the configured one."""
        arc = getattr(body, "arc_length", None)
        if arc is None or not callable(getattr(body, "touching_tip", None)):
            raise ValueError("self-touching needs a body with a touch surface (arc_length, touching_tip)")
        if arc != self.config.arc_length:
            raise ValueError(
                f"the body's touch surface is {arc:g} long but the task's arc_length is "
                f"{self.config.arc_length:g}; set the task's arc_length to the body's"
            )
        return float(arc)

    def sample(self, body: Body, n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        start = sample_safe_postures(body, n, rng, self.config.sampler)
        return {"start": start, "target_pos": rng.uniform(0.0, self._surface(body), size=n)}

    def load_problems(self, arrays: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """A problems file's ``start`` (n, n_joints) degrees and ``target_pos`` (n,) arc positions."""
        problems = require_arrays(arrays, {"start": (self.n_joints,), "target_pos": ()})
        arc = self.config.arc_length
        if ((problems["target_pos"] < 0) | (problems["target_pos"] > arc)).any():
            raise ValueError(f"target_pos must lie on the surface, in [0, {arc:g}]")
        return problems

    def goal_postures(self, body: Body, problems: Mapping[str, np.ndarray]) -> np.ndarray:
        """No goal posture: the planner finds a touching one (NaN rows)."""
        return np.full((len(problems["start"]), self.n_joints), np.nan)

    def reached(
        self, body: Body, q: np.ndarray, problems: Mapping[str, np.ndarray], strict: bool = False
    ) -> np.ndarray:
        """(n, T) bool: the contact tip lies inside the target's semicircle (``strict``:
        inside the half-radius one, nearer the target than the 1/8 sensor spacing).

        The target rides on the body, so it is placed on each posture's own segments.
        Collisions are the scorer's business (they take precedence).
        """
        s = np.broadcast_to(broadcast_rows(problems["target_pos"], q), q.shape[:-1])
        ok = np.isfinite(q).all(-1) & np.isfinite(s)
        tip = np.full(q.shape[:-1], -1)
        radius = body.config.sensor_radius * (0.5 if strict else 1.0)
        self._surface(body)  # a touch body (or it raises)
        tip[ok] = cast("TouchBody", body).touching_tip(q[ok], s[ok], radius)
        return tip >= 0

    def target_code(self, target_pos: np.ndarray) -> np.ndarray:
        return place_code_1d(target_pos, self.centres, self.width)

    def withheld(self, problems: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """No target yet: an absent (NaN) arc position, whose code is all 0."""
        return {**problems, "target_pos": np.full(len(problems["start"]), np.nan)}

    def encode(self, body: Body, q: np.ndarray, problems: Mapping[str, np.ndarray]) -> np.ndarray:
        return posture_and_code(q, self.target_code(problems["target_pos"]), body)


@hookimpl
def callosum_tasks() -> list[Component]:
    return [
        Component(
            name="self-touching",
            factory=SelfTouching,
            config=SelfTouchingConfig,
            summary="Touch a somatotopic target with the other hand; 4 + 16 place-code inputs.",
        )
    ]
