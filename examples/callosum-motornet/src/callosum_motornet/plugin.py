"""The plugin module the ``callosum`` entry point names: bodies, tasks, the architecture,
the trainer and the probe."""

from __future__ import annotations

from callosum.api import Component, hookimpl
from callosum_motornet.arm26 import Arm26, Arm26Config
from callosum_motornet.bimanual import BimanualArm26, BimanualConfig
from callosum_motornet.closed_loop import MuscleClosedLoop, MuscleLoopConfig
from callosum_motornet.gru import GRUBuilder, GRUConfig
from callosum_motornet.reach import CentreOut, CentreOutConfig, RandomReach, ReachConfig
from callosum_motornet.trainer import BackpropConfig, BackpropTrainer
from callosum_motornet.tuning import Tuning, TuningConfig


@hookimpl
def callosum_bodies() -> list[Component]:
    return [
        Component("motornet-arm26", Arm26, Arm26Config, "MotorNet's muscle-driven arm26: 2 joints, 6 Hill muscles."),
        Component(
            "motornet-bimanual-arm26",
            BimanualArm26,
            BimanualConfig,
            "Two MotorNet arm26 arms mirrored about the midline, 6 muscles each; collisions certified.",
        ),
    ]


@hookimpl
def callosum_tasks() -> list[Component]:
    return [
        Component("motornet-reach", RandomReach, ReachConfig, "MotorNet's random-target reach, per hand."),
        Component("motornet-centre-out", CentreOut, CentreOutConfig, "Centre-out reaching to 8 targets, per hand."),
    ]


@hookimpl
def callosum_architectures() -> list[Component]:
    return [Component("motornet-gru", GRUBuilder, GRUConfig, "MotorNet's policy: one GRU layer, sigmoid readout.")]


@hookimpl
def callosum_trainers() -> list[Component]:
    return [
        Component(
            "motornet-backprop",
            BackpropTrainer,
            BackpropConfig,
            "MotorNet's training: backpropagate the reaching loss through the muscle body over whole movements.",
        )
    ]


@hookimpl
def callosum_probes() -> list[Component]:
    return [
        Component(
            "motornet-tuning",
            Tuning,
            TuningConfig,
            "Centre-out preferred directions (cosine fits, R²) and each hand's reach, optionally with blocks cut.",
        ),
        Component(
            "motornet-closed-loop-fixed-points",
            MuscleClosedLoop,
            MuscleLoopConfig,
            "Fixed points of network and muscle body as one system (the body's full state), classed by the "
            "joint Jacobian, and whether centre-out movements end at a stable one.",
        ),
    ]
