"""The dynamics under both gymnasium environments, and the vectorised one.

:class:`EpisodeBatch` holds N problems of a task on a body and steps them as numpy
batches by the body's own step (:func:`callosum.framework.effectors.advance`, eq. 2 by
default), each step scored by the scorer's own rules (DESIGN §7, the collision test
certified along the step): :class:`~callosum.framework.drive.gym_env.BodyTaskEnv` is one
row of it, :class:`BodyTaskVectorEnv` N rows (``gymnasium.vector.VectorEnv``; sub-environments
reset on the step after they end, gymnasium's next-step autoreset). :class:`NetworkPolicy`
drives a batch with a network as a rollout does (:func:`callosum.framework.drive.rollout.drive`):
a recurrent network first settles at the start posture with the target withheld, its
state carried from step to step.

An action is one value per joint in [-1, 1], in units of the step bound η: the joint move
is η·a degrees, shortened to η when longer (eq. 2; an action outside the box is taken as
it is, eq. 2 bounds the step anyway). The observation is the task's input code of the
posture and problem, float32, within the task's ``input_bounds`` (default [-1, 1]: the
linear posture code within the joint limits, place codes in [0, 1]), clipped there (a
posture past the limits ends its episode).

>>> from callosum.framework.drive.gym_vector import BodyTaskVectorEnv
>>> envs = BodyTaskVectorEnv(64, body="one-arm-planar")
>>> obs, infos = envs.reset(seed=0)
>>> obs, rewards, terminated, truncated, infos = envs.step(envs.action_space.sample())
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from typing import Any

import gymnasium as gym
import numba
import numpy as np
import torch
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from callosum.framework.configs import RolloutConfig
from callosum.framework.contracts import PROBLEM_FIELDS, as_problems, field_shape
from callosum.framework.drive.scoring import score
from callosum.framework.drive.trajectories import Trajectories
from callosum.framework.effectors import advance
from callosum.framework.plugins import registry

ENDS = ("colliding", "out of bounds", "reached")  # the outcomes a step can decide
REWARD = {"reached": 1.0, "colliding": -1.0, "out of bounds": -1.0}


def components(body: str, task: str, body_params: dict | None, task_params: dict | None) -> tuple[Any, Any]:
    """The built body and task (plugin names, config params)."""
    reg = registry()
    built = reg.get("body", body).build(body_params)
    return built, reg.get("task", task).build(task_params, built)


def as_rows(body: Any, problems: Mapping[str, Any], n: int) -> dict[str, np.ndarray]:
    """Problem arrays of ``n`` rows; a declared field given without its leading axis
    (one problem: ``start`` as (n_joints,)) gets one."""
    out = {}
    for key, value in problems.items():
        array = np.asarray(value)
        if key in PROBLEM_FIELDS and array.ndim == len(field_shape(key, body)):
            array = array[None]
        if len(array) != n:
            raise ValueError(f"problem array {key!r} has {len(array)} rows; expected {n}")
        out[key] = array.copy()
    if "start" not in out:
        raise ValueError("a problem needs its 'start' posture")
    return out


@contextmanager
def one_thread() -> Iterator[None]:
    """numba's parallel kernels (a body's collision sweep) on this thread alone for the
    block: a step's batch is too small for a parallel launch to pay, whose wake-up costs
    more than the work and, on a busy machine, waits for a free core."""
    before = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        yield
    finally:
        numba.set_num_threads(before)


class EpisodeBatch:
    """N episodes of ``task`` on ``body``: their problems, postures, step counts and
    outcomes (None while running); ``eta``, ``stop``, ``max_steps`` as in a run's
    ``rollout``; ``step_cost`` the reward of a step that decides nothing; ``strict``:
    reached under the task's strict reading."""

    def __init__(
        self, body: Any, task: Any, n: int, *, eta: float, stop: float, max_steps: int, step_cost: float, strict: bool
    ) -> None:
        RolloutConfig(eta=eta, stop=stop, max_steps=max_steps)  # the same bounds as a study's
        self.body, self.task, self.n = body, task, int(n)
        self.eta, self.stop, self.max_steps = float(eta), float(stop), int(max_steps)
        self.step_cost, self.strict = float(step_cost), strict
        bounds = getattr(task, "input_bounds", (-1.0, 1.0))
        self.low, self.high = (np.broadcast_to(np.asarray(b, np.float32), (task.n_inputs,)).copy() for b in bounds)
        self.problems: dict[str, np.ndarray] = {}
        self.q = np.zeros((self.n, body.n_joints))
        self.steps = np.zeros(self.n, dtype=np.int64)
        self.outcome = np.full(self.n, None, dtype=object)

    def observation_space(self) -> gym.spaces.Box:
        return gym.spaces.Box(self.low, self.high, (self.task.n_inputs,), np.float32)

    def action_space(self) -> gym.spaces.Box:
        return gym.spaces.Box(-1.0, 1.0, (self.body.n_joints,), np.float32)

    def sample(self, n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        with one_thread():
            return as_rows(self.body, self.task.sample(self.body, n, rng), n)

    def start(self, rows: np.ndarray, problems: Mapping[str, np.ndarray]) -> None:
        """Begin new episodes in ``rows`` on ``problems`` (one row each)."""
        if not self.problems or len(rows) == self.n:
            self.problems = {k: np.array(v) for k, v in problems.items()}
        else:
            for key, value in problems.items():
                self.problems[key][rows] = value
        self.q[rows] = np.asarray(problems["start"], dtype=float)
        self.steps[rows] = 0
        self.outcome[rows] = None

    def rows(self, rows: np.ndarray) -> dict[str, np.ndarray]:
        return {k: v[rows] for k, v in self.problems.items()}

    def observe(self, rows: np.ndarray | slice = slice(None)) -> np.ndarray:
        """The (clipped) input code of ``rows``' postures and problems, float32."""
        problems = self.problems if isinstance(rows, slice) else self.rows(rows)
        code = self.task.encode(self.body, self.q[rows], as_problems(problems))
        return np.clip(code, self.low, self.high).astype(np.float32)

    def step(self, rows: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One step of the running episodes ``rows`` by ``actions`` (len(rows), n_joints):
        (rewards, terminated, truncated). A move shorter than ``stop`` is no move: the
        episode *stopped*, as a rollout stops."""
        out = self.eta * np.asarray(actions, dtype=float).reshape(len(rows), self.body.n_joints)
        size = np.linalg.norm(out, axis=1)
        if not np.isfinite(size).all():
            raise ValueError(f"actions must be finite (got {actions!r})")
        outcome = np.where(size < self.stop, "stopped", "").astype(object)
        go = size >= self.stop
        moving = rows[go]
        if len(moving):
            before = self.q[moving]
            after = advance(self.body, before, out[go], self.eta)
            self.q[moving], self.steps[moving] = after, self.steps[moving] + 1
            budget = np.full(len(moving), self.max_steps)
            segment = Trajectories(np.stack([before, after], axis=1), np.full(len(moving), 2), budget)
            with one_thread():
                scored = score(
                    self.body, self.task, as_problems(self.rows(moving)), segment, strict=self.strict
                ).outcome
            decided = np.logical_or.reduce([scored == end for end in ENDS])
            spent = self.steps[moving] >= self.max_steps
            outcome[go] = np.where(decided, scored, np.where(spent, "oscillating", ""))
        ended = outcome != ""
        outcome[~ended] = None
        self.outcome[rows] = outcome
        truncated = outcome == "oscillating"
        rewards = np.array([REWARD.get(o, 0.0 - self.step_cost) for o in outcome])  # 0.0, not -0.0
        return rewards, ended & ~truncated, truncated


class NetworkPolicy:
    """A network driving a batch's rows as a rollout drives it: ``reset(rows)`` settles
    their state (``settle`` steps at the start posture, the target withheld: what a
    recurrent run does before the target shows), ``act(obs)`` gives each row's action and
    carries the state on. ``model``: a :class:`~callosum.framework.network.Network`."""

    def __init__(self, model: Any, settle: int, batch: EpisodeBatch) -> None:
        self.model, self.settle, self.batch = model, int(settle), batch
        self.state: Any = None
        model.eval()

    @torch.no_grad()
    def reset(self, rows: np.ndarray) -> None:
        b = self.batch
        state = self.model.initial_state(len(rows))
        if self.settle:
            problems = as_problems(b.rows(rows))
            resting = b.task.encode(b.body, np.asarray(problems["start"], float), b.task.withheld(problems))
            resting = torch.from_numpy(resting.astype(np.float32))
            for _ in range(self.settle):
                _, state, _ = self.model.step(resting, state)
        if state is None or len(rows) == b.n:
            self.state = state
        elif torch.is_tensor(state) and torch.is_tensor(self.state):
            self.state = self.state.clone()
            self.state[torch.from_numpy(np.asarray(rows))] = state
        else:
            raise NotImplementedError("a network whose state is no tensor restarts whole batches only")

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        """Actions (n, n_joints) for observations (n, n_inputs): the network's move in
        degrees over η, a move longer than η shortened to η first (the same step under
        the kinematic eq. 2; a body with its own step gets the move as it is, clipped)."""
        b = self.batch
        out, self.state, _ = self.model.step(torch.from_numpy(np.asarray(obs, dtype=np.float32)), self.state)
        move = self.model.degrees(out).double().numpy()
        if getattr(b.body, "step", None) is None:
            size = np.linalg.norm(move, axis=1, keepdims=True)
            move = np.where(size > b.eta, b.eta * move / np.maximum(size, 1e-300), move)
        return np.clip(move / b.eta, -1.0, 1.0).astype(np.float32)


class BodyTaskVectorEnv(VectorEnv):
    """``num_envs`` problems of ``task`` on ``body`` stepped as one numpy batch, with the
    dynamics, rewards and ends of :class:`~callosum.framework.drive.gym_env.BodyTaskEnv`
    (rewards, terminations and truncations are (num_envs,) arrays; ``infos`` holds
    ``outcome`` (None while running; ``_outcome`` marks the sub-environments that ended),
    ``posture`` and ``steps``). A sub-environment that ended is reset on the next step,
    its action then ignored (gymnasium's next-step autoreset). ``network``: a run's
    :class:`~callosum.framework.drive.scored.ScoredNetwork` to drive it with :meth:`act`
    (:func:`~callosum.framework.drive.gym_env.vector_for_run`)."""

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int,
        body: str = "two-arm-planar",
        task: str = "posture-to-posture",
        *,
        body_params: dict[str, Any] | None = None,
        task_params: dict[str, Any] | None = None,
        eta: float = RolloutConfig().eta,
        stop: float = RolloutConfig().stop,
        max_steps: int = RolloutConfig().max_steps,
        step_cost: float = 0.0,
        strict: bool = False,
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs must be at least 1 (got {num_envs})")
        built_body, built_task = components(body, task, body_params, task_params)
        self.batch = EpisodeBatch(
            built_body,
            built_task,
            num_envs,
            eta=eta,
            stop=stop,
            max_steps=max_steps,
            step_cost=step_cost,
            strict=strict,
        )
        self.num_envs = int(num_envs)
        self.single_observation_space = self.batch.observation_space()
        self.single_action_space = self.batch.action_space()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.body, self.task = built_body, built_task
        self._ended = np.zeros(self.num_envs, dtype=bool)
        self._network: Any = None
        self.policy: NetworkPolicy | None = None

    @property
    def network(self) -> Any:
        """The run's network driving :meth:`act` (a ScoredNetwork), or None."""
        return self._network

    @network.setter
    def network(self, net: Any) -> None:
        self._network = net
        self.policy = None if net is None else NetworkPolicy(net.model, net.settle, self.batch)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """New problems for every sub-environment: sampled from the task
        (``self.np_random``), or ``options["problems"]`` (the task's arrays, num_envs rows)."""
        super().reset(seed=seed, options=options)
        given = (options or {}).get("problems")
        every = np.arange(self.num_envs)
        problems = self.batch.sample(self.num_envs, self.np_random) if given is None else given
        self.batch.start(every, as_rows(self.body, problems, self.num_envs))
        if self.policy is not None:
            self.policy.reset(every)
        self._ended[:] = False
        return self.batch.observe(), self._infos(np.zeros(self.num_envs, dtype=bool))

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        actions = np.asarray(actions).reshape(self.num_envs, -1)
        rewards = np.zeros(self.num_envs)
        terminated = np.zeros(self.num_envs, dtype=bool)
        truncated = np.zeros(self.num_envs, dtype=bool)
        restart = np.flatnonzero(self._ended)
        if len(restart):
            self.batch.start(restart, self.batch.sample(len(restart), self.np_random))
            if self.policy is not None:
                self.policy.reset(restart)
        running = np.flatnonzero(~self._ended)
        if len(running):
            r, te, tr = self.batch.step(running, actions[running])
            rewards[running], terminated[running], truncated[running] = r, te, tr
        self._ended = terminated | truncated
        return self.batch.observe(), rewards, terminated, truncated, self._infos(self._ended)

    def act(self, obs: np.ndarray | None = None) -> np.ndarray:
        """The run's network's actions for ``obs`` (default: the current observations),
        its state carried on (settled at each reset)."""
        if self.policy is None:
            raise RuntimeError("no network: set env.network (vector_for_run does)")
        return self.policy.act(self.batch.observe() if obs is None else obs)

    def _infos(self, ended: np.ndarray) -> dict[str, Any]:
        every = np.ones(self.num_envs, dtype=bool)
        return {
            "outcome": self.batch.outcome.copy(),
            "_outcome": ended.copy(),
            "posture": self.batch.q.copy(),
            "_posture": every,
            "steps": self.batch.steps.copy(),
            "_steps": every.copy(),
        }
