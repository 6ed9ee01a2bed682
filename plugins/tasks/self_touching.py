"""Task ``self-touching`` (DESIGN §3, §5): touch a somatotopic target with the other hand."""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np
from pydantic import Field

from callosum.framework import hookimpl
from callosum.framework.components import Component, ComponentConfig
from callosum.plugins.tasks.codes import broadcast_rows, place_code_1d, posture_and_code
from callosum.plugins.tasks.problems import require_arrays
from callosum.plugins.tasks.sampling import HardSamplerConfig, sample_safe_postures
from callosum.plugins.two_arm_planar.touch import ARC_LENGTH, touching_tip


class SelfTouchingConfig(ComponentConfig):
    sampler: HardSamplerConfig = HardSamplerConfig()
    units: int = Field(16, ge=2, description="somatotopic place-code units along the surface")
    width: float | None = Field(None, gt=0, description="tuning width (arc units); default = unit spacing")


class SelfTouching:
    """Input: current q (4) + a Gaussian place code of the target's arc position.

    Targets are uniform in arc length over the reachable surface s ∈ [0, 7]. The place
    code's units sit at evenly spaced arc positions from end to end; the units nearer
    the left arm (s < 3.5) count as left-side inputs for segregated networks.
    """

    problem_keys = ("start", "target_pos")

    def __init__(self, config: SelfTouchingConfig) -> None:
        self.config = config
        self.centres = np.linspace(0.0, ARC_LENGTH, config.units)
        self.width = config.width or float(self.centres[1] - self.centres[0])
        self.n_inputs = 4 + config.units
        code = np.arange(4, self.n_inputs)
        self.input_sides = {
            "left": (0, 1, *code[self.centres < ARC_LENGTH / 2].tolist()),
            "right": (2, 3, *code[self.centres >= ARC_LENGTH / 2].tolist()),
        }

    def sample(self, body: Any, n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        start = sample_safe_postures(body, n, rng, self.config.sampler)
        return {"start": start, "target_pos": rng.uniform(0.0, ARC_LENGTH, size=n)}

    def load_problems(self, arrays: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """A problems file's ``start`` (n, 4) degrees and ``target_pos`` (n,) arc positions."""
        problems = require_arrays(arrays, {"start": (4,), "target_pos": ()})
        if ((problems["target_pos"] < 0) | (problems["target_pos"] > ARC_LENGTH)).any():
            raise ValueError(f"target_pos must lie on the surface, in [0, {ARC_LENGTH:g}]")
        return problems

    def goal_postures(self, body: Any, problems: Mapping[str, np.ndarray]) -> np.ndarray:
        """No goal posture: the planner finds a touching one (NaN rows)."""
        return np.full((len(problems["start"]), 4), np.nan)

    def reached(self, body: Any, q: np.ndarray, problems: Mapping[str, np.ndarray],
                strict: bool = False) -> np.ndarray:
        """(n, T) bool: the contact tip lies inside the target's semicircle (``strict``:
        inside the half-radius one, nearer the target than the 1/8 sensor spacing).

        The target rides on the body, so it is placed on each posture's own segments.
        Collisions are the scorer's business (they take precedence).
        """
        s = np.broadcast_to(broadcast_rows(problems["target_pos"], q), q.shape[:-1])
        ok = np.isfinite(q).all(-1) & np.isfinite(s)
        tip = np.full(q.shape[:-1], -1)
        radius = body.config.sensor_radius * (0.5 if strict else 1.0)
        tip[ok] = touching_tip(body.forward(q[ok]), s[ok], radius)
        return tip >= 0

    def target_code(self, target_pos: np.ndarray) -> np.ndarray:
        return place_code_1d(target_pos, self.centres, self.width)

    def withheld(self, problems: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """No target yet: an absent (NaN) arc position, whose code is all 0."""
        return {**problems, "target_pos": np.full(len(problems["start"]), np.nan)}

    def encode(self, q: np.ndarray, problems: Mapping[str, np.ndarray], body: Any) -> np.ndarray:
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
