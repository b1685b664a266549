"""A PettingZoo ``ParallelEnv`` view of the missions of one scenario, so other MARL libraries can use it.

Needs the optional extra ``pip install modn[pettingzoo]`` (docs/peers.md). Agents are
``drone_0`` …; each sees the global encoded state (mission.encoder) and acts with
Discrete(10) (mission.Action); ``state()`` is that same global state.
``infos[agent]["action_mask"]`` holds the grid-bounds mask (int8, 1 = allowed), and
after a step ``infos[agent]`` also has the mission's ``success`` and ``steps``.

Conventions (docs/peers.md, "The adapter's conventions"):
* Seeding as Gymnasium: ``reset(seed=n)`` seeds the mission generator; ``reset()`` draws
  the next mission from it, so every mission until the next seed is fixed by ``n``.
  Never seeded, the generator starts from OS entropy.
* A mission ends by ``terminations`` (all tasks done) or, at the scenario's step cap,
  by ``truncations``; never both. After either, ``agents`` is empty until ``reset``.
* ``render_mode`` ``"rgb_array"`` / ``"ansi"`` / ``"human"`` (text printed) (mission.render).
"""
from __future__ import annotations

import gymnasium
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from mission import render as _render
from mission.encoder import obs_bounds
from mission.env import MissionEnv
from mission.errors import InputError
from mission.grid import N_ACTIONS
from mission.missions import sample_missions
from mission.safety import in_grid_mask
from mission.scenario import Scenario


class MissionParallelEnv(ParallelEnv):
    metadata = {"name": "modn_mission_v1", "render_modes": ["human", "ansi", "rgb_array"], "render_fps": 4,
                "is_parallelizable": True}

    def __init__(self, scenario: Scenario, render_mode: str | None = None):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise InputError(f"render_mode {render_mode!r} is not one of {', '.join(self.metadata['render_modes'])}")
        self.scenario = s = scenario
        self.render_mode = render_mode
        self._env = MissionEnv(s, num_envs=1, autoreset=False)
        self.possible_agents = [f"drone_{k}" for k in range(s.n_drones)]
        self.agents: list[str] = []
        low, high = obs_bounds(s)
        self._obs_space = spaces.Box(low, high, dtype=np.float32)
        self._act_space = spaces.Discrete(N_ACTIONS)
        self.state_space = self._obs_space
        # the grid-bounds mask depends only on the cell: one (cells, 10) table, looked up per step
        xy = np.stack(np.divmod(np.arange(s.n_cells), s.grid_size), axis=-1)
        self._mask_table = in_grid_mask(s, xy).astype(np.int8)
        self._rng: np.random.Generator | None = None

    @property
    def mission_env(self) -> MissionEnv:
        """The one-slot MissionEnv underneath (read-only by convention): for the planner, tools, plots."""
        return self._env

    def observation_space(self, agent):
        return self._obs_space

    def action_space(self, agent):
        return self._act_space

    def state(self) -> np.ndarray:
        return self._env.observe()[0]

    def _per_agent(self, obs: np.ndarray, extra: dict) -> tuple[dict, dict]:
        masks = self._mask_table[self._env.cell[0]]  # (K, 10), a fresh array
        observations = {a: obs.copy() for a in self.agents}
        infos = {a: {"action_mask": masks[k], **extra} for k, a in enumerate(self.agents)}
        return observations, infos

    def reset(self, seed=None, options=None):
        if seed is not None or self._rng is None:  # Gymnasium: a seed restarts the generator, None continues it
            self._rng = np.random.default_rng(seed)
        obs, _ = self._env.reset(missions=sample_missions(self.scenario, 1, self._rng))
        self.agents = list(self.possible_agents)
        return self._per_agent(obs[0], {})

    def step(self, actions):
        if not self.agents:
            raise InputError("step: the mission has ended (or never started); call reset()")
        try:
            acts = [int(actions[agent]) for agent in self.possible_agents]
        except KeyError as missing:
            raise InputError(f"step: no action for {missing.args[0]}") from None
        if not all(0 <= v < N_ACTIONS for v in acts):  # on K Python ints: cheaper than numpy's min/max here
            raise InputError(f"step: actions must be integers in [0, {N_ACTIONS - 1}] (mission.Action), got {acts}")
        obs, rew, term, trunc, info = self._env.step(np.array([acts], dtype=np.int64))
        observations, infos = self._per_agent(obs[0], {"success": bool(info["success"][0]),
                                                       "steps": int(info["steps"][0])})
        agents = self.agents
        rewards = {ag: float(rew[0, k]) for k, ag in enumerate(agents)}
        terminated, truncated = bool(term[0]), bool(trunc[0])
        terminations = dict.fromkeys(agents, terminated)
        truncations = dict.fromkeys(agents, truncated)
        if terminated or truncated:
            self.agents = []
        return observations, rewards, terminations, truncations, infos

    def render(self):
        if self.render_mode is None:
            gymnasium.logger.warn("render() was called without a render_mode; pass render_mode='rgb_array' or 'ansi'")
            return None
        e = self._env
        args = (self.scenario, e.pos[0], e.battery[0], e.task_xy[0], e.remaining[0])
        if self.render_mode == "rgb_array":
            return _render.rgb_frame(*args)
        text = _render.ansi_frame(*args, t=int(e.t[0]))
        if self.render_mode == "ansi":
            return text
        print(text)
        return None

    def close(self) -> None:
        pass


def parallel_env(scenario: Scenario, render_mode: str | None = None) -> MissionParallelEnv:
    """The PettingZoo-style constructor name (as ``pistonball_v6.parallel_env``)."""
    return MissionParallelEnv(scenario, render_mode=render_mode)
