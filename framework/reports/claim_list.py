"""The dissertation's claims about its networks' units, each with a declared criterion.

Every claim of §3.3–3.4 and §4.6–4.7 (and the fixed-point claim beyond them) is a list of
criteria (:class:`Criterion`): a number measured from probe rows, a comparison and a threshold. The
thresholds are read from the claim's own words ("most" ≥ 0.5, "some" ≥ 0.1,
"catastrophic" = fewer than half reached …) and were written here before the
three-seed probe runs that decide them (studies/probes/probes.toml); a seed reproduces
a claim when every test holds on it. :mod:`callosum.framework.reports.claims` prints them.
"""

from __future__ import annotations

from collections.abc import Callable
import json
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

FF_P2P, FF_TOUCH = "feedforward, posture-to-posture", "feedforward, self-touching"
FIG16, FIG19 = "visual target (Fig. 16)", "dual task (visual target) (Fig. 19)"
BOTH = "left->right+right->left"  # both commissures, cut together (Table 2's lesioned row)


@dataclass(frozen=True)
class Measure:
    """One number: the probe rows of ``run`` (a label) with this ``name``, ``condition``
    (and ``layer`` and a range of ``steps`` when given), reduced by ``how`` (mean, sum,
    first, last); ``config``:
    only rows of probe configs with these params (rows carry theirs as JSON, ``params``)."""

    short: str
    run: str
    probe: str
    name: str
    condition: str | None = None
    layer: str | None = None
    how: str = "mean"
    config: tuple[tuple[str, Any], ...] = ()
    steps: tuple[int, int] | None = None  # only rows whose step lies in [lo, hi]

    def value(self, rows: pd.DataFrame) -> float:
        sel = rows[(rows["label"] == self.run) & (rows["probe"] == self.probe) & (rows["name"] == self.name)]
        if not len(sel):
            return float("nan")
        if self.config:
            wanted = dict(self.config)
            fits = [p for p in sel["params"].unique() if all(json.loads(p).get(k) == v for k, v in wanted.items())]
            sel = sel[sel["params"].isin(fits)]
        if self.condition is not None:
            sel = sel[sel["condition"] == self.condition]
        if self.layer is not None:
            sel = sel[sel["layer"] == self.layer]
        if self.steps is not None:
            sel = sel[sel["step"].between(*self.steps)]
        values = sel.sort_values("step", kind="stable")["value"].to_numpy(dtype=float)
        if not len(values) or (self.how not in ("first", "last") and np.isnan(values).all()):
            return float("nan")
        if self.how in ("first", "last"):  # along step: a lesion's fraction 0 (intact) or 1
            return float(values[0 if self.how == "first" else -1])
        return float(np.nansum(values) if self.how == "sum" else np.nanmean(values))


@dataclass(frozen=True)
class Pair:
    """A number made of two measures: ``a − b`` (``minus``) or ``(a − b) / a`` (``fall``:
    the fraction by which b is below a); of one run's probe here, or of two runs (the
    claims report reads each measure from its own run's rows)."""

    short: str
    a: Measure
    b: Measure
    op: str = "minus"

    @property
    def run(self) -> str:
        return self.a.run

    @property
    def probe(self) -> str:
        return self.a.probe

    def value(self, rows: pd.DataFrame) -> float:
        return self.combine(self.a.value(rows), self.b.value(rows))

    def combine(self, a: float, b: float) -> float:
        return a - b if self.op == "minus" else (a - b) / a if a else float("nan")


OPS = {">=": lambda v, t: v >= t, "<=": lambda v, t: v <= t, "|x|<=": lambda v, t: abs(v) <= t}


@dataclass(frozen=True)
class Criterion:
    """``measure op threshold`` on one seed's rows (NaN never passes)."""

    measure: Measure | Pair
    op: str
    threshold: float

    def holds(self, value: float) -> bool:
        return bool(np.isfinite(value) and OPS[self.op](value, self.threshold))

    @property
    def text(self) -> str:
        name = f"|{self.measure.short}|" if self.op == "|x|<=" else self.measure.short
        return f"{name} {'<=' if self.op == '|x|<=' else self.op} {self.threshold:g}"


@dataclass(frozen=True)
class Claim:
    statement: str
    criteria: tuple[Criterion, ...]


def _cut(kind: str) -> tuple[tuple[str, Any], ...]:
    """Only the lesion probe's configs that cut this way (``cuts.Cut``)."""
    return (("cut", kind),)


def _both(make: Callable[[str, str], Measure | Pair], op: str, threshold: float) -> tuple[Criterion, ...]:
    """The same test on the feedforward p2p net and the Fig. 16 recurrent net."""
    return tuple(Criterion(make(prefix, run), op, threshold) for prefix, run in (("FF", FF_P2P), ("Fig. 16", FIG16)))


def _h2_fall(prefix: str, run: str) -> Pair:
    before = Measure("before", run, "time-course", "before", "last danger", layer="h2")
    after = Measure("after", run, "time-course", "after", "last danger", layer="h2")
    return Pair(f"{prefix} h2 fall after last danger", before, after, "fall")


WINDOW = 5  # steps averaged at a movement's start or end


def _h2_end(prefix: str, run: str) -> Pair:
    """h2's fall from its first WINDOW movement steps to its last WINDOW (end-aligned)."""
    first = Measure("first 5 steps", run, "time-course", "mean_onset", "onset", "h2", steps=(0, WINDOW - 1))
    last = Measure("last 5 steps", run, "time-course", "mean_end", "end", "h2", steps=(1 - WINDOW, 0))
    return Pair(f"{prefix} h2 fall from onset to end", first, last, "fall")


def _h2_end_change(prefix: str, run: str) -> Pair:
    """h2's change over the movement's last ten steps: the last five against the five before."""
    earlier = Measure("steps -9..-5", run, "time-course", "mean_end", "end", "h2", steps=(1 - 2 * WINDOW, -WINDOW))
    last = Measure("last 5 steps", run, "time-course", "mean_end", "end", "h2", steps=(1 - WINDOW, 0))
    return Pair(f"{prefix} h2 change over the last 10 steps", last, earlier)


def _gain(prefix: str, run: str, readout: str = "nonlinear") -> Pair:
    """How much better collision status reads from the hidden units than from the raw input."""
    config = (("readout", readout),)
    hidden = Measure("hidden", run, "collision-decoder", "accuracy", "hidden", config=config)
    raw = Measure("input", run, "collision-decoder", "accuracy", "input", config=config)
    return Pair(f"{prefix} hidden − posture accuracy ({readout} readout)", hidden, raw)


def _pd(name: str, label: str, condition: str | None = "left") -> Callable[[str, str], Measure]:
    return lambda prefix, run: Measure(f"{prefix} {label}", run, "preferred-direction", name, condition)


CLAIMS: tuple[Claim, ...] = (
    *(
        Claim(
            f"FF {net} hidden layer 2 shuts off once the danger of collision has passed ({reading})",
            (Criterion(fall(net, run), ">=", 0.5),),
        )
        for net, run in (("p2p", FF_P2P), ("self-touching", FF_TOUCH))
        for reading, fall in (("aligned to the last near-collision posture", _h2_fall), ("aligned to the end", _h2_end))
    ),
    Claim(
        "FF self-touching hidden layer 2 stays nearly constant after the last collision point",
        (
            Criterion(
                Measure(
                    "FF touch h2 within-trial sd after", FF_TOUCH, "time-course", "sd_after", "last danger", layer="h2"
                ),
                "<=",
                0.05,
            ),
        ),
    ),
    Claim(
        "FF self-touching hidden layer 2 stays nearly constant at the end of the movement",
        (Criterion(_h2_end_change("FF touch", FF_TOUCH), "|x|<=", 0.05),),
    ),
    *(
        Claim(
            f"collision status is decodable from FF hidden units, not explicitly from recurrent ones ({readout} readout)",
            (
                Criterion(_gain("FF", FF_P2P, readout), ">=", 0.02),
                Criterion(_gain("Fig. 16", FIG16, readout), "<=", 0.02),
            ),
        )
        for readout in ("nonlinear", "linear")
    ),
    Claim(
        "PDs depend strongly on the starting posture, some by 180°",
        _both(_pd("fraction_pd_range_over_90_initial", "share PD range > 90°"), ">=", 0.25)
        + _both(_pd("max_pd_range_initial", "max PD range (°)"), ">=", 135.0),
    ),
    Claim(
        "most units have PDs for either arm",
        _both(_pd("fraction_tuned_both_arms_initial", "tuned for both arms", None), ">=", 0.5),
    ),
    Claim(
        "left and right PDs are uncorrelated",
        _both(_pd("left_right_circular_corr_initial", "left-right circular r", None), "|x|<=", 0.2),
    ),
    Claim(
        "some PDs change by > 45° between conditions",
        _both(_pd("fraction_change_over_45_initial", "share changed > 45°", "left>parallel"), ">=", 0.1),
    ),
    Claim(
        "bilateral responses are weighted sums of unilateral ones",
        _both(lambda prefix, run: Measure(f"{prefix} mean R²", run, "bimanual", "mean_r2"), ">=", 0.8),
    ),
    Claim(
        "no exclusively bilateral units",
        _both(
            lambda p, run: Measure(
                f"{p} exclusively bilateral", run, "bimanual", "count", "exclusively-bilateral", how="sum"
            ),
            "<=",
            0.0,
        ),
    ),
    Claim(
        "posture fields are sharply bounded",
        _both(lambda prefix, run: Measure(f"{prefix} saturated share", run, "posture-field", "saturated"), ">=", 0.5),
    ),
    Claim(
        "somatotopic fields are bilateral and patch-like",
        (
            Criterion(
                Measure("FF touch bilateral share", FF_TOUCH, "receptive-field", "bilateral_fraction", "somatotopic"),
                ">=",
                0.5,
            ),
            Criterion(
                Measure("Fig. 19 bilateral share", FIG19, "receptive-field", "bilateral_fraction", "somatotopic"),
                ">=",
                0.5,
            ),
            Criterion(
                Measure("FF touch patches per unit", FF_TOUCH, "receptive-field", "mean_patches", "somatotopic"),
                ">=",
                1.5,
            ),
        ),
    ),
    Claim(
        "bimodal fields are not coherent",
        (
            Criterion(
                Measure("Fig. 19 mean coherence r", FIG19, "receptive-field", "mean_coherence", "bimodal"), "<=", 0.3
            ),
            Criterion(
                Measure("Fig. 19 coherent share", FIG19, "receptive-field", "coherent_fraction", "bimodal"), "<=", 0.5
            ),
        ),
    ),
    Claim(
        "commissural lesion is catastrophic",
        tuple(
            Criterion(
                Measure(
                    f"Fig. 16 reached, {cut} cut", FIG16, "lesion", "reached", cut, how="last", config=_cut("zero")
                ),
                "<=",
                0.5,
            )
            for cut in ("left->right", "right->left", BOTH)
        ),
    ),
    *(
        Claim(
            f"cutting both commissures folds the arms into one another ({reading})",
            tuple(
                Criterion(
                    Measure(f"{net} folded share", run, "lesion", "folded", BOTH, how="last", config=_cut(cut)),
                    ">=",
                    0.5,
                )
                for net, run in (("Fig. 16", FIG16), ("Fig. 19", FIG19))
            ),
        )
        for cut, reading in (
            ("zero", "cut: weights zeroed"),
            ("rest", "cut: clamped to rest"),
            ("mean", "cut: clamped to the mean"),
        )
    ),
    Claim(
        "direct input→output lesion is disastrous for FF self-touching",
        (
            Criterion(
                Measure("FF touch reached, input->out cut", FF_TOUCH, "lesion", "reached", "input->out", how="last"),
                "<=",
                0.5,
            ),
        ),
    ),
    Claim(
        "(beyond) the settled state sits at a stable fixed point",
        (
            Criterion(Measure("Fig. 16 stable points", FIG16, "fixed-points", "n_stable", "withheld"), ">=", 1.0),
            Criterion(
                Measure("Fig. 16 settled distance", FIG16, "fixed-points", "settled_distance", "withheld"), "<=", 0.05
            ),
        ),
    ),
    Claim(
        "(beyond) stopped-short movements end at a stable fixed point of network and body together",
        (
            Criterion(
                Measure(
                    "Fig. 16 stopped short at a stable point",
                    FIG16,
                    "closed-loop-fixed-points",
                    "stopped_at_stable",
                    "",
                ),
                ">=",
                0.5,
            ),
        ),
    ),
)
