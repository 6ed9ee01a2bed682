"""Figures of runs and studies: matplotlib on the headless Agg backend.

One module per figure, each drawing from plain data (arrays, result frames) and
returning a matplotlib figure; :mod:`callosum.framework.figures.plot` is what
``callosum plot RUN|STUDY KIND --out F.png`` runs: it finds the data for a KIND and
saves the figure. What is specific to a body (its geometry) is asked from the body
(``forward`` and ``segments``, or its own ``draw``), never assumed here.

- :mod:`~callosum.framework.figures.workspace`: sample trajectories in the workspace
- :mod:`~callosum.framework.figures.outcomes`: outcome bars beside the reference figures
- :mod:`~callosum.framework.figures.curves`: learning curves
- :mod:`~callosum.framework.figures.cmap`: configuration-space map slices
- :mod:`~callosum.framework.figures.montage`: saved figures (a run's probe figures) in one
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from callosum.framework.store.atomic import atomic_path

OUTCOME_COLORS = {
    "reached": "#2a9d4a",
    "colliding": "#d62728",
    "stopped": "#ff9f1c",
    "out of bounds": "#8e44ad",
    "oscillating": "#1f77b4",
}
"""One colour per outcome (DESIGN §7), shared by every figure that shows outcomes."""
OTHER_COLOR = "#555555"
DPI = 90


def pyplot() -> Any:
    """matplotlib.pyplot on the headless Agg backend (no display is ever needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def outcome_color(outcome: str) -> str:
    return OUTCOME_COLORS.get(outcome, OTHER_COLOR)


def save(fig: Any, path: Path, dpi: int = DPI) -> Path:
    """Write ``fig`` to ``path`` atomically (whole or not at all), in the format its
    suffix names (``.png``; also ``.pdf``, ``.svg``), and close it."""
    plt = pyplot()
    path = Path(path)
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=dpi, format=path.suffix.lower().lstrip(".") or "png")
    finally:
        plt.close(fig)
    return path
