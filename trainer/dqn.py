"""The algorithm, top to bottom: K per-drone double DQNs trained as one stacked ensemble.

One ``step()`` = one vectorised step of E parallel missions (epsilon-greedy per drone),
the E transitions into the replay, then ``replay_ratio * E`` gradient steps (fractions
carry over), each on one minibatch of B replay rows (every drone its own action and reward in them), all K drones in one batched
forward/backward. Optionally (``augment``) each sampled minibatch is also passed through
two exact symmetries of the world (task slots shuffled, grid mirrored across its
diagonal), both mapped by mission.encoder (docs/trainer.md, "Symmetry augmentation").
Every piece of state lives here so a checkpoint can hold all of it and a resumed run
continues bit for bit.
"""
from __future__ import annotations

import json

import numpy as np
import torch

from mission import N_ACTIONS, MissionEnv, Scenario
from mission.encoder import mirror_actions, mirror_states, task_permutation_columns
from mission.errors import InputError
from mission.safety import in_grid_mask

from .hyper import Hyper
from .qnet import StackedQNet
from .replay import Replay


def decay_lr(optimizer, h: Hyper, transitions: int) -> None:
    """The learning rate halves every ``h.lr_half_life`` collected transitions (0: constant)."""
    if h.lr_half_life:
        for group in optimizer.param_groups:
            group["lr"] = h.lr * 0.5 ** (transitions / h.lr_half_life)


def learn_due(trainer) -> None:
    """The gradient steps a trainer owes for the transitions just collected: ``replay_ratio`` per
    transition, the fraction carried in ``trainer.update_credit`` (so resume stays exact)."""
    trainer.update_credit += trainer.hyper.replay_ratio * trainer.env.num_envs
    n = int(trainer.update_credit)
    trainer.update_credit -= n
    for _ in range(n):
        trainer.last_loss = trainer.learn()


def env_state(env: MissionEnv) -> dict:
    """The mission state of a vectorised env (MissionEnv.get_state) as tensors and JSON."""
    st = env.get_state()
    out = {name: torch.from_numpy(np.ascontiguousarray(v)) for name, v in st.items() if name != "rng"}
    out["rng"] = json.dumps(st["rng"])
    return out


def load_env_state(env: MissionEnv, st: dict) -> None:
    try:
        env.set_state({name: (json.loads(v) if name == "rng" else v.numpy()) for name, v in st.items()})
    except (KeyError, ValueError) as exc:
        raise InputError(f"checkpoint env state does not fit this environment: {exc}") from None


def double_dqn_target(policy: StackedQNet, target: StackedQNet, rewards: torch.Tensor, next_obs: torch.Tensor,
                      terminated: torch.Tensor, gamma: float) -> torch.Tensor:
    """y = r + gamma (1 - terminated) Q_target(s', argmax_a Q_policy(s', a)), per drone: (K, B).

    A truncated transition (step cap) has terminated = 0 and is bootstrapped: the mission
    did not end by itself, the clock ran out.
    """
    with torch.no_grad():
        # the argmax in float32 even under bf16 autocast: bf16 would round near-equal
        # Q-values into ties, which argmax breaks towards action 0
        with torch.autocast("cpu", enabled=False):
            best = policy(next_obs).argmax(dim=2, keepdim=True)
        value = target(next_obs).gather(2, best).squeeze(2).float()
        return rewards + gamma * (1.0 - terminated) * value


def td_loss(policy: StackedQNet, obs: torch.Tensor, actions: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Sum over drones of each drone's MSE: every network gets exactly its own DQN gradient."""
    q = policy(obs).gather(2, actions.unsqueeze(2)).squeeze(2).float()  # float32 loss under bf16 autocast too
    return ((q - y) ** 2).mean(dim=1).sum()


class DQNTrainer:
    def __init__(self, scenario: Scenario, hyper: Hyper):
        self.scenario, self.hyper = scenario, hyper
        torch.set_num_threads(hyper.threads)
        torch.manual_seed(hyper.seed)
        self.env = MissionEnv(scenario, num_envs=hyper.num_envs)
        K, obs = scenario.n_drones, self.env.obs_size
        self.policy = StackedQNet(K, obs, hyper.hidden)
        self.target = StackedQNet(K, obs, hyper.hidden)
        self.target.load_state_dict(self.policy.state_dict())
        self.target.requires_grad_(False)
        # fused: one kernel for all parameters (3x faster than the default loop on CPU here)
        self.optimizer = torch.optim.Adam(self.policy.optimizer_parameters(), lr=hyper.lr, fused=True)
        self.replay = Replay(hyper.buffer_size, obs, K)
        mode = hyper.augment if hyper.augment != "auto" else ("both" if scenario.task_cells is None else "off")
        self.augment_tasks, self.augment_mirror = mode in ("tasks", "both"), mode in ("mirror", "both")
        # one generator for exploration and replay sampling; the env has its own for missions
        self.rng = np.random.default_rng([hyper.seed, 1])
        self.obs, _ = self.env.reset(seed=hyper.seed)
        self.transitions = 0      # collected transitions (env steps summed over the E missions)
        self.updates = 0          # gradient steps
        self.episodes = 0         # ended missions
        self.update_credit = 0.0  # fractional gradient steps owed
        self.last_loss = float("nan")
        self._pending: list[tuple] = []  # the last n_step - 1 vectorised steps, not yet in the replay
        cells_xy = np.stack(np.divmod(np.arange(scenario.n_cells), scenario.grid_size), axis=-1)
        self._in_grid = in_grid_mask(scenario, cells_xy)  # (cells, 10): moves that do not clip

    @property
    def epsilon(self) -> float:
        return self.hyper.epsilon(self.transitions)

    def act(self, obs: np.ndarray, epsilon: float) -> np.ndarray:
        """Epsilon-greedy for every drone of every mission at once: (E, K)."""
        with torch.no_grad():
            greedy = self.policy(torch.from_numpy(obs)).argmax(dim=2).T.numpy()
        E, K = greedy.shape
        explore = self.rng.random((E, K)) < epsilon
        if self.hyper.mask_explore:
            return np.where(explore, self._useful_random_actions(), greedy)
        return np.where(explore, self.rng.integers(0, N_ACTIONS, (E, K)), greedy)

    def _useful_random_actions(self) -> np.ndarray:
        """(E, K) actions drawn uniformly from each drone's useful ones (see Hyper.mask_explore):
        a clipped move repeats a shorter move or a hover, and execute off an open task only burns energy."""
        env = self.env
        useful = self._in_grid[env.cell]                                    # (E, K, 10)
        tid = np.take_along_axis(env.task_at, env.cell, axis=1)
        left = np.take_along_axis(env.remaining, np.maximum(tid, 0), axis=1)
        useful[..., 9] = (tid >= 0) & (left > 0)
        keys = np.where(useful, self.rng.random(useful.shape), -1.0)
        return keys.argmax(axis=2)

    def _task_permutation_columns(self, shape: tuple[int, int]) -> np.ndarray:
        """Column indices (*shape, obs) that list the tasks of every sample in a random order.

        Tasks are unordered, so a state with its task slots permuted is the same state:
        training on such copies teaches every network that invariance (data augmentation).
        """
        perm = np.argsort(self.rng.random(shape + (self.scenario.n_tasks,)), axis=-1)  # slot j <- task perm[j]
        return task_permutation_columns(self.scenario, perm)

    def _mirror(self, obs: np.ndarray, next_obs: np.ndarray, actions: np.ndarray,
                flip: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The transitions with the flagged samples mirrored across the grid's main diagonal
        (``flip`` shaped like the states' leading axes; actions (K, B) follow it by broadcasting).

        The mirror maps the grid onto itself with the base (N-1, N-1) fixed and every action's
        energy unchanged, so a mirrored transition is a real transition of the same scenario.
        """
        s = self.scenario
        return mirror_states(s, obs, flip), mirror_states(s, next_obs, flip), np.where(flip, mirror_actions(actions), actions)

    def learn(self) -> float:
        h = self.hyper
        # one block of B rows for all drones (trainer/replay.py): obs (B, obs), actions (K, B)
        obs, actions, rewards, next_obs, terminated = self.replay.sample(h.batch_size, self.rng)
        if self.augment_tasks:
            cols = self._task_permutation_columns(obs.shape[:1])
            obs = np.take_along_axis(obs, cols, axis=1)
            next_obs = np.take_along_axis(next_obs, cols, axis=1)
        if self.augment_mirror:
            obs, next_obs, actions = self._mirror(obs, next_obs, actions, self.rng.random(obs.shape[:1]) < 0.5)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=h.precision == "bf16"):
            y = double_dqn_target(self.policy, self.target, torch.from_numpy(rewards), torch.from_numpy(next_obs),
                                  torch.from_numpy(terminated), h.gamma)
            loss = td_loss(self.policy, torch.from_numpy(obs), torch.from_numpy(actions), y)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.policy.share_first_grad()
        decay_lr(self.optimizer, h, self.transitions)
        self.optimizer.step()
        self.updates += 1
        if self.updates % h.target_sync == 0:
            self.target.load_state_dict(self.policy.state_dict())
        return float(loss.detach()) / self.scenario.n_drones

    def step(self) -> dict:
        """Collect one vectorised step and learn; returns the env's info (ended missions etc.)."""
        h = self.hyper
        actions = self.act(self.obs, self.epsilon)
        next_obs, rewards, terminated, truncated, info = self.env.step(actions)
        # info["final_obs"] is the true next state even where the slot was just reset
        if h.n_step == 1:
            self.replay.add(self.obs, actions, rewards, info["final_obs"], terminated)
        else:
            self._pending.append((self.obs, actions, rewards, info["final_obs"], terminated, info["ended"]))
            if len(self._pending) == h.n_step:
                self.replay.add(*self._n_step_transition())
                self._pending.pop(0)
        self.obs = next_obs
        self.transitions += self.env.num_envs
        self.episodes += int(info["ended"].sum())
        if self.replay.size > h.learning_starts:
            learn_due(self)
        return info

    def _n_step_transition(self):
        """The oldest pending step as an n-step transition: rewards summed with discount until its
        mission ended (autoreset starts a new one in that slot), the next state where it stopped.
        The replay's ``terminated`` column carries the extra discount: the target's
        gamma (1 - t') equals gamma^m (1 - terminated) for a sum over m steps."""
        g = self.hyper.gamma
        obs, actions = self._pending[0][:2]
        ret = np.zeros(self._pending[0][2].shape)
        alive = np.ones(len(obs), bool)
        nxt = np.empty_like(self._pending[0][3])
        term, m = np.zeros(len(obs)), np.zeros(len(obs))
        for i, (_, _, r, final_obs, te, ended) in enumerate(self._pending):
            ret += np.where(alive[:, None], g ** i * r, 0.0)
            nxt[alive], term[alive], m[alive] = final_obs[alive], te[alive], i + 1
            alive &= ~ended
        return obs, actions, ret, nxt, 1.0 - g ** (m - 1) * (1.0 - term)

    # -------------------------------------------------------------- checkpoint
    def state(self) -> dict:
        """Everything a resumed run needs, as plain tensors and primitives."""
        env = env_state(self.env)
        replay = {k: (torch.from_numpy(v) if isinstance(v, np.ndarray) else v) for k, v in self.replay.state().items()}
        return {
            "target": {k: v.clone() for k, v in self.target.state_dict().items()},
            "optimizer": self.optimizer.state_dict(),
            "replay": replay,
            "rng": json.dumps(self.rng.bit_generator.state),
            "torch_rng": torch.get_rng_state(),
            "env": env,
            "n_step_pending": [[torch.from_numpy(np.asarray(x)) for x in step] for step in self._pending],
            "counters": {"transitions": self.transitions, "updates": self.updates, "episodes": self.episodes,
                         "update_credit": self.update_credit, "last_loss": self.last_loss},
        }

    def load_state(self, policy_state: dict, st: dict) -> None:
        self.policy.load_state_dict(policy_state)
        self.target.load_state_dict(st["target"])
        self.optimizer.load_state_dict(st["optimizer"])
        self.replay.load_state({k: (v.numpy() if isinstance(v, torch.Tensor) else v) for k, v in st["replay"].items()})
        self.rng.bit_generator.state = json.loads(st["rng"])
        torch.set_rng_state(st["torch_rng"])
        load_env_state(self.env, st["env"])
        self.obs = self.env.observe()
        self._pending = [tuple(x.numpy() for x in step) for step in st.get("n_step_pending", [])]
        c = st["counters"]
        self.transitions, self.updates, self.episodes = int(c["transitions"]), int(c["updates"]), int(c["episodes"])
        self.update_credit, self.last_loss = float(c["update_credit"]), float(c["last_loss"])
