"""The network and the body as one dynamical system: the closed-loop step as a map.

The joint state is z = (s, u): the network's state s (what ``Network.step`` carries, a
tensor (B, n_state)) and the posture in the linear code of the joint limits,
u = (q − mid) / half (so that hidden units and joints are of one scale for the search;
a diagonal change of coordinates, which leaves every eigenvalue of the Jacobian as it
is). One step is the rollout's (:func:`callosum.framework.drive.rollout.drive_from`):

    x = task.encode(body, q, problem)         the input follows the posture
    out, s' = network.step(x, s)
    q' = body.step(q, degrees(out), η)        or the kinematic default (eq. 2)

so a fixed point is the arm at rest (degrees(out) = 0 under the kinematic step) with
the state stationary. The network runs in float64 on a copy. A task's ``encode`` and a
:class:`~callosum.api.DynamicBody`'s ``step`` are numpy: their derivatives are central
differences (:data:`FD_STEP` degrees), exact to ~1e-10 (``encode`` is a smooth code of
the posture); the kinematic step is written in torch.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from callosum.api import as_problems, problem_arrays

if TYPE_CHECKING:
    from callosum.api import Body, Network, Problems, Task

FD_STEP = 1e-4  # degrees: central differences of encode and of a body's own step

NumpyRows = Callable[[np.ndarray, np.ndarray], np.ndarray]


class CentralDifference(torch.autograd.Function):
    """y = fn(rows, a) for a numpy function of float64 rows a (B, k); its backward pass
    is the central-difference Jacobian (one call of fn on all 2k perturbations)."""

    @staticmethod
    def forward(ctx: Any, fn: NumpyRows, rows: np.ndarray, a: torch.Tensor) -> torch.Tensor:
        ctx.fn, ctx.rows, ctx.a = fn, rows, a.detach().numpy().copy()
        return torch.from_numpy(np.asarray(fn(rows, ctx.a), dtype=np.float64))

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[None, None, torch.Tensor]:
        a, (b, k) = ctx.a, ctx.a.shape
        shift = FD_STEP * np.eye(k)
        moved = np.concatenate([a[None] + shift[:, None], a[None] - shift[:, None]]).reshape(-1, k)
        y = np.asarray(ctx.fn(np.tile(ctx.rows, 2 * k), moved), dtype=np.float64).reshape(2, k, b, -1)
        slope = (y[0] - y[1]) / (2 * FD_STEP)  # (k, B, out): ∂y/∂a_k
        return None, None, torch.from_numpy(np.einsum("kbo,bo->bk", slope, grad.double().numpy()))


def kinematic(q: torch.Tensor, move: torch.Tensor, eta: float) -> torch.Tensor:
    """:func:`callosum.api.kinematic_step` in torch: q + move, shortened to η degrees."""
    size = move.norm(dim=-1, keepdim=True)
    return q + torch.where(size > eta, eta * move / size.clamp_min(1e-300), move)


@dataclass(frozen=True)
class ClosedLoop:
    """The closed-loop step of ``model`` on ``body`` for each problem (a batch row each):
    :meth:`step` is the float64 map f(rows, z) of the module docstring."""

    model: Network  # the float64 copy
    body: Body
    task: Task
    problems: Problems
    eta: float
    n_state: int
    mid: np.ndarray
    half: np.ndarray

    @classmethod
    def of(cls, model: Network, body: Body, task: Task, problems: Problems, eta: float) -> ClosedLoop:
        """The closed loop of a network (copied to float64, in eval mode)."""
        model64 = copy.deepcopy(model).double().eval()
        state = model64.initial_state(1)
        if not torch.is_tensor(state) or state.ndim != 2:
            raise ValueError("closed-loop fixed points need a network whose state is one tensor (batch, units)")
        lo, hi = (np.broadcast_to(np.asarray(v, dtype=float), (body.n_joints,)) for v in body.joint_limits)
        return cls(model64, body, task, problems, eta, int(state.shape[1]), (lo + hi) / 2, (hi - lo) / 2)

    @property
    def size(self) -> int:
        return self.n_state + self.body.n_joints

    def _rows(self, rows: np.ndarray) -> Problems:
        return as_problems({k: np.asarray(v)[rows] for k, v in problem_arrays(self.problems).items()})

    def _encode(self, rows: np.ndarray, q: np.ndarray) -> np.ndarray:
        return np.asarray(self.task.encode(self.body, q, self._rows(rows)), dtype=np.float64)

    def _body_step(self, rows: np.ndarray, qm: np.ndarray) -> np.ndarray:
        j = self.body.n_joints
        return np.asarray(self.body.step(qm[:, :j], qm[:, j:], self.eta), dtype=np.float64)  # type: ignore[attr-defined]

    def posture(self, z: np.ndarray) -> np.ndarray:
        """Joint angles (degrees) of joint states z (..., size)."""
        return self.mid + self.half * np.asarray(z)[..., self.n_state :]

    def joint(self, state: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Joint states (B, size) from network states (B, n_state) and postures (B, n_joints)."""
        return np.concatenate([np.asarray(state, dtype=float), (np.asarray(q, dtype=float) - self.mid) / self.half], -1)

    def step(self, rows: np.ndarray, z: torch.Tensor, bounded: bool = True) -> torch.Tensor:
        """One closed-loop step of joint states z (len(rows), size), problem ``rows``;
        ``bounded=False`` drops the kinematic step's η bound (:meth:`unbounded`)."""
        mid, half = torch.from_numpy(self.mid), torch.from_numpy(self.half)
        s, q = z[:, : self.n_state], mid + half * z[:, self.n_state :]
        x = CentralDifference.apply(self._encode, rows, q)
        out, s_next, _ = self.model.step(x, s)
        move = self.model.degrees(out)
        if getattr(self.body, "step", None) is None:
            q_next = kinematic(q, move, self.eta) if bounded else q + move
        else:
            q_next = CentralDifference.apply(self._body_step, rows, torch.cat([q, move], -1))
        return torch.cat([s_next, (q_next - mid) / half], -1)

    def unbounded(self, rows: np.ndarray, z: torch.Tensor) -> torch.Tensor:
        """:meth:`step` without the kinematic η bound, what the search descends on: the
        same fixed points (the move is 0 there, far below η) and the same Jacobian at
        them, and no plateau of ½‖f(z) − z‖² where the bound holds the step at η (a
        body's own step is kept as it is)."""
        return self.step(rows, z, bounded=False)

    @torch.no_grad()
    def settled(self, rows: np.ndarray, settle: int) -> np.ndarray:
        """The network state after ``settle`` steps at the start with the target withheld
        (what the rollout starts from), float64."""
        part = self._rows(rows)
        start = np.asarray(part["start"], dtype=float)
        x = torch.from_numpy(np.asarray(self.task.encode(self.body, start, self.task.withheld(part)), dtype=np.float64))
        s = self.model.initial_state(len(rows)).double()
        for _ in range(settle):
            _, s, _ = self.model.step(x, s)
        return s.numpy()

    @torch.no_grad()
    def orbit(self, rows: np.ndarray, z0: np.ndarray, steps: int) -> np.ndarray:
        """Joint states (steps + 1, len(rows), size) iterating the map from z0 (no stop rule)."""
        z = torch.from_numpy(np.asarray(z0, dtype=np.float64))
        out = [z.numpy()]
        for _ in range(steps):
            z = self.step(rows, z)
            out.append(z.numpy())
        return np.stack(out)
