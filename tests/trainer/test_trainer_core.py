"""The algorithm's pieces: stacked ensemble == K separate nets, the double-DQN target,
replay rings, the exploration schedule, hyperparameter validation."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from torch import nn

from mission import presets
from mission.errors import InputError
from trainer.dqn import DQNTrainer, double_dqn_target, td_loss
from trainer.hyper import PROFILES, Hyper
from trainer.qnet import StackedQNet
from trainer.replay import Replay


def separate_nets(stacked: StackedQNet) -> list[nn.Sequential]:
    """K plain nn.Sequential models holding exactly the stacked weights."""
    nets = []
    for k in range(stacked.n_drones):
        layers = []
        for i, (w, b) in enumerate(zip(stacked.weights, stacked.biases)):
            lin = nn.Linear(w.shape[1], w.shape[2])
            with torch.no_grad():
                lin.weight.copy_(w[k].T)
                lin.bias.copy_(b[k, 0])
            layers.append(lin)
            if i < len(stacked.weights) - 1:
                layers.append(nn.ReLU())
        nets.append(nn.Sequential(*layers))
    return nets


def test_stacked_outputs_and_gradients_equal_separate_networks():
    torch.manual_seed(0)
    K, B, obs = 3, 17, 11
    stacked = StackedQNet(K, obs, (13, 7))
    nets = separate_nets(stacked)
    x = torch.randn(K, B, obs)
    actions = torch.randint(0, 10, (K, B))
    y = torch.randn(K, B)
    q = stacked(x)
    for k in range(K):
        torch.testing.assert_close(q[k], nets[k](x[k]), rtol=1e-5, atol=1e-6)
    # the ensemble loss is the sum of every drone's own MSE, so gradients match drone by drone
    td_loss(stacked, x, actions, y).backward()
    for k in range(K):
        qk = nets[k](x[k]).gather(1, actions[k][:, None]).squeeze(1)
        ((qk - y[k]) ** 2).mean().backward()
        for i in range(len(stacked.weights)):
            torch.testing.assert_close(stacked.weights[i].grad[k], nets[k][2 * i].weight.grad.T, rtol=1e-5, atol=1e-6)
            torch.testing.assert_close(stacked.biases[i].grad[k, 0], nets[k][2 * i].bias.grad, rtol=1e-5, atol=1e-6)


def test_shared_observation_is_broadcast_to_every_drone():
    net = StackedQNet(4, 6, (5,))
    x = torch.randn(9, 6)
    torch.testing.assert_close(net(x), net(x.unsqueeze(0).expand(4, -1, -1)))


def _constant_net(values: list[list[float]], obs: int = 2) -> StackedQNet:
    """A net whose Q-values ignore the input: the last bias holds them (K, 10)."""
    K = len(values)
    net = StackedQNet(K, obs, (3,))
    with torch.no_grad():
        for p in net.parameters():
            p.zero_()
        net.biases[-1].copy_(torch.tensor(values, dtype=torch.float32)[:, None, :])
    return net


def test_double_dqn_target_on_a_hand_built_batch():
    # policy prefers action 2 (drone 0) and 7 (drone 1); the target values those actions
    # at 5 and -1, while the target's own max would be 9: double DQN must take 5 and -1
    pol = [[0.0] * 10, [0.0] * 10]
    pol[0][2], pol[1][7] = 1.0, 1.0
    tgt = [[float(a) for a in range(10)], [0.0] * 10]
    tgt[0][2], tgt[1][7] = 5.0, -1.0
    policy, target = _constant_net(pol), _constant_net(tgt)
    rewards = torch.tensor([[1.0, 2.0, 0.5], [0.0, -1.0, 3.0]])
    terminated = torch.tensor([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])  # truncation stays 0: bootstrapped
    next_obs = torch.zeros(2, 3, 2)
    y = double_dqn_target(policy, target, rewards, next_obs, terminated, gamma=0.9)
    expected = torch.tensor([[1.0 + 0.9 * 5, 2.0, 0.5 + 0.9 * 5], [0.0 - 0.9, -1.0 - 0.9, 3.0]])
    torch.testing.assert_close(y, expected)


def test_bf16_gradient_step_follows_the_fp32_one_and_keeps_float32_weights():
    """precision=bf16 only lowers the matmuls: the loss, targets and weights stay float32 and
    the step's gradients point where the fp32 step's do."""
    s = presets.get("paper-random").replace(reach_features=True)
    grads, losses = {}, {}
    for precision in ("fp32", "bf16"):
        tr = DQNTrainer(s, dataclasses.replace(PROFILES["fast"], precision=precision, num_envs=8))
        for _ in range(80):  # fill the replay identically (acting is fp32 in both)
            actions = tr.act(tr.obs, 1.0)
            nxt, r, term, _, info = tr.env.step(actions)
            tr.replay.add(tr.obs, actions, r, info["final_obs"], term)
            tr.obs = nxt
        tr.optimizer.step = lambda: None  # look at the gradients only
        losses[precision] = tr.learn()
        grads[precision] = torch.cat([p.grad.flatten() for p in tr.policy.optimizer_parameters()])
        assert all(p.dtype == torch.float32 for p in tr.policy.parameters())
    cos = torch.nn.functional.cosine_similarity(grads["fp32"], grads["bf16"], dim=0)
    assert cos > 0.99 and abs(losses["bf16"] - losses["fp32"]) <= 0.02 * losses["fp32"] + 1e-6


def test_replay_ring_wraps_and_samples_one_row_block_for_all_drones():
    r = Replay(capacity=5, obs_size=2, n_drones=3)
    for step in range(7):  # 7 rows into 5 slots: rows 2..6 survive
        obs = np.full((1, 2), step, np.float32)
        r.add(obs, np.array([[step % 10, (step + 1) % 10, (step + 2) % 10]]), np.array([[step, -step, 2 * step]]),
              obs + 0.5, np.array([step % 2]))
    assert r.size == 5 and r.pos == 2
    assert sorted(r.obs[:, 0].tolist()) == [2, 3, 4, 5, 6]
    o, a, rew, o2, term = r.sample(64, np.random.default_rng(0))
    assert o.shape == (64, 2) and a.shape == (3, 64) and rew.shape == (3, 64) and term.shape == (64,)
    step = o[:, 0]
    # one block of rows for all drones: every drone's action and reward belong to the sampled row
    np.testing.assert_array_equal(a, (step[None] + np.arange(3)[:, None]) % 10)
    np.testing.assert_array_equal(rew, step[None] * np.array([1, -1, 2])[:, None])
    np.testing.assert_array_equal(o2[:, 0], step + 0.5)
    np.testing.assert_array_equal(term, step % 2)
    # uniform over the filled slots only, every surviving row drawn
    assert set(step.tolist()) == {2, 3, 4, 5, 6}


def test_exploration_schedule_paper_profile():
    h = PROFILES["paper"]
    assert h.epsilon(0) == 0.5
    assert h.epsilon(100_000) == pytest.approx(0.5 - 0.3)
    assert h.epsilon(10**7) == 0.15
    assert h.learning_starts == 128 * 10 and h.target_sync == 8000 and h.gamma == 0.9


@pytest.mark.parametrize("change, word", [
    ({"gamma": 1.5}, "gamma"), ({"batch_size": 0}, "batch-size"), ({"eps_floor": 0.9, "eps_start": 0.5}, "eps-floor"),
    ({"hidden": ()}, "hidden"), ({"augment": "sideways"}, "augment"), ({"precision": "fp16"}, "precision"), ({"stop_success": 1.0}, "stop-success"), ({"buffer_size": 10}, "buffer-size"),
])
def test_bad_hyperparameters_are_refused_by_name(change, word):
    with pytest.raises(InputError, match=word):
        dataclasses.replace(Hyper(), **change)


def test_terminal_transition_stores_final_obs_and_truncation_bootstraps():
    s = presets.get("tiny").replace(max_steps=3)
    h = dataclasses.replace(PROFILES["fast"], num_envs=2, batch_size=4, psi=1, buffer_size=64)
    tr = DQNTrainer(s, h)
    for _ in range(3):  # tiny needs more than 3 steps: every mission is truncated at t = 3
        obs_before = tr.obs.copy()
        info = tr.step()
    assert info["ended"].all()
    last = (tr.replay.pos - 2) % tr.replay.capacity
    np.testing.assert_array_equal(tr.replay.obs[last:last + 2], obs_before)
    np.testing.assert_array_equal(tr.replay.next_obs[last:last + 2], info["final_obs"])
    assert not np.array_equal(tr.replay.next_obs[last:last + 2], tr.obs)  # the new missions' first obs
    assert tr.replay.terminated[last:last + 2].tolist() == [0.0, 0.0]


def test_best_snapshot_hands_out_the_best_validated_policy():
    from types import SimpleNamespace

    from trainer.run import BestSnapshot

    net = StackedQNet(2, 3, (4,))
    trainer = SimpleNamespace(policy=net, transitions=0)
    best = BestSnapshot(enabled=True)
    assert best.selected(trainer) is net  # nothing validated yet: the current policy

    def offer(fill: float, success: float, steps: float):
        with torch.no_grad():
            for p in net.parameters():
                p.fill_(fill)
        best.offer(trainer, {"success_rate": success, "mean_steps": steps, "missions": 5, "env_steps": 0, "wall_time_s": 0})

    offer(1.0, 1.0, 9.0)
    offer(2.0, 0.8, 5.0)   # fewer steps but fewer successes: worse
    offer(3.0, 1.0, 9.0)   # a tie: the later snapshot wins
    offer(4.0, 1.0, 12.0)  # worse
    chosen = best.selected(trainer)
    assert chosen is not net and float(chosen.weights[0].detach().flatten()[0]) == 3.0
    assert best.describe(trainer)["validation"]["mean_steps"] == 9.0
    assert BestSnapshot(enabled=False).selected(trainer) is net


def test_task_permutation_keeps_each_task_whole():
    s = presets.get("paper-random")
    tr = DQNTrainer(s, dataclasses.replace(PROFILES["fast"], augment="tasks"))
    tr.env.step(np.full((16, 4), 9))
    obs = tr.env.observe()[:1]                       # one real state
    cols = tr._task_permutation_columns((4, 64))
    shuffled = np.take_along_axis(np.broadcast_to(obs, (4, 64, obs.shape[1])), cols, axis=2)
    seg = {g["name"]: g for g in __import__("mission").layout(s)}
    cells = seg["task_cells"]["offset"]
    rem = seg["remaining"]["offset"]
    def tasks(o):  # the set of (x, y, remaining) triples: order-free
        xy = o[cells:cells + 8].reshape(4, 2)
        return sorted(map(tuple, np.column_stack([xy, o[rem:rem + 4]]).tolist()))
    for o in shuffled.reshape(-1, obs.shape[1]):
        assert tasks(o) == tasks(obs[0])
        np.testing.assert_array_equal(o[8:20], obs[0, 8:20])   # drones and actions untouched
        np.testing.assert_array_equal(o[24:], obs[0, 24:])
    assert len({tuple(o) for o in shuffled.reshape(-1, obs.shape[1])}) > 1


@pytest.mark.parametrize("encoding, reach", [("scaled", False), ("onehot", False), ("scaled", True), ("onehot", True)])
def test_mirror_augmentation_is_a_true_symmetry_of_the_world(encoding, reach):
    """Fly a mission and its mirror image side by side: mirroring the first one's
    transitions must give exactly the second one's observations, rewards and actions."""
    from mission import MissionEnv, Missions, sample_missions
    from mission.encoder import mirror_actions

    s = presets.get("paper-random").replace(action_encoding=encoding, reach_features=reach)
    m = sample_missions(s, 3, 7)
    mirrored = Missions(m.task_xy[..., ::-1].copy(), m.lengths.copy())
    a_env, b_env = MissionEnv(s, 3, autoreset=False), MissionEnv(s, 3, autoreset=False)
    a_env.reset(missions=m)
    b_env.reset(missions=mirrored)
    tr = DQNTrainer(s, dataclasses.replace(PROFILES["fast"], num_envs=3))
    rng = np.random.default_rng(0)
    for _ in range(25):
        obs_a, obs_b = a_env.observe(), b_env.observe()
        actions = rng.integers(0, 10, (3, 4))
        next_a, r_a, *_ = a_env.step(actions)
        next_b, r_b, *_ = b_env.step(mirror_actions(actions))
        np.testing.assert_allclose(r_a, r_b)
        o, o2, a = obs_a[None].copy(), next_a[None].copy(), actions.T[:1].copy()  # (1, E, obs), drone 0's actions
        o, o2, a = tr._mirror(o, o2, a, np.ones((1, 3), bool))
        np.testing.assert_array_equal(o[0], obs_b)
        np.testing.assert_array_equal(o2[0], next_b)
        np.testing.assert_array_equal(a[0], mirror_actions(actions[:, 0]))
