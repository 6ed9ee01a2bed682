"""Probe ``jpca``: rotational population dynamics (Churchland et al. 2012) of the hidden
trajectories along centre-out reaches.

**Conditions.** One fixed start posture: the first hand at the centre of its usual
region (the 2nd–85th percentile box of random-but-hard safe postures, as
``preferred-direction``'s grid; on a body of two effectors the box is cut short of the
midline and the second hand mirrored about it). Per arm (``arms``: effector names, None =
every effector) ``directions`` evenly spaced centre-out reaches of ``distance`` segment
units, that arm's hand alone moving, every other effector given no target (it holds):
a condition is one (arm, direction), and jPCA is fitted per arm, over that arm's
directions (the two arms' reaches are different movements, not conditions of one). A
reach whose target is out of reach is dropped; an arm with fewer than 3 reaches left is
not fitted (``conditions`` says how many there were). Each reach is run ``repeats``
times from the start jittered by ``jitter`` degrees per joint (with optional input
``noise``), and the condition average is the mean of its copies.

**Trajectories.** Hidden activity is recorded through the ordinary closed-loop rollout
(:meth:`ProbeContext.collect`, ``steps`` movement steps at most): a feedforward net's
trajectory is its response along its own movement, a recurrent net's also its own state.
Movement onset is, per trial, the first movement step whose hand speed (the moving
hand's tip displacement over that step) reaches ``onset_fraction`` of the trial's peak
speed; a trial whose hand never moves is dropped (``unmoved``). Each trial's window is
``before`` steps before its movement onset to ``length − before − 1`` steps after it
(``length`` steps in all, a common length). Where the window runs past the trial's last
recorded step it is padded with its last activity (the network as it came to rest), and
where it starts before the record (before the first settle step, or before target onset
of a net without settle steps) with its first: ``padded_after`` and ``padded_before``
are the shares of window steps so padded, over the arm's trials. A fit resting on
mostly padded steps says little.

**Fit.** :func:`callosum.plugins.probes.jpca_fit.jpca` on the condition averages
(condition × time × unit) of each hidden layer (a segregated net's hemispheres are its
layers) and, when the net has more than one layer, of all its units together (layer
``""``): soft normalisation by range + ``soft`` (None: none), mean-centring across
conditions (``centre``), PCA to ``k`` dimensions, ``dZ ≈ Z M`` for unconstrained,
skew-symmetric and symmetric M; every choice is in that module's docstring.

**Rows** (condition = the arm, layer = the fitted layer, ``""`` for all units):
population ``r2_full``, ``r2_skew``, ``r2_sym``, ``ratio`` (R²_skew / R²_full),
``r2_plane``, ``frequency`` (cycles per step of the top jPC plane), ``period`` (steps),
``plane_variance`` (share of the prepared data's variance in the top jPC plane),
``pca_variance``, ``k`` (dimensions used), ``units`` and ``plane_frequency`` (step = plane
index, fastest first); per arm ``conditions``, ``trials``, ``unmoved``, ``onset_step``
(mean movement onset, steps after target onset), ``padded_before``, ``padded_after``;
per unit (layer fits) its loading on the top plane, ``jpc1`` and ``jpc2``. The declared
choices are rows ``declared`` (condition = the config field; ``soft`` NaN when None).

What the numbers decide: ``ratio`` near 1 with ``r2_full`` high says the population's
condition-dependent dynamics are mostly rotational (Churchland et al.'s motor cortex:
about 0.8 of the best linear fit); ``r2_skew`` well below ``r2_sym`` says they are mostly
expansion or decay. The figure shows each arm's condition averages in each fit's top
jPC plane (a circle marks the window's first step).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from pydantic import Field

from callosum.api import Component, ProbeConfig, ProbeContext, ProbeResult, Rows, RunShape, effector_names, hookimpl
from callosum.framework.probes import pyplot
from callosum.plugins.probes import trials
from callosum.plugins.probes.jpca_fit import JPCAFit, jpca
from callosum.plugins.probes.preferred_direction import GAP, hand_target_unfit
from callosum.plugins.tasks.sampling import HardSamplerConfig, sample_safe_postures

MIN_CONDITIONS = 3
"""An arm is fitted only with at least this many reaches left (a rotation needs a spread of states)."""
FIT_ROWS: tuple[str, ...] = ("r2_full", "r2_skew", "r2_sym", "ratio", "r2_plane", "frequency", "period")
FIT_ROWS += ("plane_variance", "pca_variance", "k")
DECLARED: tuple[str, ...] = ("directions", "distance", "repeats", "jitter", "noise", "steps", "before", "length")
DECLARED += ("onset_fraction", "k", "soft", "centre")


class JPCAConfig(ProbeConfig):
    arms: tuple[str, ...] | None = Field(None, min_length=1, description="effectors reaching (None: every one)")
    directions: int = Field(8, ge=MIN_CONDITIONS, description="centre-out reach directions per arm (conditions)")
    distance: float = Field(0.5, gt=0, description="reach length, segment units")
    repeats: int = Field(1, ge=1, description="copies of every reach averaged into its condition")
    jitter: float = Field(0.0, ge=0, description="start-posture jitter of each copy, degrees per joint (sd)")
    noise: float = Field(0.0, ge=0, description="input noise on every step's input (sd, input units)")
    steps: int = Field(60, ge=1, description="movement step budget of these reaches")
    before: int = Field(0, ge=0, description="window steps before movement onset")
    length: int = Field(20, ge=3, description="window length in steps (the common length of every trajectory)")
    onset_fraction: float = Field(
        0.2, gt=0, le=1, description="movement onset: the first step whose hand speed reaches this share of its peak"
    )
    k: int = Field(6, ge=2, description="PCA dimensions jPCA works in (at most the units, rounded down to even)")
    soft: float | None = Field(
        0.1, ge=0, description="soft normalisation: divide each unit by range + soft (None: none)"
    )
    centre: bool = Field(True, description="subtract the cross-condition mean at every time step")
    figures: bool = True


def centre_start(ctx: ProbeContext) -> np.ndarray:
    """The one start posture (n_joints,): the first hand at the centre of its usual
    region; two effectors: the second mirrored about the midline; one: the body's
    ``hand_ik``; more: every other effector at the mean random-but-hard safe posture."""
    body = ctx.body
    box = trials.hand_box(body, ctx.rng, 0, 2.0, 85.0)
    if len(body.effectors) == 2:
        box[0, 1] = min(box[0, 1], body.length / 2 - GAP)
    point = box.mean(1)[None]
    if len(body.effectors) == 2:
        q, ok = trials.mirrored_starts(body, point)
    else:
        rest = np.zeros(body.n_joints)
        if len(body.effectors) > 1:
            rest = sample_safe_postures(body, 2000, ctx.rng, HardSamplerConfig()).mean(0)
        q, ok = trials.one_hand_postures(body, 0, point, rest)
    if not ok[0]:
        raise ValueError("the centre start posture is not valid and safe")
    return q[0]


def reaches(
    ctx: ProbeContext, cfg: JPCAConfig, start: np.ndarray, arms: Sequence[str]
) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray]:
    """The battery: problems, per trial its arm's index, its condition (arm × direction
    index, −1 never) and direction (degrees); targets move with a jittered start's hand."""
    names = effector_names(ctx.body)
    theta = np.arange(cfg.directions) * 360.0 / cfg.directions
    hand = trials.hands(ctx.body, start[None])[0]
    parts, arm_of, cond_of, dir_of = [], [], [], []
    for a in arms:
        h = names.index(a)
        targets = np.full((cfg.directions, len(names), 2), np.nan)
        rad = np.radians(theta)
        targets[:, h] = hand[h] + cfg.distance * np.stack([np.cos(rad), np.sin(rad)], -1)
        _, feasible = trials.hand_problems(ctx.task, ctx.body, np.repeat(start[None], cfg.directions, 0), targets)
        keep = np.flatnonzero(feasible)
        copies = trials.jittered(np.repeat(start[None], len(keep), 0), cfg.repeats, cfg.jitter, ctx.rng)
        copies = copies.reshape(-1, ctx.body.n_joints)
        moved = trials.hands(ctx.body, copies) - hand  # the targets move with the hands
        problems, _ = trials.hand_problems(ctx.task, ctx.body, copies, np.repeat(targets[keep], cfg.repeats, 0) + moved)
        parts.append(problems)
        arm_of.append(np.full(len(copies), h))
        cond_of.append(np.repeat(keep, cfg.repeats))
        dir_of.append(np.repeat(theta[keep], cfg.repeats))
    return trials.stack(parts), np.concatenate(arm_of), np.concatenate(cond_of), np.concatenate(dir_of)


def movement_onset(tips: np.ndarray, lengths: np.ndarray, fraction: float) -> np.ndarray:
    """Per trial the first movement step whose hand speed reaches ``fraction`` of its
    peak (tips: (trial, T, 2) of the moving hand, NaN-padded); −1 where it never moves."""
    speed = np.linalg.norm(np.diff(tips, axis=1), axis=-1)
    speed[np.arange(speed.shape[1])[None] >= (lengths - 1)[:, None]] = 0.0
    speed = np.nan_to_num(speed, nan=0.0)
    peak = speed.max(1) if speed.shape[1] else np.zeros(len(tips))
    first = np.argmax(speed >= fraction * peak[:, None], axis=1) if speed.shape[1] else np.zeros(len(tips), int)
    return np.where(peak > 0, first, -1)


def aligned(
    act: np.ndarray, onset: int, moved: np.ndarray, last: np.ndarray, before: int, length: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(trial, length, unit) windows from ``before`` steps before each trial's movement
    onset ``moved`` (movement steps; time index ``onset + moved``), edge-padded outside
    0 … ``last`` (each trial's last recorded time index); and per trial the number of
    window steps padded before and after."""
    at = onset + moved[:, None] - before + np.arange(length)[None]
    window = np.take_along_axis(act, np.clip(at, 0, last[:, None])[..., None], 1)
    return window, (at < 0).sum(1), (at > last[:, None]).sum(1)


def groups(layers: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """(name, unit mask) of every fitted group: each layer, then all units ("") when there are several."""
    names = list(dict.fromkeys(layers))
    out = [(str(name), layers == name) for name in names]
    return out + ([("", np.ones(len(layers), dtype=bool))] if len(names) > 1 else [])


class JPCA:
    def __init__(self, config: JPCAConfig) -> None:
        self.config = config

    def unfit(self, shape: RunShape) -> str | None:
        reason = hand_target_unfit(shape)
        if reason or shape.body is None or self.config.arms is None:
            return reason
        names = effector_names(shape.body)
        unknown = [a for a in self.config.arms if a not in names]
        return f"no effector {unknown[0]!r}: the body's are {', '.join(names)}" if unknown else None

    def run(self, ctx: ProbeContext) -> ProbeResult:
        cfg = self.config
        names = effector_names(ctx.body)
        arms = list(cfg.arms or names)
        start = centre_start(ctx)
        problems, arm_of, cond_of, dir_of = reaches(ctx, cfg, start, arms)
        direction = np.full((len(arm_of), len(names)), np.nan)
        direction[np.arange(len(arm_of)), arm_of] = dir_of
        labels = np.array([f"{names[a]}:{c}" for a, c in zip(arm_of, cond_of)])
        rec = ctx.collect(
            problems, steps=cfg.steps, condition=labels, direction=direction, noise=cfg.noise, rng=ctx.rng
        )
        tips = trials.hands(ctx.body, rec.postures)  # (trial, T, effector, 2), NaN-padded
        moved = movement_onset(tips[np.arange(len(arm_of)), :, arm_of], rec.lengths, cfg.onset_fraction)
        last = rec.onset + np.maximum(rec.lengths - 1, 1) - 1
        act = rec.activity.astype(float)
        rows, units = ctx.rows(), ctx.units
        shown: dict[str, list[tuple[str, JPCAFit, np.ndarray]]] = {}
        for a in arms:
            mine = (arm_of == names.index(a)) & (moved >= 0)
            rows.population("trials", (arm_of == names.index(a)).sum(), a)
            rows.population("unmoved", ((arm_of == names.index(a)) & (moved < 0)).sum(), a)
            if not mine.any():
                rows.population("conditions", 0, a)
                continue
            window, early, late = aligned(act[mine], rec.onset, moved[mine], last[mine], cfg.before, cfg.length)
            rows.population("onset_step", moved[mine].mean(), a)
            rows.population("padded_before", early.sum() / (cfg.length * mine.sum()), a)
            rows.population("padded_after", late.sum() / (cfg.length * mine.sum()), a)
            kept = np.unique(cond_of[mine])
            rows.population("conditions", len(kept), a)
            if len(kept) < MIN_CONDITIONS:
                continue
            x = np.stack([window[cond_of[mine] == c].mean(0) for c in kept])  # (condition, time, unit)
            shown[a] = []
            for layer, cols in groups(units.layer):
                fit = jpca(x[..., cols], cfg.k, cfg.soft, cfg.centre)
                self._fit_rows(rows, a, layer, str(units.side[cols][0]) if layer else "", fit, np.flatnonzero(cols))
                shown[a].append((layer, fit, kept * 360.0 / cfg.directions))
        for name in DECLARED:
            value = getattr(cfg, name)
            rows.population("declared", np.nan if value is None else float(value), name)
        artifacts = [self._figure(ctx, a, fits) for a, fits in shown.items()] if cfg.figures else []
        return ProbeResult(rows, artifacts)

    @staticmethod
    def _fit_rows(rows: Rows, arm: str, layer: str, side: str, fit: JPCAFit, idx: np.ndarray) -> None:
        for name in FIT_ROWS:
            rows.population(name, getattr(fit, name), arm, layer=layer, side=side)
        rows.population("units", len(idx), arm, layer=layer, side=side)
        steps = np.arange(len(fit.frequencies))
        rows.population("plane_frequency", fit.frequencies, arm, steps, layer=layer, side=side)
        if layer:  # per unit: its loading on the top plane (of its own layer's fit)
            rows.per_unit("jpc1", fit.plane[:, 0], arm, units=idx)
            rows.per_unit("jpc2", fit.plane[:, 1], arm, units=idx)

    def _figure(self, ctx: ProbeContext, arm: str, fits: list[tuple[str, JPCAFit, np.ndarray]]) -> tuple[str, Path]:
        """Per fitted group: the condition averages in its top jPC plane, coloured by direction."""
        plt = pyplot()
        fig, axes = plt.subplots(1, len(fits), figsize=(2.6 * len(fits), 2.8), squeeze=False, layout="constrained")
        cmap = plt.get_cmap("hsv")
        for ax, (layer, fit, theta) in zip(axes[0], fits):
            for c, path in enumerate(fit.projection):
                colour = cmap((theta[c] % 360.0) / 360.0)
                ax.plot(path[:, 0], path[:, 1], color=colour, lw=1)
                ax.plot(path[0, 0], path[0, 1], "o", color=colour, ms=3)
            ax.set_aspect("equal", "datalim")
            ax.set_title(f"{layer or 'all'}: R² skew/full {fit.ratio:.2f}, f {fit.frequency:.3f}", fontsize=7)
            ax.set_xlabel("jPC1", fontsize=7)
            ax.set_ylabel("jPC2", fontsize=7)
            ax.tick_params(labelsize=6)
        fig.suptitle(f"jPCA, {arm} arm reaches", fontsize=8)
        return ctx.figure(fig, f"jpca_{arm}")


@hookimpl
def callosum_probes() -> list[Component]:
    return [
        Component(
            "jpca",
            JPCA,
            JPCAConfig,
            "Rotational population dynamics (jPCA) of centre-out reaches per arm and layer: R² of skew-symmetric, "
            "symmetric and full linear fits, the top rotation plane's variance and frequency.",
        )
    ]
