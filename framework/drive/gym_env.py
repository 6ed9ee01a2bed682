"""A ``gymnasium.Env`` over a body and a task, so RL and NeuroGym-style code can drive
the body (``pip install 'callosum[gym]'``), and its vectorised twin.

``reset`` samples one problem of the task; ``step(action)`` moves the posture by the
body's own step (eq. 2 by default, q ← q + m shortened to η when |m| > η), with the joint
move m = η·a degrees for an action a in [-1, 1] per joint, and scores the step by the
scorer's own rules (DESIGN §7; the collision test certified along the step). The
episode *terminates* when the posture collides, leaves the joint limits or reaches the
goal, or when |m| < ``stop`` (*stopped*, no move, as a rollout stops); it is *truncated*
after ``max_steps`` moves (*oscillating*, the budget used). The observation is the
task's input code of the posture and problem (what a network of the task sees),
float32, in the task's ``input_bounds`` (default [-1, 1]). The reward is 1 on reaching,
−1 on colliding or leaving the limits, else ``−step_cost``. ``info`` holds ``outcome``
(None while the episode runs), ``posture``, ``steps`` and the ``problem``. Both spaces
are bounded: ``gymnasium.utils.env_checker.check_env`` passes without a warning. Every
body works (its ``effectors`` and joints give the spaces' shapes).

>>> from callosum.framework.drive.gym_env import BodyTaskEnv
>>> env = BodyTaskEnv(task="posture-to-posture")
>>> obs, info = env.reset(seed=0)
>>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

:meth:`BodyTaskEnv.for_run` makes the environment of a finished network run: the run's
body, task and rollout, and ``env.network``, the run's network exactly as it was scored
(:func:`callosum.framework.drive.scored.scored_network`); ``env.act()`` is its action,
its recurrent state settled at each ``reset`` (the run's settle steps, target withheld)
and carried from step to step, so that ``env.step(env.act())`` drives the body as the
run's rollouts do. :class:`~callosum.framework.drive.gym_vector.BodyTaskVectorEnv` steps
N problems as one numpy batch (:func:`vector_for_run` for a run's). Both are registered
with gymnasium as ``callosum/BodyTask-v0``: ``gym.make("callosum/BodyTask-v0",
body="one-arm-planar")``, ``gym.make_vec(..., num_envs=64, vectorization_mode="vector_entry_point")``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from callosum.framework.configs import RolloutConfig
from callosum.framework.drive.gym_vector import BodyTaskVectorEnv, EpisodeBatch, NetworkPolicy, as_rows, components
from callosum.framework.store.db import DEFAULT_URL

if TYPE_CHECKING:
    from callosum.framework.drive.scored import ScoredNetwork
    from callosum.framework.study import RunSpec

ENV_ID = "callosum/BodyTask-v0"
__all__ = ["ENV_ID", "BodyTaskEnv", "BodyTaskVectorEnv", "vector_for_run"]


class BodyTaskEnv(gym.Env):
    """One problem of ``task`` per episode, driven by eq. 2 on ``body`` (plugin names,
    with their config params); ``eta``, ``stop`` and ``max_steps`` as in a run's
    ``rollout`` table; ``strict``: reached under the task's strict reading."""

    metadata = {"render_modes": []}

    def __init__(
        self,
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
        self.body, self.task = components(body, task, body_params, task_params)
        self.batch = EpisodeBatch(
            self.body, self.task, 1, eta=eta, stop=stop, max_steps=max_steps, step_cost=step_cost, strict=strict
        )
        self.eta, self.stop, self.max_steps = self.batch.eta, self.batch.stop, self.batch.max_steps
        self.step_cost, self.strict = self.batch.step_cost, strict
        self.observation_space = self.batch.observation_space()
        self.action_space = self.batch.action_space()
        self._network: ScoredNetwork | None = None
        self.policy: NetworkPolicy | None = None

    @property
    def network(self) -> ScoredNetwork | None:
        """The run's network (:meth:`for_run`), driving :meth:`act`; None without one."""
        return self._network

    @network.setter
    def network(self, net: ScoredNetwork | None) -> None:
        self._network = net
        self.policy = None if net is None else NetworkPolicy(net.model, net.settle, self.batch)

    @property
    def q(self) -> np.ndarray:
        """The posture (n_joints,), degrees."""
        return self.batch.q[0]

    @property
    def steps(self) -> int:
        return int(self.batch.steps[0])

    @property
    def outcome(self) -> str | None:
        return self.batch.outcome[0]

    @property
    def problem(self) -> dict[str, np.ndarray]:
        """The episode's problem: the task's arrays, one row."""
        return self.batch.rows(np.array([0]))

    @classmethod
    def for_run(cls, run: str, db: str = DEFAULT_URL, study: str | None = None, **kw: Any) -> BodyTaskEnv:
        """The environment of finished network run ``run`` (a key or unique prefix;
        ``study`` for a key in several studies): its body and task with their params, its
        rollout's ``eta``, ``stop`` and ``max_steps``; ``env.network`` is the run's network
        exactly as it was scored (its verified weights, lesions included, its settle steps:
        a :class:`~callosum.framework.drive.scored.ScoredNetwork`), driving :meth:`act`.
        ``kw``: the other options (``step_cost``, ``strict``). Raises KeyError when the
        run trained no network."""
        spec, options = _run_options(run, db, study)
        env = cls(**options, **kw)
        env.network = _scored(spec, env.body, env.task, db, study)
        return env

    def _info(self) -> dict[str, Any]:
        return {"outcome": self.outcome, "posture": self.q.copy(), "steps": self.steps, "problem": self.problem}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """A new problem: sampled from the task (``self.np_random``), or
        ``options["problem"]`` (the task's problem arrays, one row); a run's network
        settles here (:meth:`act`)."""
        super().reset(seed=seed)
        given = (options or {}).get("problem")
        problem = self.batch.sample(1, self.np_random) if given is None else as_rows(self.body, given, 1)
        self.batch.start(np.array([0]), problem)
        if self.policy is not None:
            self.policy.reset(np.array([0]))
        return self.batch.observe()[0], self._info()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        if self.outcome is not None:
            raise RuntimeError(f"the episode ended ({self.outcome}): call reset()")
        rewards, terminated, truncated = self.batch.step(np.array([0]), np.asarray(action)[None])
        return self.batch.observe()[0], float(rewards[0]), bool(terminated[0]), bool(truncated[0]), self._info()

    def act(self, obs: np.ndarray | None = None) -> np.ndarray:
        """The run's network's action for ``obs`` (default: the current observation), its
        state carried on: ``env.step(env.act())`` is one step of the run's rollout."""
        if self.policy is None:
            raise RuntimeError("no network: BodyTaskEnv.for_run(RUN) makes an environment with one")
        batch = self.batch.observe() if obs is None else np.asarray(obs, dtype=np.float32)[None]
        return self.policy.act(batch)[0]


def _run_options(run: str, db: str, study: str | None) -> tuple[RunSpec, dict[str, Any]]:
    """Finished network run ``run``'s spec and the environment options its config gives
    (its body and task with their params, its rollout)."""
    from callosum.framework.store import results as R

    spec = R.run_spec(run, db=db, study=study)
    if spec.architecture is None or spec.rollout is None:
        raise KeyError(f"run {spec.key} trained no network")
    r = spec.rollout
    parts = {"body": spec.body.name, "task": spec.task.name, "body_params": spec.body.params}
    return spec, parts | {"task_params": spec.task.params, "eta": r.eta, "stop": r.stop, "max_steps": r.max_steps}


def _scored(spec: RunSpec, body: Any, task: Any, db: str, study: str | None) -> ScoredNetwork:
    from callosum.framework.drive.scored import scored_network
    from callosum.framework.store import results as R

    return scored_network(spec, body, task, weights=R.artifact(spec.key, "weights", db=db, study=study))


def vector_for_run(
    run: str, num_envs: int, db: str = DEFAULT_URL, study: str | None = None, **kw: Any
) -> BodyTaskVectorEnv:
    """:meth:`BodyTaskEnv.for_run`'s vectorised twin: ``num_envs`` problems of run
    ``run``'s body and task, its network (``envs.network``) driving ``envs.act()``."""
    spec, options = _run_options(run, db, study)
    envs = BodyTaskVectorEnv(num_envs, **options, **kw)
    envs.network = _scored(spec, envs.body, envs.task, db, study)
    return envs


if ENV_ID not in gym.registry:
    gym.register(
        ENV_ID,
        entry_point="callosum.framework.drive.gym_env:BodyTaskEnv",
        vector_entry_point="callosum.framework.drive.gym_env:BodyTaskVectorEnv",
    )
