"""The mission-quality gate a bundle derived from a teacher must pass (a distilled student,
a quantisation-aware fine-tune): greedy success rate at most 1 point below the teacher's and
mean steps at most 1 % above, on the same held-out missions (docs/embedded.md)."""
from __future__ import annotations

#: success rate at most this far below the teacher's (absolute), mean steps at most this factor above
MAX_SUCCESS_DROP = 0.01
MAX_STEPS_RATIO = 1.01
RULE = "needs success >= teacher - 1 point and mean steps <= teacher x 1.01"


def gate(teacher: dict, candidate: dict) -> dict:
    """``teacher`` and ``candidate``: trainer.evaluate reports (success_rate, mean_steps) -> the verdict."""
    ok_success = candidate["success_rate"] >= teacher["success_rate"] - MAX_SUCCESS_DROP
    ok_steps = candidate["mean_steps"] <= teacher["mean_steps"] * MAX_STEPS_RATIO
    return {"success_within_1pt": bool(ok_success), "mean_steps_within_1pct": bool(ok_steps),
            "passed": bool(ok_success and ok_steps)}
