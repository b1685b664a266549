"""The MARL ecosystem's standard recipe runs on the adapter, unpatched (docs/peers.md).

PettingZoo's tutorials teach parameter sharing as agent_indicator_v0 ->
pettingzoo_env_to_vec_env_v1 -> concat_vec_envs_v1(..., base_class="stable_baselines3")
-> an SB3 algorithm. Needs the ``peers`` extra (stable-baselines3, supersuit).
"""
import warnings

import numpy as np
import pytest

ss = pytest.importorskip("supersuit")
sb3 = pytest.importorskip("stable_baselines3")

from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402
from stable_baselines3.common.utils import set_random_seed  # noqa: E402

from mission import presets  # noqa: E402
from mission.encoder import obs_size  # noqa: E402
from adapters.pettingzoo_env import MissionParallelEnv  # noqa: E402

COPIES = 2


def recipe(s):
    env = ss.agent_indicator_v0(MissionParallelEnv(s))
    env = ss.pettingzoo_env_to_vec_env_v1(env)
    return ss.concat_vec_envs_v1(env, COPIES, num_cpus=0, base_class="stable_baselines3")


class FirstObservations(BaseCallback):
    """The first observation of every mission each copy starts (drone 0's row of the VecEnv)."""

    def __init__(self, K):
        super().__init__()
        self.K, self.seen = K, {c: [] for c in range(COPIES)}

    def _on_training_start(self):
        for c in range(COPIES):
            self.seen[c].append(self.model._last_obs[c * self.K].copy())

    def _on_step(self):
        for c in range(COPIES):
            if self.locals["dones"][c * self.K]:
                self.seen[c].append(self.locals["new_obs"][c * self.K].copy())
        return True


def train(algo, s, seed, steps, **kw):
    set_random_seed(seed)
    vec = recipe(s)
    vec.venv.reset(seed=seed)  # SuperSuit's SB3 wrapper cannot be seeded itself (docs/peers.md)
    cls = {"dqn": sb3.DQN, "ppo": sb3.PPO}[algo]
    model = cls("MlpPolicy", vec, device="cpu", policy_kwargs=dict(net_arch=[32, 32]), **kw)
    cb = FirstObservations(s.n_drones)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.learn(total_timesteps=steps, callback=cb)
    return model, vec, cb.seen


def test_recipe_trains_sb3_dqn_and_ppo_on_the_adapter_unpatched():
    s = presets.get("paper-fixed").replace(max_steps=50)  # short missions: many resets in a few thousand steps
    K, n = s.n_drones, obs_size(s)
    vec = recipe(s)
    assert vec.num_envs == COPIES * K and vec.observation_space.shape == (n + K,)
    assert vec.render_mode is None and vec.action_space.n == 10
    dqn, _, seen = train("dqn", s, 0, 3000, learning_starts=500, train_freq=4, target_update_interval=250)
    assert dqn.num_timesteps >= 3000 and all(len(v) >= 5 for v in seen.values())
    ppo, vec, _ = train("ppo", s, 0, 3000, n_steps=64, batch_size=128, n_epochs=2)
    assert ppo.num_timesteps >= 3000
    obs = vec.reset()
    assert obs.shape == (COPIES * K, n + K) and vec.observation_space.contains(obs[0])
    # drone k's row carries its own indicator, so one shared network can act differently per drone
    assert np.array_equal(np.argmax(obs[:K, n:], axis=1), np.arange(K))
    actions, _ = ppo.predict(obs, deterministic=True)
    assert actions.shape == (COPIES * K,) and ((0 <= actions) & (actions < 10)).all()


def test_two_runs_seeded_alike_see_the_same_missions():
    s = presets.get("paper-random").replace(max_steps=20)
    kw = dict(learning_starts=200, train_freq=4)
    _, _, a = train("dqn", s, 5, 1500, **kw)
    _, _, b = train("dqn", s, 5, 1500, **kw)
    _, _, c = train("dqn", s, 6, 1500, **kw)
    for copy in range(COPIES):
        assert len(a[copy]) >= 8  # 1500 / (2 copies x 4 drones) ~ 187 fleet steps: ~9 missions of 20 steps
        assert np.array_equal(np.stack(a[copy]), np.stack(b[copy]))
        assert not np.array_equal(np.stack(a[copy][:8]), np.stack(c[copy][:8]))
    assert not np.array_equal(a[0][0], a[1][0])  # the copies draw their own missions (seed + copy)
