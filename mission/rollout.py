"""Fly a batch of missions with a policy: the one rollout every yardstick and evaluation uses
(random play, the planner, the optimum's witness, greedy evaluation), in one vectorised env;
and multiagent rollout (:func:`rollout_policy`), the yardstick one lookahead above a base policy."""
from __future__ import annotations

from typing import Callable

import numpy as np

from .env import MissionEnv, state_rows
from .missions import Missions
from .scenario import Scenario

#: a policy is a function of the env (its current state) -> actions (E, K)
Policy = Callable[[MissionEnv], np.ndarray]


def run_missions(s: Scenario, missions: Missions, policy: Policy, per_mission: bool = False) -> dict[str, np.ndarray]:
    """Fly every mission once with ``policy`` (a function of the env) in one vectorised env.

    Returns per-mission arrays: success, steps (failed missions count max_steps, as in the
    paper's metric), raw_steps, energy_used (per drone).

    ``per_mission``: the policy's actions for a mission depend on that mission's state alone (a
    greedy network, the planner; not random play, whose draws depend on the env's size). Ended
    missions then leave the env whenever half of it has ended, so a few slow or looping missions
    fly on alone instead of every mission to the step cap (the results are the same).
    """
    env = MissionEnv(s, num_envs=len(missions), autoreset=False)
    env.reset(missions=missions)
    rows = np.arange(len(missions))  # the mission each slot of env flies
    success = np.zeros(len(missions), bool)
    steps = np.zeros(len(missions), np.int64)
    energy = np.zeros((len(missions), s.n_drones))
    for _ in range(s.max_steps):
        _, _, _, _, info = env.step(policy(env))
        ended = info["ended"]
        success[rows[ended]] = info["success"][ended]
        steps[rows[ended]] = info["steps"][ended]
        energy[rows[ended]] = info["energy_used"][ended]
        if not env.active.any():
            break
        if per_mission and 2 * env.active.sum() <= env.num_envs:
            env, rows, kept = _still_flying(env, rows)
            if hasattr(policy, "keep"):  # a policy that remembers its missions (mission.loopguard)
                policy.keep(kept)
    return {"success": success, "raw_steps": steps, "steps": np.where(success, steps, s.max_steps),
            "energy_used": energy}


def _still_flying(env: MissionEnv, rows: np.ndarray) -> tuple[MissionEnv, np.ndarray, np.ndarray]:
    """A smaller env holding only the active missions of ``env``, exactly where they are; the
    missions' rows, and the slots of ``env`` it kept."""
    keep = np.flatnonzero(env.active)
    return MissionEnv.from_state(env.scenario, state_rows(env.get_state(), keep)), rows[keep], keep


def _repeat_env(env: MissionEnv, copies: int) -> MissionEnv:
    """A frozen-slot env holding ``copies`` copies of every mission of ``env`` (mission-major)."""
    st = env.get_state()
    return MissionEnv.from_state(env.scenario, {k: (v if k == "rng" else np.repeat(v, copies, axis=0))
                                                for k, v in st.items()})


def _finish_cost(env: MissionEnv, first: np.ndarray, base: Policy) -> np.ndarray:
    """Steps at which each slot's mission ends when it takes the joint action ``first`` now and
    ``base`` afterwards (failures and the step cap count max_steps + 1)."""
    s = env.scenario
    cost = np.full(env.num_envs, s.max_steps + 1, np.int64)
    actions = first
    while env.active.any():
        _, _, _, _, info = env.step(actions)
        done = info["ended"] & info["success"]
        cost[done] = info["steps"][done]
        actions = base(env)
    return cost


def rollout_policy(base: Policy) -> Policy:
    """Multiagent rollout over ``base`` (Bertsekas 2021): drones choose one at a time; drone k tries
    every action, with drones < k on their choices and drones > k on ``base``, each candidate
    finished by ``base`` to the end; the fewest steps win, ties keep ``base``'s own action, so the
    result never does worse than ``base`` on a deterministic world."""
    def act(env: MissionEnv) -> np.ndarray:
        from .grid import N_ACTIONS

        chosen = base(env).copy()                                   # (E, K)
        E, K = chosen.shape
        for k in range(K):
            trial = np.repeat(chosen, N_ACTIONS, axis=0)            # (E * A, K), mission-major
            trial[:, k] = np.tile(np.arange(N_ACTIONS), E)
            cost = _finish_cost(_repeat_env(env, N_ACTIONS), trial, base).reshape(E, N_ACTIONS)
            keep = cost[np.arange(E), chosen[:, k]]
            best = cost.argmin(axis=1)
            chosen[:, k] = np.where(cost[np.arange(E), best] < keep, best, chosen[:, k])
        return chosen
    return act
