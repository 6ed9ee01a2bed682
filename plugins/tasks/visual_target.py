"""Task ``visual-target`` (§4.2): reach a workspace target with each hand (or one hand).

Any body: one target per effector (its tip), one place-code grid per effector.
"""

from __future__ import annotations

from typing import Literal, Mapping, TYPE_CHECKING, cast

import numpy as np
from pydantic import Field

from callosum.api import Component, ComponentConfig, effector_tips, hookimpl, joint_mask, per_effector_max
from callosum.plugins.tasks.codes import broadcast_rows, place_code_2d, posture_and_code
from callosum.plugins.tasks.problems import require_arrays
from callosum.plugins.tasks.sampling import ContinuousConfig, HardSamplerConfig, holds, sample_safe_postures

if TYPE_CHECKING:
    from callosum.api import Body

GRID_POINTS = 81**2  # postures per effector sampled for its place-code grid's bounding box


class VisualTargetConfig(ComponentConfig):
    sampler: HardSamplerConfig = HardSamplerConfig()
    targets: Literal["two", "one-or-two"] = Field(
        "two",
        description="'two': every hand has a target; 'one-or-two': equal shares of every hand and of each "
        "hand alone (two arms: 1/3 both, left, right; one arm: always its hand)",
    )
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
    """Input: current q (n_joints) + a grid×grid place code per effector's target (zeros
    when its target is absent).

    Targets are the tip positions of a random-but-hard safe goal posture, so all are
    reachable at once without collision; the goal posture is their inverse kinematics
    (``Body.hand_ik``: unique for the two-arm body; a redundant limb's own rule picks one
    of its family). With some targets absent, those effectors' goal is their start
    posture, and the combined goal must be safe too (rows that are not are redrawn).
    Each place-code grid spans the bounding box of its own effector's reachable workspace.
    """

    problem_keys = ("start", "targets", "target_mask")

    def __init__(self, config: VisualTargetConfig, body: Body) -> None:
        self.config = config
        g = config.grid * config.grid
        j, effectors = body.n_joints, body.effectors
        self.n_joints, self.n_effectors, self.tips = j, len(effectors), effector_tips(body)
        self.n_inputs = j + len(effectors) * g
        self.input_sides = {e.name: (*e.joints, *range(j + k * g, j + (k + 1) * g)) for k, e in enumerate(effectors)}
        self._grids: dict[str, tuple[np.ndarray, np.ndarray, float]] = {}

    # -- sampling -------------------------------------------------------------------------
    def _masks(self, n: int, rng: np.random.Generator) -> np.ndarray:
        e = self.n_effectors
        if self.config.targets == "two" or e == 1:
            return np.ones((n, e), dtype=bool)
        kinds = np.concatenate([np.ones((1, e), dtype=bool), np.eye(e, dtype=bool)])  # every hand; each alone
        return kinds[rng.integers(0, len(kinds), size=n)]

    def _goals(self, body: Body, start: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Safe goal postures and masks for these starts, redrawing unsafe combinations."""
        n = len(start)
        goal, mask = np.empty((n, self.n_joints)), np.empty((n, self.n_effectors), dtype=bool)
        todo = np.arange(n)
        while len(todo):
            full = sample_safe_postures(body, len(todo), rng, self.config.sampler)
            m = self._masks(len(todo), rng)
            g = np.where(joint_mask(body, m), full, start[todo])
            ok = body.classify(g) == 0
            goal[todo[ok]], mask[todo[ok]] = g[ok], m[ok]
            todo = todo[~ok]
        return goal, mask

    def sample(self, body: Body, n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        cfg = self.config
        if cfg.continuous.enabled and cfg.targets == "one-or-two":
            # each goal depends on the previous one (the idle arm stays put): chain in order
            j, e = self.n_joints, self.n_effectors
            start, goal, mask = np.empty((n, j)), np.empty((n, j)), np.empty((n, e), dtype=bool)
            current = sample_safe_postures(body, 1, rng, cfg.sampler)
            for i in range(n):
                start[i] = current[0]
                g, m = self._goals(body, current, rng)
                goal[i], mask[i], current = g[0], m[0], g
        elif cfg.continuous.enabled:
            postures = sample_safe_postures(body, n + 1, rng, cfg.sampler)
            start, goal, mask = postures[:-1], postures[1:], np.ones((n, self.n_effectors), dtype=bool)
        else:
            start = sample_safe_postures(body, n, rng, cfg.sampler)
            goal, mask = self._goals(body, start, rng)
        targets = body.forward(goal)[:, self.tips, :]
        targets[~mask] = np.nan
        return {"start": start, "targets": targets, "target_mask": mask, "hold": holds(n, rng, cfg.continuous)}

    def load_problems(self, arrays: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """``start`` (n, n_joints), ``targets`` (n, n_effectors, 2) tip points, ``target_mask``
        (n, n_effectors) bool."""
        problems = require_arrays(arrays, self.shapes(), allow_nan=("targets",))
        problems["target_mask"] = problems["target_mask"].astype(bool)
        if not np.isfinite(problems["targets"][problems["target_mask"]]).all():
            raise ValueError("targets marked present in target_mask must be finite")
        return problems

    def shapes(self) -> dict[str, tuple[int, ...]]:
        """The per-problem shapes of this task's arrays on its body."""
        e = self.n_effectors
        return {"start": (self.n_joints,), "targets": (e, 2), "target_mask": (e,)}

    # -- goals and scoring ----------------------------------------------------------------
    def goal_postures(self, body: Body, problems: Mapping[str, np.ndarray]) -> np.ndarray:
        """IK of the present targets; an effector without a target keeps its start posture.

        A row whose present target is out of reach is NaN (planners then fail it).
        """
        mask = problems["target_mask"]
        q, valid = body.hand_ik(np.where(mask[..., None], problems["targets"], 0.0))
        goal = np.where(joint_mask(body, mask), q, problems["start"])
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
        """Per effector (…, n_effectors): has a target, its tip is on it, it is still where it started."""
        cfg = self.config
        hands = body.forward(q)[..., self.tips, :]
        targets = broadcast_rows(problems["targets"], q[..., 0, None])
        mask = broadcast_rows(problems["target_mask"], q[..., 0, None])
        start = np.broadcast_to(broadcast_rows(problems["start"], q), q.shape)
        with np.errstate(invalid="ignore"):
            near = np.linalg.norm(hands - targets, axis=-1) <= cfg.tolerance
            if cfg.idle == "hand":
                still = np.linalg.norm(hands - body.forward(start)[..., self.tips, :], axis=-1) <= cfg.tolerance
            else:
                still = per_effector_max(body, np.abs(q - start)) <= cfg.joint_tolerance
        return np.broadcast_to(mask, near.shape), near, still

    # -- input code -----------------------------------------------------------------------
    def _grid(self, body: Body, hand: int) -> tuple[np.ndarray, np.ndarray, float]:
        """Place-code centres spanning the bounding box of one effector's reachable
        workspace (its joints on a regular grid of about 81² postures over the limits)."""
        key = f"{body.params_hash()}-{hand}"
        if key not in self._grids:
            effector = body.effectors[hand]
            k = len(effector.joints)
            lo, hi = effector.limits
            axes = np.meshgrid(*[np.linspace(lo, hi, round(GRID_POINTS ** (1 / k)))] * k)
            q = np.full((axes[0].size, body.n_joints), (lo + hi) / 2)
            q[:, list(effector.joints)] = np.stack([a.ravel() for a in axes], -1)
            tips = body.forward(q)[:, effector.tip]
            n = self.config.grid
            gx = np.linspace(tips[:, 0].min(), tips[:, 0].max(), n)
            gy = np.linspace(tips[:, 1].min(), tips[:, 1].max(), n)
            width = self.config.width or float(max(gx[1] - gx[0], gy[1] - gy[0]))
            self._grids[key] = (gx, gy, width)
        return self._grids[key]

    def target_code(self, body: Body, targets: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """(n, n_effectors·grid²): each effector's target on its own grid, zeros where absent."""
        codes = [place_code_2d(targets[:, h], *self._grid(body, h)) * mask[:, h, None] for h in range(self.n_effectors)]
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
            summary="Reach one workspace target per hand (or one hand); n_joints + hands × 4×4 place-code inputs.",
        )
    ]
