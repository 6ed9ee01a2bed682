"""Probe ``preferred-direction`` (Georgopoulos; dissertation Figs. 22–29).

From start hand positions on a workspace grid, each hand is sent ``distance`` segment
units in one of ``directions`` evenly spaced directions under the movement conditions:
one per effector of the body, named by it (unilateral: that hand alone moves, every
other effector has no target and holds still; ``left`` / ``right`` on the two-arm
body), and on a body of two effectors the bimanual ones: ``parallel`` (both hands the
same direction), ``opposite``, ``symmetric`` (mirror images about the vertical midline)
and ``interactive`` (opposite directions from postures whose effectors are within
``near`` of each other). ``conditions`` = None (the default) runs every condition the
body has; a body without two effectors has no bimanual conditions (skipped there, and
``unfit`` refuses a config that names one). Grid starts put the first hand on a grid;
with two effectors the second at the mirror image of the first (so every condition but
``interactive`` shares its start locations), with one the hand's posture is
``body.hand_ik``'s (a redundant limb's, e.g. ``three-link-planar``: the one posture its
documented redundancy rule picks; the jittered copies move off it by ``jitter``), and
with more, every other effector at the mean random-but-hard safe posture.

Each unit's response is its mean activity over the ``initial`` steps after target onset
(``*_initial``) and over the whole movement (``*_movement``); per unit × start ×
condition b0 + b·cos(θ − θpd) is fitted by linear regression with a permutation p-value.
Bimanual conditions are fitted against the first hand's direction (condition name) and
the second's (``name@<second effector>``, e.g. ``parallel@right``). Trials vary by
``repeats`` copies of each trial with the start jittered by ``jitter`` degrees per joint,
the targets moving with the hands so that directions stay exact (and optional input
``noise``). The estimates (pd, b0, b, r2,
depth, cosine share) describe the network's responses as recorded; every test is run on
those responses plus the declared trial noise ``response_noise`` (sd in activity units,
independent per unit and trial: the variability a recorded neuron has and a
deterministic network lacks), so that a p-value can fail; see docs/decisions.md.

What the tests decide, per unit × start × condition (Georgopoulos et al. 1982's two
steps): *tuned* (``tuned_*``) — the response depends on the movement direction: the
permutation one-way ANOVA over directions (trials shuffled across directions) gives
``anova_p`` < ``alpha`` **and** the range of the direction means (``depth_*``) is at
least ``depth`` activity units; *cosine-tuned* (``cosine_tuned_*``) — tuned **and** the
first harmonic (the cosine fit) carries at least ``min_cosine_share`` of the
direction-dependent variance (``cosine_share_*``: the fit's sum of squares over the
between-direction sum of squares of the direction means). ``p_*`` is the cosine fit's own
permutation p (of R²); PD changes are bootstrapped from the noisy responses. A PD is read
only where the unit is cosine-tuned: the Rayleigh test, PD ranges, the two hands'
circular correlation (``left_right_circular_corr_*`` on the two-arm body) and PD changes
use cosine-tuned fits; ``fraction_tuned_both_arms`` (two effectors) uses *tuned*. The
criteria are in the rows as ``declared`` (condition = the config field).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from pydantic import Field

from callosum.api import (
    Component,
    ProbeConfig,
    ProbeContext,
    ProbeResult,
    Rows,
    RunShape,
    effector_names,
    hookimpl,
)
from callosum.framework.probes import unit_panels
from callosum.plugins.probes import stats, trials
from callosum.plugins.tasks.sampling import HardSamplerConfig, sample_safe_postures

BIMANUAL: tuple[str, ...] = ("parallel", "opposite", "symmetric", "interactive")
"""The conditions that move two effectors together (bodies of two effectors only)."""
WINDOWS = ("initial", "movement")
GAP = 0.25  # segment units between the first hand and the midline at mirrored grid starts


def conditions_of(names: Sequence[str], asked: Sequence[str] | None = None) -> tuple[str, ...]:
    """The conditions run on a body whose effectors are ``names``: ``asked`` (None: every
    effector alone, then the bimanual ones) less the bimanual ones where the body has
    not two effectors. ValueError for a name that is neither an effector nor bimanual."""
    wanted = (*names, *BIMANUAL) if asked is None else tuple(asked)
    unknown = [c for c in wanted if c not in names and c not in BIMANUAL]
    if unknown:
        raise ValueError(
            f"no condition {unknown[0]!r}: the body's effectors are {', '.join(names)}; bimanual: {', '.join(BIMANUAL)}"
        )
    return tuple(c for c in wanted if c in names or len(names) == 2)


def hand_directions(condition: str, theta: np.ndarray, names: Sequence[str]) -> np.ndarray:
    """(k, n_effectors) movement direction of each hand (NaN = no target) for reference
    angles θ, on a body whose effectors are ``names``: an effector's own condition moves
    it alone; a bimanual one (two effectors) moves both."""
    nan = np.full_like(theta, np.nan)
    if condition in names:
        cols = [theta if name == condition else nan for name in names]
    elif condition in BIMANUAL and len(names) == 2:
        cols = list(
            {
                "parallel": (theta, theta),
                "opposite": (theta, theta + 180.0),
                "symmetric": (theta, 180.0 - theta),
                "interactive": (theta, theta + 180.0),
            }[condition]
        )
    else:
        raise ValueError(f"condition {condition!r} is not one of this body's ({', '.join(names)})")
    return np.stack(cols, -1) % 360.0


class DirectionTrialsConfig(ProbeConfig):
    """The trial battery shared by preferred-direction and bimanual."""

    grid: int = Field(4, ge=1, description="start locations: grid × grid first-hand positions")
    directions: int = Field(8, ge=3, description="evenly spaced movement directions")
    distance: float = Field(1 / 3, gt=0, description="target distance from the hand, segment units")
    repeats: int = Field(4, ge=1, description="jittered copies of every trial")
    jitter: float = Field(1.0, ge=0, description="start-posture jitter, degrees per joint (sd)")
    noise: float = Field(0.0, ge=0, description="input noise on every step's input (sd, input units)")
    response_noise: float = Field(
        0.01, ge=0, description="trial noise the tests are decided against (sd, activity units, per unit and trial)"
    )
    initial: int = Field(5, ge=1, description="steps after target onset in the initial response")
    steps: int = Field(60, ge=1, description="movement step budget of these trials")
    shuffles: int = Field(500, ge=0, description="permutations per significance test")
    alpha: float = Field(0.05, gt=0, lt=1, description="significance level")
    depth: float = Field(0.02, ge=0, description="least modulation (range of direction means) counted")


class PreferredDirectionConfig(DirectionTrialsConfig):
    conditions: tuple[str, ...] | None = Field(
        None,
        min_length=1,
        description="effector names (each alone) and bimanual conditions (parallel, opposite, symmetric, "
        "interactive: two effectors only); None: every one the body has",
    )
    near: float = Field(0.4, gt=0, description="interactive starts: effectors closer than this (segment units)")
    min_cosine_share: float = Field(
        0.8, ge=0, le=1, description="cosine-tuned: least share of the direction-dependent variance in the cosine"
    )
    bootstrap: int = Field(200, ge=0, description="resamples for the CI of PD changes")
    figures: bool = True


def hand_target_unfit(shape: RunShape) -> str | None:
    if not trials.states_hand_targets(shape.task):
        return "the task cannot state a hand target (needs a visual-target or posture-to-posture task)"
    return None


def grid_starts(ctx: ProbeContext, cfg: DirectionTrialsConfig) -> tuple[np.ndarray, np.ndarray]:
    """Start postures on a grid of first-hand positions (the hand's usual region, its
    2nd–85th percentile box) and their hands (S, n_effectors, 2). Two effectors: the
    second hand mirrored about the midline, the box cut ``GAP`` short of it so that the
    hands do not meet. One: the hand's posture by ``body.hand_ik`` (a redundant limb's
    rule). More: every other effector at the mean random-but-hard safe posture. Only
    valid, safe starts are kept."""
    body = ctx.body
    box = trials.hand_box(body, ctx.rng, 0, 2.0, 85.0)
    if len(body.effectors) == 2:
        box[0, 1] = min(box[0, 1], body.length / 2 - GAP)
        q, ok = trials.mirrored_starts(body, trials.grid_points(box, cfg.grid))
    else:
        rest = np.zeros(body.n_joints)
        if len(body.effectors) > 1:
            rest = sample_safe_postures(body, 2000, ctx.rng, HardSamplerConfig()).mean(0)
        q, ok = trials.one_hand_postures(body, 0, trials.grid_points(box, cfg.grid), rest)
    return q[ok], trials.hands(body, q[ok])


def direction_battery(
    ctx: ProbeContext, cfg: DirectionTrialsConfig, blocks: dict[str, tuple[np.ndarray, np.ndarray]]
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Trials for named blocks {name: (starts (S, n_joints), hand directions (S, K,
    n_effectors))}: each start × direction tuple × repeat, starts jittered and targets
    moved with the hands (so every trial's direction is exact); starts whose nominal
    targets are not all reachable are dropped. Returns the trials' problems, per-trial
    directions (n, n_effectors) and condition labels, and {name: kept starts (S',)} as
    indices into its starts."""
    j, e = ctx.body.n_joints, len(ctx.body.effectors)
    parts, dirs, labels, kept = [], [], [], {}
    for name, (start, direction) in blocks.items():
        s, k = direction.shape[:2]
        hand = trials.hands(ctx.body, start)
        rad = np.radians(direction)
        targets = hand[:, None] + cfg.distance * np.stack([np.cos(rad), np.sin(rad)], -1)  # (S, K, E, 2)
        _, feasible = trials.hand_problems(ctx.task, ctx.body, np.repeat(start, k, 0), targets.reshape(-1, e, 2))
        keep = feasible.reshape(s, k).all(1)
        kept[name] = np.flatnonzero(keep)
        jit = trials.jittered(np.repeat(start[keep], k, 0).reshape(-1, k, j), cfg.repeats, cfg.jitter, ctx.rng)
        moved = trials.hands(ctx.body, jit.reshape(-1, j)) - np.repeat(hand[keep], k * cfg.repeats, 0)
        tgt = np.repeat(targets[keep][:, :, None], cfg.repeats, 2).reshape(-1, e, 2) + moved  # keep the direction
        problems, _ = trials.hand_problems(ctx.task, ctx.body, jit.reshape(-1, j), tgt)
        parts.append(problems)
        dirs.append(np.repeat(direction[keep][:, :, None], cfg.repeats, 2).reshape(-1, e))
        labels.append(np.full(len(jit.reshape(-1, j)), name))
    return trials.stack(parts), {"direction": np.concatenate(dirs), "condition": np.concatenate(labels)}, kept


def responses(
    ctx: ProbeContext, cfg: DirectionTrialsConfig, problems: dict[str, np.ndarray], labels: dict[str, np.ndarray]
) -> dict[str, np.ndarray]:
    """Record the battery; {window: (trial, unit) response}."""
    rec = ctx.collect(
        problems,
        steps=cfg.steps,
        condition=labels["condition"],
        direction=labels["direction"],
        noise=cfg.noise,
        rng=ctx.rng,
    )
    return {"initial": rec.window(0, cfg.initial), "movement": rec.window(0)}


class PreferredDirection:
    def __init__(self, config: PreferredDirectionConfig) -> None:
        self.config = config

    def unfit(self, shape: RunShape) -> str | None:
        reason = hand_target_unfit(shape)
        if reason or shape.body is None or self.config.conditions is None:
            return reason
        names = effector_names(shape.body)
        try:
            kept = conditions_of(names, self.config.conditions)
        except ValueError as exc:
            return str(exc)
        dropped = [c for c in self.config.conditions if c not in kept]
        if dropped:
            return (
                f"condition {dropped[0]!r} moves two effectors together; "
                f"this body has {len(names)} ({', '.join(names)})"
            )
        return None

    def run(self, ctx: ProbeContext) -> ProbeResult:
        cfg = self.config
        names = effector_names(ctx.body)
        conditions = conditions_of(names, cfg.conditions)
        theta = np.arange(cfg.directions) * 360.0 / cfg.directions
        start, _ = grid_starts(ctx, cfg)
        near = start[:0]
        if len(names) == 2:  # the interactive starts: the two effectors close together
            near = sample_safe_postures(ctx.body, 4000, ctx.rng, HardSamplerConfig())
            clearance = ctx.body.clearance(near)
            closest = np.argsort(clearance)[: max(len(start), 1)]
            near = near[closest][clearance[closest] < cfg.near]
        blocks: dict[str, tuple[np.ndarray, np.ndarray]]  # condition -> (starts, hand directions)
        blocks = {
            c: (
                near if c == "interactive" else start,
                np.broadcast_to(
                    hand_directions(c, theta, names),
                    (len(near if c == "interactive" else start), cfg.directions, len(names)),
                ),
            )
            for c in conditions
        }
        blocks = {c: b for c, b in blocks.items() if len(b[0])}
        problems, labels, kept = direction_battery(ctx, cfg, blocks)
        blocks = {c: b for c, b in blocks.items() if len(kept[c])}  # every start's targets out of reach
        if not blocks:
            raise ValueError("no start location has all its targets within reach")
        resp = responses(ctx, cfg, problems, labels)
        rows, artifacts = ctx.rows(), []
        units = len(rows.units)
        for c, (s, _) in blocks.items():
            hand = trials.hands(ctx.body, s[kept[c]])
            for h, side in enumerate(names):
                rows.population(f"start_{side}_x", hand[:, h, 0], c, np.arange(len(hand)))
                rows.population(f"start_{side}_y", hand[:, h, 1], c, np.arange(len(hand)))
        for window in WINDOWS:
            fits = {}
            for c in blocks:
                y = resp[window][labels["condition"] == c].reshape(len(kept[c]), cfg.directions * cfg.repeats, units)
                y = y.transpose(2, 0, 1)  # (unit, start, trial)
                noisy = stats.recorded(y, cfg.response_noise, ctx.rng)  # one recording of these trials
                for h in range(len(names)):
                    th = hand_directions(c, np.repeat(theta, cfg.repeats), names)[:, h]
                    if np.isnan(th).any():
                        continue
                    label = c if (c in names or h == 0) else f"{c}@{names[h]}"
                    fits[label] = (th, noisy, self._fit(ctx, th, y, noisy))
            self._fit_rows(rows, window, fits)
            self._summaries(rows, ctx, window, fits, kept)
            if cfg.figures and window == "initial":
                artifacts += [
                    self._figure(ctx, c, fits[c][2], trials.hands(ctx.body, blocks[c][0][kept[c]]))
                    for c in blocks
                    if c in fits and len(kept[c])
                ]
        for name in ("alpha", "depth", "min_cosine_share", "response_noise", "noise"):
            rows.population("declared", getattr(cfg, name), name)
        return ProbeResult(rows, artifacts)

    def _fit(self, ctx: ProbeContext, theta: np.ndarray, y: np.ndarray, noisy: np.ndarray) -> dict[str, np.ndarray]:
        """Cosine fit and depth of y (unit, start, trial) at trial directions ``theta``,
        the tests on ``noisy`` (y with the declared trial noise), and the verdicts."""
        cfg = self.config
        fit = stats.cosine_fit(theta, y, ctx.rng, 0)
        fit["p"] = stats.cosine_fit(theta, noisy, ctx.rng, cfg.shuffles)["p"]
        _, groups = np.unique(theta, return_inverse=True)
        n = int(groups.max()) + 1
        _, fit["anova_p"] = stats.anova_pvalue(noisy, groups, n, ctx.rng, cfg.shuffles)
        means = stats.group_means(y, groups, n)
        fit["depth"] = means.max(-1) - means.min(-1)
        fit["tuned"] = (fit["anova_p"] < cfg.alpha) & (fit["depth"] >= cfg.depth)
        fit["cosine_tuned"] = fit["tuned"] & (np.nan_to_num(fit["share"], nan=0.0) >= cfg.min_cosine_share)
        return fit

    def _fit_rows(self, rows: Rows, window: str, fits: dict[str, Any]) -> None:
        for label, (_, _, fit) in fits.items():
            steps = np.arange(fit["pd"].shape[1])
            for name in ("pd", "b0", "b", "r2", "p", "anova_p", "depth", "tuned", "cosine_share", "cosine_tuned"):
                key = "share" if name == "cosine_share" else name
                rows.per_unit(f"{name}_{window}", np.asarray(fit[key], dtype=float), label, steps)

    def _summaries(
        self, rows: Rows, ctx: ProbeContext, window: str, fits: dict[str, Any], kept: dict[str, np.ndarray]
    ) -> None:
        tuned = {label: fit["tuned"] for label, (_, _, fit) in fits.items()}
        sig = {label: fit["cosine_tuned"] for label, (_, _, fit) in fits.items()}  # where a PD is read
        for label, (_, _, fit) in fits.items():
            rows.population(f"tuned_fraction_{window}", tuned[label].mean(), label)
            rows.population(f"cosine_tuned_fraction_{window}", sig[label].mean(), label)
            r, z, p = stats.rayleigh(fit["pd"][sig[label]])
            rows.population(f"rayleigh_R_{window}", r, label)
            rows.population(f"rayleigh_z_{window}", z, label)
            rows.population(f"rayleigh_p_{window}", p, label)
            # posture dependence: the largest PD difference between cosine-tuned starts
            pd = np.where(sig[label], fit["pd"], np.nan)
            spread = np.abs(stats.angle_diff(pd[:, :, None], pd[:, None, :]))
            with np.errstate(invalid="ignore"):
                widest = np.where(
                    np.isfinite(spread).any((1, 2)), np.nanmax(np.nan_to_num(spread, nan=-1.0), (1, 2)), np.nan
                )
            widest[widest < 0] = np.nan
            rows.per_unit(f"pd_range_{window}", widest, label)
            ok = np.isfinite(widest)
            rows.population(
                f"fraction_pd_range_over_90_{window}", (widest[ok] > 90).mean() if ok.any() else np.nan, label
            )
            rows.population(f"max_pd_range_{window}", widest[ok].max() if ok.any() else np.nan, label)
        names = effector_names(ctx.body)
        if len(names) != 2:
            return
        a, b = names
        if a in fits and b in fits:
            either = tuned[a].any(1) | tuned[b].any(1)
            both = tuned[a].any(1) & tuned[b].any(1)
            rows.population(f"fraction_tuned_both_arms_{window}", both[either].mean() if either.any() else np.nan)
            if np.array_equal(kept[a], kept[b]):
                pair = sig[a] & sig[b]
                rows.population(
                    f"{a}_{b}_circular_corr_{window}",
                    stats.circular_corr(fits[a][2]["pd"][pair], fits[b][2]["pd"][pair]),
                )
        for ref, hand in ((a, ""), (b, f"@{b}")):
            for c in ("parallel", "opposite", "symmetric"):
                other = c + hand
                if ref in fits and other in fits and np.array_equal(kept[ref], kept[c]):
                    self._change(rows, ctx, window, f"{ref}>{other}", fits[ref], fits[other], sig[ref] & sig[other])

    def _change(self, rows: Rows, ctx: ProbeContext, window: str, label: str, a: Any, b: Any, both: np.ndarray) -> None:
        """PD change b − a per unit × start with a stratified bootstrap CI (repeats of
        each direction resampled, so every resample keeps all directions) of the
        responses with the declared trial noise."""
        cfg = self.config
        delta = stats.angle_diff(b[2]["pd"], a[2]["pd"])
        lo = hi = np.full_like(delta, np.nan)
        if cfg.bootstrap and cfg.repeats > 1:
            k = cfg.directions * cfg.repeats
            base = np.repeat(np.arange(cfg.directions) * cfg.repeats, cfg.repeats)
            draw = lambda: base + ctx.rng.integers(0, cfg.repeats, size=(cfg.bootstrap, k))  # noqa: E731
            pd_a = stats.cosine_pd(a[0], a[1][..., draw()])
            pd_b = stats.cosine_pd(b[0], b[1][..., draw()])
            offset = stats.angle_diff(stats.angle_diff(pd_b, pd_a), delta[..., None])
            lo, hi = (delta + np.percentile(offset, q, axis=-1) for q in (2.5, 97.5))
        rows.per_unit(f"pd_change_{window}", delta, label, np.arange(delta.shape[1]))
        rows.per_unit(f"pd_change_lo_{window}", lo, label, np.arange(delta.shape[1]))
        rows.per_unit(f"pd_change_hi_{window}", hi, label, np.arange(delta.shape[1]))
        changed = both & (np.abs(delta) > 45) & ((lo > 0) | (hi < 0))
        rows.population(f"fraction_change_over_45_{window}", changed[both].mean() if both.any() else np.nan, label)
        rows.population(f"max_abs_change_{window}", np.abs(delta[both]).max() if both.any() else np.nan, label)

    def _figure(
        self, ctx: ProbeContext, condition: str, fit: dict[str, np.ndarray], hand: np.ndarray
    ) -> tuple[str, Any]:
        """Fig. 22–28 style: one panel per unit, an arrow per start location pointing
        along its PD, length ∝ depth b; grey where the unit is not cosine-tuned there."""
        fig, panels = unit_panels(ctx.units.names())
        names = effector_names(ctx.body)
        h = names.index(condition) if condition in names else 0  # a bimanual condition: the first hand's
        scale = 0.25 / max(float(np.nanmax(fit["b"])), 1e-9)
        for u, ax in enumerate(panels):
            ax.set_axis_off()
            rad = np.radians(fit["pd"][u])
            colour = np.where(fit["cosine_tuned"][u], "k", "0.75")
            ax.quiver(
                hand[:, h, 0],
                hand[:, h, 1],
                scale * fit["b"][u] * np.cos(rad),
                scale * fit["b"][u] * np.sin(rad),
                color=colour,
                angles="xy",
                scale_units="xy",
                scale=1,
                width=0.02,
            )
            ax.set_aspect("equal")
            ax.set_xlim(hand[:, h, 0].min() - 0.3, hand[:, h, 0].max() + 0.3)
            ax.set_ylim(hand[:, h, 1].min() - 0.3, hand[:, h, 1].max() + 0.3)
        fig.suptitle(f"preferred directions, {condition}", fontsize=9)
        return ctx.figure(fig, f"pd_{condition}")


@hookimpl
def callosum_probes() -> list[Component]:
    return [
        Component(
            "preferred-direction",
            PreferredDirection,
            PreferredDirectionConfig,
            "Directional and cosine tuning (θpd, b0, b, R², p; tuned, cosine-tuned) per unit × start × "
            "movement condition (Figs. 22–29).",
        )
    ]
