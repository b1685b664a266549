"""The two reward modes (docs/mission.md, "Rewards"), on arrays shaped (E, K).

Both see the same step outcome: ``progress`` (E, K) — 1 where drone k's own execute
reduced a task this step — ``done`` (E,) — all tasks finished this step — and
``can_return`` (E, K) under the scenario's success rule (None when no mission ended).
"""
from __future__ import annotations

import numpy as np

from .scenario import Scenario


def individual(s: Scenario, progress: np.ndarray, done: np.ndarray, can_return: np.ndarray,
               battery: np.ndarray) -> np.ndarray:
    """R_{t+1,k} = E(t+1,k) [+ alpha mu_k if everyone can return | - beta if k cannot].

    When the mission ends with a drone short of its return energy, only the drones
    that cannot return are penalised (the paper's case 2 read per drone); the authors'
    extra -penalty per step for a negative battery is added on top.
    """
    r = progress.astype(np.float64)
    if s.step_penalty:
        r -= s.step_penalty
    if s.negative_battery_penalty:
        r -= s.negative_battery_penalty * (battery < 0)
    if not done.any():
        return r
    all_ok = can_return.all(axis=1)
    bonus = s.alpha * battery / s.battery
    r += np.where((done & all_ok)[:, None], bonus, 0.0)
    r -= np.where((done & ~all_ok)[:, None] & ~can_return, s.beta, 0.0)
    return r


def shared(s: Scenario, progress: np.ndarray, done: np.ndarray, can_return: np.ndarray,
           battery: np.ndarray) -> np.ndarray:
    """Every drone gets the team reward: total progress, then at the end
    + shared_bonus * mean(B_k / B) if everyone can return, else - (number who cannot)."""
    team = progress.sum(axis=1).astype(np.float64)
    if s.step_penalty:
        team -= s.step_penalty
    if not done.any():
        return np.repeat(team[:, None], progress.shape[1], axis=1)
    all_ok = can_return.all(axis=1)
    team += np.where(done & all_ok, s.shared_bonus * (battery / s.battery).mean(axis=1), 0.0)
    team -= np.where(done & ~all_ok, (~can_return).sum(axis=1), 0)
    return np.repeat(team[:, None], progress.shape[1], axis=1)


MODES = {"individual": individual, "shared": shared}
