"""The yardsticks for every learned result: random play and a simple planner.

Both run on the very same :class:`~mission.env.MissionEnv` step as the learned
policies, on missions drawn from a seed, so their numbers are comparable.

The planner: drone k owns tasks k, k+K, k+2K, ... (nearest first); it flies the
Chebyshev-shortest way to its next task, executes it alone until it is done, and when
it has nothing left to do flies home along the cheapest route and parks. Success is
then judged by the environment (all tasks done, everyone above its return energy).
"""
from __future__ import annotations

from dataclasses import dataclass, asdict

import numpy as np

from .env import MissionEnv
from .errors import InputError
from .grid import Action, step_towards
from .missions import Missions, sample_missions
from .rollout import Policy, run_missions  # noqa: F401  (run_missions: part of this module's interface)
from .scenario import Scenario
from . import optimum



def random_policy(rng: np.random.Generator) -> Policy:
    def act(env: MissionEnv) -> np.ndarray:
        return rng.integers(0, len(Action), size=(env.num_envs, env.scenario.n_drones))
    return act


def planner_policy(env: MissionEnv) -> np.ndarray:
    return planner_actions(env.scenario, env.task_xy, env.remaining, env.pos)


def planner_actions(s: Scenario, task_xy: np.ndarray, remaining: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """The planner's actions (E, K) from the board alone: task cells (E, Kt, 2), remaining units
    (E, Kt) and drone cells (E, K, 2) -- what a companion holds too (onboard.loop's loop guard)."""
    K, Kt = s.n_drones, s.n_tasks
    owner = np.arange(Kt) % K                                          # task j belongs to drone j mod K
    mine = (owner[None, None, :] == np.arange(K)[None, :, None])      # (1, K, Kt)
    open_ = (remaining > 0)[:, None, :] & mine                        # (E, K, Kt)
    dist = np.abs(task_xy[:, None, :, :] - pos[:, :, None, :]).max(axis=-1)  # (E, K, Kt)
    dist = np.where(open_, dist, np.iinfo(np.int64).max)
    target = dist.argmin(axis=2)                                      # nearest open task of each drone
    has_work = open_.any(axis=2)
    txy = np.take_along_axis(task_xy, target[..., None].repeat(2, axis=-1), axis=1)
    at_task = np.all(pos == txy, axis=-1)
    go = step_towards(pos, txy)
    home = s.home_actions[pos[..., 0] * s.grid_size + pos[..., 1]]
    return np.where(has_work, np.where(at_task, int(Action.EXECUTE), go), home)


@dataclass
class Report:
    scenario: str
    policy: str
    missions: int
    success_rate: float
    mean_steps: float
    median_steps: float
    mean_energy_used: float

    def to_dict(self) -> dict:
        return asdict(self)


def summarize(s: Scenario, name: str, result: dict[str, np.ndarray]) -> Report:
    return Report(
        scenario=s.name, policy=name, missions=int(len(result["success"])),
        success_rate=float(result["success"].mean()),
        mean_steps=float(result["steps"].mean()),
        median_steps=float(np.median(result["steps"])),
        mean_energy_used=float(result["energy_used"].mean()),
    )


def baseline(s: Scenario, policy: str, missions: int = 1000, seed: int = 0) -> Report:
    """A yardstick (:data:`POLICIES`) on ``missions`` missions drawn from ``seed``."""
    if missions < 1:
        raise InputError(f"missions must be >= 1, got {missions}")
    m = sample_missions(s, missions, np.random.default_rng(seed))
    return summarize(s, policy, policy_result(s, m, policy, np.random.default_rng([seed, 1])))


#: every yardstick by name: random play, the planner, multiagent rollout over the planner (one drone
#: at a time, mission/rollout.py), the proven optimum (small scenarios) and the proven lower bound
#: (any scenario; see mission/optimum.py)
POLICIES = ("random", "planner", "rollout", "optimal", "bound")


def policy_result(s: Scenario, m: Missions, policy: str, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """One yardstick on the missions ``m``, as :func:`run_missions` returns it."""
    if policy == "random":
        return run_missions(s, m, random_policy(rng))
    if policy == "planner":
        return run_missions(s, m, planner_policy)
    if policy == "rollout":
        from .rollout import rollout_policy

        return run_missions(s, m, rollout_policy(planner_policy))
    if policy in ("optimal", "bound"):
        return optimum.optimal_rollout(s, m) if policy == "optimal" else optimum.bound_result(s, m)
    raise InputError(f"unknown baseline policy {policy!r}; choose one of {', '.join(POLICIES)}")
