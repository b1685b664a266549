"""The vectorised mission environment: E parallel missions as numpy arrays.

``reset(seed)`` and ``step(actions[E, K])`` in the Gymnasium spirit. Per step, in
this order: every drone moves (clipped at the grid edge) and pays its energy;
executing drones then make progress in drone order k = 1..K, each taking one unit of
the task under it while any is left (docs/mission.md, "Step semantics") — so with one unit left and two
executors, the first one gets it; finally rewards, termination and success.

Autoreset rule (``autoreset=True``, the default, "same-step"): when a mission ends in
``step``, that slot starts a new mission at once; the returned observation is the
first of the new mission, and ``info["final_obs"]`` holds the last observation of the
ended one (valid where ``info["ended"]``). With ``autoreset=False`` an ended slot
freezes: it ignores further actions, earns 0 and reports ``info["active"] = False``.
"""
from __future__ import annotations

import numpy as np

from . import rewards
from .encoder import encode, obs_size
from .energy import execute_energy, step_energy
from .grid import DISPLACEMENT, N_ACTIONS, Action
from .missions import Missions, sample_missions
from .scenario import Scenario

_HOVER, _EXECUTE = int(Action.HOVER), int(Action.EXECUTE)


class MissionEnv:
    """E parallel missions of one scenario.

    State (public, read-only by convention): ``cell`` (E, K) row-major cell of every drone
    (``pos`` gives it as (E, K, 2) x, y), ``battery`` (E, K), ``last_action`` (E, K),
    ``task_xy`` (E, Kt, 2), ``task_len`` and ``remaining`` (E, Kt), ``t`` (E,) steps
    taken, ``active`` (E,). Use :meth:`place` to put drones somewhere by hand.

    Speed: the grid's transitions and energies are precomputed as (cells, 10) tables, so
    a step is a handful of gathers over (E, K) arrays whatever the grid.
    """

    def __init__(self, scenario: Scenario, num_envs: int = 1, autoreset: bool = True):
        if int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        self.scenario = s = scenario
        self.num_envs = E = int(num_envs)
        self.autoreset = autoreset
        self.obs_size = obs_size(s)
        K, Kt, C = s.n_drones, s.n_tasks, s.n_cells
        # (cells, N_ACTIONS) tables: where each action leads and what it costs, from step_energy itself
        xy = np.stack(np.divmod(np.arange(C), s.grid_size), axis=-1)
        nxt = np.clip(xy[:, None, :] + DISPLACEMENT[None], 0, s.grid_size - 1)
        self._xy = xy
        self._next = nxt[..., 0] * s.grid_size + nxt[..., 1]
        self._cost = step_energy(s, np.broadcast_to(xy[:, None, :], nxt.shape), nxt,
                                 np.broadcast_to(np.arange(N_ACTIONS), (C, N_ACTIONS)))
        self._ret = s.return_energy_table
        self.cell = np.full((E, K), s.base_index, np.int64)
        self.battery = np.zeros((E, K))
        self.last_action = np.zeros((E, K), np.int64)
        self.task_xy = np.zeros((E, Kt, 2), np.int64)
        self.task_len = np.zeros((E, Kt), np.int64)
        self.remaining = np.zeros((E, Kt), np.int64)
        self.task_at = np.full((E, C), -1, np.int64)  # cell -> task id
        self.t = np.zeros(E, np.int64)
        self.active = np.zeros(E, bool)
        self._row_c = np.arange(E)[:, None] * C       # flat offsets into task_at
        self._row_t = np.arange(E)[:, None] * Kt      # flat offsets into remaining
        self._rng = np.random.default_rng()
        self._rewards = rewards.MODES[s.reward_mode]

    @property
    def pos(self) -> np.ndarray:
        """Drone cells as (E, K, 2) x, y (a read-only view; see :meth:`place`)."""
        p = np.take(self._xy, self.cell, axis=0)
        p.setflags(write=False)
        return p

    def place(self, slot: int, positions) -> None:
        """Put the drones of environment ``slot`` on cells given as (K, 2) x, y (tests, tools)."""
        p = np.asarray(positions, dtype=np.int64).reshape(self.scenario.n_drones, 2)
        if np.any((p < 0) | (p >= self.scenario.grid_size)):
            raise ValueError("place: positions outside the grid")
        self.cell[slot] = p[:, 0] * self.scenario.grid_size + p[:, 1]

    # ------------------------------------------------------------------ state
    _STATE = ("cell", "battery", "last_action", "task_xy", "task_len", "remaining", "task_at", "t", "active")

    def get_state(self) -> dict:
        """Everything that evolves, as copies of plain arrays plus the mission RNG's state
        (a JSON-able dict): ``set_state`` on an env of the same scenario and size resumes exactly."""
        st = {name: getattr(self, name).copy() for name in self._STATE}
        st["rng"] = self._rng.bit_generator.state
        return st

    def set_state(self, state: dict) -> None:
        for name in self._STATE:
            cur, new = getattr(self, name), np.asarray(state[name])
            if new.shape != cur.shape:
                raise ValueError(f"set_state: {name!r} is shaped {new.shape}, this environment needs {cur.shape}")
            setattr(self, name, new.astype(cur.dtype, copy=True))
        self._rng.bit_generator.state = state["rng"]

    @classmethod
    def from_state(cls, scenario: Scenario, state: dict) -> "MissionEnv":
        """A frozen-slot env (no autoreset) holding exactly the missions of ``state``, where they are."""
        env = cls(scenario, num_envs=len(state["cell"]), autoreset=False)
        env.set_state(state)
        return env

    # ------------------------------------------------------------------ reset
    def reset(self, seed: int | None = None, missions: Missions | None = None):
        """Start E missions: drawn from ``seed`` or given as ``missions`` (len E)."""
        self._rng = np.random.default_rng(seed)
        if missions is None:
            missions = sample_missions(self.scenario, self.num_envs, self._rng)
        missions.check(self.scenario)
        if len(missions) != self.num_envs:
            raise ValueError(f"reset: got {len(missions)} missions for {self.num_envs} environments")
        self._load(np.arange(self.num_envs), missions)
        return self.observe(), {"missions": missions}

    def _load(self, slots: np.ndarray, m: Missions) -> None:
        s = self.scenario
        self.cell[slots] = s.base_index
        self.battery[slots] = s.battery
        self.last_action[slots] = int(Action.HOVER)
        self.task_xy[slots] = m.task_xy
        self.task_len[slots] = m.lengths
        self.remaining[slots] = m.lengths
        self.t[slots] = 0
        self.active[slots] = True
        self.task_at[slots] = -1
        cells = m.task_xy[..., 0] * s.grid_size + m.task_xy[..., 1]
        self.task_at[np.repeat(slots, s.n_tasks), cells.ravel()] = np.tile(np.arange(s.n_tasks), len(slots))

    def observe(self) -> np.ndarray:
        """The encoded global state (E, obs_size), float32; every drone sees the same."""
        return encode(self.scenario, self.task_xy, np.take(self._xy, self.cell, axis=0), self.last_action, self.remaining,
                      self.battery)

    def return_energy(self) -> np.ndarray:
        """B_R of every drone from its current cell, (E, K)."""
        return np.take(self._ret, self.cell)

    def can_return(self) -> np.ndarray:
        if self.scenario.success_rule == "non-negative":
            return self.battery >= 0
        return self.battery >= np.take(self._ret, self.cell) - 1e-9

    @staticmethod
    def _first_come(eligible: np.ndarray, flat: np.ndarray, left: np.ndarray) -> np.ndarray:
        """Of the eligible executors, those whose rank among earlier drones (k order) on the
        same task is below the units left. A stable sort by task keeps drone order inside
        each group, so a drone's rank is its distance from the start of its group."""
        keys = flat[eligible]  # row-major: mission by mission, drone by drone
        order = np.argsort(keys, kind="stable")
        sorted_keys = keys[order]
        pos = np.arange(keys.size)
        starts = np.r_[True, sorted_keys[1:] != sorted_keys[:-1]]
        rank = np.empty_like(pos)
        rank[order] = pos - np.maximum.accumulate(np.where(starts, pos, 0))
        progress = np.zeros_like(eligible)
        progress[eligible] = rank < left[eligible]
        return progress

    # ------------------------------------------------------------------ step
    def step(self, actions):
        s = self.scenario
        a = np.asarray(actions)
        if a.shape != (self.num_envs, s.n_drones):
            raise ValueError(f"step: actions must be shaped ({self.num_envs}, {s.n_drones}), got {a.shape}")
        if a.dtype.kind not in "iu" or a.min() < 0 or a.max() >= N_ACTIONS:
            raise ValueError(f"step: actions must be integers in [0, {N_ACTIONS - 1}] (mission.Action)")
        all_live = self.active.all()
        if not all_live:  # frozen slots (autoreset=False) hover in place and pay nothing
            a = np.where(self.active[:, None], a, _HOVER)
        battery_before = self.battery

        # 1. moves and energy, from the precomputed tables
        cell_action = self.cell * N_ACTIONS + a
        cost = np.take(self._cost, cell_action)
        if not all_live:
            cost = cost * self.active[:, None]
        self.battery = self.battery - cost
        self.cell = np.take(self._next, cell_action)
        self.last_action = a.astype(np.int64, copy=True)

        # 2. execution: drone k gets a unit if fewer earlier executors took that task than were left
        tid = np.take(self.task_at, self._row_c + self.cell)
        eligible = (a == _EXECUTE) & (tid >= 0)
        progress = eligible
        if eligible.any():
            flat = self._row_t + np.where(eligible, tid, 0)
            left = np.take(self.remaining, flat)
            eligible &= left > 0
            if s.execute_needs_energy:
                eligible &= battery_before > execute_energy(s)
            demand = np.bincount(flat[eligible], minlength=self.remaining.size)
            if np.any(demand > self.remaining.ravel()):  # more executors than units left somewhere
                progress = self._first_come(eligible, flat, left)
                demand = np.bincount(flat[progress], minlength=self.remaining.size)
            self.remaining = self.remaining - demand.reshape(self.remaining.shape)

        # 3. termination, success, rewards (missions can only finish on a step with progress,
        #    and only be truncated at the cap: skip both checks on the many steps with neither)
        self.t += self.active
        none = np.zeros(self.num_envs, bool)
        terminated = self.active & (self.remaining.sum(axis=1) == 0) if progress.any() else none
        truncated = self.active & ~terminated & (self.t >= s.max_steps) if self.t.max() >= s.max_steps else none
        if terminated.any():
            can_return = self.can_return()
            success = terminated & can_return.all(axis=1)
        else:
            can_return, success = None, none
        reward = self._rewards(s, progress, terminated, can_return, self.battery)
        if not all_live:
            reward *= self.active[:, None]
        ended = terminated | truncated
        obs = self.observe()
        info = {"ended": ended, "success": success, "steps": self.t.copy(), "progress": progress,
                "energy_used": s.battery - self.battery, "final_obs": obs}
        if ended.any():
            slots = np.nonzero(ended)[0]
            info["final_obs"] = obs.copy()
            if self.autoreset:
                self._load(slots, sample_missions(s, len(slots), self._rng))
                obs[slots] = self.observe()[slots]
            else:
                self.active[slots] = False
        info["active"] = self.active.copy()
        return obs, reward, terminated, truncated, info


def state_rows(state: dict, rows) -> dict:
    """The missions ``rows`` (indices or a slice) of a :meth:`MissionEnv.get_state` dict; the RNG's state as is."""
    return {k: (v if k == "rng" else v[rows]) for k, v in state.items()}
