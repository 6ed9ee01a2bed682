"""Evaluation reports its progress like planning and training: off a terminal, plain
lines on stderr counting the tasks driven to their end."""

from __future__ import annotations

import re

import numpy as np

from callosum.framework.configs import RolloutConfig
from callosum.framework.drive.rollout import drive, evaluate, evaluate_chained
from callosum.framework.plugins import registry
from callosum.plugins.architectures.feedforward import FeedForward
from helpers import two_arm


class GoalMinusQ(FeedForward):
    """out = goal − q, the straight-line field, from the p2p linear input code."""

    def step(self, x, state=None):
        return x[:, 4:] - x[:, :4], None, {}


LINE = re.compile(r"^(evaluating[^:]*): (\d+)/(\d+) \(\d+%\), (done, )?\d+s elapsed")


def lines(err: str) -> list[tuple[str, int, int, bool]]:
    found = [LINE.match(line) for line in err.splitlines()]
    assert all(found), err
    return [(m[1], int(m[2]), int(m[3]), bool(m[4])) for m in found]


def test_an_evaluation_off_a_terminal_prints_progress_lines(body, task, hard_problems, monkeypatch, capsys) -> None:
    monkeypatch.setenv("CALLOSUM_PROGRESS_S", "0")  # a line at every step that ends a trajectory
    problems = {k: v[:60] for k, v in hard_problems.items()}
    evaluate(GoalMinusQ(8, 4, (1, 1), 80.0), body, task, problems, RolloutConfig(chunk=25))
    said = lines(capsys.readouterr().err)
    assert len(said) >= 3 and {d for d, *_ in said} == {"evaluating"} and all(t == 60 for _, _, t, _ in said)
    counts = [c for _, c, _, _ in said]
    assert counts == sorted(counts) and counts[-1] == 60 and said[-1][3]  # ends with "60/60 (100%), done"
    assert any(0 < c < 60 for c in counts)  # lines along the way, not only at the end


def test_a_strict_and_a_chained_evaluation_say_which_they_are(body, monkeypatch, capsys) -> None:
    monkeypatch.setenv("CALLOSUM_PROGRESS_S", "0")
    chained = (
        registry().get("task", "posture-to-posture").build({"continuous": {"enabled": True, "hold_max": 3}}, two_arm())
    )
    problems = chained.sample(body, 12, np.random.default_rng(0))
    net = GoalMinusQ(8, 4, (1, 1), 80.0)
    evaluate(net, body, chained, problems, RolloutConfig(max_steps=6), strict=True)
    evaluate_chained(net, body, chained, problems, RolloutConfig(max_steps=6), chain=3)
    said = lines(capsys.readouterr().err)
    assert {d for d, *_ in said} == {"evaluating (strict)", "evaluating chains"}
    assert [c for d, c, t, done in said if done] == [12, 12]


def test_a_short_evaluation_stays_quiet_and_drive_alone_prints_nothing(body, task, hard_problems, capsys) -> None:
    problems = {k: v[:10] for k, v in hard_problems.items()}
    told: list[int] = []
    drive(GoalMinusQ(8, 4, (1, 1), 80.0), body, task, problems, RolloutConfig(), progress=told.append)
    assert sum(told) == 10  # every trajectory counted once, when it ended
    evaluate(GoalMinusQ(8, 4, (1, 1), 80.0), body, task, problems, RolloutConfig())
    assert capsys.readouterr().err == ""  # under the period ($CALLOSUM_PROGRESS_S, 5 s): no line
