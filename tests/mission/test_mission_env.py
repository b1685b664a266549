"""The vectorised environment: execution order, rewards, success, truncation, seeding,
and step-by-step agreement with the plain per-drone reference implementation."""
import numpy as np
import pytest

from mission import Action, MissionEnv, presets, sample_missions
from mission.reference import ReferenceMission
from support.missions import env_with, step1

E, H, X = int(Action.EXECUTE), int(Action.HOVER), int(Action.UP)
BASE5 = (4, 4)


def two_drones(**changes):
    return presets.get("paper-fixed").replace(n_drones=2, n_tasks=1, task_cells=None, **changes)


def test_first_drone_in_order_gets_the_last_unit():
    s = two_drones()
    env = env_with(s, [(1, 1)], [1], positions=[(1, 1), (1, 1)])
    _, r, term, _, info = step1(env, [E, E])
    assert info["progress"][0].tolist() == [True, False]
    assert env.remaining[0, 0] == 0 and term[0]
    # both paid for executing, only drone 0 is credited
    assert r[0, 0] == pytest.approx(1 + 3 * (1800 - 7) / 1800)
    assert r[0, 1] == pytest.approx(0 + 3 * (1800 - 7) / 1800)


def test_co_execution_and_remaining_never_below_zero():
    s = presets.get("paper-fixed").replace(n_drones=3, n_tasks=2, task_cells=None)
    env = env_with(s, [(1, 1), (2, 2)], [2, 5], positions=[(1, 1)] * 3)
    _, _, _, _, info = step1(env, [E, E, E])
    assert env.remaining[0].tolist() == [0, 5]
    assert info["progress"][0].tolist() == [True, True, False]
    step1(env, [E, E, E])
    assert env.remaining[0].tolist() == [0, 5]


def test_individual_completion_bonus_and_penalty_for_a_drone_short_of_home():
    s = two_drones()
    # drone 1 sits at (0, 0) whose return energy is 10 units; give it 9 after this step
    env = env_with(s, [(1, 1)], [1], positions=[(1, 1), (0, 0)], battery=[1800, 9 + 4])
    _, r, term, _, info = step1(env, [E, H])
    assert term[0] and not info["success"][0]
    assert r[0].tolist() == pytest.approx([1.0, -1.0])  # no bonus for anyone; -beta for drone 1


def test_negative_battery_penalty_per_step():
    s = two_drones()
    env = env_with(s, [(1, 1)], [5], positions=[(2, 2), (2, 2)], battery=[2.0, 100.0])
    _, r, _, _, _ = step1(env, [H, H])
    assert r[0].tolist() == pytest.approx([-1.0, 0.0])
    s0 = two_drones(negative_battery_penalty=0.0)
    env = env_with(s0, [(1, 1)], [5], positions=[(2, 2), (2, 2)], battery=[2.0, 100.0])
    _, r, _, _, _ = step1(env, [H, H])
    assert r[0].tolist() == [0.0, 0.0]


def test_shared_reward_is_the_team_reward():
    s = two_drones(reward_mode="shared")
    env = env_with(s, [(1, 1)], [2], positions=[(1, 1), (1, 1)])
    _, r, term, _, _ = step1(env, [E, E])
    assert term[0]
    mean_left = ((1800 - 7) + (1800 - 7)) / 2 / 1800
    assert r[0].tolist() == pytest.approx([2 + 100 * mean_left] * 2)
    env = env_with(s, [(1, 1)], [2], positions=[(1, 1), (1, 1)], battery=[1800, 8.0])
    _, r, _, _, _ = step1(env, [E, E])
    assert r[0].tolist() == pytest.approx([2 - 1] * 2)  # drone 1 cannot return: -1 for the team


@pytest.mark.parametrize("spare, success", [(0.0, True), (-1.0, False)])
def test_success_versus_failure_by_one_energy_unit(spare, success):
    s = two_drones()
    ret = s.return_energy_table[1 * 5 + 1]  # from the task cell (1, 1)
    env = env_with(s, [(1, 1)], [1], positions=[(1, 1), BASE5], battery=[ret + 7 + spare, 1800])
    _, _, term, _, info = step1(env, [E, H])
    assert term[0] and bool(info["success"][0]) is success


def test_non_negative_success_rule_of_the_authors_code():
    s = two_drones(success_rule="non-negative")
    env = env_with(s, [(1, 1)], [1], positions=[(1, 1), BASE5], battery=[7.6, 1800])
    _, _, term, _, info = step1(env, [E, H])
    assert term[0] and info["success"][0]  # 0.6 left: short of home, but not negative


def test_truncation_at_the_step_cap():
    s = two_drones(max_steps=3)
    env = env_with(s, [(1, 1)], [1])
    for i in range(3):
        _, _, term, trunc, info = step1(env, [H, H])
        assert not term[0]
    assert trunc[0] and not info["success"][0] and info["steps"][0] == 3
    assert not env.active[0]


def test_same_step_autoreset_returns_the_new_missions_first_observation():
    s = two_drones()
    env = MissionEnv(s, num_envs=1, autoreset=True)
    env.reset(seed=3)
    env.place(0, [env.task_xy[0, 0]] * 2)
    env.remaining[0] = 1
    obs, _, term, _, info = env.step(np.array([[E, H]]))
    assert term[0] and info["ended"][0]
    assert not np.array_equal(obs[0], info["final_obs"][0])
    assert np.array_equal(obs[0], env.observe()[0]) and env.t[0] == 0 and env.battery[0, 0] == 1800


def test_a_seed_reproduces_trajectories_and_different_seeds_differ():
    s = presets.get("paper-random")

    def rollout(seed):
        env = MissionEnv(s, num_envs=8)
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(99)
        trace = [obs]
        for _ in range(200):
            obs, r, *_ = env.step(rng.integers(0, 10, (8, 4)))
            trace += [obs, r]
        return trace

    a, b, c = rollout(1), rollout(1), rollout(2)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a[0], c[0])


def test_step_rejects_bad_actions():
    env = MissionEnv(presets.get("paper-fixed"), num_envs=2)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shaped"):
        env.step(np.zeros((2, 3), np.int64))
    with pytest.raises(ValueError, match=r"\[0, 9\]"):
        env.step(np.full((2, 4), 10))


@pytest.mark.parametrize("name, changes", [
    ("paper-fixed", {}),
    ("paper-random", {"reward_mode": "shared", "step_penalty": 0.1}),
    ("paper-random", {"step_penalty": 0.05}),
    ("paper-fixed", {"clip_energy": "full", "success_rule": "non-negative", "battery": 300.0}),
    ("density-6", {"battery": 250.0, "max_steps": 120}),
    ("grid-6", {"n_drones": 7, "battery": 200.0}),
])
def test_vectorised_env_agrees_with_the_reference_step_by_step(name, changes):
    s = presets.get(name).replace(**changes)
    missions = sample_missions(s, 6, 5)
    env = MissionEnv(s, num_envs=6, autoreset=False)
    env.reset(missions=missions)
    refs = [ReferenceMission(s, [tuple(c) for c in missions.task_xy[i]], missions.lengths[i].tolist()) for i in range(6)]
    rng = np.random.default_rng(0)
    finished = [False] * 6
    for _ in range(s.max_steps):
        # bias towards execute so tasks actually finish
        acts = np.where(rng.random((6, s.n_drones)) < 0.3, E, rng.integers(0, 10, (6, s.n_drones)))
        _, r, term, trunc, info = env.step(acts)
        for i, ref in enumerate(refs):
            if finished[i]:
                continue
            rr, done, truncated, success = ref.step(acts[i].tolist())
            assert np.allclose(r[i], rr), (i, r[i], rr)
            assert [tuple(p) for p in env.pos[i].tolist()] == ref.positions
            assert np.allclose(env.battery[i], ref.batteries)
            assert env.remaining[i].tolist() == ref.remaining
            assert (bool(term[i]), bool(trunc[i]), bool(info["success"][i])) == (done, truncated, success)
            finished[i] = done or truncated
        if all(finished):
            break
    assert any(finished)


def test_get_and_set_state_resume_exactly():
    s = presets.get("paper-random")
    a, b = MissionEnv(s, num_envs=4), MissionEnv(s, num_envs=4)
    a.reset(seed=5)
    rng = np.random.default_rng(2)
    for _ in range(300):
        a.step(rng.integers(0, 10, (4, 4)))
    b.reset(seed=99)
    b.set_state(a.get_state())
    acts = rng.integers(0, 10, (400, 4, 4))
    for act in acts:  # long enough for autoresets: the mission RNG must match too
        oa, ra, *_ = a.step(act)
        ob, rb, *_ = b.step(act)
        assert np.array_equal(oa, ob) and np.array_equal(ra, rb)
    with pytest.raises(ValueError, match="shaped"):
        MissionEnv(s, num_envs=2).set_state(a.get_state())
