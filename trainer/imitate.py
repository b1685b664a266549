"""Learning from an expert (DAgger): the same K per-drone Q-networks, taught the expert's actions
on the states they reach themselves.

One ``step()`` = one vectorised step of E parallel missions: the expert labels every drone's
state (mission/expert.py: the optimum re-solved from that state, or the planner), the drones
act — each drone follows the expert with probability ``beta`` (falling linearly from 1 to 0
over ``expert_decay`` transitions), else its own greedy action, else (``epsilon``) a random
one — the (state, expert actions) pairs join an aggregated dataset, and ``replay_ratio * E``
gradient steps follow, each on one minibatch of B rows for all drones: the sum over drones of
the cross-entropy between the softmax of the drone's 10 Q-values and the expert's action.
Only the argmax is ever flown (greedy evaluation, export, onboard), so the deployed network,
its export and its onboard code do not change; the expert lives on the base station only.

Why DAgger and not cloning the expert's own flights: cloned flights cover only states the
expert visits, and one wrong step of one drone leads where no label was ever given
(docs/trainer.md, "Learning from the optimum"). Why no symmetry augmentation: the expert's
tie-break is not symmetric, so a mirrored state's label may differ from the mirrored label.

Every piece of state lives here, so a checkpoint holds all of it and a resumed run continues
bit for bit (the expert's cache is not state: its answers are a function of the state).
"""
from __future__ import annotations

import json

import numpy as np
import torch

from mission import N_ACTIONS, MissionEnv, Scenario
from mission.baselines import planner_policy
from mission.errors import InputError

from .dqn import decay_lr, env_state, learn_due, load_env_state
from .hyper import Hyper
from .qnet import StackedQNet


class PlannerExpert:
    """The planner as the expert: any scenario, and at best the planner's own steps."""

    name = "planner"

    def __init__(self, s: Scenario):
        self.solves = 0

    def actions(self, env: MissionEnv) -> np.ndarray:
        return planner_policy(env)


def make_expert(s: Scenario, name: str):
    """The named expert for ``s``; InputError (naming the alternative) where it cannot teach ``s``."""
    if name == "optimum":
        from mission.expert import OptimumExpert

        return OptimumExpert(s)
    if name == "planner":
        return PlannerExpert(s)
    raise InputError(f"unknown expert {name!r}; choose optimum or planner")


class Demonstrations:
    """The aggregated dataset: states and the expert's actions for them, in a preallocated ring."""

    def __init__(self, capacity: int, obs_size: int, n_drones: int):
        self.capacity = capacity
        self.obs = np.zeros((capacity, obs_size), np.float32)
        self.labels = np.zeros((capacity, n_drones), np.int64)
        self.pos = self.size = 0

    def add(self, obs: np.ndarray, labels: np.ndarray) -> None:
        idx = (self.pos + np.arange(len(obs))) % self.capacity
        self.obs[idx], self.labels[idx] = obs, labels
        self.pos = int((self.pos + len(obs)) % self.capacity)
        self.size = int(min(self.size + len(obs), self.capacity))

    def sample(self, batch: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        idx = rng.integers(0, self.size, size=batch)
        return self.obs[idx], self.labels[idx].T

    def state(self) -> dict:
        n = self.size
        return {"capacity": self.capacity, "pos": self.pos, "size": n, "obs": torch.from_numpy(self.obs[:n].copy()),
                "labels": torch.from_numpy(self.labels[:n].copy())}

    def load_state(self, st: dict) -> None:
        if st["capacity"] != self.capacity:
            raise InputError(f"demonstration capacity {st['capacity']} in the checkpoint differs from {self.capacity}")
        n = int(st["size"])
        self.obs[:n], self.labels[:n] = st["obs"].numpy(), st["labels"].numpy()
        self.pos, self.size = int(st["pos"]), n


def imitation_loss(policy: StackedQNet, obs: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Sum over drones of each drone's mean cross-entropy of its Q-values (as logits) against the expert."""
    q = policy(obs)  # (K, B, A)
    return torch.nn.functional.cross_entropy(q.reshape(-1, q.shape[-1]), labels.reshape(-1)) * q.shape[0]


class ImitationTrainer:
    def __init__(self, scenario: Scenario, hyper: Hyper):
        self.scenario, self.hyper = scenario, hyper
        self.expert = make_expert(scenario, hyper.expert)  # before any work: a refusal writes nothing
        torch.set_num_threads(hyper.threads)
        torch.manual_seed(hyper.seed)
        self.env = MissionEnv(scenario, num_envs=hyper.num_envs)
        K, obs = scenario.n_drones, self.env.obs_size
        self.policy = StackedQNet(K, obs, hyper.hidden)
        self.optimizer = torch.optim.Adam(self.policy.optimizer_parameters(), lr=hyper.lr, fused=True)
        self.data = Demonstrations(hyper.buffer_size, obs, K)
        self.rng = np.random.default_rng([hyper.seed, 1])
        self.obs, _ = self.env.reset(seed=hyper.seed)
        self.transitions = self.updates = self.episodes = 0
        self.update_credit = 0.0
        self.last_loss = float("nan")

    @property
    def epsilon(self) -> float:
        return self.hyper.epsilon(self.transitions)

    @property
    def beta(self) -> float:
        """The share of drone steps the expert flies (falls linearly to 0 over expert_decay transitions)."""
        d = self.hyper.expert_decay
        return max(0.0, 1.0 - self.transitions / d) if d > 0 else 0.0

    def act(self, obs: np.ndarray, expert: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            greedy = self.policy(torch.from_numpy(obs)).argmax(dim=2).T.numpy()
        E, K = greedy.shape
        u = self.rng.random((E, K))
        random = self.rng.integers(0, N_ACTIONS, (E, K))
        beta, eps = self.beta, self.epsilon
        return np.where(u < beta, expert, np.where(u < beta + (1 - beta) * eps, random, greedy))

    def learn(self) -> float:
        obs, labels = self.data.sample(self.hyper.batch_size, self.rng)
        loss = imitation_loss(self.policy, torch.from_numpy(obs), torch.from_numpy(labels))
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.policy.share_first_grad()
        decay_lr(self.optimizer, self.hyper, self.transitions)
        self.optimizer.step()
        self.updates += 1
        return float(loss.detach()) / self.scenario.n_drones

    def step(self) -> dict:
        """Label, act, aggregate, learn; returns the env's info (ended missions etc.)."""
        h = self.hyper
        expert = self.expert.actions(self.env)
        self.data.add(self.obs, expert)
        actions = self.act(self.obs, expert)
        self.obs, _, _, _, info = self.env.step(actions)
        self.transitions += self.env.num_envs
        self.episodes += int(info["ended"].sum())
        if self.data.size > h.learning_starts:
            learn_due(self)
        return info

    # -------------------------------------------------------------- checkpoint
    def state(self) -> dict:
        return {"optimizer": self.optimizer.state_dict(), "demonstrations": self.data.state(),
                "rng": json.dumps(self.rng.bit_generator.state), "torch_rng": torch.get_rng_state(),
                "env": env_state(self.env),
                "counters": {"transitions": self.transitions, "updates": self.updates, "episodes": self.episodes,
                             "update_credit": self.update_credit, "last_loss": self.last_loss}}

    def load_state(self, policy_state: dict, st: dict) -> None:
        self.policy.load_state_dict(policy_state)
        self.optimizer.load_state_dict(st["optimizer"])
        self.data.load_state(st["demonstrations"])
        self.rng.bit_generator.state = json.loads(st["rng"])
        torch.set_rng_state(st["torch_rng"])
        load_env_state(self.env, st["env"])
        self.obs = self.env.observe()
        c = st["counters"]
        self.transitions, self.updates, self.episodes = int(c["transitions"]), int(c["updates"]), int(c["episodes"])
        self.update_credit, self.last_loss = float(c["update_credit"]), float(c["last_loss"])
