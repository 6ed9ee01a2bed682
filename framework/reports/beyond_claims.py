"""The Discussion's conjectures (§4.6–4.8) as claims with declared criteria, decided by
the studies beyond the dissertation (studies/beyond/).

A measure here reads a study's run metrics (probe ``"metrics"``: ``reached``,
``colliding`` …, one value per run) or its probe rows, of the run labelled
``"STUDY: LABEL"``; a :class:`~callosum.framework.reports.claim_list.Pair` may compare two
runs (the intact net and its lesioned evaluation are two runs). The thresholds follow
the wording as in :mod:`claim_list` ("keeps the coordination": at least half of the
intact net's reaches; "carries": cutting it loses at least half; "falls back to":
within 5 points; "tracks": a correlation beyond 0.3 in the declared direction). They
were written before the runs at the dissertation's sizes that decide them; the reduced
runs of earlier sessions had been seen (docs/results/beyond.md), and
docs/decisions/probes.md says so. These claims have no untrained or shuffled control:
each is a comparison between trained runs (intact against lesioned, layered against
monolithic), which is its own control.
"""

from __future__ import annotations

from callosum.framework.reports.claim_list import Claim, Criterion, Measure, Pair

METRICS = "metrics"  # the probe name of a run-metric measure
STUDIES = ("commissurotomy", "agenesis", "layered", "modular", "visual_to_touch")


def metric(short: str, study: str, label: str, name: str = "reached") -> Measure:
    """A run metric of the run ``label`` of ``study``."""
    return Measure(short, f"{study}: {label}", METRICS, name)


def _fall(short: str, study: str, before: str, after: str) -> Pair:
    """The fraction of run ``before``'s reaches that run ``after`` loses."""
    return Pair(short, metric("before", study, before), metric("after", study, after), "fall")


def _route(k: int) -> Claim:
    intact, cut, both = (f"subcortical k={k}, {s}" for s in ("intact", "commissure cut", "both cut"))
    return Claim(
        f"(beyond, §4.6) a subcortical route of {k} units keeps the coordination after commissurotomy",
        (
            Criterion(_fall(f"k={k} reached lost, commissure cut", "commissurotomy", intact, cut), "<=", 0.5),
            Criterion(_fall(f"k={k} reached lost, route cut too", "commissurotomy", cut, both), ">=", 0.5),
        ),
    )


def _agenesis(k: int) -> Claim:
    intact, cut = (f"no commissure, route k={k}, {s}" for s in ("intact", "route cut"))
    return Claim(
        f"(beyond, §4.6) with no commissure, a route of {k} units carries the crossing",
        (Criterion(_fall(f"k={k} reached lost, route cut", "agenesis", intact, cut), ">=", 0.5),),
    )


LAYERED = "layered: frozen base + top 12+12 (712 parameters)"
MONOLITHIC = "monolithic feedforward 16+16 (Fig. 6, 708 parameters)"
LESIONED = "layered, top layer lesioned (t1->out, t2->out)"
STRAIGHT = "straight-line planner"
GATED = {
    "without a clearance target": (
        "modular, frozen straight-line goal module (709 parameters)",
        "modular, all modules trained jointly (693 parameters)",
    ),
    "with a clearance-trained avoidance module": (
        "modular, frozen goal module, clearance-trained avoidance (747 parameters)",
        "modular, trained jointly, clearance-trained avoidance (731 parameters)",
    ),
}


def _versus(short: str, study: str, a: str, b: str, name: str = "reached") -> Pair:
    return Pair(short, metric("a", study, a, name), metric("b", study, b, name))


BEYOND: tuple[Claim, ...] = (
    *(_route(k) for k in (2, 4, 8)),
    *(_agenesis(k) for k in (2, 4, 8)),
    Claim(
        "(beyond, §4.8) a net layered on a tenured direct-reaching net learns collision avoidance as well as a "
        "monolithic one",
        (Criterion(_versus("layered − monolithic reached", "layered", LAYERED, MONOLITHIC), ">=", -0.02),),
    ),
    Claim(
        "(beyond, §4.8) with its top layer lesioned, the layered net falls back to direct reaching",
        tuple(
            Criterion(_versus(f"lesioned − straight line {name}", "layered", LESIONED, STRAIGHT, name), "|x|<=", 0.05)
            for name in ("reached", "colliding")
        ),
    ),
    *(
        Claim(
            f"(beyond, §4.8) the gate weighs the modules by context: it rises as clearance falls ({reading})",
            tuple(
                Criterion(
                    Measure(
                        f"gate–clearance r, {label.split(' (')[0]}", f"modular: {label}", "gate-clearance", "pearson_r"
                    ),
                    "<=",
                    -0.3,
                )
                for label in labels
            ),  # fmt: skip
        )
        for reading, labels in GATED.items()
    ),
    Claim(
        "(beyond, §4.7) trained to touch the body site nearest a visual target, the net has coherent bimodal fields",
        tuple(
            Criterion(
                Measure(short, "visual_to_touch: visual-to-touch (visual trials)", "receptive-field", name, "bimodal"),
                ">=",
                threshold,
            )
            for short, name, threshold in (
                ("visual-to-touch mean coherence r", "mean_coherence", 0.3),
                ("visual-to-touch coherent share", "coherent_fraction", 0.5),
            )
        ),
    ),
)
