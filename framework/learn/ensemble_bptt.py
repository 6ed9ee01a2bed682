"""Backpropagation through time of a stack of seeds' recurrent networks at once, for
:mod:`.ensemble_sequences`: the kernel (:class:`~.ensemble_kernels.Kernel`) of every
network whose step is one logistic recurrence (capability ``matrices``: the
``recurrent``, ``partially-segregated``, ``fully-segregated`` and
``segregated-subcortical`` architectures).

Every seed's trainable weights are one row of a flat ``(S, P)`` tensor in
:func:`~.ensemble_kernels.trainable_names` order. Where each weight lies in the
whole-network matrices (w_in, w_rec, w_comm, w_out, b_hidden, b_out) is read once off
the network's own ``matrices()``, run on a copy whose weights are their own positions:
segregation (the zeros between the hemispheres, a layer's own input units) and a
detached commissure come out exactly as the serial net builds them, and each step the
seeds' matrices are one gather of their rows.

Each seed's minibatch keeps its own shape (T_s steps, B_s sequences), and the kernel
does, seed by seed, the products autograd does for ``sequence_loss`` of that minibatch
alone (the input drive, the outputs, the loss's backward in autograd's order, the
weight gradients over all steps: each the same op on the same shapes). Only the
recurrence, the part that loops over time steps, is stacked: the seeds whose minibatches
have one size B run as hidden states (n, B, H), one grouped ``bmm`` per step forward
and back (:class:`~callosum.plugins.architectures.recurrent.LogisticRecurrence`'s
in-place ops, the detached commissure's error held back from the sending layer), the
longest first so that a step's live seeds are a prefix (a seed's steps end with its own
sequences). Rows are never padded, since the product of a few rows may sum in another
order than the same rows among more. A seed whose minibatch has fewer than
:data:`SMALL` sequences runs alone, with the serial products.

So each seed's gradient is the serial one wherever a grouped ``bmm`` of a seed's rows
equals its own ``mm``: bit for bit on this machine's CPU (MKL) at the Table 2 sizes
(tests/test_ensemble_sequences.py); elsewhere to float rounding.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any, Sequence, cast

import numba as nb
import torch

from callosum.framework.capabilities import LogisticRecurrentNetwork, RecurrentNetwork
from callosum.framework.learn.ensemble_kernels import contiguous_views, pack, trainable_names
from callosum.framework.learn.networks import Network

SMALL = 8  # fewer sequences than this: a seed runs alone, with the serial products
SMALL_HIDDEN = 16  # fewer hidden units: every seed does (bmm of such tiny products may sum otherwise)
GRADIENT_ORDER = ("w_in", "w_rec", "w_out", "b_hidden", "b_out")  # each seed's matrix gradients, concatenated


@dataclass
class Stacked:
    """The seeds' whole-network matrices, (S, ·): ``w_rec`` drives the recurrence
    (the commissure included), ``w_back`` carries the error back (a detached
    commissure's blocks left out)."""

    w_in: torch.Tensor
    w_rec: torch.Tensor
    w_back: torch.Tensor
    w_out: torch.Tensor
    b_hidden: torch.Tensor
    b_out: torch.Tensor


@dataclass(eq=False)  # told apart by identity
class Run:
    """Seeds whose minibatches have one size, run together, the longest first: their
    hidden states (T + 1, n, B, H), the start state first, their backward matrices
    (n, H, H) and each step's live seeds (those whose sequences are that long: a prefix)."""

    seeds: list[int]
    states: torch.Tensor
    w_back: torch.Tensor
    live: list[int]


@dataclass
class Seed:
    """One seed's part of a :class:`Run` (its ``index`` there): its states (T_s·B_s, H)
    and outputs (T_s, B_s, n_out)."""

    run: Run
    index: int
    states: torch.Tensor
    out: torch.Tensor


def _layout(model: Network, shapes: dict[str, torch.Size]) -> dict[str, torch.Tensor | None]:
    """The network's own matrices of a copy whose every trainable weight holds its
    position in a flat row, plus one (0 where no weight lies)."""
    probe = copy.deepcopy(model)
    own, offset = dict(probe.named_parameters()), 0
    with torch.no_grad():
        for name, shape in shapes.items():
            own[name].copy_(torch.arange(offset + 1, offset + 1 + shape.numel(), dtype=torch.float32).view(shape))
            offset += shape.numel()
        return dict(cast(LogisticRecurrentNetwork, probe).matrices())  # type: ignore[arg-type]


class RecurrenceKernel:
    """The seeds' logistic recurrences h ← σ(b_hidden + w_in·x + (w_rec + w_comm)·h),
    out = w_out·h + b_out, from the state ``initial_state`` gives, trained through time."""

    name = "bptt"

    def __init__(self, models: Sequence[Network]) -> None:
        model = models[0]
        own = dict(model.named_parameters())
        self.shapes = {n: own[n].shape for n in trainable_names(model)}
        self.n_params = sum(s.numel() for s in self.shapes.values())
        maps = _layout(model, self.shapes)
        slot = lambda m: (m.round().long() - 1).where(m > 0, self.n_params)  # noqa: E731  # P: the zero column
        w_comm = maps["w_comm"]
        assert maps["w_in"] is not None and maps["w_rec"] is not None and maps["w_out"] is not None
        assert maps["b_hidden"] is not None and maps["b_out"] is not None
        self.n_hidden, self.n_inputs = maps["w_in"].shape
        self.n_outputs = maps["w_out"].shape[0]
        recurrent = maps["w_rec"] if w_comm is None else maps["w_rec"] + w_comm  # disjoint: exact
        self.matrix_shapes = {
            "w_in": maps["w_in"].shape,
            "w_rec": recurrent.shape,
            "w_back": recurrent.shape,
            "w_out": maps["w_out"].shape,
            "b_hidden": maps["b_hidden"].shape,
            "b_out": maps["b_out"].shape,
        }
        forward = [maps["w_in"], recurrent, maps["w_out"], maps["b_hidden"], maps["b_out"]]  # GRADIENT_ORDER
        self.entries = torch.cat([m.reshape(-1) for m in forward])  # each weight once, else reason() refuses
        self.gather = torch.cat([slot(m).reshape(-1) for m in (*forward[:2], maps["w_rec"], *forward[2:])])
        # each weight's place among the matrix gradients (a detached commissure's: w_rec's, as serial)
        order = slot(self.entries)
        self.position = torch.zeros(self.n_params, dtype=torch.long)
        placed = order < self.n_params
        self.position[order[placed]] = torch.nonzero(placed).squeeze(1)
        self.fuse = True  # on the CPU, a backward step's elementwise ops in one call (_pre_activation)
        self.h0 = model.initial_state(1)[0].detach().clone()  # type: ignore[operator]  # nn.Module types attributes as Tensor | Module

    @staticmethod
    def reason(models: Sequence[Network]) -> str | None:
        """Why this kernel cannot train ``models`` (None: it can): each must be a logistic
        recurrence (capability ``matrices``) whose every trainable weight lies at one
        place of its matrices, whose start state is one row for every sequence, and
        whose own ``run`` and gradient this kernel reproduces on a probe batch."""
        model = models[0]
        if not all(isinstance(m, RecurrentNetwork) and isinstance(m, LogisticRecurrentNetwork) for m in models):
            return f"{type(model).__name__} is not a logistic recurrence (capability matrices)"
        names = trainable_names(model)
        for m in models:
            if type(m) is not type(model) or [(n, p.shape) for n, p in m.named_parameters()] != [
                (n, dict(model.named_parameters())[n].shape) for n in names
            ]:
                return "the networks differ in their blocks or shapes (an ensemble trains one architecture)"
            if [n for n, _ in m.named_buffers()] != ["output_scale"] or float(m.output_scale) != float(
                model.output_scale
            ):
                return "the networks differ in their output scale or carry buffers the kernel does not know"
        kernel = RecurrenceKernel(models)
        entries, n = kernel.entries[kernel.entries != 0], kernel.n_params
        whole = bool((entries.round() == entries).all() and (entries >= 1).all() and (entries <= n).all())
        if not whole or not bool((torch.bincount(entries.long() - 1, minlength=n) == 1).all()):
            return "a weight of the network is not one entry of its matrices"
        states = [m.initial_state(3) for m in models]  # type: ignore[operator]  # nn.Module types attributes as Tensor | Module
        if any(s.shape != (3, kernel.n_hidden) or not bool((s == kernel.h0).all()) for s in states):
            return "the start state differs from sequence to sequence or from seed to seed"
        return kernel._probe(models)

    def _probe(self, models: Sequence[Network]) -> str | None:
        """Whether each network's own run and sequence-loss gradient agree with the kernel's."""
        gen = torch.Generator().manual_seed(0)
        x = torch.randn(len(models), 5, 3, self.n_inputs, generator=gen)
        y = torch.randn(len(models), 5, 3, self.n_outputs, generator=gen)
        w = torch.rand(len(models), 5, 3, self.n_outputs, generator=gen)
        flat = pack(self, models)
        scale = torch.full((len(models),), 1.0 / (15 * self.n_outputs))
        ours, grad = self.forward(flat, x), self.loss_and_grad(flat, x, y, w, scale)[1]
        for s, model in enumerate(models):
            twin = copy.deepcopy(model)
            out, _ = cast(Any, twin).run(x[s], twin.initial_state(3))
            loss = (w[s] * (out - y[s]) ** 2).sum() * scale[s]
            loss.backward()
            theirs = torch.cat([dict(twin.named_parameters())[n].grad.reshape(-1) for n in self.shapes])  # type: ignore[union-attr]
            close = lambda a, b: bool(torch.allclose(a, b, rtol=1e-4, atol=1e-6 * float(b.abs().max())))  # noqa: E731
            if not close(ours[s], out.detach()) or not close(grad[s], theirs):
                return f"{type(model).__name__}'s run is not the logistic recurrence of its matrices"
        return None

    def to(self, device: torch.device) -> RecurrenceKernel:
        self.gather, self.position, self.h0 = self.gather.to(device), self.position.to(device), self.h0.to(device)
        return self

    def views(self, flat: torch.Tensor) -> dict[str, torch.Tensor]:
        return contiguous_views(flat, self.shapes)

    def stacked(self, flat: torch.Tensor) -> Stacked:
        """The seeds' matrices: one gather of their rows (a zero column for the empty entries)."""
        padded = torch.cat([flat, flat.new_zeros(flat.shape[0], 1)], 1)
        return Stacked(**contiguous_views(padded.index_select(1, self.gather), self.matrix_shapes))

    def _runs(self, m: Stacked, xs: Sequence[torch.Tensor | None]) -> list[Run]:
        """The hidden states of the inputs ``xs[s]`` (T_s, B_s, n_in) (None: no sequences),
        the seeds with one minibatch size run together: each seed's drive as
        ``RecurrentNet.run`` computes it, then one grouped product a step for the seeds
        still live, in place as LogisticRecurrence.forward writes each step. A seed's
        rows are never padded with others' (a product of a few rows alone may sum in
        another order), and its states past its own steps are neither computed nor read."""
        groups: dict[int, list[int]] = {}
        for s, x in enumerate(xs):
            if x is not None:
                alone = x.shape[1] < SMALL or self.n_hidden < SMALL_HIDDEN
                groups.setdefault(-1 - s if alone else x.shape[1], []).append(s)
        runs = []
        for group in groups.values():
            seeds = sorted(group, key=lambda s: -cast(torch.Tensor, xs[s]).shape[0])  # longest first
            lengths = [cast(torch.Tensor, xs[s]).shape[0] for s in seeds]
            live = [sum(n > t for n in lengths) for t in range(lengths[0])]  # a step's live seeds: a prefix
            index = None if seeds == list(range(len(xs))) else torch.tensor(seeds, device=m.w_rec.device)
            pick = (lambda a: a) if index is None else (lambda a: a.index_select(0, index))  # noqa: E731
            size = cast(torch.Tensor, xs[seeds[0]]).shape[1]
            # uninitialised past each seed's own steps: those rows are never computed nor read
            buf = m.w_in.new_empty((lengths[0] + 1, len(seeds), size, self.n_hidden))
            buf[0] = self.h0
            for i, s in enumerate(seeds):
                x = cast(torch.Tensor, xs[s])
                drive = torch.addmm(m.b_hidden[s], x.reshape(-1, self.n_inputs), m.w_in[s].T)
                buf[1 : x.shape[0] + 1, i] = drive.view(*x.shape[:2], -1)
            w_t = pick(m.w_rec).transpose(1, 2)
            if len(seeds) == 1:  # LogisticRecurrence.forward's own product
                rows, w_one = buf[:, 0].unbind(0), w_t[0]
                for t in range(lengths[0]):
                    torch.sigmoid_(torch.addmm(rows[t + 1], rows[t], w_one, out=rows[t + 1]))
            else:
                states, n = buf.unbind(0), len(seeds)
                w_live = {k: w_t if k == n else w_t[:k] for k in set(live)}
                for t, k in enumerate(live):
                    into, last = (states[t + 1], states[t]) if k == n else (states[t + 1][:k], states[t][:k])
                    torch.sigmoid_(torch.baddbmm(into, last, w_live[k], out=into))  # out=: no copy
            runs.append(Run(seeds, buf, pick(m.w_back), live))
        return runs

    def _outputs(
        self, flat: torch.Tensor, xs: Sequence[torch.Tensor | None]
    ) -> tuple[Stacked, list[Run], list[Seed | None]]:
        """Matrices, runs and each seed's states and outputs (None: no sequences)."""
        m = self.stacked(flat)
        runs = self._runs(m, xs)
        seeds: list[Seed | None] = [None] * len(xs)
        for run in runs:
            for i, s in enumerate(run.seeds):
                steps = cast(torch.Tensor, xs[s]).shape[0]
                states = run.states[1 : steps + 1, i].reshape(-1, self.n_hidden)
                out = torch.addmm(m.b_out[s], states, m.w_out[s].T).view(steps, -1, self.n_outputs)
                seeds[s] = Seed(run, i, states, out)
        return m, runs, seeds

    def forward(self, flat: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """Outputs (S, T, B, n_out) of inputs (S, T, B, n_in) from the start state; no gradient."""
        with torch.no_grad():
            return torch.stack([cast(Seed, seed).out for seed in self._outputs(flat, list(x))[2]])

    def outputs(self, flat: torch.Tensor, xs: Sequence[torch.Tensor | None]) -> list[torch.Tensor | None]:
        """Each seed's outputs (T_s, B_s, n_out) of its inputs (T_s, B_s, n_in); no gradient."""
        with torch.no_grad():
            return [None if seed is None else seed.out for seed in self._outputs(flat, xs)[2]]

    def loss_and_grad(
        self, flat: torch.Tensor, x: torch.Tensor, y: torch.Tensor, w: torch.Tensor, scale: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Each seed's ``scale · Σ w (out − y)²`` over its sequences (S, T, B, ·) and the
        gradient (S, P); ``scale`` 0: no sequences (a gradient of 0)."""
        live = scale.tolist()
        batches = [(x[s], y[s], w[s], scale[s]) if live[s] else None for s in range(len(live))]
        sums, grad = self.sums_and_grad(flat, batches)
        return torch.stack([flat.new_zeros(()) if v is None else v for v in sums]) * scale, grad

    def sums_and_grad(
        self, flat: torch.Tensor, batches: Sequence[tuple[torch.Tensor, ...] | None]
    ) -> tuple[list[torch.Tensor | None], torch.Tensor]:
        """Each seed's Σ w (out − y)² and the gradient (S, P) of its loss ``scale · that``:
        ``batches[s]`` = its inputs, targets, weights (T_s, B_s, ·) and ``scale`` (0-dim),
        or None (no step: a gradient of 0). Each seed's products are those autograd runs
        for ``sequence_loss`` on that seed's minibatch alone, in its shapes."""
        with torch.no_grad():
            m, runs, seeds = self._outputs(flat, [None if b is None else b[0] for b in batches])
            grad_hs = [torch.empty_like(run.states[1:]) for run in runs]  # each seed fills its own steps
            sums: list[torch.Tensor | None] = [None] * len(batches)
            errors: dict[int, torch.Tensor] = {}
            for s, (batch, seed) in enumerate(zip(batches, seeds)):
                if batch is None or seed is None:
                    continue
                x, y, w, scale = batch
                diff = seed.out - y
                sums[s] = (w * diff**2).sum()
                errors[s] = ((scale * w) * (2.0 * diff)).view(-1, self.n_outputs)  # autograd's order for Σ w·diff² / n
                into = grad_hs[runs.index(seed.run)]
                into[: x.shape[0], seed.index] = errors[s].mm(m.w_out[s]).view(*x.shape[:2], -1)
            grad_pre = [self._backward(g, run, self.fuse) for g, run in zip(grad_hs, runs)]
            grad = flat.new_zeros((flat.shape[0], len(self.position)))
            for s, g_err in errors.items():
                seed, x = cast(Seed, seeds[s]), cast(tuple[torch.Tensor, ...], batches[s])[0]
                pre = grad_pre[runs.index(seed.run)][: x.shape[0], seed.index].reshape(-1, self.n_hidden)
                previous = seed.run.states[: x.shape[0], seed.index].reshape(-1, self.n_hidden)
                parts = (
                    pre.t().mm(x.reshape(-1, self.n_inputs)),  # as autograd's mm_mat2_backward for x @ w_in.T
                    pre.T @ previous,  # LogisticRecurrence.backward's grad_w
                    g_err.t().mm(seed.states),
                    pre.sum(0),
                    g_err.sum(0),
                )
                grad[s] = torch.cat([p.reshape(-1) for p in parts]).index_select(0, self.position)
            return sums, grad

    @staticmethod
    def _backward(grad_hs: torch.Tensor, run: Run, fuse: bool = True) -> torch.Tensor:
        """dL/d(pre-activation) (T, n, B, H) of a run, in place of ``grad_hs`` (dL/dh), step
        by step back in time as LogisticRecurrence.backward: (g + carry) · h · (1 − h),
        carry = that · w_rec (each step's live seeds only: their steps past their own
        are never read). On the CPU (``fuse``) the three elementwise ops of a step are one
        call of :func:`_pre_activation`, the same float32 ops in the same order."""
        hs = run.states[1:]
        complement = 1.0 - hs
        carry = torch.zeros_like(hs[0])
        fused = fuse and grad_hs.device.type == "cpu" and all(a.is_contiguous() for a in (grad_hs, hs, complement))
        arrays = tuple(a.numpy() for a in (grad_hs, carry, hs, complement)) if fused else ()
        g = grad_hs.unbind(0)
        h, c = ((), ()) if fused else (hs.unbind(0), complement.unbind(0))  # torch's ops alone read them
        n = len(run.seeds)
        live = {k: (carry[:k], run.w_back[:k]) for k in set(run.live) if k < n}
        lone = (carry[0], run.w_back[0])  # a live seed alone: serial's own product
        for t in range(len(run.live) - 1, -1, -1):
            k = run.live[t]
            if fused:
                _pre_activation(*arrays, t, k)  # type: ignore[call-arg]  # numba's Dispatcher stub
                step = g[t] if k == n else g[t][:k]
            elif k == n:
                step = g[t].add_(carry).mul_(h[t]).mul_(c[t])
            else:
                step = g[t][:k].add_(live[k][0]).mul_(h[t][:k]).mul_(c[t][:k])
            if not t:
                break
            if k == 1:
                torch.mm(step[0], lone[1], out=lone[0])
            elif k == n:
                torch.bmm(step, run.w_back, out=carry)
            else:
                torch.bmm(step, live[k][1], out=live[k][0])
        return grad_hs


@nb.njit(cache=True)
def _pre_activation(g, carry, h, c, t, k):  # type: ignore[no-untyped-def]
    """g[t, :k] ← ((g[t, :k] + carry[:k]) · h[t, :k]) · c[t, :k] in place: torch's
    ``add_``, ``mul_``, ``mul_`` of a backward step, element by element in float32 (each
    op rounded as torch rounds it; no product is added to, so none can fuse), one
    call instead of three dispatches."""
    for s in range(k):
        for b in range(g.shape[2]):
            for j in range(g.shape[3]):
                g[t, s, b, j] = ((g[t, s, b, j] + carry[s, b, j]) * h[t, s, b, j]) * c[t, s, b, j]
