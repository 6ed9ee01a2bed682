"""Plugin hooks. These docstrings are the plugin reference (``callosum plugins --docs``).

Every hook returns a list of :class:`callosum.api.Component` records: a ``name``
unique within its kind, a ``factory`` that takes a validated config, the pydantic
``config`` model (a :class:`callosum.api.ComponentConfig`: unknown keys forbidden) and a
one-line ``summary``; each implementation is decorated with :data:`callosum.api.hookimpl`.
Built-in components under ``plugins/`` use these same hooks; third-party packages
declare an entry point in the ``callosum`` group pointing at a module that implements
some of them::

    [project.entry-points.callosum]
    my_nets = "my_package.callosum_plugin"

Everything a plugin imports is in :mod:`callosum.api`: what each kind's object must
provide (one runtime-checkable protocol per kind, and :class:`callosum.api.Problems`), the
network class :class:`callosum.api.Network` and its optional capabilities, the probe
contract, and :func:`callosum.api.check_component`, which exercises a component against
its contract; ``docs/plugins.md`` has a worked example per kind.
"""

from __future__ import annotations

import pluggy

from callosum.framework.components import Component

hookspec = pluggy.HookspecMarker("callosum")


@hookspec
def callosum_bodies() -> list[Component]:
    """Bodies: their effectors, kinematics, collision geometry and configuration-space maps.

    Contract: :class:`callosum.api.Body`. A body object declares its limbs, ``effectors``
    (a list of :class:`callosum.api.Effector`: name, joints, tip, limits; any number),
    and provides ``n_joints``,
    ``joint_limits``, ``length``, ``thickness``, ``params_hash()``, ``forward(q)`` →
    points (n, P, 2), ``hand_ik(tips)``, ``in_bounds(q)``, ``clearance(q)``,
    ``classify(q)`` → codes (safe/near/colliding/out of bounds),
    ``polyline_check(traj, lengths)`` and ``segment_clear(qa, qb)`` for continuous checks
    of joint-space paths, ``cell_centres``/``grid_labels(resolution)``/``touch_bits`` for
    configuration-space maps, and ``segments`` (index pairs into the points, for
    drawing); optionally its own step dynamics (``DynamicBody``: ``step(q, out, eta)``;
    the default is the kinematic eq. 2, :func:`callosum.api.kinematic_step`), or a state
    that is more than its posture (``StatefulBody``, a muscle-driven arm: ``n_controls``
    network outputs, ``initial_state(q)`` → state at rest at postures q,
    ``step_state(state, out)`` → the next state, ``posture(state)`` → the joint angles
    (n, n_joints) that scoring, goal tests, recordings and figures read; a task may encode
    the whole state, ``StateTask.encode_state(body, state, problems)``), and
    (``TouchBody``, for self-touch tasks) a touch surface: ``arc_length`` and
    ``touching_tip(q, s, radius)``.
    """


@hookspec
def callosum_tasks() -> list[Component]:
    """Tasks (environments): problem samplers, input codes and goal tests.

    Contract: :class:`callosum.api.Task` (optional parts: ``HoldingTask``,
    ``SubsetTask``). The factory is ``factory(config, body)``: a task is built for a
    body, whose effectors shape its inputs and problems. A task object provides ``sample(body, n, rng)`` →
    :class:`callosum.api.Problems`, per-problem arrays (``start`` always; ``goal``,
    ``target_pos`` (arc position, a touch goal), ``targets``/``target_mask``, ``hold`` …
    as the task needs); ``problem_keys`` and
    ``load_problems(arrays)`` for problems files; ``goal_postures(body, problems)``
    (NaN rows where the goal is a touch target); ``reached(body, q, problems,
    strict=False)`` → bool per posture; ``encode(body, q, problems)`` → network input of ``n_inputs`` units;
    ``input_sides`` ({effector name: input units}) for segregated networks;
    ``withheld(problems)`` → the same problems with the target not yet shown (what a
    recurrent network sees while it settles at the start posture; the teacher output
    is then 0); optionally ``holding(body, q, problems)`` (the strict idle-arm rule)
    and ``subsets`` ({name: problems → bool mask}) naming kinds of problem that can be
    scored alone (``evaluation.subset``).
    """


@hookspec
def callosum_planners() -> list[Component]:
    """Motion planners: teachers that turn problems into joint-space trajectories.

    Contract: :class:`callosum.api.Planner`. A planner object provides
    ``plan(body, task, problems, progress=None)`` →
    :class:`callosum.api.Trajectories` (NaN-padded postures and lengths, and
    the intermediate point p at every posture, so that (q, p − q) are teacher pairs).
    """


@hookspec
def callosum_architectures() -> list[Component]:
    """Network architectures: PyTorch modules with named connection blocks.

    Contracts: :class:`callosum.api.ArchitectureBuilder` and the one network class,
    :class:`callosum.api.Network` (its docstring is the network contract). The factory
    receives the config and returns a builder whose ``build(n_inputs, n_outputs, task,
    output_scale)`` gives a ``Network`` subclass: named bias-free blocks
    (``"input->h1"`` …) that probes can read or lesion, and ``step(x, state) → (out,
    state, hidden)`` exposing every hidden layer's activation per step (the units every
    probe names). ``task.input_sides`` says which input units belong to which effector, for
    segregated architectures. Optional capabilities (:data:`callosum.api.CAPABILITIES`;
    whatever needs one a network lacks names the missing member): ``run`` — a builder
    with ``recurrent = True`` is trained through time (``training.sequence``) and its
    network provides ``initial_state(batch)`` and ``run(x, h)`` over a whole sequence,
    inputs (T, B, n_inputs) → outputs (T, B, n_outputs) and hidden activity;
    ``matrices`` — ``matrices()``, the step as one logistic recurrence (what the
    ``fixed-points`` probe needs); ``auxiliary`` — a network trained on pairs provides
    ``auxiliary_targets(body, postures)`` (a target row per training posture, or None)
    and ``auxiliary_loss(x, targets)``, a loss added to the movement loss on every
    minibatch (the ``modular`` net's clearance-trained danger readout).
    """


@hookspec
def callosum_probes() -> list[Component]:
    """Neurophysiology-style probes run on a trained network (lesions, tuning, fields).

    Contract: :class:`callosum.api.Probe`. A probe object provides ``unfit(shape)`` → why
    it cannot run on a run of this :class:`callosum.api.RunShape` (task, untrained
    network), or None — checked when a study is validated; a probe that needs a network
    capability returns :func:`callosum.api.missing_capability`, which names the missing
    member — and ``run(context)`` → :class:`callosum.api.ProbeResult` (tidy rows and
    artifacts) from a :class:`callosum.api.ProbeContext`, whose ``collect`` records
    hidden activity through the ordinary rollout. Study files list
    them per run: ``probes = [{ name = "lesion", blocks = ["h1->out"] }]``.
    """


@hookspec
def callosum_executors() -> list[Component]:
    """Executors: where a study's runs execute (in-process, a process pool, a cluster).

    Contract: :class:`callosum.api.Executor`. An executor object
    provides ``map(fn, items)`` → iterator of ``(item, result or exception)`` in
    completion order; the driver writes each result to the database.
    ``items`` is a lazy iterator (the driver claims a run as it hands it out): take an
    item only when a worker can start it. ``fn`` and the items are picklable.
    """


@hookspec
def callosum_trainers() -> list[Component]:
    """Trainers: ways of training a run's network other than imitating a planner's teacher.

    Contract: :class:`callosum.api.Trainer` (:mod:`callosum.framework.trainers`). A study
    selects one per run, ``trainer = { name = "...", ... }`` (its params are the trainer's
    config); without one a network run imitates its planner (``training``), the default.
    A trainer object provides ``unfit(shape)`` → why it cannot train a run of this
    :class:`callosum.api.RunShape` (task, untrained network, body), or None — checked when
    a study is validated — and ``train(network, body, task, seed)``, which trains the
    network in place, every random draw from ``seed``, and returns its training metrics
    as ``(name, step, value)`` triples. A run with a trainer takes no ``training`` table;
    its ``planner`` is optional and only scores (the step budget and path ratio of the
    evaluation: without one every task gets ``rollout.max_steps``). The trained weights
    are cached by the run's config, trainer table included, and the trainer's code.
    """
