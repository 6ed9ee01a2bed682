"""Probe ``gate-clearance`` (§4.8): does a gating unit track the danger of collision?

On ``n`` of the run's evaluation problems, driven closed loop, it pairs the activity of
the gating layer (``layer``, default ``gate``: the ``modular`` architecture's gate unit,
the weight of its collision-avoidance module) at each movement step with the body's
clearance at the posture the network responded to (``body.clearance``: the shortest
distance between the body's checked segments, 0 in contact). Population rows:

- ``pearson_r``, ``spearman_r``: correlation of gate weight with clearance over all
  (trial, step) samples (negative: the gate opens as the arms come close);
- ``within_trial_r``: the mean of each trajectory's own Pearson r (trials with at least
  ``min_steps`` steps and a gate that varies);
- ``gate_near``, ``gate_far``: mean gate weight at clearance below / above ``danger``;
  ``share_near``: the share of samples below it; ``samples``, ``trials``;
- with a danger readout (hidden layer ``danger``, the ``modular`` net's clearance-trained
  avoidance module): ``danger_r`` (its Pearson r with clearance: does the readout still
  track clearance along the net's own trajectories) and ``gate_danger_r`` (gate with
  readout);
- condition ``binned``, step k = clearance bin k of ``bins`` equal bins over [0, 1]
  (clearance ≥ 1 in the last): ``bin_clearance`` (the bin's mean clearance),
  ``gate_by_clearance`` (its mean gate weight), ``danger_by_clearance`` (with a readout),
  ``bin_samples`` — the binned curve of gate weight against clearance.
"""

from __future__ import annotations

import numpy as np
from pydantic import Field

from callosum.api import Component, ProbeConfig, ProbeContext, ProbeResult, RunShape, hookimpl
from callosum.framework.probes import pyplot


class GateClearanceConfig(ProbeConfig):
    n: int = Field(500, ge=1, description="evaluation problems driven")
    layer: str = Field("gate", description="the hidden layer whose first unit is the gate weight")
    danger: float = Field(1 / 3, gt=0, description="near-collision: clearance below this (segment units)")
    min_steps: int = Field(5, ge=2, description="steps a trial needs for its own correlation")
    bins: int = Field(10, ge=1, description="clearance bins over [0, 1] for the binned curve")
    danger_layer: str = Field("danger", description="the danger readout's hidden layer, if the net has one")
    figures: bool = True


def _rank(v: np.ndarray) -> np.ndarray:
    order = np.argsort(v, kind="stable")
    ranks = np.empty(len(v))
    ranks[order] = np.arange(len(v))
    return ranks


def _pearson(a: np.ndarray, b: np.ndarray) -> float:
    if len(a) < 2 or np.std(a) == 0 or np.std(b) == 0:
        return float("nan")
    return float(np.corrcoef(a, b)[0, 1])


def gate_and_clearance(body, rec, layer: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(gate, clearance, trial) per valid movement step of a record: the activity at
    time ``onset + t`` is the response to posture ``t``."""
    cols = np.flatnonzero(rec.units.layer == layer)
    gate = rec.activity[:, rec.onset :, cols[0]].astype(float)
    width = min(gate.shape[1], rec.postures.shape[1])
    gate, postures = gate[:, :width], rec.postures[:, :width]
    valid = np.isfinite(gate) & (np.arange(width)[None] < rec.lengths[:, None]) & np.isfinite(postures).all(-1)
    trial = np.broadcast_to(np.arange(len(gate))[:, None], gate.shape)[valid]
    return gate[valid], body.clearance(postures[valid]), trial


class GateClearance:
    def __init__(self, config: GateClearanceConfig) -> None:
        self.config = config

    def unfit(self, shape: RunShape) -> str | None:
        import torch

        net, n = shape.network, shape.task.n_inputs
        with torch.no_grad():
            _, _, hidden = net.step(torch.zeros(1, n), net.initial_state(1))
        if self.config.layer not in hidden:
            return f"the network has no hidden layer {self.config.layer!r} (layers: {', '.join(hidden)})"
        return None

    def run(self, ctx: ProbeContext) -> ProbeResult:
        cfg = self.config
        rec = ctx.collect(ctx.problems(cfg.n))
        rows = ctx.rows()
        gate, clear, trial = gate_and_clearance(ctx.body, rec, cfg.layer)
        near = clear < cfg.danger
        within = []
        for t in np.unique(trial):
            pick = trial == t
            if pick.sum() >= cfg.min_steps:
                r = _pearson(gate[pick], clear[pick])
                if np.isfinite(r):
                    within.append(r)
        rows.population("pearson_r", _pearson(gate, clear), layer=cfg.layer)
        rows.population("spearman_r", _pearson(_rank(gate), _rank(clear)), layer=cfg.layer)
        rows.population("within_trial_r", np.mean(within) if within else np.nan, layer=cfg.layer)
        rows.population("gate_near", gate[near].mean() if near.any() else np.nan, layer=cfg.layer)
        rows.population("gate_far", gate[~near].mean() if (~near).any() else np.nan, layer=cfg.layer)
        rows.population("share_near", near.mean() if len(near) else np.nan, layer=cfg.layer)
        rows.population("samples", len(gate), layer=cfg.layer)
        rows.population("trials", len(within), layer=cfg.layer)
        danger = None
        if cfg.danger_layer in set(rec.units.layer):
            danger = gate_and_clearance(ctx.body, rec, cfg.danger_layer)[0]
            rows.population("danger_r", _pearson(danger, clear), layer=cfg.danger_layer)
            rows.population("gate_danger_r", _pearson(gate, danger), layer=cfg.layer)
        which = np.minimum((np.clip(clear, 0.0, None) * cfg.bins).astype(int), cfg.bins - 1)
        count = np.bincount(which, minlength=cfg.bins)
        mean = lambda v: np.bincount(which, v, minlength=cfg.bins) / np.where(count, count, np.nan)  # noqa: E731
        steps = np.arange(cfg.bins)
        rows.population("bin_clearance", mean(clear), "binned", steps, layer=cfg.layer)
        rows.population("gate_by_clearance", mean(gate), "binned", steps, layer=cfg.layer)
        if danger is not None:
            rows.population("danger_by_clearance", mean(danger), "binned", steps, layer=cfg.danger_layer)
        rows.population("bin_samples", count, "binned", steps, layer=cfg.layer)
        artifacts = [self._figure(ctx, gate, clear)] if cfg.figures and len(gate) else []
        return ProbeResult(rows, artifacts)

    def _figure(self, ctx: ProbeContext, gate: np.ndarray, clear: np.ndarray) -> tuple:
        plt = pyplot()
        fig, ax = plt.subplots(figsize=(4, 3))
        ax.hexbin(clear, gate, gridsize=40, bins="log", cmap="viridis")
        ax.axvline(self.config.danger, color="w", lw=0.8, ls="--")
        ax.set_xlabel("clearance (segment units)")
        ax.set_ylabel(f"{self.config.layer} weight")
        fig.tight_layout()
        return ctx.figure(fig, "gate_clearance")


@hookimpl
def callosum_probes() -> list[Component]:
    return [
        Component(
            "gate-clearance",
            GateClearance,
            GateClearanceConfig,
            "Correlation of a gating unit's weight with the body's clearance along trajectories (§4.8).",
        )
    ]
