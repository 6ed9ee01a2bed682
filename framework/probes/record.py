"""Collecting hidden activity for a battery of trials: the one service every probe reads.

Probes ask for trials (problems plus per-trial labels) and analyse the :class:`Record`
this returns; none drives the body itself. The movement is the ordinary closed-loop
rollout (:func:`callosum.framework.drive.rollout.drive` with ``keep_hidden``); only the settle steps
before target onset are stepped here, because ``drive`` does not keep them and they
are what "aligned to target onset" and posture fields need (the state they end in is
exactly the state ``drive`` starts its movement from: both step the same network on the
same withheld input from ``initial_state``).

Record file (``.npz``, :meth:`Record.save` / :meth:`Record.load`):

================  ======================  ===============================================
array             shape                   meaning
================  ======================  ===============================================
activity          (trial, time, unit) f4  hidden activity; time 0 … onset−1 are the settle
                                          steps (target withheld), onset … the movement
                                          steps (the network's response to posture t −
                                          onset); NaN past the last step that moved
                                          the arm (a trial that never moved keeps its
                                          first response)
onset             ()                      index of target onset on the time axis
postures          (trial, T, n_joints)    joint angles (degrees), NaN-padded
lengths           (trial,)                valid postures per trial (the start included)
outcome           (trial,) str            scored outcome (reached, colliding, …)
condition         (trial,) str            the probe's condition label
start             (trial, n_joints)       start posture (degrees)
hands             (trial, n_effectors, 2) each effector's tip at the start (the body's order)
target            (trial, n_effectors, 2) tip targets (NaN where absent or not visual)
target_pos        (trial,)                somatotopic target arc position (NaN if none)
direction         (trial, n_effectors)    movement direction per effector, degrees (NaN if none)
unit_layer        (unit,) str             the unit's layer (``h1``, ``left`` …)
unit_index        (unit,)                 its index within the layer
unit_side         (unit,) str             the effector its layer is named after (segregated
                                          layers: ``left`` / ``right`` on the two-arm body),
                                          else ``all``
unit_blocks       (unit,) str             the blocks carrying its activity out (comma-joined)
================  ======================  ===============================================

The effector axis of ``hands``, ``target`` and ``direction`` is the body's
``effectors`` order (:func:`callosum.framework.effectors.effector_names`).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import torch

from callosum.framework.store.atomic import atomic_path
from callosum.framework.configs import RolloutConfig
from callosum.framework.learn.networks import Network
from callosum.framework.drive.rollout import drive
from callosum.framework.drive.scoring import score
from callosum.framework.effectors import ALL, effector_names, effector_tips

if TYPE_CHECKING:
    from callosum.framework.contracts import Body, Problems, Task


@dataclass(frozen=True)
class Units:
    """Per-unit labels of a network's hidden layers, in the order of ``Network.step``."""

    layer: np.ndarray
    index: np.ndarray
    side: np.ndarray
    blocks: np.ndarray

    def __len__(self) -> int:
        return len(self.layer)

    def names(self) -> list[str]:
        """``layer:index`` per unit (what lesion unit sets name)."""
        return [f"{a}:{i}" for a, i in zip(self.layer, self.index)]


def units_of(model: Network, n_inputs: int, body: Body) -> Units:
    """Label every hidden unit by one step on a zero input (layer names and widths are
    whatever the architecture reports, so any plugin architecture works). A unit's side
    is the name of the body's effector its layer is named after (a segregated net's
    ``left`` / ``right`` layers), else ``all``."""
    sides = set(effector_names(body))
    with torch.no_grad():
        _, _, layers = model.step(torch.zeros(1, n_inputs), model.initial_state(1))
    layer, index, side, blocks = [], [], [], []
    for name, act in layers.items():
        width = act.shape[-1]
        out = ",".join(b for b in model.blocks if b.split("->")[0] == name)
        layer += [name] * width
        index += list(range(width))
        side += [name if name in sides else ALL] * width
        blocks += [out] * width
    return Units(np.array(layer), np.array(index), np.array(side), np.array(blocks))


@dataclass(frozen=True)
class Record:
    """Hidden activity of a battery of trials with per-trial and per-unit labels."""

    activity: np.ndarray
    onset: int
    postures: np.ndarray
    lengths: np.ndarray
    outcome: np.ndarray
    condition: np.ndarray
    start: np.ndarray
    hands: np.ndarray
    target: np.ndarray
    target_pos: np.ndarray
    direction: np.ndarray
    units: Units

    def __len__(self) -> int:
        return len(self.lengths)

    def window(self, first: int, steps: int | None = None) -> np.ndarray:
        """Mean activity (trial, unit) over movement steps ``first`` … ``first+steps−1``
        after onset (to each trial's end if ``steps`` is None), ignoring NaN past the end."""
        lo = self.onset + first
        hi = None if steps is None else lo + steps
        part = self.activity[:, lo:hi]
        with np.errstate(invalid="ignore"):
            count = np.isfinite(part).sum(1)
            return np.where(count > 0, np.nansum(part, 1) / np.maximum(count, 1), np.nan)

    def save(self, path: Path) -> Path:
        """Write the documented ``.npz`` (atomically); see the module docstring."""
        arrays = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "units"}
        arrays |= {f"unit_{f.name}": getattr(self.units, f.name) for f in fields(Units)}
        with atomic_path(Path(path)) as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, **arrays)
        return Path(path)

    @classmethod
    def load(cls, path: Path) -> "Record":
        with np.load(path, allow_pickle=False) as z:
            units = Units(*(z[f"unit_{f.name}"] for f in fields(Units)))
            data = {f.name: z[f.name] for f in fields(cls) if f.name != "units"}
        return cls(**{**data, "onset": int(data["onset"])}, units=units)


class NoisyInput:
    """A task whose encoded input gets Gaussian noise of sd ``noise`` (trial variability
    for deterministic networks); everything else is the wrapped task's."""

    def __init__(self, task: Task, noise: float, rng: np.random.Generator) -> None:
        self._task, self._noise, self._rng = task, noise, rng

    def __getattr__(self, name: str) -> Any:
        return getattr(self._task, name)

    def encode(self, body: Body, q: np.ndarray, problems: Problems) -> np.ndarray:
        x = self._task.encode(body, q, problems)
        return x + self._rng.normal(0.0, self._noise, size=x.shape)


def collect(
    model: Network,
    body: Body,
    task: Task,
    problems: Problems,
    rollout: RolloutConfig,
    *,
    settle: int = 0,
    steps: int | None = None,
    condition: np.ndarray | str = "",
    direction: np.ndarray | None = None,
    noise: float = 0.0,
    rng: np.random.Generator | None = None,
    scored: bool = True,
) -> Record:
    """Drive the network on every problem and record its hidden activity.

    ``steps`` caps the movement (the rollout's step budget); ``noise`` adds input noise
    (needs ``rng``). ``condition`` and ``direction`` are the probe's per-trial labels.
    ``scored=False`` skips scoring (outcome "") for scans that need only the activity.
    """
    n = len(problems["start"])
    if noise and rng is None:
        raise ValueError("input noise needs an rng")
    # the settle pass gets a copy of the noise stream: its first draw is then the same
    # resting input that drive's own settle loop sees first, so both end in one state
    # a NoisyInput is the wrapped task (its other members through __getattr__)
    seen = cast("Task", NoisyInput(task, noise, rng)) if noise and rng is not None else task  # rng: checked above
    resting = cast("Task", NoisyInput(task, noise, copy.deepcopy(rng))) if noise and rng is not None else task
    cfg = rollout if steps is None else replace_steps(rollout, steps)
    units = units_of(model, task.n_inputs, body)
    model.eval()
    before = _settle_activity(model, body, resting, problems, settle, len(units))
    traj, hidden = drive(model, body, seen, problems, cfg, keep_hidden=n, settle=settle)
    moving = np.concatenate([hidden[k] for k in dict.fromkeys(units.layer)], axis=-1)
    moving[np.arange(moving.shape[1])[None, :] >= np.maximum(traj.steps, 1)[:, None]] = np.nan
    outcome = np.asarray(score(body, task, problems, traj).outcome, dtype=str) if scored else np.full(n, "")
    start = np.asarray(problems["start"], dtype=float)
    targets = problems.get("targets")
    e = len(body.effectors)
    return Record(
        activity=np.concatenate([before, moving], axis=1).astype(np.float32),
        onset=settle,
        postures=traj.postures,
        lengths=traj.lengths,
        outcome=outcome,
        condition=np.broadcast_to(np.asarray(condition, dtype=str), (n,)).copy(),
        start=start,
        hands=tips_of(body, start),
        target=np.full((n, e, 2), np.nan) if targets is None else np.asarray(targets, dtype=float),
        target_pos=np.asarray(problems.get("target_pos", np.full(n, np.nan)), dtype=float),
        direction=np.full((n, e), np.nan) if direction is None else np.asarray(direction, dtype=float),
        units=units,
    )


def tips_of(body: Body, q: np.ndarray) -> np.ndarray:
    """Each effector's tip (..., n_effectors, 2) at postures q (..., n_joints)."""
    return body.forward(q)[..., effector_tips(body), :]


def replace_steps(rollout: RolloutConfig, steps: int) -> RolloutConfig:
    return rollout.model_copy(update={"max_steps": int(steps)})


@torch.no_grad()
def _settle_activity(model: Network, body: Body, task: Task, problems: Problems, settle: int, width: int) -> np.ndarray:
    """(trial, settle, unit) activity while resting at the start with the target withheld."""
    n = len(problems["start"])
    if not settle:
        return np.zeros((n, 0, width))
    resting = torch.from_numpy(
        task.encode(body, np.asarray(problems["start"], dtype=float), task.withheld(problems)).astype(np.float32)
    )
    state, out = model.initial_state(n), []
    for _ in range(settle):
        _, state, layers = model.step(resting, state)
        out.append(torch.cat(list(layers.values()), dim=-1).numpy())
    return np.stack(out, axis=1)
