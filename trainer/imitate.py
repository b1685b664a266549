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

Three refinements (docs/trainer.md, "Learning from the optimum"): the learner tie-break (a row
is labelled with the networks' own greedy joint action where it proved optimal, since ties
are everywhere), averaged networks (``ema``: a Polyak average is validated, handed out and
flown) and ``greedy_envs`` missions that never explore. The expert may solve in a second
process (trainer/expert_worker.py) while the gradient steps run; the labels are the same.

Why DAgger and not cloning the expert's own flights: cloned flights cover only states the
expert visits, and one wrong step of one drone leads where no label was ever given
(docs/trainer.md, "Learning from the optimum"). Why no symmetry augmentation: the expert's
tie-break is not symmetric, so a mirrored state's label may differ from the mirrored label.

Every piece of state lives here, so a checkpoint holds all of it and a resumed run continues
bit for bit (the expert's cache is not state: its answers are a function of the state).
"""
from __future__ import annotations

import json
import weakref

import numpy as np
import torch

from mission import N_ACTIONS, MissionEnv, Scenario
from mission.baselines import planner_policy
from mission.rollout import rollout_policy
from mission.errors import InputError

from .dqn import decay_lr, env_state, learn_due, load_env_state
from .expert_worker import ExpertLabeller
from .hyper import Hyper
from .qnet import StackedQNet


class PlannerExpert:
    """The planner as the expert: any scenario, and at best the planner's own steps."""

    name = "planner"

    def __init__(self, s: Scenario):
        self.solves = 0

    def label(self, env: MissionEnv) -> tuple[np.ndarray, np.ndarray]:
        """No optimum left is known (-1): the learner's own actions are never proven optimal."""
        return np.full(env.num_envs, -1, np.int64), planner_policy(env)


class RolloutExpert:
    """Multiagent rollout over the planner (mission.rollout) as the expert: any scenario, never worse
    than the planner on a deterministic world, ten finished missions per drone and state to pay."""

    name = "rollout"
    splits = True  # with --expert-workers 1 a second process labels half the missions (trainer/expert_worker.py)

    def __init__(self, s: Scenario):
        self.solves = 0
        self._act = rollout_policy(planner_policy)

    def label(self, env: MissionEnv) -> tuple[np.ndarray, np.ndarray]:
        """No optimum left is known (-1), as for the planner."""
        self.solves += env.num_envs
        return np.full(env.num_envs, -1, np.int64), self._act(env)


#: the largest fleet ``--expert auto`` gives the rollout expert: a label costs ~10 K^2 planner steps, measured at
#: 127 labelled states/s at 10 drones on 8x8 and 8/s at 26 drones (16 missions, one core; docs/trainer.md,
#: "Which expert"), so beyond 10 drones a 10-minute run would see too few states; the planner teaches there
ROLLOUT_MAX_DRONES = 10


def choose_expert(s: Scenario) -> tuple[str, str]:
    """``--expert auto``: (the expert, why). The optimum where it can teach ``s``, else rollout over the planner
    up to ROLLOUT_MAX_DRONES drones, else the planner. A battery that binds on the optimum is refused
    (InputError naming --profile fast), not passed on: the planner ignores the battery, so no expert here fits."""
    from mission.expert import MAX_EXPERT_SEARCH, check_expert, expert_fits

    if expert_fits(s):
        check_expert(s)
        return "optimum", "the exact optimum fits this scenario"
    size = f"{s.n_drones} drones and {s.n_tasks} tasks are beyond the optimum's exact search " \
           f"((2^tasks)^(drones+1) <= {MAX_EXPERT_SEARCH:,})"
    if s.n_drones <= ROLLOUT_MAX_DRONES:
        return "rollout", size
    return "planner", f"{size}, and rollout's labels are too slow beyond {ROLLOUT_MAX_DRONES} drones"


def make_expert(s: Scenario, name: str):
    """The named expert for ``s``; InputError (naming the alternative) where it cannot teach ``s``."""
    if name == "auto":
        name = choose_expert(s)[0]
    if name == "optimum":
        from mission.expert import OptimumExpert

        return OptimumExpert(s)
    if name == "planner":
        return PlannerExpert(s)
    if name == "rollout":
        return RolloutExpert(s)
    raise InputError(f"unknown expert {name!r}; choose auto, optimum, rollout or planner")


class Demonstrations:
    """The aggregated dataset: states and the expert's actions for them, in a preallocated ring."""

    def __init__(self, capacity: int, obs_size: int, n_drones: int):
        self.capacity = capacity
        self.obs = np.zeros((capacity, obs_size), np.float32)
        self.labels = np.zeros((capacity, n_drones), np.int64)
        self.pos = self.size = 0

    def add(self, obs: np.ndarray, labels: np.ndarray) -> np.ndarray:
        """Store the rows; returns where they went (a later step may relabel them)."""
        idx = (self.pos + np.arange(len(obs))) % self.capacity
        self.obs[idx], self.labels[idx] = obs, labels
        self.pos = int((self.pos + len(obs)) % self.capacity)
        self.size = int(min(self.size + len(obs), self.capacity))
        return idx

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
        self.labeller = ExpertLabeller(scenario, self.expert, hyper.expert_workers)
        weakref.finalize(self, self.labeller.close)
        torch.set_num_threads(hyper.threads)
        torch.manual_seed(hyper.seed)
        self.env = MissionEnv(scenario, num_envs=hyper.num_envs)
        K, obs = scenario.n_drones, self.env.obs_size
        self.online = StackedQNet(K, obs, hyper.hidden)  # the networks the gradient steps train
        self.optimizer = torch.optim.Adam(self.online.optimizer_parameters(), lr=hyper.lr, fused=True)
        # the networks handed out (validated, exported, flown): the online ones, or their running average
        self.policy = self.online if not hyper.ema else StackedQNet(K, obs, hyper.hidden).requires_grad_(False)
        if hyper.ema:
            self.policy.load_state_dict(self.online.state_dict())
        self.data = Demonstrations(hyper.buffer_size, obs, K)
        self.rng = np.random.default_rng([hyper.seed, 1])
        self.obs, _ = self.env.reset(seed=hyper.seed)
        self.transitions = self.updates = self.episodes = 0
        self.update_credit = 0.0
        self.last_loss = float("nan")
        self.pending: dict[str, np.ndarray] | None = None  # last step's rows, awaiting the optimum left after it
        self.relabelled = 0

    @property
    def epsilon(self) -> float:
        return self.hyper.epsilon(self.transitions)

    @property
    def beta(self) -> float:
        """The share of drone steps the expert flies (falls linearly to 0 over expert_decay transitions)."""
        d = self.hyper.expert_decay
        return max(0.0, 1.0 - self.transitions / d) if d > 0 else 0.0

    def act(self, obs: np.ndarray, expert: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(the actions flown, the networks' greedy actions), both (E, K)."""
        with torch.no_grad():  # the networks handed out fly, so the states labelled are the ones they reach
            greedy = self.policy(torch.from_numpy(obs)).argmax(dim=2).T.numpy()
        E, K = greedy.shape
        u = self.rng.random((E, K))
        random = self.rng.integers(0, N_ACTIONS, (E, K))
        beta = self.beta
        # the first greedy_envs missions never explore: a loop the greedy networks fall into lasts there,
        # so its states are labelled many times over instead of being broken by a random step
        eps = np.where(np.arange(E) < self.hyper.greedy_envs, 0.0, self.epsilon)[:, None]
        return np.where(u < beta, expert, np.where(u < beta + (1 - beta) * eps, random, greedy)), greedy

    def settle(self, left_now: np.ndarray) -> None:
        """Learner tie-break: where the networks' own greedy joint action was flown last step and the
        optimum left fell by exactly one (or the mission ended on its last optimal step), that joint
        action starts an optimal schedule too, and becomes the rows' label instead of the expert's
        arbitrary pick among the ties (docs/trainer.md, "Learning from the optimum")."""
        p, self.pending = self.pending, None
        if p is None:
            return
        before = p["left"]
        proven = np.where(p["ended"], p["terminated"] & (before == 1), left_now == before - 1)
        own = p["flew_greedy"] & proven & (before > 0)
        if own.any():
            self.data.labels[p["rows"][own]] = p["greedy"][own]
            self.relabelled += int(own.sum())

    def remember(self, rows, left, actions, greedy, terminated, info) -> None:
        """What settle() needs at the next step to judge the joint actions just flown."""
        self.pending = None if self.hyper.ties != "learner" else {
            "rows": rows, "left": left, "greedy": greedy, "flew_greedy": (actions == greedy).all(axis=1),
            "ended": info["ended"].copy(), "terminated": np.asarray(terminated).copy()}

    def learn(self) -> float:
        obs, labels = self.data.sample(self.hyper.batch_size, self.rng)
        loss = imitation_loss(self.online, torch.from_numpy(obs), torch.from_numpy(labels))
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.online.share_first_grad()
        decay_lr(self.optimizer, self.hyper, self.transitions)
        self.optimizer.step()
        if self.hyper.ema:  # Polyak average: the greedy choices of a snapshot jitter less than the online nets'
            with torch.no_grad():
                torch._foreach_lerp_(self.policy.optimizer_parameters(), self.online.optimizer_parameters(),
                                     1.0 - self.hyper.ema)
        self.updates += 1
        return float(loss.detach()) / self.scenario.n_drones

    def step(self) -> dict:
        """Label, act, aggregate, learn; returns the env's info (ended missions etc.)."""
        h = self.hyper
        self.labeller.submit(self.env)  # the expert solves (in its own process) while the networks learn
        if self.data.size > h.learning_starts:
            learn_due(self)
        left, expert = self.labeller.label(self.env)
        self.settle(left)
        rows = self.data.add(self.obs, expert)
        actions, greedy = self.act(self.obs, expert)
        self.obs, _, terminated, _, info = self.env.step(actions)
        self.remember(rows, left, actions, greedy, terminated, info)
        self.transitions += self.env.num_envs
        self.episodes += int(info["ended"].sum())
        return info

    # -------------------------------------------------------------- checkpoint
    def state(self) -> dict:
        return {"optimizer": self.optimizer.state_dict(), "demonstrations": self.data.state(),
                "rng": json.dumps(self.rng.bit_generator.state), "torch_rng": torch.get_rng_state(),
                "env": env_state(self.env), "pending": _pending_state(self.pending),
                "online": {k: v.detach().clone() for k, v in self.online.state_dict().items()},
                "counters": {"transitions": self.transitions, "updates": self.updates, "episodes": self.episodes,
                             "update_credit": self.update_credit, "last_loss": self.last_loss,
                             "relabelled": self.relabelled}}

    def load_state(self, policy_state: dict, st: dict) -> None:
        self.policy.load_state_dict(policy_state)
        if self.hyper.ema:
            self.online.load_state_dict(st["online"])
        self.optimizer.load_state_dict(st["optimizer"])
        self.data.load_state(st["demonstrations"])
        self.rng.bit_generator.state = json.loads(st["rng"])
        torch.set_rng_state(st["torch_rng"])
        load_env_state(self.env, st["env"])
        self.obs = self.env.observe()
        c = st["counters"]
        self.transitions, self.updates, self.episodes = int(c["transitions"]), int(c["updates"]), int(c["episodes"])
        self.update_credit, self.last_loss = float(c["update_credit"]), float(c["last_loss"])
        self.relabelled = int(c.get("relabelled", 0))
        p = st.get("pending")
        self.pending = None if p is None else {k: v.numpy().copy() for k, v in p.items()}


def _pending_state(p: dict | None) -> dict | None:
    return None if p is None else {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in p.items()}
