"""Learning curves: train and validation loss per epoch, one line per run, coloured by
label (the frame of :func:`callosum.framework.store.results.curves`)."""

from __future__ import annotations

from typing import Any

import pandas as pd

from callosum.framework.figures import pyplot

PANELS = (("train_loss", "training loss"), ("val_loss", "validation loss"))


def curves(frame: pd.DataFrame, title: str = "") -> Any:
    """Two panels (training, validation loss; log scale) over epochs; runs sharing a
    label (seeds) share its colour, the first of them names it in the legend."""
    plt = pyplot()
    if frame.empty:
        raise ValueError("no learning curves to draw")
    frame = frame.assign(_label=frame["label"].fillna("").astype(str))
    labels = list(dict.fromkeys(frame["_label"]))
    cmap = plt.get_cmap("tab10" if len(labels) <= 10 else "tab20")
    colors = {label: cmap(i % cmap.N) for i, label in enumerate(labels)}
    rows = (len(labels) + 2) // 3  # legend rows
    height = 3.6 + 0.2 * rows
    fig, axes = plt.subplots(1, 2, figsize=(10, height), squeeze=False)
    named: set[str] = set()
    for _, part in frame.groupby("run", sort=False):
        label = part["_label"].iloc[0]
        for ax, (column, _) in zip(axes[0], PANELS):
            data = part[["epoch", column]].dropna()
            ax.plot(
                data["epoch"],
                data[column],
                color=colors[label],
                linewidth=1.1,
                alpha=0.85,
                label=label if label not in named and ax is axes[0][0] else None,
            )
        named.add(label)
    for ax, (column, name) in zip(axes[0], PANELS):
        ax.set(xlabel="epoch", ylabel=name, title=name)
        if (frame[column].dropna() > 0).all() and frame[column].notna().any():
            ax.set_yscale("log")
        ax.grid(linewidth=0.4, alpha=0.5)
    handles, names = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, names, loc="lower center", ncol=min(len(names), 3), fontsize=7, frameon=False)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, (0.2 * rows + 0.1) / height, 1, 1))
    return fig
