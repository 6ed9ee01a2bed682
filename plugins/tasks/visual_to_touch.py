"""Task ``visual-to-touch`` (§4.7's conjecture): see a point in the workspace, touch the
place on the body nearest to it.

The dissertation's dual-task net had bimodal but incoherent receptive fields, "probably
due to the fact that the network was not trained to explicitly correlate the locations
of targets in the workspace with targets on the arms"; its conjecture is a network
"trained to report the somatotopic location nearest to a visual target in the
workspace". This task is that training, stated exactly:

- A **visual trial** shows one visual target v, a workspace point, to one hand h (the
  visual-target task's place code for hand h; the other hand's code is 0) and no
  somatotopic target. Its goal is to touch, with the touch machinery of the
  ``self-touching`` task, the **site** nearest to v (Euclidean, in the start posture,
  where the target appears) among the sensor sites hand h can touch: the other arm's
  sides and the body segment CD (DESIGN §3: the left arm's sides are touched by the
  right hand, the right arm's by the left, CD by either). The sites are the sensors, at
  arc positions s = j + (k + 0.5)/m on side j (m sensors per side, 8 by default); a
  site's workspace point is its half-disc's centroid, 4r/3π off the segment along the
  sensor's outward normal (r the body's sensor radius), so that the inner and outer
  sensors of AB and EF, which share a centre on the segment, are told apart by the side
  of the segment v lies on. Ties (v on a segment's line) go to the lower arc position.
  ``target_pos`` holds that site's arc position: the planner's goal and what
  ``reached`` tests, never shown to the network (its somatotopic code stays 0).
- A **touch trial** (with ``somatotopic = true``, every odd-numbered problem, as in the
  dual task) is a plain self-touching trial: the somatotopic code of ``target_pos``
  shown, no visual target.

Visual targets are drawn near the body: an arc position uniform over hand h's sites'
range, its surface point in the start posture, plus an isotropic Gaussian offset of
sd ``spread``; the hand is left or right with equal odds. Input: q (4) + the visual
code (2 × grid²) + the somatotopic code (units): 52 by default, the dual task's layout,
so the dual task's architectures and probes apply unchanged (the receptive-field
probe's coherence block shows a visual target on a surface point to the hand that
would touch it — for this task exactly a visual trial whose answer is that point).

Surface points come from the body (``TouchBody.surface_frame`` over the chain points of
``body.forward``).
"""

from __future__ import annotations

from typing import Any, Mapping, TYPE_CHECKING, cast

import numpy as np
from pydantic import Field

from callosum.api import Component, ComponentConfig, hookimpl
from callosum.plugins.tasks.codes import posture_and_code
from callosum.plugins.tasks.problems import require_arrays
from callosum.plugins.tasks.self_touching import SelfTouching, SelfTouchingConfig
from callosum.plugins.tasks.visual_target import VisualTarget, VisualTargetConfig

if TYPE_CHECKING:
    from callosum.api import Body, TouchBody

N_SIDES = 7  # DESIGN §3: the reachable surface, one unit of arc per side, s ∈ [0, 7]
ARC = float(N_SIDES)
# sides each hand can touch (slot 0 = left hand A, slot 1 = right hand F): the other arm and CD
HAND_SIDES = ((3, 4, 5, 6), (0, 1, 2, 3))


def surface_points(body: TouchBody, q: np.ndarray, s: np.ndarray, lift: float = 0.0) -> np.ndarray:
    """Workspace points (n, k, 2) of arc positions s (k,) or (n, k) on postures q (n, 4),
    moved ``lift`` along the outward normal (0: on the segment itself)."""
    pts = body.forward(np.asarray(q, dtype=float))  # (n, 6, 2)
    s = np.broadcast_to(np.asarray(s, dtype=float), (len(pts), np.shape(s)[-1]))
    point, normal = body.surface_frame(np.repeat(pts[:, None], s.shape[1], 1), s)
    return point + lift * normal


def site_lift(body: Body) -> float:
    """Where a sensor site sits off its segment: the centroid of its half-disc of radius
    r, 4r/3π along the outward normal, so that the two sides of a segment (AB and EF
    have sensors on both) are different points."""
    return 4.0 * float(body.config.sensor_radius) / (3.0 * np.pi)


class VisualToTouchConfig(ComponentConfig):
    visual: VisualTargetConfig = VisualTargetConfig()
    touch: SelfTouchingConfig = SelfTouchingConfig()
    somatotopic: bool = Field(
        True,
        description="every odd-numbered problem is a plain self-touching trial "
        "(somatotopic target shown), as in the dual task; false: visual trials only",
    )
    spread: float = Field(
        0.25, ge=0, description="sd of the visual target's offset from its surface point, segment units"
    )
    per_side: int = Field(
        8, ge=1, description="sensor sites per side: the body's sensors_per_side (8 for its default 56 sensors)"
    )


class VisualToTouch:
    """Visual target → touch the nearest sensor site (see the module docstring)."""

    problem_keys = ("start", "targets", "target_mask", "target_pos")

    def __init__(self, config: VisualToTouchConfig, body: Body) -> None:
        self.config = config
        self.touch = SelfTouching(config.touch, body)  # first: it names what the body lacks
        self.visual = VisualTarget(config.visual, body)
        j = self.n_joints = body.n_joints
        nv = self.visual.n_inputs - j
        self.n_inputs = j + nv + config.touch.units
        shift = lambda units: tuple(u + nv for u in units if u >= j)  # noqa: E731  # touch code after the visual code
        self.input_sides = {
            side: self.visual.input_sides[side] + shift(self.touch.input_sides[side])
            for side in self.visual.input_sides
        }
        m = config.per_side
        sites = np.arange(N_SIDES * m)
        self.sites = sites // m + (sites % m + 0.5) / m  # arc positions of every sensor centre
        self.hand_sites = tuple(self.sites[np.isin(sites // m, sides)] for sides in HAND_SIDES)

    # -- kinds of trial -------------------------------------------------------------------
    @property
    def subsets(self) -> dict[str, Any]:
        """``visual`` (a visual target shown) and ``touch`` (a somatotopic one shown)."""
        return {"visual": self.is_visual, "touch": lambda p: ~self.is_visual(p)}

    @staticmethod
    def is_visual(problems: Mapping[str, np.ndarray]) -> np.ndarray:
        return np.asarray(np.asarray(problems["target_mask"], dtype=bool).any(-1))

    # -- the definition -------------------------------------------------------------------
    def nearest_site(self, body: Body, start: np.ndarray, targets: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """Arc position (n,) of the site nearest to each row's visual target, among those
        its hand can touch, on the start posture; NaN for rows without a visual target."""
        start, mask = np.asarray(start, dtype=float), np.asarray(mask, dtype=bool)
        body_m = getattr(body, "sensors_per_side", self.config.per_side)
        if body_m != self.config.per_side:
            raise ValueError(
                f"the body has {body_m} sensors per side but the task's per_side is "
                f"{self.config.per_side}; set the task's per_side to the body's sensors_per_side"
            )
        out = np.full(len(start), np.nan)
        for h in (0, 1):
            rows = np.flatnonzero(mask[:, h])
            if not len(rows):
                continue
            sites = self.hand_sites[h]
            # the task's body has a touch surface (its self-touching half checks it)
            pts = surface_points(cast("TouchBody", body), start[rows], sites, site_lift(body))  # (r, k, 2)
            d = np.linalg.norm(pts - np.asarray(targets, dtype=float)[rows, h, None, :], axis=-1)
            out[rows] = sites[np.argmin(d, axis=1)]
        return out

    def resolved(self, body: Body, problems: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The problems with ``target_pos`` = the nearest site on every visual row (probe
        trials state only the visual target)."""
        visual = self.is_visual(problems)
        pos = np.asarray(problems["target_pos"], dtype=float).copy()
        todo = visual & ~np.isfinite(pos)
        if todo.any():
            pos[todo] = self.nearest_site(
                body, problems["start"][todo], problems["targets"][todo], problems["target_mask"][todo]
            )
        return {**problems, "target_pos": pos}

    # -- sampling -------------------------------------------------------------------------
    def sample(self, body: Body, n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        cfg = self.config
        soma = self.touch.sample(body, n, rng)
        start = soma["start"]
        hand = rng.integers(0, 2, size=n)
        lo = np.where(hand == 0, 3.0, 0.0)  # the left hand's sites lie on [3, 7], the right's on [0, 4]
        s0 = lo + rng.uniform(0.0, 4.0, size=n)
        # a touch body: self.touch.sample checked its surface
        points = surface_points(cast("TouchBody", body), start, s0[:, None])[:, 0] + rng.normal(
            0.0, cfg.spread, size=(n, 2)
        )
        mask = np.stack([hand == 0, hand == 1], -1)
        targets = np.where(mask[..., None], points[:, None, :], np.nan)
        touch = (np.arange(n) % 2 == 1) if cfg.somatotopic else np.zeros(n, dtype=bool)
        mask &= ~touch[:, None]
        targets[touch] = np.nan
        answer = self.nearest_site(body, start, targets, mask)
        return {
            "start": start,
            "targets": targets,
            "target_mask": mask,
            "target_pos": np.where(touch, soma["target_pos"], answer),
            "hold": np.zeros(n, dtype=np.int64),
        }

    def load_problems(self, arrays: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """``start`` (n, 4); ``targets`` (n, 2, 2) and ``target_mask`` (n, 2): at most one
        visual target per row; ``target_pos`` (n,) on every row: the touch target of a touch
        row, the answer (nearest site) of a visual row."""
        shapes = {**self.visual.shapes(), "target_pos": ()}
        problems = require_arrays(arrays, shapes, allow_nan=("targets",))
        problems["target_mask"] = problems["target_mask"].astype(bool)
        if (problems["target_mask"].sum(-1) > 1).any():
            raise ValueError("a visual-to-touch row shows at most one visual target (target_mask: one hand)")
        if not np.isfinite(problems["targets"][problems["target_mask"]]).all():
            raise ValueError("targets marked present in target_mask must be finite")
        if ((problems["target_pos"] < 0) | (problems["target_pos"] > ARC)).any():
            raise ValueError(f"target_pos must lie on the surface, in [0, {ARC:g}]")
        return problems

    # -- goals and scoring ----------------------------------------------------------------
    def goal_postures(self, body: Body, problems: Mapping[str, np.ndarray]) -> np.ndarray:
        """No goal posture: every row is a touch of ``target_pos`` (NaN rows)."""
        return np.full((len(problems["start"]), self.n_joints), np.nan)

    def reached(
        self, body: Body, q: np.ndarray, problems: Mapping[str, np.ndarray], strict: bool = False
    ) -> np.ndarray:
        """The self-touching rule at ``target_pos`` (the nearest site on visual rows)."""
        return self.touch.reached(body, q, self.resolved(body, problems), strict=strict)

    def withheld(self, problems: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """No target of either kind yet: every target unit 0."""
        return {**self.visual.withheld(problems), "target_pos": np.full(len(problems["start"]), np.nan)}

    def encode(self, body: Body, q: np.ndarray, problems: Mapping[str, np.ndarray]) -> np.ndarray:
        """Visual rows show their visual target only; touch rows their somatotopic target."""
        visual = self.is_visual(problems)
        vcode = self.visual.target_code(body, problems["targets"], problems["target_mask"])
        shown = np.where(visual, np.nan, np.asarray(problems["target_pos"], dtype=float))
        soma = np.nan_to_num(self.touch.target_code(shown))
        return posture_and_code(q, np.concatenate([vcode, soma], -1), body)


@hookimpl
def callosum_tasks() -> list[Component]:
    return [
        Component(
            name="visual-to-touch",
            factory=VisualToTouch,
            config=VisualToTouchConfig,
            summary="See a workspace point, touch the sensor site nearest to it (§4.7's conjecture); "
            "with self-touching trials; 4 + 32 + 16 inputs.",
        )
    ]
