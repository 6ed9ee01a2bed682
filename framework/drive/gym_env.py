"""A ``gymnasium.Env`` over a body and a task, so RL and NeuroGym-style code can drive
the body (``pip install 'callosum[gym]'``).

``reset`` samples one problem of the task; ``step(action)`` moves the posture by eq. 2,
q ← q + η·a/|a| if |a| > η else q + a (``a`` in joint degrees), and scores the step by
the scorer's own rules (DESIGN §7; the collision test certified along the step). Actions are joint degrees, within ± the
joints' range (gymnasium's checker recommends [-1, 1]; eq. 2 is kept as in rollouts): the
episode *terminates* when the posture collides, leaves the joint limits or reaches the
goal, or when |a| < ``stop`` (*stopped*); it is *truncated* after ``max_steps`` steps
(*oscillating*, the budget used). The observation is the task's input code of the
posture and problem (what a network of the task sees), float32. The reward is 1 on
reaching, −1 on colliding or leaving the limits, else ``−step_cost``. ``info`` holds
``outcome`` (None while the episode runs), ``posture``, ``steps`` and the ``problem``.

>>> from callosum.framework.drive.gym_env import BodyTaskEnv
>>> env = BodyTaskEnv(task="posture-to-posture")
>>> obs, info = env.reset(seed=0)
>>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

:meth:`BodyTaskEnv.for_run` makes the environment of a finished network run: the run's
body, task and rollout, and ``env.network``, the run's network exactly as it was scored
(:func:`callosum.framework.drive.scored.scored_network`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from callosum.framework.configs import RolloutConfig
from callosum.framework.effectors import advance
from callosum.framework.contracts import as_problems
from callosum.framework.plugins import registry
from callosum.framework.drive.scoring import score
from callosum.framework.drive.trajectories import Trajectories
from callosum.framework.store.db import DEFAULT_URL

if TYPE_CHECKING:
    from callosum.framework.drive.scored import ScoredNetwork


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
        RolloutConfig(eta=eta, stop=stop, max_steps=max_steps)  # the same bounds as a study's
        reg = registry()
        self.body = reg.get("body", body).build(body_params)
        self.task = reg.get("task", task).build(task_params, self.body)
        self.eta, self.stop, self.max_steps = float(eta), float(stop), int(max_steps)
        self.step_cost, self.strict = float(step_cost), strict
        joints = self.body.n_joints
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (self.task.n_inputs,), np.float32)
        lo, hi = (np.asarray(v, dtype=float) for v in self.body.joint_limits)
        span = float(np.max(hi - lo))  # degrees: any move within the joint range (eq. 2 caps it at η)
        self.action_space = gym.spaces.Box(-span, span, (joints,), np.float32)
        self.problem: dict[str, np.ndarray] = {}
        self.q = np.zeros(joints)
        self.steps = 0
        self.outcome: str | None = None
        self.network: ScoredNetwork | None = None  # a run's network, with for_run

    @classmethod
    def for_run(cls, run: str, db: str = DEFAULT_URL, study: str | None = None, **kw: Any) -> BodyTaskEnv:
        """The environment of finished network run ``run`` (a key or unique prefix;
        ``study`` for a key in several studies): its body and task with their params, its
        rollout's ``eta``, ``stop`` and ``max_steps``; ``env.network`` is the run's network
        exactly as it was scored (its verified weights, lesions included, its settle steps:
        a :class:`~callosum.framework.drive.scored.ScoredNetwork`), to drive as a policy or
        to compare with one. ``kw``: the other options (``step_cost``, ``strict``). Raises
        KeyError when the run trained no network."""
        from callosum.framework.drive.scored import scored_network
        from callosum.framework.store import results as R

        spec = R.run_spec(run, db=db, study=study)
        if spec.architecture is None or spec.rollout is None:
            raise KeyError(f"run {spec.key} trained no network")
        r = spec.rollout
        env = cls(
            spec.body.name,
            spec.task.name,
            body_params=spec.body.params,
            task_params=spec.task.params,
            eta=r.eta,
            stop=r.stop,
            max_steps=r.max_steps,
            **kw,
        )
        weights = R.artifact(spec.key, "weights", db=db, study=study)
        env.network = scored_network(spec, env.body, env.task, weights=weights)
        return env

    def _obs(self) -> np.ndarray:
        return self.task.encode(self.body, self.q[None], self.problem)[0].astype(np.float32)

    def _info(self) -> dict[str, Any]:
        problem = {k: np.array(v) for k, v in self.problem.items()}  # the caller's own copy
        return {"outcome": self.outcome, "posture": self.q.copy(), "steps": self.steps, "problem": problem}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """A new problem: sampled from the task (``self.np_random``), or
        ``options["problem"]`` (the task's problem arrays, one row)."""
        super().reset(seed=seed)
        given = (options or {}).get("problem")
        if given is not None:
            self.problem = {
                k: np.asarray(v)[None] if np.ndim(v) < 2 and k in ("start", "goal") else np.asarray(v)
                for k, v in given.items()
            }
        else:
            self.problem = self.task.sample(self.body, 1, self.np_random)
        self.q = np.asarray(self.problem["start"], dtype=float)[0].copy()
        self.steps, self.outcome = 0, None
        return self._obs(), self._info()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        if self.outcome is not None:
            raise RuntimeError(f"the episode ended ({self.outcome}): call reset()")
        a = np.asarray(action, dtype=float).reshape(self.q.shape)
        size = float(np.linalg.norm(a))
        if not np.isfinite(size):
            raise ValueError(f"action must be finite (got {action!r})")
        before, self.q = self.q, advance(self.body, self.q[None], a[None], self.eta)[0]
        self.steps += 1
        segment = Trajectories(np.stack([before, self.q])[None], np.array([2]), np.array([self.max_steps]))
        outcome = str(score(self.body, self.task, as_problems(self.problem), segment, strict=self.strict).outcome[0])
        terminated = truncated = False
        if outcome in ("colliding", "out of bounds", "reached"):
            self.outcome, terminated = outcome, True
        elif size < self.stop:
            self.outcome, terminated = "stopped", True
        elif self.steps >= self.max_steps:
            self.outcome, truncated = "oscillating", True
        reward = {"reached": 1.0, "colliding": -1.0, "out of bounds": -1.0}.get(self.outcome or "", -self.step_cost)
        return self._obs(), reward, terminated, truncated, self._info()
