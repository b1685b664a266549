"""n-step returns, masked exploration and the learning-rate half-life (trainer.hyper, trainer.dqn)."""
import dataclasses

import numpy as np
import pytest

from mission import presets
from mission.safety import in_grid_mask
from trainer.dqn import DQNTrainer
from trainer.hyper import PROFILES, Hyper


def trainer(**changes) -> DQNTrainer:
    h = dataclasses.replace(PROFILES["fast"], num_envs=2, batch_size=8, psi=2, buffer_size=512, hidden=(8,), **changes)
    return DQNTrainer(presets.get("tiny"), h)


def test_n_step_transition_sums_until_the_mission_ends():
    tr = trainer(n_step=3, gamma=0.5)
    obs = [np.full((2, tr.env.obs_size), i, np.float32) for i in range(4)]
    r = [np.array([[1.0, 0.0], [1.0, 2.0]]), np.array([[1.0, 0.0], [4.0, 0.0]]), np.array([[1.0, 8.0], [16.0, 0.0]])]
    # slot 0 runs through all three steps; slot 1 terminates on the second step
    tr._pending = [(obs[0], np.zeros((2, 2), np.int64), r[0], obs[1], np.array([False, False]), np.array([False, False])),
                   (obs[1], np.zeros((2, 2), np.int64), r[1], obs[2], np.array([False, True]), np.array([False, True])),
                   (obs[2], np.zeros((2, 2), np.int64), r[2], obs[3], np.array([False, False]), np.array([False, False]))]
    o, a, ret, nxt, term = tr._n_step_transition()
    assert np.allclose(ret[0], [1 + 0.5 + 0.25, 0 + 0 + 0.25 * 8])
    assert np.allclose(ret[1], [1 + 0.5 * 4, 2])             # the third step is already a new mission
    assert np.all(nxt[0] == 3) and np.all(nxt[1] == 2)
    # gamma (1 - t') = gamma^3 for the open slot, 0 for the terminated one
    assert np.isclose(0.5 * (1 - term[0]), 0.5 ** 3) and term[1] == 1.0


def test_one_step_and_n_step_fill_the_replay_alike():
    for n in (1, 3):
        tr = trainer(n_step=n)
        for _ in range(20):
            tr.step()
        assert tr.replay.size == 2 * (20 - (n - 1))


def test_n_step_pending_survives_a_checkpoint():
    tr = trainer(n_step=4)
    for _ in range(7):
        tr.step()
    st = tr.state()
    other = trainer(n_step=4)
    other.load_state(tr.policy.state_dict(), st)
    assert len(other._pending) == 3
    for a, b in zip(tr._pending, other._pending):
        for x, y in zip(a, b):
            assert np.array_equal(x, y)


def test_masked_exploration_draws_only_useful_actions():
    tr = trainer(mask_explore=True)
    s = tr.scenario
    seen = set()
    for _ in range(200):
        a = tr._useful_random_actions()
        pos = tr.env.pos
        assert np.all(np.take_along_axis(in_grid_mask(s, pos), a[..., None], axis=2))
        tid = np.take_along_axis(tr.env.task_at, tr.env.cell, axis=1)
        on_open = (tid >= 0) & (np.take_along_axis(tr.env.remaining, np.maximum(tid, 0), axis=1) > 0)
        assert not np.any((a == 9) & ~on_open)
        seen.update(a[on_open].tolist())
        tr.env.step(tr.rng.integers(0, 8, a.shape))
    assert 9 in seen  # execute is drawn where it helps


def test_lr_half_life_halves_the_rate():
    tr = trainer(lr_half_life=1000.0, lr=1e-3)
    tr.transitions = 2000
    for _ in range(8):
        tr.step()
        if tr.updates:
            break
    while not tr.updates:
        tr.step()
    assert tr.optimizer.param_groups[0]["lr"] == pytest.approx(1e-3 * 0.5 ** (tr.transitions / 1000), rel=0.05)


@pytest.mark.parametrize("field,value", [("n_step", 0), ("n_step", 33), ("lr_half_life", -1.0), ("mask_explore", 1)])
def test_bad_values_are_refused(field, value):
    with pytest.raises(ValueError, match=field.replace("_", "-")):
        Hyper(**{field: value})


def test_resume_is_exact_with_n_step_mask_and_lr_decay(tmp_path):
    import torch

    from trainer.checkpoint import load_checkpoint
    from trainer.run import Budget, train

    s = presets.get("tiny")
    h = dataclasses.replace(PROFILES["fast"], num_envs=4, batch_size=16, psi=2, buffer_size=2000, window=10,
                            hidden=(16,), eval_missions=4, final_eval_missions=4, eval_every_s=1e9,
                            n_step=3, mask_explore=True, lr_half_life=500.0)
    train(tmp_path / "straight", s, h, Budget(env_steps=800), progress=False)
    train(tmp_path / "split", s, h, Budget(env_steps=400), progress=False)
    train(tmp_path / "split", None, None, Budget(env_steps=800), resume=True, progress=False)
    a, b = (load_checkpoint(tmp_path / d, with_train_state=True).train_state["policy"] for d in ("straight", "split"))
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0)
