"""The planner (mission.baselines.planner_policy) as a policy runtime, so the onboard agents can
fly it over MAVLink where a trained bundle would be: a policy that never looks at its battery.

It reads the same encoded observation a network reads (mission.encoder, the paper's state with
scaled action codes) and answers Q-values that are 1 at the planner's action and 0 elsewhere.
That makes it the hardest customer of the shield: it keeps flying to its tasks whatever the
pack holds, so every drone that comes home does so because the shield sent it (the drain tests
and study, tests/ground/test_drain_fleet.py and ground/drain_study.py, fly it for that reason,
and because it needs no training for any grid size).
"""
from __future__ import annotations

import numpy as np

from mission import Action, Scenario
from mission.grid import step_towards


class PlannerRuntime:
    """Quacks like onboard.runtime.PolicyRuntime for ``drones`` (all by default)."""

    def __init__(self, scenario: Scenario, drones: tuple[int, ...] | None = None):
        if scenario.reach_features or scenario.action_encoding != "scaled":
            raise ValueError("the planner runtime reads the paper's state with scaled action codes")
        self.scenario = scenario
        self.drones = tuple(range(scenario.n_drones)) if drones is None else tuple(drones)

    def _decode(self, obs: np.ndarray):
        s = self.scenario
        kt, k, span = s.n_tasks, s.n_drones, s.grid_size - 1
        x = np.asarray(obs, float)
        task_xy = np.rint(x[: 2 * kt] * span).astype(np.int64).reshape(kt, 2)
        pos = np.rint(x[2 * kt: 2 * kt + 2 * k] * span).astype(np.int64).reshape(k, 2)
        o = 2 * kt + 2 * k + k
        remaining = np.rint(x[o: o + kt] * s.max_task_length).astype(np.int64)
        return task_xy, pos, remaining

    def action(self, obs: np.ndarray, drone: int) -> int:
        """The planner's action for ``drone``: its nearest open task (tasks j with j mod K = drone),
        execute there, else the cheapest way home."""
        s = self.scenario
        task_xy, pos, remaining = self._decode(obs)
        mine = (np.arange(s.n_tasks) % s.n_drones == drone) & (remaining > 0)
        here = pos[drone]
        if not mine.any():
            return int(s.home_actions[here[0] * s.grid_size + here[1]])
        dist = np.where(mine, np.abs(task_xy - here).max(axis=-1), np.iinfo(np.int64).max)
        target = task_xy[int(dist.argmin())]
        if np.all(target == here):
            return int(Action.EXECUTE)
        return int(step_towards(here[None], target[None])[0])

    def q(self, obs: np.ndarray, drone: int | None = None) -> np.ndarray:
        k = self.drones[0] if drone is None else drone
        q = np.zeros(10, np.float32)
        q[self.action(obs, k)] = 1.0
        return q

    def q_fleet(self, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, np.float32).reshape(-1, np.shape(obs)[-1])
        out = np.zeros((len(self.drones), len(x), 10), np.float32)
        for i, k in enumerate(self.drones):
            for b, row in enumerate(x):
                out[i, b, self.action(row, k)] = 1.0
        return out
