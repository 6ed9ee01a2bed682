"""Recurrent networks: one BPTT training step per simulated step, minibatch assembly,
and closed-loop rollouts.

Why: issue 5's speed targets — training the 32-unit recurrent net (forward + backward
through time + Adam step) at ≤ 0.5 ms per simulated step at batch 256 on this CPU
(MotorNet's GRU-32 with its arm takes ~5 ms here), and 10,000 closed-loop visual-target
rollouts. The baseline, timed in the same run, is the same network trained through
autograd's per-step graph (the obvious implementation) instead of the hand-written
backward pass of ``callosum.plugins.architectures.recurrent.LogisticRecurrence``.
Minibatch assembly (the training loop's other cost, Table 2's minibatches of 32): one
epoch's batches gathered from the segment store against computed afresh from the
teacher arrays (the posture-noise path), on a visual-target teacher set.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from _common import alternating, median, times, timed
from callosum.framework.configs import RolloutConfig, SequenceConfig, TrainingConfig
from callosum.framework.learn.datasets import teacher_dataset
from callosum.framework.learn.sequences import TeacherSequences, sequence_loss
from callosum.framework.plugins import registry
from callosum.framework.drive.rollout import evaluate
from callosum.framework.seeds import evaluation_rng

TARGET_MS = 0.5


def autograd_run(model, x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
    """The baseline: the same recurrence, one autograd node per operation and step."""
    m = model.matrices()
    drive = x @ m["w_in"].T + m["b_hidden"]
    states = []
    for t in range(x.shape[0]):
        h = torch.sigmoid(drive[t] + h @ m["w_rec"].T)
        states.append(h)
    return torch.stack(states) @ m["w_out"].T + m["b_out"]


def step_ms(model, run, batch: int, steps: int, repeats: int) -> float:
    """Median ms per simulated step of forward + backward + optimizer step."""
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    x = torch.rand(steps, batch, model.n_inputs)
    y = torch.randn(steps, batch, model.n_outputs)

    def train_step() -> None:
        out = run(model, x, model.initial_state(batch))
        loss = ((out - y) ** 2).mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    return 1000 * median(times(train_step, repeats)) / steps


def ensemble_backward(reg, task, data: TeacherSequences, epoch: list[np.ndarray]) -> None:
    """Issue 31: a 3-seed ensemble's BPTT step (``RecurrenceKernel.sums_and_grad``) on
    these minibatches of 32, each backward step's elementwise ops fused into one numba
    call against torch's three (``kernel.fuse``), alternating, best of 5."""
    from callosum.framework.learn.ensemble_bptt import RecurrenceKernel
    from callosum.framework.learn.ensemble_kernels import pack
    from callosum.framework.learn.ensemble_sequences import loss_scale

    models = []
    for seed in range(3):
        torch.manual_seed(seed)
        models.append(reg.get("architecture", "recurrent").build().build(task.n_inputs, 4, task, 1.0))
    kernel, steps = RecurrenceKernel(models), min(60, len(epoch) // 3)
    flat = pack(kernel, models)
    parts = [
        [(b.x, b.y, b.w, loss_scale(b)[1]) for b in map(data.batch, epoch[3 * k : 3 * k + 3])] for k in range(steps)
    ]

    def step(fuse: bool):
        kernel.fuse = fuse
        return [kernel.sums_and_grad(flat, p)[1].clone() for p in parts]

    (with_call, fused), (with_ops, plain) = alternating([lambda: step(True), lambda: step(False)], 5)
    same = all(torch.equal(a.view(torch.int32), b.view(torch.int32)) for a, b in zip(with_call, with_ops))
    fused, plain = 1000 * fused / steps, 1000 * plain / steps
    print(
        f"ensemble BPTT step (3 seeds, minibatches of 32, {steps} steps), best of 5: {fused:.2f} ms with each "
        f"backward step's elementwise ops in one call vs {plain:.2f} ms as torch's three: {plain / fused:.2f}x faster; "
        f"gradients {'bit for bit the same' if same else 'DIFFERENT'}",
        flush=True,
    )


def main(
    batch: int, steps: int, repeats: int, n_rollouts: int, threads: int, weights: str | None, n_teacher: int
) -> None:
    torch.set_num_threads(threads)
    reg = registry()
    body = reg.get("body", "two-arm-planar").build()
    task = reg.get("task", "visual-target").build({"targets": "one-or-two"}, body)
    torch.manual_seed(0)
    model = reg.get("architecture", "recurrent").build().build(task.n_inputs, 4, task, 1.0)
    for size in (batch, 32):  # the target's batch, then Table 2's minibatches of 32
        fast = step_ms(model, lambda m, x, h: m.run(x, h)[0], size, steps, repeats)
        slow = step_ms(model, autograd_run, size, steps, repeats)
        verdict = f"; target <= {TARGET_MS} ms: {'PASS' if fast <= TARGET_MS else 'FAIL'}" if size == batch else ""
        print(
            f"BPTT train step, recurrent 32, batch {size}, {steps}-step sequences, {threads} thread(s): "
            f"{fast:.3f} ms per simulated step (hand-written backward) vs {slow:.3f} ms (autograd per step): "
            f"{slow / fast:.1f}x faster{verdict}",
            flush=True,
        )

    planner = reg.get("planner", "nf1").build()
    dataset, planned = timed(lambda: teacher_dataset(body, task, planner, n_teacher, seed=0))
    cfg = TrainingConfig(trajectories=n_teacher, target="delta", sequence=SequenceConfig(batch=32))
    data = TeacherSequences(dataset, cfg, 1.0)
    epoch = data.batches(np.arange(len(data)), torch.Generator().manual_seed(0))
    _, computed = timed(lambda: [data._computed(ids, None, settle=True) for ids in epoch])
    _, filled = timed(data._store)
    _, stored = timed(lambda: [data._stored(ids, settle=True) for ids in epoch])
    (gathered, time_major), (padded, general) = alternating(
        [lambda: [data._gathered(ids) for ids in epoch], lambda: [data._padded(ids, None) for ids in epoch]], 5
    )
    same = all(
        torch.equal(a.view(torch.int32), b.view(torch.int32))
        for g, p in zip(gathered, padded)
        for a, b in ((g.x, p.x), (g.y, p.y), (g.w, p.w))
    )
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)

    def train_epoch() -> None:
        for ids in epoch:
            loss = sequence_loss(model, data.batch(ids))
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()

    _, from_store = timed(train_epoch)
    data._gathered = lambda ids: data._padded(ids, None)  # the baseline: no store, the general path
    data._segment = lambda ids, rng, settle: data._computed(ids, rng, settle)
    _, afresh = timed(train_epoch)
    print(
        f"minibatch assembly, {n_teacher:,} visual-target trajectories (planned in {planned:.0f} s or cached), "
        f"{len(epoch)} minibatches of 32: one epoch's segments {1000 * stored:.0f} ms gathered from the segment "
        f"store (filled once in {1000 * filled:.0f} ms) vs {1000 * computed:.0f} ms computed afresh: "
        f"{computed / stored:.1f}x faster; a training epoch (batches, BPTT, Adam) {from_store:.2f} s vs "
        f"{afresh:.2f} s: {afresh / from_store:.2f}x faster",
        flush=True,
    )
    print(
        f"time-major minibatches (single movements, the training's path), best of 5: one epoch's {1000 * time_major:.0f} ms "
        f"gathered from the store's float32 rows vs {1000 * general:.0f} ms padded, concatenated and transposed: "
        f"{general / time_major:.1f}x faster; {'bit for bit the same' if same else 'DIFFERENT'}",
        flush=True,
    )

    ensemble_backward(reg, task, data, epoch)

    # closed loop: a trained visual-target network (a table2 run's weights) if given
    if weights:
        from callosum.framework.learn.networks import load_weights

        model.load_state_dict(load_weights(weights)[0])
    problems = task.sample(body, n_rollouts, evaluation_rng(0))
    ev, seconds = timed(lambda: evaluate(model, body, task, problems, RolloutConfig(), settle=10))
    simulated = int(ev.steps.sum()) + 10 * n_rollouts
    print(
        f"closed-loop rollouts: {n_rollouts:,} visual-target tasks in {seconds:.1f} s "
        f"({n_rollouts / seconds:,.0f} tasks/s; {simulated:,} simulated steps incl. 10 settle steps each, "
        f"{1e6 * seconds / simulated:.2f} us per task-step; mean {np.mean(ev.steps):.0f} steps; "
        f"{'trained' if weights else 'untrained'} net, reached {ev.scores.rates()['reached']:.1%})",
        flush=True,
    )


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--steps", type=int, default=60, help="sequence length (a mean trajectory + settle)")
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--rollouts", type=int, default=10_000)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--teacher", type=int, default=5000, help="visual-target trajectories for minibatch assembly")
    ap.add_argument("--weights", help="weights.pt of a trained recurrent visual-target run (table2, Fig. 14)")
    a = ap.parse_args()
    main(a.batch, a.steps, a.repeats, a.rollouts, a.threads, a.weights, a.teacher)
