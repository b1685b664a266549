"""Small builders for hand-made missions in the mission tests."""
from __future__ import annotations

import numpy as np

from mission import MissionEnv, Missions, Scenario


def one_mission(s: Scenario, cells, lengths) -> Missions:
    return Missions(np.array([cells], dtype=np.int64).reshape(1, -1, 2), np.array([lengths], dtype=np.int64))


def env_with(s: Scenario, cells, lengths, positions=None, battery=None, autoreset=False) -> MissionEnv:
    env = MissionEnv(s, num_envs=1, autoreset=autoreset)
    env.reset(missions=one_mission(s, cells, lengths))
    if positions is not None:
        env.place(0, positions)
    if battery is not None:
        env.battery[0] = np.array(battery, dtype=float)
    return env


def step1(env: MissionEnv, actions):
    return env.step(np.array([actions], dtype=np.int64))
