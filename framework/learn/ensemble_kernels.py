"""The forward and backward of a stack of seeds' networks at once, for
:mod:`.ensemble`: every seed's trainable weights are one row of a flat ``(S, P)``
tensor, and a kernel knows where each named parameter lies in a row (:meth:`views`)
and computes each seed's weighted-MSE loss and its gradient (rows ``(S, P)``).

Two kernels:

- :class:`VmapKernel`, for any stateless :class:`~callosum.framework.network.Network`:
  the network's own ``forward`` under ``torch.vmap`` through
  ``torch.func.functional_call`` (the other parameters and buffers stacked by
  ``torch.func.stack_module_state``), backward by autograd.
- :class:`LayeredKernel`, for the logistic net whose every layer feeds every later one
  (the ``feedforward`` architecture, Fig. 6): the blocks into a layer are one matrix
  (a grouped ``bmm`` per layer), backward written out (the sigmoid's with autograd's
  own ``sigmoid_backward``). 2.5x faster on CPU than the vmap kernel at the Table 1
  sizes (``bench/bench_tables.py`` measures both: a step of 6 seeds about one serial
  seed's step). It is used only for a network whose parameters are exactly that
  structure and whose own forward it reproduces on a probe batch.

Both compute each seed's loss as :func:`~callosum.framework.learn.weighting.weighted_mse`
does, ``mean(w · (out − y)²)``, as a sum times ``scale`` = 1 / (rows · outputs) per seed
(0 for a seed that takes no step: its gradient is then 0), with the backward in the
order of autograd's for the serial loss; only the matmuls' summation order differs
from a serial run (float tolerance).
"""

from __future__ import annotations

from typing import Protocol, Sequence

import torch
from torch.func import functional_call, stack_module_state

from callosum.framework.learn.networks import Network


def trainable_names(model: Network) -> list[str]:
    """The parameters :func:`~callosum.framework.learn.loop.make_optimizer` trains, in
    its order: every block's weight, then every bias."""
    return [f"blocks.{b}.weight" for b in model.blocks] + [f"biases.{k}" for k in model.biases]


class Kernel(Protocol):
    name: str
    n_params: int  # P: trainable weights per seed

    def to(self, device: torch.device) -> Kernel:
        """The kernel with its fixed tensors on ``device``."""
        ...

    def views(self, flat: torch.Tensor) -> dict[str, torch.Tensor]:
        """Each trainable parameter of the seeds as a view (S, *shape) of ``flat`` (S, P)."""
        ...

    def forward(self, flat: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """Outputs (S, B, n_out) of inputs ``x`` (S, B, n_in); no gradient."""
        ...

    def loss_and_grad(
        self, flat: torch.Tensor, x: torch.Tensor, y: torch.Tensor, w: torch.Tensor, scale: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Each seed's loss (S,) and its gradient (S, P), which the next call may
        overwrite; ``scale`` (S,): 1 / elements of the seed's minibatch (0: no step)."""
        ...


def contiguous_views(flat: torch.Tensor, shapes: dict[str, torch.Size]) -> dict[str, torch.Tensor]:
    out, offset = {}, 0
    for name, shape in shapes.items():
        size = shape.numel()
        out[name] = flat[:, offset : offset + size].view(flat.shape[0], *shape)
        offset += size
    return out


class VmapKernel:
    """Any stateless network: its own forward, vmapped over the seeds' stacked weights."""

    name = "vmap"

    def __init__(self, models: Sequence[Network]) -> None:
        self.model = models[0]
        self.names = trainable_names(self.model)
        own = dict(self.model.named_parameters())
        self.shapes = {n: own[n].shape for n in self.names}
        self.n_params = sum(s.numel() for s in self.shapes.values())
        params, buffers = stack_module_state(list(models))  # type: ignore[arg-type]
        self.fixed = {k: v.detach() for k, v in (params | buffers).items() if k not in self.shapes}
        self.batched = torch.vmap(self._one)

    def _one(self, params: dict[str, torch.Tensor], fixed: dict[str, torch.Tensor], x: torch.Tensor) -> torch.Tensor:
        return functional_call(self.model, params | fixed, (x,))

    def to(self, device: torch.device) -> VmapKernel:
        self.fixed = {k: v.to(device) for k, v in self.fixed.items()}
        return self

    def views(self, flat: torch.Tensor) -> dict[str, torch.Tensor]:
        return contiguous_views(flat, self.shapes)

    def forward(self, flat: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return self.batched(self.views(flat), self.fixed, x)

    def loss_and_grad(
        self, flat: torch.Tensor, x: torch.Tensor, y: torch.Tensor, w: torch.Tensor, scale: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        leaf = flat.detach().requires_grad_()
        out = self.batched(self.views(leaf), self.fixed, x)
        per = (scale[:, None, None] * (w[..., None] * (out - y) ** 2)).sum((1, 2))
        per.sum().backward()
        assert leaf.grad is not None
        return per.detach(), leaf.grad


class LayeredKernel:
    """Layers L0 (input) … Lk (output), every layer wired to every later one, logistic
    hidden layers, a linear output, one bias per receiving layer: the ``feedforward``
    architecture. Layer j's incoming blocks are the column blocks of one matrix
    W_j (n_j × (n_0 + … + n_{j−1})), stored row-major in a seed's flat row, then the
    biases; activations go side by side into one buffer Z = [x, h1, …]."""

    name = "bmm"

    def __init__(self, models: Sequence[Network]) -> None:
        model = models[0]
        self.layers = list(model.sizes)
        self.widths = [model.sizes[layer] for layer in self.layers]
        self.starts = [sum(self.widths[:j]) for j in range(len(self.widths) + 1)]  # column of each layer in Z
        self.names = trainable_names(model)
        self.shapes: dict[str, torch.Size] = {}
        for j in range(1, len(self.layers)):
            self.shapes[f"W.{self.layers[j]}"] = torch.Size((self.widths[j], self.starts[j]))
        for j in range(1, len(self.layers)):
            self.shapes[f"b.{self.layers[j]}"] = torch.Size((self.widths[j],))
        self.n_params = sum(s.numel() for s in self.shapes.values())
        self.buffers: dict[str, torch.Tensor] = {}

    @staticmethod
    def fits(models: Sequence[Network]) -> bool:
        """Whether every model is exactly this structure and its own forward agrees."""
        model = models[0]
        layers = list(model.sizes)
        blocks = [f"{a}->{b}" for i, a in enumerate(layers) for b in layers[i + 1 :]]
        expected = {f"blocks.{b}.weight" for b in blocks} | {f"biases.{layer}" for layer in layers[1:]}
        for m in models:
            if list(m.sizes) != layers or sorted(m.blocks) != sorted(blocks) or list(m.biases) != layers[1:]:
                return False
            if {n for n, _ in m.named_parameters()} != expected or [n for n, _ in m.named_buffers()] != [
                "output_scale"
            ]:
                return False
        kernel = LayeredKernel(models)
        flat = pack(kernel, models)
        x = torch.randn(5, model.sizes[layers[0]], generator=torch.Generator().manual_seed(0)) * 3
        with torch.no_grad():
            ours = kernel.forward(flat, x.expand(len(models), *x.shape))
            theirs = torch.stack([m(x) for m in models])
        return bool(torch.allclose(ours, theirs, rtol=1e-5, atol=1e-5))

    def to(self, device: torch.device) -> LayeredKernel:
        return self

    def _buffer(self, name: str, shape: tuple[int, ...], like: torch.Tensor) -> torch.Tensor:
        """A work buffer kept from call to call (the next call overwrites it): fresh
        large tensors cost page faults on every step."""
        key = f"{name}{shape}"
        have = self.buffers.get(key)
        if have is None or have.device != like.device:
            have = self.buffers[key] = like.new_empty(shape)
        return have

    def views(self, flat: torch.Tensor) -> dict[str, torch.Tensor]:
        own = contiguous_views(flat, self.shapes)
        out = {}
        for j in range(1, len(self.layers)):
            target, matrix = self.layers[j], own[f"W.{self.layers[j]}"]
            for i in range(j):
                out[f"blocks.{self.layers[i]}->{target}.weight"] = matrix[:, :, self.starts[i] : self.starts[i + 1]]
        return out | {f"biases.{layer}": own[f"b.{layer}"] for layer in self.layers[1:]}

    def _forward(self, flat: torch.Tensor, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Z = [x, h1, …] (S, B, ·) and the output transposed, (S, n_out, B): MKL's
        batched gemm is about twice as fast with the long batch axis last."""
        own, last = contiguous_views(flat, self.shapes), len(self.layers) - 1
        z = self._buffer("z", (*x.shape[:2], self.starts[last]), x)
        z[..., : self.starts[1]] = x
        for j in range(1, last):
            weight, bias = own[f"W.{self.layers[j]}"], own[f"b.{self.layers[j]}"]
            a = torch.baddbmm(bias[:, None], z[..., : self.starts[j]], weight.transpose(1, 2))
            z[..., self.starts[j] : self.starts[j + 1]] = torch.sigmoid(a)
        weight, bias = own[f"W.{self.layers[last]}"], own[f"b.{self.layers[last]}"]
        return z, torch.baddbmm(bias[:, :, None], weight, z.transpose(1, 2))

    def forward(self, flat: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        return self._forward(flat, x)[1].transpose(1, 2)

    def loss_and_grad(
        self, flat: torch.Tensor, x: torch.Tensor, y: torch.Tensor, w: torch.Tensor, scale: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        z, out = self._forward(flat, x)  # out: (S, n_out, B)
        err = out - y.transpose(1, 2)
        sw = scale[:, None, None] * w[:, None, :]  # d loss / d err² (autograd's order for mean(w · err²))
        per = (sw * err**2).sum((1, 2))
        own, grad = contiguous_views(flat, self.shapes), self._buffer("grad", tuple(flat.shape), flat)
        gown = contiguous_views(grad, self.shapes)
        n0, last = self.starts[1], len(self.layers) - 1
        delta = sw * (2 * err)  # d loss / d the output layer's net input, (S, n_out, B)
        gown[f"W.{self.layers[last]}"].copy_(torch.bmm(delta, z))
        gown[f"b.{self.layers[last]}"].copy_(delta.sum(2))
        into = own[f"W.{self.layers[last]}"][:, :, n0:]
        dz = torch.bmm(delta.transpose(1, 2), into)  # d loss / d z[..., n0:], the hidden activations
        for j in range(last - 1, 0, -1):
            h = z[..., self.starts[j] : self.starts[j + 1]]
            delta = torch.ops.aten.sigmoid_backward(dz[..., self.starts[j] - n0 : self.starts[j + 1] - n0], h)
            gown[f"W.{self.layers[j]}"].copy_(
                torch.bmm(z[..., : self.starts[j]].transpose(1, 2), delta).transpose(1, 2)
            )
            gown[f"b.{self.layers[j]}"].copy_(delta.sum(1))
            if j > 1:  # d loss / d the hidden layers before j, added to what later layers sent
                into = own[f"W.{self.layers[j]}"][:, :, n0:]
                dz = torch.baddbmm(dz[..., : into.shape[-1]], delta, into)
        return per, grad


def make_kernel(models: Sequence[Network], kind: str = "auto") -> Kernel:
    """The kernel for ``models`` (``kind``: "auto" — the layered one where it fits, else
    vmap — or "bmm", "vmap")."""
    if kind not in ("auto", "bmm", "vmap"):
        raise ValueError(f"unknown ensemble kernel {kind!r}: auto, bmm or vmap")
    if kind == "vmap":
        return VmapKernel(models)
    if LayeredKernel.fits(models):
        return LayeredKernel(models)
    if kind == "bmm":
        raise ValueError(
            f"the bmm kernel needs a logistic every-layer-to-every-later net; {type(models[0]).__name__} is not"
        )
    return VmapKernel(models)


def pack(kernel: Kernel, models: Sequence[Network]) -> torch.Tensor:
    """The models' trainable weights as the kernel's flat rows (S, P)."""
    flat = torch.empty(len(models), kernel.n_params)
    views = kernel.views(flat)
    for name, view in views.items():
        view.copy_(torch.stack([dict(m.named_parameters())[name].detach() for m in models]))
    return flat
