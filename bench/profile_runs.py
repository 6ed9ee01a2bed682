"""Where a table's time goes (issue 31): exclusive seconds per phase of three whole runs.

Why: issue 31 asks to measure before speeding anything up. This runs, in this process
and one after another, the Table 1 posture-to-posture row, the Table 1 self-touching row
(both seed 0, studies/tables/table1.toml) and the Table 2 fully segregated visual-target row
(Fig. 16, seed 0, studies/tables/table2.toml) exactly as the runner's worker does
(``worker.execute(Job(...))``), each in a fresh ``CALLOSUM_CACHE`` (nothing is reused:
teacher set, planner reference, network, map are all computed) and a throw-away run
folder. Timing wrappers are monkeypatched around the functions that implement each
phase; a stack of phase clocks counts nested time once (an inner phase pauses the outer
one), and "other" is the run's wall time less every phase. Nothing under plugins/ or
framework/ is edited.

    .venv/bin/python bench/profile_runs.py            # the dissertation's sizes (~16 min)
    .venv/bin/python bench/profile_runs.py --quick    # scaled down: a smoke test (~1 min)
"""

from __future__ import annotations

import argparse
import functools
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

from _common import ROOT, fresh_cache

# (column, what it holds) in print order; every wrapped function maps to one of these
PHASES: dict[str, str] = {
    "teacher planning": "datasets._generate: the planner's teacher trajectories (map build apart)",
    "map build": "cmaps.config_space_map: the configuration-space map the planners read",
    "dataset assembly": "trajectory_samples, still-idle/strict teacher, pair tensors, sequence store, "
    "auxiliary targets, per-minibatch sequence batches, relabelled rows appended",
    "goal samples": "pairs.goal_samples",
    "minibatch steps": "loop.fit's epochs: forward, backward, optimizer step (+ lr decay, best-weights copy)",
    "validation": "the epoch's validation loss (Objective.validate)",
    "checkpoints": "loop/phases save_checkpoint after every epoch and phase",
    "relabel rollouts": "drive() inside relabel.own_rollout_sequences",
    "relabel planning": "the rest of own_rollout_sequences: the planner's continuations",
    "reference planning": "protocol.planner_reference: the planner on the evaluation problems (step budget)",
    "evaluation rollouts": "drive() of the worker's evaluation (loose, and strict where asked)",
    "scoring": "scoring.score wherever it is called (evaluation, relabelling, strict teacher, reference)",
}
SHORT = {
    "teacher planning": "teach",
    "map build": "map",
    "dataset assembly": "data",
    "goal samples": "goals",
    "minibatch steps": "steps",
    "validation": "val",
    "checkpoints": "ckpt",
    "relabel rollouts": "rl-roll",
    "relabel planning": "rl-plan",
    "reference planning": "ref-plan",
    "evaluation rollouts": "ev-roll",
    "scoring": "score",
}

RUNS = [  # (label as printed, study file, run label, seed)
    ("table1 p2p", "studies/tables/table1.toml", "posture-to-posture", 0),
    ("table1 self-touch", "studies/tables/table1.toml", "self-touching", 0),
    ("table2 visual Fig16", "studies/tables/table2.toml", "visual target (Fig. 16)", 0),
]


class Clocks:
    """Exclusive seconds per phase: entering a phase pauses the one it is nested in."""

    def __init__(self) -> None:
        self.totals: dict[str, float] = {}
        self.stack: list[list[Any]] = []  # [phase, started]

    def reset(self) -> None:
        self.totals = {name: 0.0 for name in PHASES}
        self.stack = []

    def inside(self, phase: str) -> bool:
        return any(entry[0] == phase for entry in self.stack)

    def run(self, phase: str, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        now = time.perf_counter()
        if self.stack:
            outer = self.stack[-1]
            self.totals[outer[0]] += now - outer[1]
        self.stack.append([phase, now])
        try:
            return fn(*args, **kwargs)
        finally:
            end = time.perf_counter()
            name, started = self.stack.pop()
            self.totals[name] += end - started
            if self.stack:
                self.stack[-1][1] = end


CLOCKS = Clocks()


def _rebind(original: Any, wrapper: Any) -> int:
    """Bind ``wrapper`` wherever a loaded callosum module holds ``original`` by name."""
    count = 0
    for module in list(sys.modules.values()):
        if not getattr(module, "__name__", "").startswith("callosum"):
            continue
        for name, value in list(vars(module).items()):
            if value is original:
                setattr(module, name, wrapper)
                count += 1
    return count


def wrap_function(module: Any, name: str, phase: str | Callable[[], str]) -> None:
    original = getattr(module, name)

    @functools.wraps(original)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        return CLOCKS.run(phase() if callable(phase) else phase, original, *args, **kwargs)

    if _rebind(original, wrapper) == 0:
        raise RuntimeError(f"{module.__name__}.{name} is bound nowhere")


def wrap_generator(module: Any, name: str, phase: str) -> None:
    """Time a generator function's work: each of its steps runs in ``phase``."""
    original = getattr(module, name)
    end = object()

    @functools.wraps(original)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        steps = original(*args, **kwargs)
        while (item := CLOCKS.run(phase, next, steps, end)) is not end:
            yield item

    if _rebind(original, wrapper) == 0:
        raise RuntimeError(f"{module.__name__}.{name} is bound nowhere")


def wrap_method(cls: type, name: str, phase: str) -> None:
    original = getattr(cls, name)

    @functools.wraps(original)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        return CLOCKS.run(phase, original, *args, **kwargs)

    setattr(cls, name, wrapper)


def instrument() -> None:
    """Wrap every phase's functions (after the modules that import them by name are loaded)."""
    import callosum.framework.drive.scored  # noqa: F401  (binds evaluate, planner_reference by name)
    import callosum.framework.learn.sequences as sequences
    import callosum.framework.learn.ensemble  # noqa: F401  (binds epoch_loop, relabel_round by name)
    import callosum.framework.learn.ensemble_sequences as ensemble_sequences
    import callosum.framework.learn.training  # noqa: F401
    import callosum.framework.worker  # noqa: F401
    from callosum.framework.drive import protocol, rollout, scoring
    from callosum.framework.learn import auxiliary, checkpoints, datasets, loop, pairs, relabel
    from callosum.framework.learn import ensemble_loop, ensemble_pairs, ensemble_relabel
    from callosum.framework.plan import cmaps
    from callosum.framework.plugins import registry

    registry()  # loads the plugins, so the planners' own imports of config_space_map are bound too
    with fresh_cache():  # building a component must not touch the real cache
        for spec in study_specs(quick=False):
            spec.component("planner")
            spec.component("architecture")

    wrap_function(datasets, "_generate", "teacher planning")
    wrap_function(cmaps, "config_space_map", "map build")
    for name in ("trajectory_samples", "still_idle_demonstrations", "strict_demonstrations"):
        wrap_function(datasets, name, "dataset assembly")
    wrap_function(pairs, "dataset_tensors", "dataset assembly")
    wrap_function(pairs, "split_by_trajectory", "dataset assembly")
    wrap_function(pairs, "goal_samples", "goal samples")
    wrap_method(pairs.Pairs, "append", "dataset assembly")
    wrap_function(auxiliary, "auxiliary_targets", "dataset assembly")
    for name in ("__init__", "batch", "extend"):
        wrap_method(sequences.TeacherSequences, name, "dataset assembly")
    wrap_function(relabel, "own_rollout_sequences", "relabel planning")
    # the seed ensembles (issue 31): a row's epochs, validation, rows and relabelling rounds
    wrap_function(ensemble_loop, "epoch_loop", "minibatch steps")
    wrap_method(ensemble_pairs.Validation, "__call__", "validation")
    wrap_method(ensemble_sequences.Validation, "__call__", "validation")
    wrap_function(ensemble_pairs, "ensemble_rows", "dataset assembly")
    wrap_method(ensemble_pairs.EnsembleRows, "grow", "dataset assembly")
    wrap_function(ensemble_relabel, "new_pairs", "dataset assembly")
    wrap_generator(ensemble_relabel, "relabel_round", "relabel planning")
    wrap_function(protocol, "planner_reference", "reference planning")
    wrap_function(scoring, "score", "scoring")
    wrap_function(checkpoints, "save_checkpoint", "checkpoints")

    def drive_phase() -> str:
        if CLOCKS.inside("relabel planning"):
            return "relabel rollouts"
        if CLOCKS.inside("minibatch steps"):  # training.select's rollouts (none of these three runs)
            return "validation"
        return "evaluation rollouts"

    wrap_function(rollout, "drive", drive_phase)

    original_fit = loop.fit

    @functools.wraps(original_fit)
    def fit(model: Any, objective: Any, *args: Any, **kwargs: Any) -> Any:
        def timed(phase: str, fn: Callable[..., Any] | None) -> Callable[..., Any] | None:
            return None if fn is None else functools.partial(CLOCKS.run, phase, fn)

        wrapped = loop.Objective(
            epoch=timed("minibatch steps", objective.epoch),
            validate=timed("validation", objective.validate),
            samples=objective.samples,
            reached=timed("validation", objective.reached),
        )
        return CLOCKS.run("minibatch steps", original_fit, model, wrapped, *args, **kwargs)

    _rebind(original_fit, fit)


def study_specs(quick: bool) -> list[Any]:
    """The three runs' specs as the studies define them (``quick``: scaled down)."""
    from callosum.framework.study import load_study

    specs = []
    for _, path, label, seed in RUNS:
        runs = [r for r in load_study(ROOT / path).runs if r.label == label and r.seed == seed]
        if len(runs) != 1:
            raise SystemExit(f"{path}: {len(runs)} runs labelled {label!r} with seed {seed}")
        spec = runs[0]
        if quick:
            spec = scaled_down(spec)
        specs.append(spec)
    return specs


def scaled_down(spec: Any) -> Any:
    """The run at smoke-test size: few trajectories, epochs, relabel problems, evaluations."""
    t = spec.training
    update: dict[str, Any] = {"trajectories": 300, "epochs": 2, "patience": 2}
    if t.relabel is not None:
        update["relabel"] = t.relabel.model_copy(update={"rounds": 1, "problems": 100, "epochs": 1})
    if t.sequence is not None and t.sequence.relabel is not None:
        update["sequence"] = t.sequence.model_copy(
            update={"relabel": t.sequence.relabel.model_copy(update={"rounds": 1, "problems": 100, "epochs": 1})}
        )
    evaluation = spec.evaluation.model_copy(update={"n": 200, "record": 0})
    return spec.model_copy(update={"training": t.model_copy(update=update), "evaluation": evaluation})


def profile(spec: Any) -> tuple[dict[str, float], float, str | None]:
    """(exclusive seconds per phase, wall seconds, error) of one run as the worker runs it."""
    from callosum.framework.worker import Job, execute

    with fresh_cache(), tempfile.TemporaryDirectory(prefix="callosum-profile-") as tmp:
        CLOCKS.reset()
        t0 = time.perf_counter()
        outcome = execute(Job(spec, Path(tmp) / spec.key))
        wall = time.perf_counter() - t0
    return dict(CLOCKS.totals), wall, outcome.error


def table(rows: list[tuple[str, dict[str, float], float]]) -> str:
    """Seconds, then % of wall, one row per run; columns the phases, other, wall."""
    heads = [SHORT[p] for p in PHASES] + ["other", "wall"]
    width = max(len(r[0]) for r in rows) if rows else 10
    out = []
    for unit in ("s", "%"):
        out.append(f"{'run (' + unit + ')':{width}s} " + " ".join(f"{h:>8s}" for h in heads))
        for name, totals, wall in rows:
            values = [totals[p] for p in PHASES] + [wall - sum(totals.values()), wall]
            if unit == "%":
                cells = [f"{100 * v / wall:8.1f}" for v in values]
            else:
                cells = [f"{v:8.1f}" for v in values]
            out.append(f"{name:{width}s} " + " ".join(cells))
        out.append("")
    return "\n".join(out)


def reading(rows: list[tuple[str, dict[str, float], float]]) -> str:
    """One line: each run's two largest phases and their share of the wall."""
    parts = []
    for name, totals, wall in rows:
        share = dict(totals, other=wall - sum(totals.values()))
        top = sorted(share.items(), key=lambda kv: -kv[1])[:2]
        parts.append(f"{name}: " + " + ".join(f"{k} {100 * v / wall:.0f}%" for k, v in top))
    return "where the time goes: " + "; ".join(parts)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="scaled-down runs (smoke test, ~1 min)")
    parser.add_argument("--runs", nargs="*", type=int, default=None, help="indices of RUNS to profile (default: all)")
    args = parser.parse_args(argv)
    instrument()
    specs = study_specs(args.quick)
    rows: list[tuple[str, dict[str, float], float]] = []
    failed = False
    for i, ((name, path, label, seed), spec) in enumerate(zip(RUNS, specs)):
        if args.runs is not None and i not in args.runs:
            continue
        print(f"profiling {name}: {path} {label!r} seed {seed} (run {spec.key})", flush=True)
        totals, wall, error = profile(spec)
        if error is not None:
            print(f"{name} FAILED:\n{error}", flush=True)
            failed = True
            continue
        rows.append((name, totals, wall))
        print(f"{name}: {wall:.1f} s wall", flush=True)
        print(table(rows), flush=True)  # so far: a partial table survives an interrupted profile
    print("columns: " + "; ".join(f"{SHORT[p]} = {p}" for p in PHASES))
    print(reading(rows))
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
