"""The contract checks of architectures (an untrained network, and every optional
capability it has) and of probes (``unfit`` on every built-in task × architecture):
what :func:`callosum.framework.testing.check_component` runs for those kinds.
"""

from __future__ import annotations

import inspect
from collections.abc import Mapping
from typing import Any

import numpy as np

from callosum.framework.capabilities import CAPABILITIES, MATRIX_KEYS, has_capability, missing_capability
from callosum.framework.contracts import Body, NamedBlocksBuilder, RunShape, members
from callosum.framework.plugins import registry
from callosum.framework.testing_base import Checker, built, safe_postures


def check_architecture(check: Checker, builder: Any, body: str, task: str) -> None:
    """An untrained network stepped, run, differentiated, reloaded and lesioned."""
    import torch

    from callosum.framework.network import Network

    b = built("body", body)
    t = built("task", task, b)
    n_in, n_out, batch = t.n_inputs, b.n_joints, 5
    net = check.call("build(n_inputs, n_outputs, task, 2.0)", builder.build, n_in, n_out, t, 2.0)
    check.expect(
        isinstance(net, Network),
        f"build must return a callosum.api.Network subclass, got {type(net)}",
    )
    recurrent = bool(getattr(builder, "recurrent", False))
    check.expect(
        bool(net.recurrent) == recurrent, f"builder.recurrent is {recurrent} but network.recurrent is {net.recurrent}"
    )
    check.expect(
        len(net.blocks) and all(name.count("->") == 1 for name in net.blocks), "blocks must be named 'source->target'"
    )
    if isinstance(builder, NamedBlocksBuilder):
        named = list(check.call("block_names()", builder.block_names))
        check.expect(
            named == list(net.blocks),
            f"block_names() gives {named}, but the built network's blocks are {list(net.blocks)}",
        )
    x = torch.randn(batch, n_in)
    out, _, hidden = check.call("step(x, initial_state(B))", net.step, x, net.initial_state(batch))
    check.expect(
        tuple(out.shape) == (batch, n_out),
        f"step output must be (B, n_outputs) = {(batch, n_out)}, got {tuple(out.shape)}",
    )
    check.expect(
        hidden and all(tuple(h.shape[:1]) == (batch,) and h.ndim == 2 for h in hidden.values()),
        "step's hidden activity must be a non-empty {layer: (B, units)}",
    )
    check.expect(torch.allclose(net.degrees(out), out * 2.0), "degrees(out) must scale by output_scale")
    if not recurrent:  # pair training calls net(x)
        with torch.no_grad():
            direct = check.call("forward(x)", net, x)
        check.expect(
            torch.allclose(direct, out.detach(), atol=1e-6), "forward(x) must give step(x, initial_state(B))'s output"
        )
    out.pow(2).sum().backward()
    check.expect(
        any(p.grad is not None and p.grad.abs().sum() > 0 for p in net.parameters()),
        "no parameter gets a gradient from the output",
    )
    for name, cap in CAPABILITIES.items():  # a capability comes whole or not at all
        reason = missing_capability(net, name)
        some = [m for m in members(cap.protocol) if getattr(net, m, None) is not None]
        check.expect(not (some and reason), f"has {', '.join(some)} of capability {name!r}, but {reason}")
    if recurrent:
        reason = missing_capability(net, "run")
        check.expect(reason is None, f"a recurrent builder's network must provide run(x, h): {reason}")
        xs = torch.randn(3, batch, n_in)
        outs, hs = check.call("run(x (T, B, n_inputs), h)", net.run, xs, net.initial_state(batch))
        check.expect(
            tuple(outs.shape) == (3, batch, n_out) and hs.shape[:2] == (3, batch),
            f"run must give outputs (T, B, n_outputs) and activity (T, B, units), got {tuple(outs.shape)}",
        )
        first = net.step(xs[0], net.initial_state(batch))[0]
        check.expect(torch.allclose(outs[0], first, atol=1e-5), "run's first step disagrees with step")
    if has_capability(net, "matrices"):
        check_matrices(check, net, n_in, n_out)
    if has_capability(net, "auxiliary"):
        check_auxiliary(check, net, b, n_in)
    with torch.no_grad():
        fresh = builder.build(n_in, n_out, t, 2.0)
        check.call("load_state_dict(state_dict())", fresh.load_state_dict, net.state_dict())
        check.expect(torch.allclose(fresh.step(x, fresh.initial_state(batch))[0], out), "a reloaded network differs")
    check.expect(net.n_parameters() > 0, "n_parameters() must be positive")
    name = next(iter(net.blocks))
    zeroed = check.call(f"lesion({name!r})", net.lesion, name)
    check.expect(
        zeroed == net.blocks[name].weight.numel() and not net.blocks[name].weight.any(),
        f"lesion({name!r}) must zero the whole block",
    )


def check_matrices(check: Checker, net: Any, n_in: int, n_out: int) -> None:
    """Capability ``matrices``: the keys and shapes of ``matrices()``, and two steps of the
    network against the logistic recurrence they describe."""
    import torch

    batch = 3
    with torch.no_grad():
        m = check.call("matrices()", net.matrices)
        check.expect(
            isinstance(m, Mapping) and set(MATRIX_KEYS) <= set(m),
            f"matrices() must give a mapping with {', '.join(MATRIX_KEYS)}",
        )
        x1, x2 = torch.randn(batch, n_in), torch.randn(batch, n_in)
        _, state, layers = net.step(x1, net.initial_state(batch))
        out, _, after = net.step(x2, state)
        h, h2 = torch.cat(list(layers.values()), -1), torch.cat(list(after.values()), -1)
        units = h.shape[-1]
        want = {
            "w_in": (units, n_in),
            "w_rec": (units, units),
            "b_hidden": (units,),
            "w_out": (n_out, units),
            "b_out": (n_out,),
        } | ({} if m["w_comm"] is None else {"w_comm": (units, units)})
        for key, shape in want.items():
            got = tuple(m[key].shape)
            check.expect(got == shape, f"matrices()[{key!r}] must be {shape} (units: step's layers), got {got}")
        w = m["w_rec"] if m["w_comm"] is None else m["w_rec"] + m["w_comm"]
        recur = torch.sigmoid(m["b_hidden"] + x2 @ m["w_in"].T + h @ w.T)
        check.expect(
            torch.allclose(h2, recur, atol=1e-5),
            "matrices() disagree with step: the activity after a step must be "
            "σ(b_hidden + w_in·x + (w_rec + w_comm)·h) of the activity h before it",
        )
        check.expect(
            torch.allclose(out, h2 @ m["w_out"].T + m["b_out"], atol=1e-5),
            "matrices() disagree with step: the output must be w_out·h + b_out of the step's activity",
        )


def check_auxiliary(check: Checker, net: Any, body: Body, n_in: int) -> None:
    """Capability ``auxiliary``: target rows for a few safe postures, and a scalar loss."""
    import torch

    postures, _ = safe_postures(check, body, 4, np.random.default_rng(2))
    targets = check.call("auxiliary_targets(body, postures)", net.auxiliary_targets, body, postures)
    if targets is None:
        return
    rows = np.asarray(targets, dtype=np.float32)
    check.expect(
        rows.ndim == 2 and len(rows) == len(postures),
        f"auxiliary_targets(body, postures (4, n_joints)) must give rows (4, k) or None, got {rows.shape}",
    )
    loss = check.call(
        "auxiliary_loss(x, targets)", net.auxiliary_loss, torch.randn(len(rows), n_in), torch.from_numpy(rows)
    )
    check.expect(
        isinstance(loss, torch.Tensor) and loss.ndim == 0 and bool(torch.isfinite(loss)),
        f"auxiliary_loss must give a finite scalar tensor, got {loss!r}",
    )


def check_probe(check: Checker, probe: Any, body: str, task: str) -> None:
    """``unfit`` on every registered task × architecture the body can have (a task built
    for other bodies, or an architecture that refuses the task, makes no run to fit):
    None or a reason, and fit somewhere."""
    from callosum.framework.effectors import n_controls

    reg, b = registry(), built("body", body)
    fits, reasons = 0, []
    for task_name in reg.names("task"):
        try:
            t = built("task", task_name, b)
        except ValueError:
            continue  # a task for other bodies: no run of this body has it
        for arch in reg.names("architecture"):
            try:
                net = built("architecture", arch).build(t.n_inputs, n_controls(b), t, 1.0)
            except ValueError:
                continue  # e.g. a segregated net on a one-armed body
            reason = check.call(f"unfit(shape of {task_name} × {arch})", probe.unfit, RunShape(t, net, b))
            check.expect(
                reason is None or (isinstance(reason, str) and reason),
                f"unfit must return None or a non-empty reason, got {reason!r}",
            )
            fits += reason is None
            reasons.append(f"{task_name} × {arch}: {reason}")
    check.expect(fits, f"with this config unfit rules out every built-in task × architecture ({reasons[0]} …)")
    check.expect(len(inspect.signature(probe.run).parameters) == 1, "run must take one argument, the ProbeContext")


def check_trainer(check: Checker, trainer: Any, body: str, task: str, architecture: str = "recurrent") -> None:
    """``unfit`` on the chosen body, task and architecture's untrained network; where it
    fits, ``train`` twice from one seed: metrics ``(name, step, value)``, the weights
    changed, and changed alike both times (the trained-network cache relies on it)."""
    import torch

    from callosum.framework.effectors import n_controls

    b = built("body", body)
    t = built("task", task, b)
    builder = built("architecture", architecture)

    def fresh() -> Any:
        torch.manual_seed(0)
        return builder.build(t.n_inputs, n_controls(b), t, 1.0)

    net = fresh()
    before = {k: v.clone() for k, v in net.state_dict().items()}
    reason = check.call("unfit(shape)", trainer.unfit, RunShape(t, net, b))
    check.expect(reason is None or isinstance(reason, str), f"unfit must give None or a reason, got {reason!r}")
    check.expect(
        reason is None,
        f"cannot train architecture {architecture!r} on body {body!r}, task {task!r} ({reason}): check it where "
        "it fits (check_component(..., body=..., task=..., architecture=...))",
    )
    metrics = list(check.call("train(network, body, task, seed=0)", trainer.train, net, b, t, 0))
    check.expect(metrics, "train returned no metrics")
    for m in metrics:
        ok = len(m) == 3 and isinstance(m[0], str) and isinstance(m[1], (int, np.integer))
        check.expect(ok and np.isfinite(float(m[2])), f"a metric must be (name, step, finite value), got {m!r}")
    after = net.state_dict()
    check.expect(any(not torch.equal(before[k], after[k]) for k in before), "train left every weight as it was")
    again = fresh()
    trainer.train(again, b, t, 0)
    same = all(torch.equal(after[k], v) for k, v in again.state_dict().items())
    check.expect(same, "train from the same network and seed gave other weights: it must draw everything from seed")
