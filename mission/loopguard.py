"""The loop guard: a mission whose learned policy stops making progress is handed to the planner.

Greedy per-drone networks can, rarely, fly a mission in circles: four networks that each wait
for another to take the last task, or two drones swapping cells for ever (docs/trainer.md,
"Loops"). Nothing in the network's input can tell it that it has been here before, and the step
cap ends such a mission as a failure hundreds of steps later. The guard counts, per mission, the
decisions since a task unit was last done; once the count passes :func:`stall_limit` -- longer
than a mission that makes progress ever waits -- every drone of that mission flies the planner
(mission.baselines) for the rest of it. The handover is for good, so the network and the planner
can never take turns.

Why this bound: from any cell a drone reaches any other in at most ``N - 1`` steps (Chebyshev
moves), and the next unit of a task is done one step after arriving. A mission that goes
``2 (N - 1) + 1`` decisions without a unit done has wasted at least a full crossing of the grid.

The rule is the same arrays in three places: the vectorised rollouts (:class:`GuardedPolicy`,
every greedy evaluation), a single mission (the onboard loop and its replay keep a
:class:`MissionStallCounter`),
and the bundle's manifest, which records the limit so the companion applies the rule it was judged
by.
"""
from __future__ import annotations

import numpy as np

from .env import MissionEnv
from .rollout import Policy
from .scenario import Scenario


def stall_limit(s: Scenario) -> int:
    """Decisions without a task unit done after which a mission is handed to the planner."""
    return 2 * (s.grid_size - 1) + 1


def _checked(limit: int) -> int:
    if limit < 1:
        raise ValueError(f"a stall limit must be >= 1, got {limit}")
    return limit


class StallCounter:
    """Per mission: decisions since the board's remaining units last fell, and whether the mission
    has been handed over."""

    def __init__(self, limit: int):
        self.limit = _checked(limit)
        self.last: np.ndarray | None = None   # the remaining units seen at the previous decision
        self.idle = np.zeros(0, np.int64)
        self.handed = np.zeros(0, bool)

    def update(self, remaining_total: np.ndarray) -> np.ndarray:
        """Called once a decision with each mission's remaining task units; returns which missions
        the planner flies from this decision on."""
        total = np.asarray(remaining_total, np.int64)
        if self.last is None or len(self.last) != len(total):
            self.last, self.idle, self.handed = total.copy(), np.zeros(len(total), np.int64), np.zeros(len(total), bool)
        else:
            self.idle = np.where(total < self.last, 0, self.idle + 1)
            self.last = total.copy()
        self.handed |= (self.idle > self.limit) & (total > 0)  # a finished board is not a stall
        return self.handed

    def keep(self, rows: np.ndarray) -> None:
        """Keep only the missions ``rows`` (in that order), as mission.rollout drops ended ones."""
        if self.last is not None:
            self.last, self.idle, self.handed = self.last[rows], self.idle[rows], self.handed[rows]


class MissionStallCounter:
    """:class:`StallCounter` for one mission, in Python ints: the companion's path, well under a
    microsecond a decision instead of a dozen numpy calls (the same rule, tested alike)."""

    def __init__(self, limit: int):
        self.limit = _checked(limit)
        self.last: int | None = None   # the remaining units seen at the previous decision
        self.idle, self.handed = 0, False

    def update(self, remaining_total: int) -> bool:
        """Called once a decision with the board's remaining task units; True from the handover on."""
        if self.last is not None:
            self.idle = 0 if remaining_total < self.last else self.idle + 1
        self.last = remaining_total
        self.handed = self.handed or (self.idle > self.limit and remaining_total > 0)
        return self.handed


class GuardedPolicy:
    """``policy`` with the loop guard: missions that stall fly ``fallback`` (the planner) from then on.

    One instance flies one batch of missions (it remembers them); ``handovers`` counts the missions
    it handed over so far."""

    def __init__(self, policy: Policy, s: Scenario, limit: int | None = None, fallback: Policy | None = None):
        from .baselines import planner_policy  # baselines imports the rollout this module builds on

        self.policy, self.fallback = policy, fallback or planner_policy
        self.counter = StallCounter(stall_limit(s) if limit is None else limit)
        self.handovers = 0

    def __call__(self, env: MissionEnv) -> np.ndarray:
        before = self.counter.handed.copy()
        handed = self.counter.update(env.remaining.sum(axis=1))
        newly = handed & env.active & (~before if len(before) == len(handed) else True)
        self.handovers += int(newly.sum())
        actions = self.policy(env)
        if handed.any():
            actions = np.where(handed[:, None], self.fallback(env), actions)
        return actions

    def keep(self, rows: np.ndarray) -> None:
        self.counter.keep(rows)
