"""Figures already saved (PNG files: a run's probe figures) gathered into one."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from callosum.framework.figures import pyplot

PANEL_IN = 6.0  # width of one panel, inches


def montage(images: Sequence[tuple[str, Path]], title: str = "", cols: int = 2) -> Any:
    """The images ``(caption, path)`` in a grid of ``cols`` columns, each captioned, at
    their own aspect ratio (a row is as tall as its tallest image)."""
    from matplotlib.image import imread

    plt = pyplot()
    if not images:
        raise ValueError("no figures to gather")
    pixels = [imread(str(path)) for _, path in images]
    cols = max(1, min(cols, len(pixels)))
    rows = int(np.ceil(len(pixels) / cols))
    heights = [max(p.shape[0] / p.shape[1] for p in pixels[i * cols : (i + 1) * cols]) for i in range(rows)]
    caption_in = 0.35
    fig = plt.figure(figsize=(PANEL_IN * cols, sum(PANEL_IN * h + caption_in for h in heights) + 0.5))
    grid = fig.add_gridspec(
        rows,
        cols,
        height_ratios=[PANEL_IN * h + caption_in for h in heights],
        left=0.01,
        right=0.99,
        bottom=0.01,
        top=1 - 0.5 / fig.get_figheight(),
        wspace=0.03,
        hspace=0.02,
    )
    for k, ((caption, _), image) in enumerate(zip(images, pixels)):
        ax = fig.add_subplot(grid[k // cols, k % cols])
        ax.imshow(image, interpolation="antialiased")
        ax.set_axis_off()
        ax.set_title(caption, fontsize=9, loc="left")
    fig.suptitle(title, fontsize=11, y=1 - 0.1 / fig.get_figheight(), va="top")
    return fig
