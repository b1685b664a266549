"""Raw world states for the targets' parity gates, and the onboard decision on them.

A generated target takes what the onboard world model holds (task cells, remaining units,
drone cells, last actions, batteries), not an encoded vector, so its gate needs raw states.
They come from missions flown by random play and the planner (each drone picks one per
step, as export/parity.py samples), and a quarter of them get their batteries redrawn
uniformly in [0, B] so the shield's return-reserve veto is exercised often, not only at
the end of long missions.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from export.parity import ARGMAX_GAP  # below it, float32 sum order may legitimately flip the argmax
from mission import MissionEnv, Scenario
from mission.baselines import planner_policy
from mission.encoder import encode
from onboard.shield import default_margin, shield_actions


@dataclass
class WorldStates:
    task_xy: np.ndarray      # (n, Kt, 2) int64
    remaining: np.ndarray    # (n, Kt) int64
    pos: np.ndarray          # (n, K, 2) int64
    last_action: np.ndarray  # (n, K) int64
    battery: np.ndarray      # (n, K) float64, policy units

    def __len__(self) -> int:
        return len(self.remaining)

    def one(self, i: int) -> tuple:
        """Arguments of mission.encoder.encode for state i (the onboard call's order)."""
        return self.task_xy[i], self.pos[i], self.last_action[i], self.remaining[i], self.battery[i]

    def obs(self, s: Scenario) -> np.ndarray:
        """(n, obs_size) float32, each state encoded alone as the onboard loop encodes it."""
        return np.stack([encode(s, *self.one(i)) for i in range(len(self))])


def sample_world_states(s: Scenario, n: int, seed: int) -> WorldStates:
    envs = max(1, min(100, n))
    env = MissionEnv(s, num_envs=envs)
    env.reset(seed=seed)
    rng = np.random.default_rng([seed, 13])
    parts: dict[str, list] = {k: [] for k in ("task_xy", "remaining", "pos", "last_action", "battery")}
    for _ in range(-(-n // envs)):
        for k in parts:
            parts[k].append(np.array(getattr(env, k)))
        random_a = rng.integers(0, 10, size=(envs, s.n_drones))
        env.step(np.where(rng.random((envs, s.n_drones)) < 0.5, random_a, planner_policy(env)))
    out = {k: np.concatenate(v)[:n] for k, v in parts.items()}
    redraw = rng.random(n) < 0.25
    out["battery"] = out["battery"].astype(np.float64)
    out["battery"][redraw] = rng.uniform(0.0, s.battery, size=(int(redraw.sum()), s.n_drones))
    return WorldStates(**{k: v.astype(np.float64 if k == "battery" else np.int64) for k, v in out.items()})


def onboard_decisions(s: Scenario, rt, states: WorldStates, drones, margin: float | None = None):
    """What onboard/loop.py decides for each state and drone: encode -> the numpy runtime's
    Q-values -> argmax -> the shield. Returns (q (n, D, 10), executed (n, D), alternative
    (n, D)): ``alternative`` is the shielded second-best action where the top-two gap is
    under ARGMAX_GAP (a near-tie either side may take), else equal to ``executed``."""
    margin = default_margin(s) if margin is None else margin
    n, D = len(states), len(drones)
    q = np.empty((n, D, 10), np.float32)
    for i in range(n):
        x = encode(s, *states.one(i))
        for j, d in enumerate(drones):
            q[i, j] = rt.q(x, drone=d)
    order = np.argsort(-q.astype(np.float64), axis=-1, kind="stable")
    best, second = order[..., 0], order[..., 1]
    gap = np.take_along_axis(q, best[..., None], -1)[..., 0] - np.take_along_axis(q, second[..., None], -1)[..., 0]
    pos = states.pos[:, list(drones)]
    bat = states.battery[:, list(drones)]
    executed, _ = shield_actions(s, pos, bat, q.argmax(-1), margin)
    alt, _ = shield_actions(s, pos, bat, second, margin)
    return q, executed, np.where(gap <= ARGMAX_GAP, alt, executed)


def above_reserve(s: Scenario, states: WorldStates, drones, actions: np.ndarray, margin: float | None = None) -> np.ndarray:
    """(n, D) bool: the action leaves at least the return reserve + margin, or is the home move."""
    from mission.safety import action_mask

    margin = default_margin(s) if margin is None else margin
    pos = states.pos[:, list(drones)]
    allowed = action_mask(s, pos, states.battery[:, list(drones)], reserve=True, margin=margin)
    a = np.clip(actions, 0, 9)
    return np.take_along_axis(allowed, a[..., None], -1)[..., 0] & (actions >= 0)
