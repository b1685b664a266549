"""The PettingZoo adapter follows PettingZoo and Gymnasium conventions (docs/peers.md)."""
import numpy as np
import pytest

pytest.importorskip("pettingzoo")

from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test, render_test  # noqa: E402
from pettingzoo.utils.conversions import parallel_to_aec  # noqa: E402

from mission import presets  # noqa: E402
from mission.baselines import planner_policy  # noqa: E402
from mission.errors import InputError  # noqa: E402
from adapters.pettingzoo_env import MissionParallelEnv, parallel_env  # noqa: E402


def first_missions(env, n):
    """Task cells and lengths of the next n missions, as the env hands them out on reset()."""
    out = []
    for _ in range(n):
        env.reset()
        m = env.mission_env
        out.append((m.task_xy[0].tolist(), m.task_len[0].tolist()))
    return out


def test_pettingzoo_checkers_parallel_aec_seed_and_render():
    s = presets.get("paper-random")
    parallel_api_test(MissionParallelEnv(s), num_cycles=700)  # past the 600-step cap: truncation, then reset
    parallel_seed_test(lambda: MissionParallelEnv(s))
    api_test(parallel_to_aec(MissionParallelEnv(presets.get("paper-fixed"))), num_cycles=50)
    render_test(lambda render_mode=None: parallel_to_aec(MissionParallelEnv(s, render_mode=render_mode)))


def test_a_seed_fixes_every_later_mission_until_the_next_seed():
    s = presets.get("paper-random")
    a, b = MissionParallelEnv(s), MissionParallelEnv(s)
    a.reset(seed=7)
    b.reset(seed=7)
    seq_a, seq_b = first_missions(a, 5), first_missions(b, 5)
    assert seq_a == seq_b
    assert len({str(m) for m in seq_a}) == 5  # reset() continues the generator: a new mission each time
    a.reset(seed=7)
    assert first_missions(a, 5) == seq_a      # re-seeding replays the sequence
    a.reset(seed=8)
    assert first_missions(a, 5) != seq_a
    c, d = MissionParallelEnv(s), MissionParallelEnv(s)  # never seeded: OS entropy, different streams
    assert first_missions(c, 3) != first_missions(d, 3)


def test_truncation_at_the_step_cap_is_reported_as_truncation():
    s = presets.get("paper-fixed").replace(max_steps=12)
    env = MissionParallelEnv(s)
    env.reset(seed=0)
    hover = dict.fromkeys(env.possible_agents, 8)
    for t in range(1, 13):
        _, _, term, trunc, info = env.step(hover)
        assert not any(term.values())
        assert all(trunc.values()) == (t == 12) and info["drone_0"]["steps"] == t
    assert env.agents == [] and not info["drone_0"]["success"]
    with pytest.raises(InputError, match="has ended"):
        env.step(hover)


def test_the_planner_ends_a_mission_by_termination_with_success():
    env = MissionParallelEnv(presets.get("paper-fixed"))
    env.reset(seed=0)
    for _ in range(20):
        a = planner_policy(env.mission_env)[0]
        obs, rew, term, trunc, info = env.step(dict(zip(env.agents, a)))
        if not env.agents:
            break
    assert all(term.values()) and not any(trunc.values())
    assert info["drone_0"] == {**info["drone_0"], "success": True, "steps": 8}
    assert set(rew) == set(env.possible_agents) and all(np.array_equal(o, env.state()) for o in obs.values())


def test_infos_carry_the_grid_bounds_mask_and_observations_are_per_agent_copies():
    env = MissionParallelEnv(presets.get("paper-fixed"))
    obs, infos = env.reset(seed=0)
    mask = infos["drone_0"]["action_mask"]
    assert mask.dtype == np.int8 and mask.shape == (10,)
    assert mask.tolist() == [1, 0, 1, 0, 1, 0, 0, 0, 1, 1]  # at the base (bottom-right): up, left, up-left, hover, execute
    obs["drone_0"][:] = -1
    assert not np.array_equal(obs["drone_1"], obs["drone_0"])


def test_bad_actions_and_render_modes_get_one_clear_error():
    env = MissionParallelEnv(presets.get("paper-fixed"))
    env.reset(seed=0)
    with pytest.raises(InputError, match="no action for drone_3"):
        env.step({"drone_0": 1, "drone_1": 1, "drone_2": 1})
    with pytest.raises(InputError, match=r"integers in \[0, 9\]"):
        env.step(dict.fromkeys(env.agents, 10))
    with pytest.raises(InputError, match="render_mode 'video'"):
        MissionParallelEnv(presets.get("paper-fixed"), render_mode="video")
    with pytest.warns(UserWarning, match="without a render_mode"):  # Gymnasium: warn, return None
        assert env.render() is None


def test_rgb_array_draws_grid_drones_tasks_and_batteries():
    s = presets.get("paper-fixed")
    env = parallel_env(s, render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    G, cell = s.grid_size, 48
    assert img.dtype == np.uint8 and img.shape[1] == G * cell and img.shape[0] > G * cell and img.shape[2] == 3
    x, y = s.base_xy  # all drones start at the base: their discs are there, each in its own colour
    base = img[y * cell:(y + 1) * cell, x * cell:(x + 1) * cell].reshape(-1, 3)
    colours = {tuple(c) for c in base}
    assert {(31, 119, 180), (214, 39, 40), (148, 103, 189), (23, 190, 207)} <= colours
    tx, ty = env.mission_env.task_xy[0, 0]
    centre = img[ty * cell + cell // 8 + 1, tx * cell + cell // 8 + 1]
    assert tuple(centre) == (235, 150, 40)  # an open task
    bars = img[G * cell:]
    assert (bars == (31, 119, 180)).all(axis=-1).any()  # drone 0's full battery bar
    # a drained battery shows red; a finished task green
    env.mission_env.battery[0, 0] = 0.0
    env.mission_env.remaining[0, 0] = 0
    img2 = env.render()
    assert tuple(img2[ty * cell + cell // 8 + 1, tx * cell + cell // 8 + 1]) == (80, 170, 90)
    assert not (img2[G * cell:] == (31, 119, 180)).all(axis=-1).any()


def test_ansi_text_shows_every_drone_task_and_battery():
    s = presets.get("paper-fixed")
    env = MissionParallelEnv(s, render_mode="ansi")
    env.reset(seed=0)
    env.step(dict.fromkeys(env.agents, 0))  # all fly up
    text = env.render()
    lines = text.splitlines()
    assert len(lines) == s.grid_size + 1 + s.n_drones
    assert lines[s.grid_size - 2].split()[-1] == "ABCD"  # together one cell above the base
    assert "step 1/600" in text and lines[-1].startswith("D: battery")
    units = sum(int(ch) for row in lines[:s.grid_size] for ch in row.split() if ch.isdigit())
    assert units == int(env.mission_env.remaining.sum())
