"""Configuration-space map slices (DESIGN §2, :mod:`callosum.framework.plan.cmaps`): the
map's safe / near / colliding cells over two joints, at a few values of the others.

The two joints drawn are one limb's (the body's first effector with two joints), else
the first two; the panels step through low, middle and high cells of the
next two joints (any further joint at its middle cell).
"""

from __future__ import annotations

import textwrap
from itertools import product
from typing import Any, TYPE_CHECKING

import numpy as np

from callosum.framework.figures import pyplot

if TYPE_CHECKING:
    from callosum.framework.contracts import Body

CODES = (("safe", "#f4f4f4"), ("near", "#f2c14e"), ("colliding", "#d62728"))


def slice_joints(body: Body) -> tuple[int, int]:
    """The two joints a slice spans: an effector's, when the body has one of two joints."""
    for effector in body.effectors:
        if len(effector.joints) == 2:
            return int(effector.joints[0]), int(effector.joints[1])
    return 0, 1


def cmap_slices(body: Body, cmap: Any, title: str = "", steps: int = 3) -> Any:
    """Panels of the map ``cmap`` (:class:`~callosum.framework.plan.cmaps.ConfigSpaceMap`
    of ``body``): rows and columns step through ``steps`` cells of the two joints not drawn."""
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    plt = pyplot()
    labels = np.asarray(cmap.labels)
    n_joints, r = labels.ndim, labels.shape[0]
    if n_joints < 2:
        raise ValueError("a configuration-space slice needs at least two joints")
    a, b = slice_joints(body)
    others = [j for j in range(n_joints) if j not in (a, b)]
    stepped, held = others[:2], others[2:]
    picks = np.unique(np.round(np.linspace(r / (2 * steps), r - 1 - r / (2 * steps), steps)).astype(int))
    centres = body.cell_centres(r)
    grid = list(product(picks, repeat=len(stepped)))
    shape = (len(picks), len(picks)) if len(stepped) == 2 else (1, len(grid))
    fig, axes = plt.subplots(
        *shape, figsize=(max(2.3 * shape[1] + 0.4, 4.8), 2.3 * shape[0] + 0.9), squeeze=False, sharex=True, sharey=True
    )
    colors = ListedColormap([c for _, c in CODES])
    lo, hi = cmap.lo, cmap.hi
    for k, cells in enumerate(grid):
        ax = axes.ravel()[k]
        index: list[Any] = [r // 2] * n_joints
        index[a], index[b] = slice(None), slice(None)
        for j, c in zip(stepped, cells):
            index[j] = c
        part = labels[tuple(index)]  # (r, r) over joints a, b in index order
        part = part if a < b else part.T
        ax.imshow(
            np.minimum(part, 2).T,
            origin="lower",
            extent=(lo, hi, lo, hi),
            cmap=colors,
            vmin=0,
            vmax=2,
            interpolation="nearest",
        )
        ax.set_title(", ".join(f"θ{j + 1} = {centres[c]:.0f}°" for j, c in zip(stepped, cells)) or "map", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in axes[-1]:
        ax.set_xlabel(f"θ{a + 1} (°)", fontsize=8)
    for ax in axes[:, 0]:
        ax.set_ylabel(f"θ{b + 1} (°)", fontsize=8)
    held_text = "".join(f", θ{j + 1} = {centres[r // 2]:.0f}°" for j in held)
    fig.legend(
        handles=[Patch(facecolor=c, edgecolor="#999999", label=n) for n, c in CODES],
        loc="lower center",
        ncol=len(CODES),
        fontsize=8,
        frameon=False,
    )
    heading = f"{title}{' — ' if title else ''}configuration space, {r} cells per joint{held_text}"
    fig.suptitle(textwrap.fill(heading, int(fig.get_figwidth() * 11)), fontsize=10)  # ~11 characters an inch
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    return fig
