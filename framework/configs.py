"""Configs of network runs: how to train on the teacher data and how to drive the body.

Kept free of torch so that reading and validating a study stays fast.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

Count = Annotated[int, Field(strict=True, gt=0)]


class RelabelConfig(BaseModel):
    """Training on the network's own rollouts (DAgger-style): after the teacher-forced
    epochs, each round rolls the network out closed-loop on ``problems`` training tasks,
    branches each rollout at a random step, asks the planner for the way on from there,
    and trains ``epochs`` more epochs (at ``lr``) on the teacher data plus these
    sequences — for a recurrent network the network's own prefix (no loss) then the
    planner's continuation; for a stateless one the continuation's pairs alone.
    ``strict`` rolls out and keeps continuations under the task's strict reading of
    "reached", so the branch points include the postures a network visits between the
    loose and the strict goal (None: the loose reading; None rather than False keeps
    the run keys of earlier relabelled runs)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    rounds: Count = 2
    problems: Count = 4000
    epochs: Count = 10
    lr: Annotated[float, Field(gt=0)] = 1e-3
    strict: bool | None = None
    branch_from: Annotated[float, Field(gt=0, lt=1)] | None = Field(
        None,
        description="draw each branch step from the rollout's last (1 - branch_from) of steps, "
        "e.g. 0.5: its second half (None: from any step after the first)",
    )


class SelectConfig(BaseModel):
    """Keeping the network by what it does rather than by its loss: after every epoch the
    network is rolled out closed-loop on (up to) ``problems`` of the validation
    trajectories' tasks — training-stream tasks that no epoch trains on — and the epoch,
    of any phase, that reaches the most is kept; early stopping counts epochs without a
    better reached fraction. ``strict`` scores under the task's strict reading. The
    validation loss is still computed and stored; it only stops choosing."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    problems: Count = 2000
    strict: bool = False


class NearContactConfig(BaseModel):
    """Extra loss weight on teacher postures near contact: each teacher sample weighs
    1 + ``gain`` · exp(−clearance / ``scale``) (clearance: the body's shortest distance
    between checked segments), settle and hold steps 1; rescaled so that the teacher
    set's mean sample weight is unchanged. Why: collisions are the recurrent nets' main
    failure, and near contact a small output error is the difference between a glancing
    pass and a collision."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    gain: Annotated[float, Field(gt=0)] = Field(description="extra weight at contact (clearance 0)")
    scale: Annotated[float, Field(gt=0)] = Field(0.05, description="clearance at which the extra weight falls to 1/e")


class SequenceConfig(BaseModel):
    """Backpropagation through time on whole teacher trajectories (recurrent networks).

    Each sequence starts with ``settle`` steps at the start posture with the target
    withheld (teacher output 0), then the target appears and the teacher's postures are
    fed in order (teacher forcing). ``noise`` perturbs the posture input by a random
    walk-like (AR(1)) offset ε and asks for the corrected output y − ε, which teaches
    the way back to the teacher's path that closed-loop drift needs.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    settle: Annotated[int, Field(strict=True, ge=0)] = Field(
        10,
        description="steps at the start posture before the target appears (§4.7, Fig. 30), "
        "in training and in every rollout",
    )
    delay: Annotated[int, Field(strict=True, ge=0)] = Field(
        0, description="training delay: the output d steps later answers each input (dissertation: 4)"
    )
    hold: Annotated[int, Field(strict=True, ge=0)] = Field(
        0, description="steps resting at the final posture after each trajectory (output 0)"
    )
    batch: Count = Field(128, description="trajectories per minibatch")
    noise: Annotated[float, Field(ge=0)] = Field(0.0, description="sd of the posture-input offset ε, degrees")
    noise_correlation: Annotated[float, Field(ge=0, lt=1)] = Field(
        0.9, description="AR(1) coefficient of ε from step to step (0 = independent)"
    )
    clip: Annotated[float, Field(gt=0)] = Field(1.0, description="gradient-norm clip per minibatch")
    idle_weight: Annotated[float, Field(gt=0)] | None = Field(
        None,
        description="loss weight on the outputs of an idle arm (its goal posture is its start: no "
        "target), against 1 for the others; the weights are rescaled to mean 1 over the teacher set",
    )
    relabel: RelabelConfig | None = Field(None, description="then train on the network's own rollouts")
    near_contact: NearContactConfig | None = Field(
        None, description="weigh teacher samples near contact more in the loss (off: every sample alike)"
    )
    chain: Annotated[int, Field(strict=True, ge=2)] | None = Field(
        None,
        description="continuous movement (§4.1): train on chains of this many consecutive teacher "
        "trajectories (the task's continuous sampler: each goal is the next start, with its holds), the "
        "state carried from one movement to the next; settle only before the first",
    )

    @model_validator(mode="after")
    def _chain_alone(self) -> "SequenceConfig":
        if self.chain is not None and (self.delay or self.relabel is not None):
            raise ValueError("chain trains on teacher chains only: it takes no delay and no relabel")
        return self


class TrainingConfig(BaseModel):
    """Supervised training on a teacher dataset of ``trajectories`` planned trajectories."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    trajectories: Count = 45_000
    dataset_seed: Annotated[int, Field(strict=True, ge=0)] = 0
    target: Literal["gradient", "delta"] = "gradient"
    loss_floor: Annotated[float, Field(gt=0)] = Field(
        5.0,
        description="degrees: each sample's squared error is divided by max(|target|, floor)², "
        "so far-off targets count for their direction and near goals for their exact vector "
        "(a huge floor is plain MSE)",
    )
    optimizer: Literal["adam", "momentum"] = "adam"
    lr: Annotated[float, Field(gt=0)] = 3e-3
    momentum: Annotated[float, Field(ge=0, lt=1)] = 0.9
    layer_lr: dict[str, Annotated[float, Field(gt=0)]] = Field(
        default_factory=dict, description="per-block learning-rate multipliers, e.g. {'input->h1': 4}"
    )
    goal_samples: Annotated[int, Field(strict=True, ge=0)] = Field(
        8, description="extra samples per trajectory near its final posture (see docs/decisions.md)"
    )
    goal_spread: Annotated[float, Field(gt=0)] = Field(2.0, description="their per-joint sd, degrees")
    batch_size: Count = 1024
    epochs: Count = 30
    patience: Count = 8
    validation: Annotated[float, Field(gt=0, lt=0.5)] = 0.05
    lr_decay: Annotated[float, Field(gt=0, le=1)] = 0.92
    sequence: SequenceConfig | None = Field(
        None,
        description="train through time on sequences (filled in for recurrent architectures; "
        "goal_samples and batch_size then do not apply)",
    )
    relabel: RelabelConfig | None = Field(
        None,
        description="then train on the network's own rollouts (stateless networks; recurrent ones "
        "take sequence.relabel)",
    )
    average: Annotated[float, Field(gt=0, lt=1)] | None = Field(
        None,
        description="decay of an exponential moving average of the weights, updated after every step; "
        "the average is what is validated, selected and kept (None: the weights as trained)",
    )
    select: SelectConfig | None = Field(
        None, description="keep the epoch whose closed-loop rollouts reach most (None: least validation loss)"
    )
    strict_teacher: bool | None = Field(
        None,
        description="learn only from the teacher trajectories that reach under the task's strict reading "
        "(an idle arm's hand held at every step, a touch inside the half radius); None keeps every one",
    )
    still_idle_teacher: bool | None = Field(
        None,
        description="hold each idle joint (goal angle = start angle) at its start along the teacher's "
        "path wherever that path stays certified clear and in bounds; None keeps the planner's path",
    )
    subset_weights: dict[str, Annotated[float, Field(gt=0)]] | None = Field(
        None,
        description="loss weight of each named kind of problem (the task's subsets, e.g. the dual task's "
        "{visual = 2}), rescaled to a mean of 1 over the teacher set; other problems weigh 1 before rescaling",
    )

    @model_validator(mode="after")
    def _select_whole_movements(self) -> "TrainingConfig":
        if self.select is not None and self.sequence is not None and self.sequence.chain is not None:
            raise ValueError("select rolls out single movements: it takes no sequence.chain")
        return self


class RolloutConfig(BaseModel):
    """Driving the body with a network (eq. 2): step η along ``out``, or ``out`` itself
    when shorter; *stopped* when |out| < ``stop`` away from the goal; at most ``max_steps``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    eta: Annotated[float, Field(gt=0)] = 1.0
    stop: Annotated[float, Field(gt=0)] = 0.05
    max_steps: Count = 400
    chunk: Count = 20_000
