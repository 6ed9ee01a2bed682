"""Executor ``local``: in-process and pool modes; an interrupted pool leaves no workers."""

from __future__ import annotations

import os
import time

from callosum.plugins.executors.local import LocalConfig, LocalExecutor


def _pid_or_sleep(x: int) -> int:
    if x == 0:
        return os.getpid()
    time.sleep(60)
    return x


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_in_process_map_reports_failures_and_goes_on():
    out = dict(LocalExecutor(LocalConfig()).map(lambda x: 1 / x, [1, 0, 2]))
    assert out[1] == 1.0 and isinstance(out[0], ZeroDivisionError) and out[2] == 0.5


def test_an_interrupted_pool_terminates_its_workers():
    results = LocalExecutor(LocalConfig(workers=2)).map(_pid_or_sleep, [0, 1, 2])
    _, pid = next(results)  # one worker is free again; the others sleep
    assert _alive(pid)
    results.close()  # what an interrupt (Ctrl-C, `kill`) does to the driver's loop
    deadline = time.time() + 10
    while _alive(pid) and time.time() < deadline:
        time.sleep(0.1)
    assert not _alive(pid)


def test_pool_workers_share_the_cores():
    threads = dict(LocalExecutor(LocalConfig(workers=2)).map(_numba_threads, [0]))[0]
    assert threads == max(1, (os.cpu_count() or 1) // 2)


def _numba_threads(_: int) -> int:
    import numba

    return numba.get_num_threads()


def test_runs_sharing_a_network_are_claimed_after_every_other_training():
    """Two runs of one network side by side would leave a pool worker waiting on the
    cache's lock for a whole training; the runner claims the second behind the rest. So
    too another seed of a row, whose network trains in the row's ensemble (issue 31).
    The trainings go before the planner runs: the longest work first."""
    from callosum.framework.runner import trainings_first
    from callosum.framework.study import parse_study

    study = parse_study(
        """
name = "order"
[defaults]
body = { name = "two-arm-planar" }
task = { name = "posture-to-posture" }
planner = { name = "nf1" }
[[runs]]
label = "a"
architecture = { name = "feedforward" }
[[runs]]
label = "a, lesioned"
architecture = { name = "feedforward" }
evaluation = { lesion = ["h1->out"] }
[[runs]]
label = "planner"
[[runs]]
label = "b"
architecture = { name = "feedforward" }
training = { epochs = 2 }
[[runs]]
label = "b, fewer tasks"
architecture = { name = "feedforward" }
training = { epochs = 2 }
evaluation = { n = 10 }
[[runs]]
label = "a, seed 1"
architecture = { name = "feedforward" }
seed = 1
""",
        "order.toml",
    )
    assert [s.label for s in trainings_first(study.runs)] == [
        "a",
        "b",
        "planner",
        "a, lesioned",
        "b, fewer tasks",
        "a, seed 1",
    ]


def test_a_worker_takes_a_ready_row_before_one_still_training():
    """Two rows of two seeds: while row p's ensemble is in flight and row q's has
    finished, the next free worker gets q's second seed (its network is in the cache),
    not p's (which would wait on p's lock); p's comes out last, when nothing else is left."""
    from callosum.framework.runner import RunQueue
    from callosum.framework.study import parse_study

    study = parse_study(
        """
name = "queue"
[defaults]
body = { name = "two-arm-planar" }
task = { name = "posture-to-posture" }
planner = { name = "nf1" }
[[runs]]
label = "p"
architecture = { name = "feedforward" }
[[runs]]
label = "q"
architecture = { name = "feedforward" }
training = { epochs = 2 }
[[runs]]
label = "planner"
[sweep]
seed = [0, 1]
""",
        "queue.toml",
    )
    queue = RunQueue(study.runs)
    taken = []

    def take():
        spec = queue.take()
        assert spec is not None
        taken.append((spec.label or "", spec.seed))
        return spec

    p0, q0 = take(), take()
    queue.started(p0)
    queue.started(q0)
    queue.ended(q0)  # q's ensemble done first
    for _ in range(3):
        queue.started(take())  # the planner runs, then q's second seed
    assert taken[2:] == [("planner", 0), ("planner", 1), ("q", 1)]
    assert take() == next(s for s in study.runs if s.label == "p" and s.seed == 1)  # waits: nothing else left
    assert queue.take() is None
