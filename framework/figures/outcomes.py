"""Outcome bars per label of a study, each beside the study's ``[reference]`` figure:
the data of ``callosum results STUDY`` (:func:`callosum.framework.store.results.grouped`),
with one dot per run (e.g. per seed) where the group has several
(:func:`callosum.framework.store.results.run_values`)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from callosum.framework.figures import OTHER_COLOR, outcome_color, pyplot

RATES = ("reached", "reached_strict", "colliding", "stopped", "out_of_bounds", "oscillating")
REFERENCE_COLOR = "#bbbbbb"


def _color(metric: str) -> str:
    return outcome_color(metric.removesuffix("_strict").replace("_", " "))


def outcomes(
    stats: pd.DataFrame, title: str = "", metrics: tuple[str, ...] = RATES, runs: pd.DataFrame | None = None
) -> Any:
    """One panel per outcome rate, one pair of bars per group of ``stats`` (the frame
    of :func:`~callosum.framework.store.results.grouped`: ``group, metric, n, mean, sd,
    reference``): the mean in % with ± sd over its runs, and the reference below it;
    ``runs`` (``group, metric, value`` per run: :func:`~callosum.framework.store.results.run_values`)
    adds each run of a group of several as a dot on its bar."""
    plt = pyplot()
    shown = [m for m in metrics if m in set(stats["metric"])]
    if not shown:
        raise ValueError("no outcome rates to show")
    groups = list(dict.fromkeys(stats["group"]))
    by = stats.set_index(["group", "metric"])

    def cell(group: str, metric: str, column: str) -> float:
        return float(by.at[(group, metric), column]) if (group, metric) in by.index else float("nan")

    height = 0.42 * len(groups) + 1.3
    fig, axes = plt.subplots(
        1, len(shown), figsize=(2.0 * len(shown) + 3.2, height), sharey=True, squeeze=False, layout="constrained"
    )
    axes = axes[0]
    y = np.arange(len(groups))[::-1].astype(float)
    has_reference = bool(stats["reference"].notna().any())
    bar = 0.38 if has_reference else 0.7
    for ax, metric in zip(axes, shown):
        mean = np.array([100 * cell(g, metric, "mean") for g in groups])
        n = np.array([cell(g, metric, "n") for g in groups])
        sd = np.where(n > 1, [100 * cell(g, metric, "sd") for g in groups], np.nan)
        ref = np.array([100 * cell(g, metric, "reference") for g in groups])
        top = y + (bar / 2 if has_reference else 0)
        spread = np.where(np.isfinite(sd), sd, 0.0)
        ax.barh(
            top,
            np.nan_to_num(mean),
            height=bar,
            color=_color(metric),
            xerr=spread if spread.any() else None,
            error_kw={"elinewidth": 0.8, "capsize": 2},
        )
        if runs is not None:
            for yy, group, count in zip(top, groups, n):
                values = runs[(runs["group"] == group) & (runs["metric"] == metric)]["value"].to_numpy(dtype=float)
                if count > 1 and len(values):
                    offsets = np.linspace(-0.25, 0.25, len(values)) * bar
                    ax.scatter(100 * values, yy + offsets, s=7, color="black", zorder=3, linewidths=0)
        if has_reference:
            ax.barh(
                y - bar / 2,
                np.nan_to_num(ref),
                height=bar,
                color=REFERENCE_COLOR,
                hatch="///",
                edgecolor="white",
                linewidth=0,
            )
        # rates near 0 get a scale of their own: 0 to a little over the largest value shown
        largest = np.nanmax(np.concatenate([mean + spread, ref, [0.0]]))
        right = 100.0 if largest > 50 else max(2.0, 1.25 * float(largest))
        for yy, v, color in [(yy, v, "black") for yy, v in zip(top, mean)] + [
            (yy, v, OTHER_COLOR) for yy, v in zip(y - bar / 2, ref) if has_reference
        ]:
            if np.isfinite(v):
                ax.text(
                    v + 0.015 * right,
                    yy,
                    f"{v:.1f}" if color == "black" else f"{v:.3g}",
                    va="center",
                    fontsize=6.5,
                    color=color,
                )
        ax.set_xlim(0, 1.12 * right)
        ax.set_title(f"{metric} %", fontsize=9)
        ax.tick_params(labelsize=7)
        ax.grid(axis="x", linewidth=0.4, alpha=0.5)
        ax.set_axisbelow(True)
    axes[0].set_yticks(y, [f"{g} (n = {int(np.nanmax([cell(g, m, 'n') for m in shown]))})" for g in groups], fontsize=7)
    if has_reference:
        handles = [
            plt.Rectangle((0, 0), 1, 1, color=outcome_color("reached"), label="this study (mean ± sd)"),
            plt.Rectangle(
                (0, 0),
                1,
                1,
                facecolor=REFERENCE_COLOR,
                hatch="///",
                edgecolor="white",
                label="dissertation ([reference])",
            ),
        ]
        fig.legend(handles=handles, loc="outside lower center", ncol=2, fontsize=7.5, frameon=False)
    fig.suptitle(title, fontsize=10)
    return fig
