"""Per-drone experience replay in preallocated numpy rings (never a deque).

Every drone owns its transitions (its own action and its own reward). The observation is
global and identical for every drone (docs/mission.md, "The encoder and its symmetries"), so
the obs and next-obs columns are stored once and shared, and ``sample`` draws one block of B
rows that every drone trains on (its own action and reward in each row): each drone's
minibatch is a uniform draw from its memory, as with K separate DQNs, and the states are
gathered (and augmented) once instead of K times — at K = 26 with the reach segment that
gather and its augmentation were three quarters of a gradient step (docs/trainer.md, "Throughput").
"""
from __future__ import annotations

import numpy as np

from mission.errors import InputError


class Replay:
    def __init__(self, capacity: int, obs_size: int, n_drones: int):
        self.capacity, self.obs_size, self.n_drones = capacity, obs_size, n_drones
        self.obs = np.zeros((capacity, obs_size), np.float32)
        self.next_obs = np.zeros((capacity, obs_size), np.float32)
        self.actions = np.zeros((capacity, n_drones), np.int64)
        self.rewards = np.zeros((capacity, n_drones), np.float32)
        self.terminated = np.zeros(capacity, np.float32)  # 1 = no bootstrap; truncation stays 0
        self.pos = 0    # next slot to write
        self.size = 0   # filled slots

    def add(self, obs, actions, rewards, next_obs, terminated) -> None:
        """Add E transitions: obs (E, obs), actions (E, K), rewards (E, K), next_obs (E, obs), terminated (E,)."""
        n = len(obs)
        idx = (self.pos + np.arange(n)) % self.capacity
        self.obs[idx] = obs
        self.next_obs[idx] = next_obs
        self.actions[idx] = actions
        self.rewards[idx] = rewards
        self.terminated[idx] = terminated
        self.pos = int((self.pos + n) % self.capacity)
        self.size = int(min(self.size + n, self.capacity))

    def sample(self, batch: int, rng: np.random.Generator):
        """One minibatch of B rows for all drones: obs (B, obs), actions (K, B), rewards (K, B),
        next_obs (B, obs), terminated (B,)."""
        idx = rng.integers(0, self.size, size=batch)
        return self.obs[idx], self.actions[idx].T, self.rewards[idx].T, self.next_obs[idx], self.terminated[idx]

    # -------------------------------------------------------------- checkpoint
    def state(self) -> dict:
        """The filled part, as plain arrays (in slot order, so resume is exact)."""
        n = self.size
        return {"capacity": self.capacity, "pos": self.pos, "size": n,
                "obs": self.obs[:n].copy(), "next_obs": self.next_obs[:n].copy(), "actions": self.actions[:n].copy(),
                "rewards": self.rewards[:n].copy(), "terminated": self.terminated[:n].copy()}

    def load_state(self, st: dict) -> None:
        if st["capacity"] != self.capacity:
            raise InputError(f"replay capacity {st['capacity']} in the checkpoint differs from {self.capacity}")
        n = st["size"]
        for name in ("obs", "next_obs", "actions", "rewards", "terminated"):
            getattr(self, name)[:n] = st[name]
        self.pos, self.size = int(st["pos"]), int(n)
