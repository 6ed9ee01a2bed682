"""Task ``visual-target`` (§4.2): reach a workspace target with each hand (or one hand)."""

from __future__ import annotations

from typing import Literal, Mapping, TYPE_CHECKING, cast

import numpy as np
from pydantic import Field

from callosum.api import Component, ComponentConfig, hookimpl
from callosum.plugins.tasks.codes import broadcast_rows, place_code_2d, posture_and_code
from callosum.plugins.tasks.problems import require_arrays
from callosum.plugins.tasks.sampling import ContinuousConfig, HardSamplerConfig, holds, sample_safe_postures

if TYPE_CHECKING:
    from callosum.api import Body

HANDS = (0, 5)  # chain indices of the hand tips A (left) and F (right)


class VisualTargetConfig(ComponentConfig):
    sampler: HardSamplerConfig = HardSamplerConfig()
    targets: Literal["two", "one-or-two"] = Field("two", description="always both hands, or 1/3 left, right, both")
    grid: int = Field(4, ge=2, description="place code: grid × grid units per target")
    width: float | None = Field(None, gt=0, description="tuning width (segment units); default = grid spacing")
    tolerance: float = Field(0.05, gt=0, description="reached = each present target within this distance")
    idle: Literal["hand", "joints"] = Field(
        "hand",
        description="an arm without a target holds its position: its hand stays within `tolerance` "
        "of where it started ('hand'), or every joint within `joint_tolerance` of its start ('joints')",
    )
    joint_tolerance: float = Field(1.0, gt=0, description="degrees, for idle = 'joints'")
    continuous: ContinuousConfig = ContinuousConfig()


class VisualTarget:
    """Input: current q (4) + a 4×4 place code per target (zeros when a target is absent).

    Targets are the hand positions of a random-but-hard safe goal posture, so both are
    reachable at once without collision; the goal posture is their (unique) inverse
    kinematics. With one target, the other arm's goal is its start posture, and the
    combined goal must be safe too (rows that are not are redrawn). Each place-code grid
    spans the bounding box of its own hand's reachable workspace.
    """

    problem_keys = ("start", "targets", "target_mask")

    def __init__(self, config: VisualTargetConfig) -> None:
        self.config = config
        g = config.grid * config.grid
        self.n_inputs = 4 + 2 * g
        self.input_sides = {"left": (0, 1, *range(4, 4 + g)), "right": (2, 3, *range(4 + g, 4 + 2 * g))}
        self._grids: dict[str, tuple[np.ndarray, np.ndarray, float]] = {}

    # -- sampling -------------------------------------------------------------------------
    def _masks(self, n: int, rng: np.random.Generator) -> np.ndarray:
        if self.config.targets == "two":
            return np.ones((n, 2), dtype=bool)
        return np.array([[True, True], [True, False], [False, True]])[rng.integers(0, 3, size=n)]

    def _goals(self, body: Body, start: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Safe goal postures and masks for these starts, redrawing unsafe combinations."""
        n = len(start)
        goal, mask = np.empty((n, 4)), np.empty((n, 2), dtype=bool)
        todo = np.arange(n)
        while len(todo):
            full = sample_safe_postures(body, len(todo), rng, self.config.sampler)
            m = self._masks(len(todo), rng)
            arm = np.repeat(m, 2, axis=1)
            g = np.where(arm, full, start[todo])
            ok = body.classify(g) == 0
            goal[todo[ok]], mask[todo[ok]] = g[ok], m[ok]
            todo = todo[~ok]
        return goal, mask

    def sample(self, body: Body, n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        cfg = self.config
        if cfg.continuous.enabled and cfg.targets == "one-or-two":
            # each goal depends on the previous one (the idle arm stays put): chain in order
            start, goal, mask = np.empty((n, 4)), np.empty((n, 4)), np.empty((n, 2), dtype=bool)
            current = sample_safe_postures(body, 1, rng, cfg.sampler)
            for i in range(n):
                start[i] = current[0]
                g, m = self._goals(body, current, rng)
                goal[i], mask[i], current = g[0], m[0], g
        elif cfg.continuous.enabled:
            postures = sample_safe_postures(body, n + 1, rng, cfg.sampler)
            start, goal, mask = postures[:-1], postures[1:], np.ones((n, 2), dtype=bool)
        else:
            start = sample_safe_postures(body, n, rng, cfg.sampler)
            goal, mask = self._goals(body, start, rng)
        targets = body.forward(goal)[:, HANDS, :]
        targets[~mask] = np.nan
        return {"start": start, "targets": targets, "target_mask": mask, "hold": holds(n, rng, cfg.continuous)}

    def load_problems(self, arrays: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """``start`` (n, 4), ``targets`` (n, 2, 2) hand points, ``target_mask`` (n, 2) bool."""
        problems = require_arrays(
            arrays, {"start": (4,), "targets": (2, 2), "target_mask": (2,)}, allow_nan=("targets",)
        )
        problems["target_mask"] = problems["target_mask"].astype(bool)
        if not np.isfinite(problems["targets"][problems["target_mask"]]).all():
            raise ValueError("targets marked present in target_mask must be finite")
        return problems

    # -- goals and scoring ----------------------------------------------------------------
    def goal_postures(self, body: Body, problems: Mapping[str, np.ndarray]) -> np.ndarray:
        """IK of the present targets; an arm without a target keeps its start posture.

        A row whose present target is out of reach is NaN (planners then fail it).
        """
        mask = problems["target_mask"]
        q, valid = body.hand_ik(np.where(mask[..., None], problems["targets"], 0.0))
        goal = np.where(np.repeat(mask, 2, axis=1), q, problems["start"])
        goal[(mask & ~valid).any(1)] = np.nan
        return goal

    def reached(
        self, body: Body, q: np.ndarray, problems: Mapping[str, np.ndarray], strict: bool = False
    ) -> np.ndarray:
        """(n, T) bool: every present target under its hand (within ``tolerance``) and every
        arm without a target holding its position (see ``idle``; docs/decisions.md). The
        posture rule is the same under ``strict``; what strict adds is ``holding`` at every
        step on the way (the scorer and the rollout apply it)."""
        mask, near, still = self._arms(body, q, problems)
        return cast(np.ndarray, np.where(mask, near, still).all(-1))  # numpy types .all(axis) as bool | array

    def holding(self, body: Body, q: np.ndarray, problems: Mapping[str, np.ndarray]) -> np.ndarray:
        """(n, T) bool: every arm without a target within its ``idle`` tolerance of its start."""
        mask, _, still = self._arms(body, q, problems)
        return (mask | still).all(-1)

    def _arms(self, body: Body, q: np.ndarray, problems: Mapping[str, np.ndarray]) -> tuple[np.ndarray, ...]:
        """Per arm (…, 2): has a target, its hand is on it, it is still where it started."""
        cfg = self.config
        hands = body.forward(q)[..., HANDS, :]
        targets = broadcast_rows(problems["targets"], q[..., 0, None])
        mask = broadcast_rows(problems["target_mask"], q[..., 0, None])
        start = np.broadcast_to(broadcast_rows(problems["start"], q), q.shape)
        with np.errstate(invalid="ignore"):
            near = np.linalg.norm(hands - targets, axis=-1) <= cfg.tolerance
            if cfg.idle == "hand":
                still = np.linalg.norm(hands - body.forward(start)[..., HANDS, :], axis=-1) <= cfg.tolerance
            else:
                still = np.abs(q - start).reshape(*q.shape[:-1], 2, 2).max(-1) <= cfg.joint_tolerance
        return np.broadcast_to(mask, near.shape), near, still

    # -- input code -----------------------------------------------------------------------
    def _grid(self, body: Body, hand: int) -> tuple[np.ndarray, np.ndarray, float]:
        """Place-code centres spanning the bounding box of one hand's reachable workspace."""
        key = f"{body.params_hash()}-{hand}"
        if key not in self._grids:
            lo, hi = body.joint_limits
            a, b = np.meshgrid(np.linspace(lo, hi, 81), np.linspace(lo, hi, 81))
            arm = np.stack([a.ravel(), b.ravel()], -1)
            q = np.concatenate([arm, arm], -1)
            tips = body.forward(q)[:, HANDS[hand]]
            n = self.config.grid
            gx = np.linspace(tips[:, 0].min(), tips[:, 0].max(), n)
            gy = np.linspace(tips[:, 1].min(), tips[:, 1].max(), n)
            width = self.config.width or float(max(gx[1] - gx[0], gy[1] - gy[0]))
            self._grids[key] = (gx, gy, width)
        return self._grids[key]

    def target_code(self, body: Body, targets: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """(n, 2·grid²): each hand's target on its own grid, zeros where absent."""
        codes = [place_code_2d(targets[:, h], *self._grid(body, h)) * mask[:, h, None] for h in (0, 1)]
        return np.nan_to_num(np.concatenate(codes, -1))

    def withheld(self, problems: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """No target yet: both targets absent (their units 0)."""
        return {**problems, "target_mask": np.zeros_like(problems["target_mask"], dtype=bool)}

    def encode(self, body: Body, q: np.ndarray, problems: Mapping[str, np.ndarray]) -> np.ndarray:
        return posture_and_code(q, self.target_code(body, problems["targets"], problems["target_mask"]), body)


@hookimpl
def callosum_tasks() -> list[Component]:
    return [
        Component(
            name="visual-target",
            factory=VisualTarget,
            config=VisualTargetConfig,
            summary="Reach one workspace target per hand (or one hand); 4 + 2×4×4 place-code inputs.",
        )
    ]
