"""Probe ``collision-decoder`` (Figs. 9–10): is the collision status of the current posture
readable from the frozen network's hidden units?

A readout (``readout = "nonlinear"``: one hidden layer of ``hidden`` logistic units, one
logistic output; ``"linear"``: logistic regression, what a downstream unit could read in
one synapse) is trained
on ``train`` random-but-focused postures — drawn around the hard sampler's mean with
twice its spread, where the arms are often close — each with a goal (or touch target)
from the run's evaluation problems, to the posture's status (``unsafe``: near or
colliding; or ``colliding`` only). Then the whole configuration space is scanned at
``resolution`` cells per joint (resolution^n_joints cells), each cell centre seen with
``goals`` goals; the readout's
mean output per cell, thresholded at ½, is compared with the true map: cell accuracy,
the confusion matrix (fractions of cells), and the majority-class baseline. A control
readout of the same shape reads the raw network input instead.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import torch
from pydantic import Field

from callosum.api import (
    COLLIDING,
    Component,
    ProbeConfig,
    ProbeContext,
    ProbeResult,
    RunShape,
    SAFE,
    as_problems,
    hookimpl,
    problem_arrays,
)
from callosum.framework.plan.cmaps import config_space_map
from callosum.framework.probes import pyplot
from callosum.plugins.tasks.sampling import HardSamplerConfig


class CollisionDecoderConfig(ProbeConfig):
    status: Literal["unsafe", "colliding"] = "unsafe"
    train: int = Field(20000, ge=10, description="training postures")
    readout: Literal["nonlinear", "linear"] = Field(
        "nonlinear", description="a readout with one hidden layer, or a linear (logistic-regression) one"
    )
    hidden: int = Field(16, ge=1, description="logistic units in the nonlinear readout's hidden layer")
    epochs: int = Field(300, ge=1, description="full-batch Adam steps")
    lr: float = Field(0.02, gt=0)
    resolution: int = Field(10, ge=2, description="scan cells per joint (resolution^n_joints cells)")
    goals: int = Field(100, ge=1, description="goals (or touch targets) per scanned cell")
    chunk: int = Field(50_000, ge=1000, description="scan trials per batch (bounds the activity buffers)")
    figures: bool = True


def readout(features: np.ndarray, labels: np.ndarray, cfg: CollisionDecoderConfig, seed: int) -> torch.nn.Module:
    """Train the readout (features standardised inside it): ``hidden`` logistic units, or
    none (a linear readout)."""
    torch.manual_seed(seed)
    x = torch.as_tensor(features, dtype=torch.float32)
    y = torch.as_tensor(labels, dtype=torch.float32)
    mean, sd = x.mean(0), x.std(0).clamp_min(1e-6)
    net = (
        torch.nn.Sequential(torch.nn.Linear(x.shape[1], 1))
        if cfg.readout == "linear"
        else torch.nn.Sequential(
            torch.nn.Linear(x.shape[1], cfg.hidden), torch.nn.Sigmoid(), torch.nn.Linear(cfg.hidden, 1)
        )
    )
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    loss = torch.nn.BCEWithLogitsLoss()
    z = (x - mean) / sd
    for _ in range(cfg.epochs):
        opt.zero_grad()
        loss(net(z)[:, 0], y).backward()
        opt.step()
    model = torch.nn.Sequential(_Standardise(mean, sd), net, torch.nn.Sigmoid())
    return model.eval()


class _Standardise(torch.nn.Module):
    def __init__(self, mean: torch.Tensor, sd: torch.Tensor) -> None:
        super().__init__()
        self.mean, self.sd = mean, sd

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.sd


class CollisionDecoder:
    def __init__(self, config: CollisionDecoderConfig) -> None:
        self.config = config

    def unfit(self, shape: RunShape) -> str | None:
        return None

    def _label(self, codes: np.ndarray) -> np.ndarray:
        return (codes == COLLIDING) if self.config.status == "colliding" else (codes != SAFE)

    def _features(
        self, ctx: ProbeContext, q: np.ndarray, template: dict[str, np.ndarray]
    ) -> tuple[np.ndarray, np.ndarray]:
        """Hidden activity (n, units) and raw input (n, inputs) at postures q, each with
        the goal of template row i mod len(template)."""
        rows = np.arange(len(q)) % len(template["start"])
        problems = {k: v[rows] for k, v in template.items()} | {"start": q}
        rec = ctx.collect(problems, keep=False, steps=1, scored=False)
        return rec.activity[:, rec.onset], ctx.task.encode(ctx.body, q, as_problems(problems))

    def run(self, ctx: ProbeContext) -> ProbeResult:
        cfg = self.config
        template = problem_arrays(ctx.problems(max(cfg.goals, 100)))
        lo, hi = ctx.body.joint_limits
        j = ctx.body.n_joints
        mean, sd = HardSamplerConfig().means(j), HardSamplerConfig().sd
        q = np.clip(ctx.rng.normal(mean, 2 * sd, size=(cfg.train, j)), lo, hi)
        y = self._label(ctx.body.classify(q))
        hidden, raw = self._features(ctx, q, template)
        seed = int(ctx.rng.integers(2**31))
        decoders = {"hidden": readout(hidden, y, cfg, seed), "input": readout(raw, y, cfg, seed)}
        cmap = config_space_map(ctx.body, cfg.resolution)
        truth = self._label(cmap.labels).ravel()
        centres = ctx.body.cell_centres(cfg.resolution)
        grid = np.stack(np.meshgrid(*[centres] * j, indexing="ij"), -1).reshape(-1, j)
        goal_rows = {k: v[: cfg.goals] for k, v in template.items()}
        prob = {name: np.zeros(len(grid)) for name in decoders}
        cells = np.repeat(np.arange(len(grid)), cfg.goals)
        for lo_i in range(0, len(cells), cfg.chunk):  # bounded memory: the scan is cells × goals trials
            c = cells[lo_i : lo_i + cfg.chunk]
            h, x = self._features(ctx, grid[c], {k: np.roll(v, -(lo_i % cfg.goals), 0) for k, v in goal_rows.items()})
            with torch.no_grad():
                for name, feats in (("hidden", h), ("input", x)):
                    out = decoders[name](torch.as_tensor(feats, dtype=torch.float32))[:, 0].numpy()
                    np.add.at(prob[name], c, out / cfg.goals)
        rows = ctx.rows()
        rows.population("unsafe_cells" if cfg.status == "unsafe" else "colliding_cells", truth.mean())
        rows.population("majority_accuracy", max(truth.mean(), 1 - truth.mean()))
        for name, p in prob.items():
            pred = p > 0.5
            rows.population("accuracy", (pred == truth).mean(), name)
            for label, cell in (
                ("tn", ~truth & ~pred),
                ("fp", ~truth & pred),
                ("fn", truth & ~pred),
                ("tp", truth & pred),
            ):
                rows.population(label, cell.mean(), name)
            with torch.no_grad():
                feats = hidden if name == "hidden" else raw
                train = decoders[name](torch.as_tensor(feats, dtype=torch.float32))[:, 0].numpy() > 0.5
            rows.population("train_accuracy", (train == y).mean(), name)
        artifacts = [self._figure(ctx, truth, prob)] if cfg.figures else []
        return ProbeResult(rows, artifacts)

    def _figure(self, ctx: ProbeContext, truth: np.ndarray, prob: dict[str, np.ndarray]) -> tuple:
        """Slices of the map over two joints (θ1 × θ(j/2+1): θ1 × θ3 of four joints, the
        whole map of two), every other joint at one cell, three such cells (the same for
        all of them: θ2 = θ4 of four joints): the true map beside both readouts."""
        plt = pyplot()
        r, j = self.config.resolution, ctx.body.n_joints
        across = j // 2  # the second axis shown
        rest = [k for k in range(1, j) if k != across]
        maps = {"true map": truth.astype(float), **{f"readout ({k})": v for k, v in prob.items()}}
        picks = sorted({r // 4, r // 2, (3 * r) // 4}) if rest else [0]
        fig, axes = plt.subplots(len(picks), len(maps), figsize=(2.2 * len(maps), 2.2 * len(picks)), squeeze=False)
        for i, k in enumerate(picks):
            for col, (title, m) in enumerate(maps.items()):
                ax = axes[i, col]
                cut = tuple(k if axis in rest else slice(None) for axis in range(j))
                ax.imshow(np.atleast_2d(m.reshape((r,) * j)[cut]), origin="lower", vmin=0, vmax=1, cmap="magma")
                ax.set_xticks([]), ax.set_yticks([])
                held = "=".join(f"θ{axis + 1}" for axis in rest)
                ax.set_title(f"{title}, {held} cell {k}" if rest else title, fontsize=7)
        fig.supxlabel(f"θ{across + 1}", fontsize=8)
        fig.supylabel("θ1", fontsize=8)
        return ctx.figure(fig, "collision_map")


@hookimpl
def callosum_probes() -> list[Component]:
    return [
        Component(
            "collision-decoder",
            CollisionDecoder,
            CollisionDecoderConfig,
            "Readout of posture collision status from frozen hidden units vs the true map (Figs. 9–10).",
        )
    ]
