"""Sample trajectories drawn in the workspace: the body at a few postures along each
path, its hand paths, the goal posture and the targets, coloured by outcome.

The geometry is the body's own: its chain points (``body.forward``) joined by its
``segments``, the hand tips being the chain's first and last points (the Body
contract). Nothing here knows how many arms or joints a body has.
"""

from __future__ import annotations

import textwrap

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, TYPE_CHECKING

import numpy as np

from callosum.framework.figures import OUTCOME_COLORS, outcome_color, pyplot

if TYPE_CHECKING:
    from callosum.framework.contracts import Body

POSES = 5  # postures drawn along each path, start to end
GOAL_COLOR = "#9a9a9a"
TARGET_COLOR = "#111111"
PANEL_IN = 2.3  # panel width, inches
LABEL_CHARS = 34  # a row label wraps at this width


@dataclass(frozen=True)
class RolloutSample:
    """Sample rollouts of one run, what drawing them needs."""

    label: str
    body: Body
    postures: np.ndarray  # (k, T, n_joints) degrees, NaN past lengths[i]
    lengths: np.ndarray  # (k,) valid postures (the first is the start)
    outcomes: Sequence[str]  # (k,)
    goals: np.ndarray | None = None  # (k, n_joints); NaN rows: no goal posture (touch tasks)
    targets: np.ndarray | None = None  # (k, m, 2) workspace points; NaN where absent

    def __len__(self) -> int:
        return len(self.lengths)


def segment_lines(body: Body, q: np.ndarray) -> np.ndarray:
    """The body's segments at postures q (m, n_joints) as lines (m, n_segments, 2, 2),
    from its chain points and segment index pairs."""
    pts = np.asarray(body.forward(np.asarray(q, dtype=float)), dtype=float)
    return pts[:, np.asarray(body.segments), :]


def draw_postures(ax: Any, body: Body, q: np.ndarray, color: str, alphas: Iterable[float], **style: Any) -> None:
    """Postures q (m, n_joints) of ``body`` on ``ax``, posture j with opacity alphas[j]:
    one line collection of every segment, the chain points as dots."""
    from matplotlib.collections import LineCollection
    from matplotlib.colors import to_rgba

    lines = segment_lines(body, q)
    m, n_seg = lines.shape[:2]
    rgba = np.array([to_rgba(color, float(np.clip(a, 0.0, 1.0))) for a in alphas])
    ax.add_collection(
        LineCollection(
            lines.reshape(m * n_seg, 2, 2),  # type: ignore[arg-type]  # matplotlib's stubs want a Sequence
            colors=np.repeat(rgba, n_seg, axis=0),
            linewidths=style.get("linewidth", 2.0),
            linestyles=style.get("linestyle", "-"),
            capstyle="round",
            zorder=style.get("zorder", 2),
        )
    )
    pts = np.asarray(body.forward(np.asarray(q, dtype=float))).reshape(m, -1, 2)
    ax.scatter(
        pts[..., 0].ravel(),
        pts[..., 1].ravel(),
        s=4,
        c=np.repeat(rgba, pts.shape[1], axis=0),
        zorder=style.get("zorder", 2),
        linewidths=0,
    )


def _poses(length: int, count: int = POSES) -> np.ndarray:
    return np.unique(np.round(np.linspace(0, max(length - 1, 0), count)).astype(int))


def _extent(samples: Sequence[RolloutSample]) -> tuple[tuple[float, float], tuple[float, float]]:
    """Workspace limits holding every drawn posture, goal and target, with a margin."""
    points = []
    for s in samples:
        for i, n in enumerate(s.lengths):
            points.append(np.asarray(s.body.forward(s.postures[i, : max(int(n), 1)])).reshape(-1, 2))
        if s.goals is not None:
            goals = s.goals[np.isfinite(s.goals).all(axis=1)]
            if len(goals):
                points.append(np.asarray(s.body.forward(goals)).reshape(-1, 2))
        if s.targets is not None:
            points.append(np.asarray(s.targets, dtype=float).reshape(-1, 2))
    pts = np.concatenate(points)
    pts = pts[np.isfinite(pts).all(axis=1)]
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = 0.06 * float(np.max(hi - lo)) + 0.05
    return (lo[0] - pad, hi[0] + pad), (lo[1] - pad, hi[1] + pad)


def draw_rollout(ax: Any, sample: RolloutSample, i: int) -> None:
    """Rollout ``i`` of ``sample`` on ``ax``: goal (dashed grey), the body at a few
    postures from faint (start) to solid (end), both hand paths, the targets (×)."""
    body, n = sample.body, max(int(sample.lengths[i]), 1)
    path, color = np.asarray(sample.postures[i, :n], dtype=float), outcome_color(sample.outcomes[i])
    if sample.goals is not None and np.isfinite(sample.goals[i]).all():
        draw_postures(ax, body, sample.goals[i][None], GOAL_COLOR, [0.9], linestyle="--", linewidth=1.3, zorder=1)
    steps = _poses(n)
    draw_postures(ax, body, path[steps], color, 0.2 + 0.8 * np.arange(1, len(steps) + 1) / len(steps))
    chain = np.asarray(body.forward(path))
    for tip in (0, -1):  # the hand tips: the chain's first and last points
        ax.plot(chain[:, tip, 0], chain[:, tip, 1], color=color, linewidth=0.8, alpha=0.8, zorder=3)
    if sample.targets is not None:
        targets = np.asarray(sample.targets[i], dtype=float).reshape(-1, 2)
        targets = targets[np.isfinite(targets).all(axis=1)]  # absent targets are not drawn
        ax.plot(targets[:, 0], targets[:, 1], "x", color=TARGET_COLOR, markersize=7, mew=2, zorder=20)
    ax.set_title(f"{i}: {sample.outcomes[i]}, {n - 1} steps", fontsize=8, color=color, pad=2)


def trajectories(samples: Sequence[RolloutSample], cols: int = 4, title: str | None = None) -> Any:
    """A figure of sample rollouts: one run's in a grid of ``cols`` columns, or several
    runs' one row each (the row named by the run's label)."""
    plt = pyplot()
    samples = [s for s in samples if len(s)]
    if not samples:
        raise ValueError("no rollouts to draw")
    if len(samples) == 1:
        cols = min(cols, len(samples[0]))
        rows = int(np.ceil(len(samples[0]) / cols))
        cells = [(i // cols, i % cols, samples[0], i) for i in range(len(samples[0]))]
    else:
        cols = max(min(cols, len(s)) for s in samples)
        rows = len(samples)
        cells = [(r, i, s, i) for r, s in enumerate(samples) for i in range(min(cols, len(s)))]
    xlim, ylim = _extent(samples)
    ratio = (ylim[1] - ylim[0]) / (xlim[1] - xlim[0])
    names = [textwrap.fill(s.label, LABEL_CHARS) for s in samples]  # long labels wrap: a line each
    label_in = 0.15 + 0.15 * max(n.count("\n") + 1 for n in names) if len(samples) > 1 else 0.0
    width, height = PANEL_IN * cols + label_in, (PANEL_IN * ratio + 0.3) * rows + 0.75
    fig, axes = plt.subplots(rows, cols, figsize=(width, height), squeeze=False)
    fig.subplots_adjust(
        left=0.02 + label_in / width,
        right=0.98,
        bottom=0.45 / height,
        top=1 - 0.4 / height,
        wspace=0.05,
        hspace=0.3 / (PANEL_IN * ratio),
    )
    for ax in axes.ravel():
        ax.set_axis_off()
    for r, c, sample, i in cells:
        ax = axes[r, c]
        ax.set_axis_on()
        draw_rollout(ax, sample, i)
        ax.set(xlim=xlim, ylim=ylim, aspect="equal", xticks=[], yticks=[])
        if len(samples) > 1 and c == 0:
            ax.set_ylabel(names[r], fontsize=8)
    seen = {sample.outcomes[i] for _, _, sample, i in cells}
    handles = [plt.Line2D([], [], color=c, linewidth=3, label=o) for o, c in OUTCOME_COLORS.items() if o in seen]
    handles.append(plt.Line2D([], [], color=GOAL_COLOR, linestyle="--", label="goal posture"))
    if any(s.targets is not None and np.isfinite(s.targets).any() for s in samples):
        handles.append(plt.Line2D([], [], color=TARGET_COLOR, marker="x", linestyle="", label="target"))
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=8, frameon=False)
    fig.suptitle(
        title or (samples[0].label if len(samples) == 1 else "sample rollouts"),
        fontsize=10,
        y=1 - 0.08 / height,
        va="top",
    )
    return fig
