"""Fly a batch of missions with a policy: the one rollout every yardstick and evaluation uses
(random play, the planner, the optimum's witness, greedy evaluation), in one vectorised env."""
from __future__ import annotations

from typing import Callable

import numpy as np

from .env import MissionEnv
from .missions import Missions
from .scenario import Scenario

#: a policy is a function of the env (its current state) -> actions (E, K)
Policy = Callable[[MissionEnv], np.ndarray]


def run_missions(s: Scenario, missions: Missions, policy: Policy) -> dict[str, np.ndarray]:
    """Fly every mission once with ``policy`` (a function of the env) in one vectorised env.

    Returns per-mission arrays: success, steps (failed missions count max_steps, as in the
    paper's metric), raw_steps, energy_used (per drone).
    """
    env = MissionEnv(s, num_envs=len(missions), autoreset=False)
    env.reset(missions=missions)
    success = np.zeros(len(missions), bool)
    steps = np.zeros(len(missions), np.int64)
    energy = np.zeros((len(missions), s.n_drones))
    for _ in range(s.max_steps):
        _, _, _, _, info = env.step(policy(env))
        ended = info["ended"]
        success[ended] = info["success"][ended]
        steps[ended] = info["steps"][ended]
        energy[ended] = info["energy_used"][ended]
        if not env.active.any():
            break
    return {"success": success, "raw_steps": steps, "steps": np.where(success, steps, s.max_steps),
            "energy_used": energy}
