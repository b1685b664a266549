"""TEMPORARY: the old hand-decoded augmentations of trainer/dqn.py against mission.encoder's maps."""
import dataclasses

import numpy as np
import pytest

from mission import encode, presets
from mission.encoder import mirror_actions, mirror_states, task_permutation_columns
from trainer.dqn import DQNTrainer
from trainer.hyper import PROFILES


def random_states(s, shape, rng):
    kt, k, n = s.n_tasks, s.n_drones, s.grid_size
    task_xy = rng.integers(0, n, shape + (kt, 2))
    drone_xy = rng.integers(0, n, shape + (k, 2))
    last = rng.integers(0, 10, shape + (k,))
    rem = rng.integers(0, s.task_length + 1, shape + (kt,))
    bat = rng.uniform(-s.battery, s.battery * 1.2, shape + (k,))
    return encode(s, task_xy, drone_xy, last, rem, bat)


@pytest.mark.parametrize("encoding, reach", [("scaled", False), ("onehot", False), ("scaled", True), ("onehot", True)])
def test_old_and_new_augmentations_agree(encoding, reach):
    s = presets.get("paper-random").replace(action_encoding=encoding, reach_features=reach)
    tr = DQNTrainer(s, dataclasses.replace(PROFILES["fast"], num_envs=2))
    rng = np.random.default_rng(5)
    for _ in range(20):
        obs, nxt = random_states(s, (4, 64), rng), random_states(s, (4, 64), rng)
        actions = rng.integers(0, 10, (4, 64))
        state = tr.rng.bit_generator.state
        cols_old = tr._task_permutation_columns((4, 64))
        tr.rng.bit_generator.state = state
        perm = np.argsort(tr.rng.random((4, 64, s.n_tasks)), axis=-1)
        np.testing.assert_array_equal(cols_old, task_permutation_columns(s, perm))
        flip = rng.random((4, 64)) < 0.5
        o, o2, a = obs.copy(), nxt.copy(), actions.copy()
        tr._transpose(o, o2, a, flip)
        new_o, new_o2 = mirror_states(s, obs, flip), mirror_states(s, nxt, flip)
        assert new_o.dtype == o.dtype == np.float32
        np.testing.assert_array_equal(o, new_o)
        np.testing.assert_array_equal(o2, new_o2)
        assert o.tobytes() == new_o.tobytes() and o2.tobytes() == new_o2.tobytes()
        np.testing.assert_array_equal(a, np.where(flip, mirror_actions(actions), actions))
