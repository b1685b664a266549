"""A PettingZoo ``ParallelEnv`` view of one mission, so other MARL libraries can use it.

Needs the optional extra ``pip install modn[pettingzoo]``. Agents are ``drone_0`` …;
each sees the global encoded state (mission.encoder) and acts with Discrete(10)
(mission.Action). ``infos[agent]["action_mask"]`` holds the grid-bounds mask.
"""
from __future__ import annotations

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from .encoder import obs_bounds
from .env import MissionEnv
from .grid import N_ACTIONS
from .safety import action_mask
from .scenario import Scenario


class MissionParallelEnv(ParallelEnv):
    metadata = {"name": "modn_mission_v0", "render_modes": []}

    def __init__(self, scenario: Scenario):
        self.scenario = scenario
        self._env = MissionEnv(scenario, num_envs=1, autoreset=False)
        self.possible_agents = [f"drone_{k}" for k in range(scenario.n_drones)]
        self.agents: list[str] = []
        low, high = obs_bounds(scenario)
        self._obs_space = spaces.Box(low, high, dtype=np.float32)
        self._act_space = spaces.Discrete(N_ACTIONS)

    def observation_space(self, agent):
        return self._obs_space

    def action_space(self, agent):
        return self._act_space

    def _infos(self, extra: dict | None = None) -> dict:
        mask = action_mask(self.scenario, self._env.pos[0], self._env.battery[0]).astype(np.int8)
        return {a: {"action_mask": mask[k], **(extra or {})} for k, a in enumerate(self.agents)}

    def reset(self, seed=None, options=None):
        if seed is None:  # a fresh mission, but reproducible from the action-space RNG's seed stream
            seed = int(np.random.SeedSequence().entropy % (2**63))
        obs, _ = self._env.reset(seed=seed)
        self.agents = list(self.possible_agents)
        return {a: obs[0] for a in self.agents}, self._infos()

    def step(self, actions):
        missing = [agent for agent in self.agents if agent not in actions]
        if missing or not self.agents:
            raise ValueError(f"step: no action for {', '.join(missing)}" if missing else "step: the mission has ended; reset()")
        a = np.array([[int(actions[agent]) for agent in self.possible_agents]], dtype=np.int64)
        obs, rew, term, trunc, info = self._env.step(a)
        extra = {"success": bool(info["success"][0]), "steps": int(info["steps"][0])}
        agents = self.agents
        out = (
            {ag: obs[0] for ag in agents},
            {ag: float(rew[0, k]) for k, ag in enumerate(agents)},
            {ag: bool(term[0]) for ag in agents},
            {ag: bool(trunc[0]) for ag in agents},
            self._infos(extra),
        )
        if term[0] or trunc[0]:
            self.agents = []
        return out
