"""Scenario validation, JSON round trip, presets and overrides."""
import json
import math

import numpy as np
import pytest

from mission import Scenario, presets
from mission.safety import action_mask, in_grid_mask
from mission import encoder


@pytest.mark.parametrize("changes, field", [
    ({"grid_size": 1}, "grid_size"),
    ({"grid_size": 2.5}, "grid_size"),
    ({"grid_size": 3, "n_tasks": 9, "n_drones": 1}, "n_tasks"),
    ({"n_drones": 0}, "n_drones"),
    ({"battery": 0}, "battery"),
    ({"battery": float("nan")}, "battery"),
    ({"p_hover": -1}, "p_hover"),
    ({"p_forward": -0.5}, "p_forward"),
    ({"p_execute": -3}, "p_execute"),
    ({"max_steps": 0}, "max_steps"),
    ({"reward_mode": "team"}, "reward_mode"),
    ({"success_rule": "maybe"}, "success_rule"),
    ({"clip_energy": "half"}, "clip_energy"),
    ({"task_length": 0}, "task_length"),
    ({"random_lengths": True, "min_task_length": 6}, "min_task_length"),
    ({"task_cells": (6, 8, 16)}, "task_cells"),
    ({"task_cells": (6, 8, 16, 24)}, "task_cells"),   # 24 is the base on 5x5
    ({"task_cells": (6, 6, 16, 18)}, "task_cells"),
    ({"task_cells": (6, 8, 16, 99)}, "task_cells"),
    ({"cell_size_m": 0}, "cell_size_m"),
    ({"origin_lat_deg": 91}, "origin_lat_deg"),
])
def test_invalid_scenarios_are_rejected_naming_the_field(changes, field):
    with pytest.raises(ValueError, match=f"'{field}'"):
        presets.get("paper-fixed").replace(**changes)


def test_invalid_airframe_is_rejected():
    with pytest.raises(ValueError, match="airframe.mass_kg"):
        presets.apply_overrides(presets.get("paper-fixed"), ["airframe.mass_kg=-2"])


def test_json_round_trip_for_every_preset():
    for name in presets.names():
        s = presets.get(name)
        back = Scenario.from_json(s.to_json())
        assert back == s
        assert json.loads(back.to_json()) == json.loads(s.to_json())


def test_json_rejects_unknown_fields_and_newer_schema():
    d = presets.get("paper-fixed").to_dict()
    with pytest.raises(ValueError, match="unknown scenario field"):
        Scenario.from_dict({**d, "batery": 1})
    with pytest.raises(ValueError, match="schema_version"):
        Scenario.from_dict({**d, "schema_version": 99})
    with pytest.raises(ValueError, match="not valid"):
        Scenario.from_json("{nope")


def test_paper_presets():
    s = presets.get("paper-fixed")
    assert (s.grid_size, s.n_drones, s.task_cells, s.task_length, s.battery) == (5, 4, (6, 8, 16, 18), 5, 1800)
    assert (s.p_execute, s.p_hover, s.p_forward, s.max_steps) == (3, 4, 2.5, 600)
    assert [presets.get(f"grid-{n}").n_tasks for n in (5, 6, 7, 8)] == [10, 15, 20, 26]
    assert [presets.get(f"density-{k}").n_drones for k in (2, 4, 6, 8, 10)] == [2, 4, 6, 8, 10]
    assert presets.get("paper-random").random_lengths and presets.get("paper-random").task_cells is None


def test_authors_code_variant_and_overrides():
    a = presets.get("paper-fixed@authors-code")
    assert (a.battery, a.p_hover, a.clip_energy, a.success_rule) == (1200, 2, "full", "non-negative")
    assert presets.get("paper-fixed", authors_code=True) == a
    s = presets.apply_overrides(presets.get("paper-fixed"), ["battery=1000", "reward_mode=shared", "task_cells=[1,2,3,4]"])
    assert (s.battery, s.reward_mode, s.task_cells) == (1000.0, "shared", (1, 2, 3, 4))
    with pytest.raises(ValueError, match="unknown scenario field"):
        presets.apply_overrides(s, ["battry=3"])
    with pytest.raises(ValueError, match="unknown scenario"):
        presets.get("paper-fxed")


def test_return_energy_is_the_cheapest_flight_and_never_below_the_paper_bound():
    s = presets.get("paper-fixed")
    r = s.return_energy_table.reshape(5, 5)
    straight = 2.5 * math.sqrt(2) / 2 + 4 * (1 - math.sqrt(2) / 2)
    assert r[4, 4] == 0 and r[3, 3] == 2.5 and r[3, 4] == pytest.approx(straight)
    assert r[2, 4] == pytest.approx(5.0)       # two diagonals zig-zag beat two straight moves
    assert r[0, 0] == pytest.approx(10.0) and r[1, 0] == pytest.approx(7.5 + straight)
    for x in range(5):
        for y in range(5):
            # paper: d * P_F / v, with v = one diagonal (sqrt 2 cells) per step
            assert r[x, y] >= math.hypot(4 - x, 4 - y) / math.sqrt(2) * 2.5 - 1e-9


@pytest.mark.parametrize("changes", [{}, {"p_forward": 0.0}, {"p_hover": 0.5, "p_forward": 6.0}])
def test_home_actions_lead_home_at_the_return_energy(changes):
    from support.missions import env_with
    s = presets.get("grid-8").replace(**changes)
    for start in [(0, 0), (3, 7), (7, 2), (5, 5), (7, 0)]:
        env = env_with(s.replace(n_drones=1, n_tasks=1), [(1, 1)], [5], positions=[start])
        for _ in range(7):  # the Chebyshev distance: never more moves than that
            c = env.pos[0, 0, 0] * 8 + env.pos[0, 0, 1]
            env.step(np.array([[s.home_actions[c]]]))
        assert tuple(env.pos[0, 0]) == (7, 7)
        assert 1800 - env.battery[0, 0] == pytest.approx(s.return_energy_table[start[0] * 8 + start[1]])


def test_action_mask_grid_bounds_and_reserve():
    s = presets.get("paper-fixed")
    m = action_mask(s, np.array([0, 0]), np.array(1800.0))
    assert m.tolist() == [False, True, False, True, False, False, False, True, True, True]
    # with just the return energy left, only the cheapest homeward move is allowed
    m = action_mask(s, np.array([0, 0]), np.array(10.0), reserve=True)
    assert np.flatnonzero(m).tolist() == [int(s.home_actions[0])]
    m = action_mask(s, np.array([2, 2]), np.array(1800.0), reserve=True, margin=5)
    assert m.all()


def test_encoder_layout_and_bounds():
    s = presets.get("paper-fixed")
    assert encoder.obs_size(s) == 7 * 4
    names = [seg["name"] for seg in encoder.layout(s)]
    assert names == ["task_cells", "drone_cells", "last_actions", "remaining", "battery"]
    oh = s.replace(action_encoding="onehot")
    assert encoder.obs_size(oh) == 8 + 8 + 40 + 4 + 4
    from mission import MissionEnv
    env = MissionEnv(s, num_envs=4)
    obs, _ = env.reset(seed=0)
    # task (1,1) -> 0.25, 0.25; drones at base -> 1; last action hover -> 8/9; full tasks -> 1; full battery -> 1
    assert obs[0, :2].tolist() == [0.25, 0.25]
    assert np.allclose(obs[0, 8:16], 1) and np.allclose(obs[0, 16:20], 8 / 9) and np.allclose(obs[0, 20:], 1)
    low, high = encoder.obs_bounds(s)
    rng = np.random.default_rng(0)
    for _ in range(700):
        obs, *_ = env.step(rng.integers(0, 10, (4, 4)))
        assert obs.dtype == np.float32 and np.all(obs >= low) and np.all(obs <= high)


def test_reach_features_count_the_steps_to_the_nearest_open_task():
    s = presets.get("paper-random").replace(reach_features=True)
    assert encoder.obs_size(s) == 7 * 4 + 9 * 4 and encoder.layout(s)[-1]["name"] == "reach"
    tasks = np.array([[1, 4], [3, 1], [0, 2], [3, 3]])
    drones = np.array([[4, 4], [0, 0], [3, 3], [0, 4]])
    remaining = np.array([1, 2, 3, 0])              # task (3, 3) is done: it no longer attracts anyone
    r = encoder.reach(s, tasks, drones, remaining) * 4
    # drone 0 at the base (4, 4), 3 steps from (1, 4) and (3, 1): down, right and down-right are
    # clipped back onto the base (3), up-right is clipped to (4, 3) (2), up-left lands on the done task (2)
    assert r[0].tolist() == [2, 3, 2, 3, 2, 2, 2, 3, 3]
    # drone 1 at (0, 0), 2 steps from (0, 2): down, down-left (clipped to (0, 1)) and down-right get closer
    assert r[1].tolist() == [2, 1, 2, 2, 2, 2, 1, 1, 2]
    # drone 2 sits on the done task: nothing here, (3, 1) is 2 steps away, 1 after moving up
    assert r[2, 8] == 2 and r[2, 0] == 1
    # nothing open: every value is N - 1 steps, i.e. 1 after scaling
    assert np.all(encoder.reach(s, tasks, drones, np.zeros(4)) == 1)
    # task slots are unordered: permuting them changes nothing
    perm = [2, 0, 3, 1]
    assert np.array_equal(encoder.reach(s, tasks[perm], drones, remaining[perm]) * 4, r)


def test_one_state_encodes_exactly_as_in_a_batch():
    from mission import MissionEnv
    for s in (presets.get("paper-fixed"), presets.get("grid-8"), presets.get("paper-fixed").replace(action_encoding="onehot"),
              presets.get("grid-8").replace(reach_features=True)):
        env = MissionEnv(s, num_envs=3)
        env.reset(seed=1)
        rng = np.random.default_rng(1)
        for _ in range(30):
            env.step(rng.integers(0, 10, (3, s.n_drones)))
        batch = env.observe()
        for i in range(3):
            one = encoder.encode(s, env.task_xy[i], env.pos[i], env.last_action[i], env.remaining[i], env.battery[i])
            assert one.dtype == np.float32 and np.array_equal(one, batch[i])


def test_clip_to_grid_is_what_the_environment_flies():
    from mission import MissionEnv
    from mission.safety import clip_to_grid
    s = presets.get("paper-fixed")
    rng = np.random.default_rng(4)
    a, b = MissionEnv(s, num_envs=64, autoreset=False), MissionEnv(s, num_envs=64, autoreset=False)
    a.reset(seed=4), b.reset(seed=4)
    for e in range(64):
        start = rng.integers(0, 5, size=(4, 2))
        a.place(e, start), b.place(e, start)
    acts = rng.integers(0, 10, (64, 4))
    clipped = clip_to_grid(s, a.pos, acts)
    assert np.all(in_grid_mask(s, a.pos)[np.arange(64)[:, None], np.arange(4), clipped])
    a.step(acts), b.step(clipped)
    assert np.array_equal(a.pos, b.pos) and np.allclose(a.battery, b.battery)


def test_user_input_errors_are_input_errors(tmp_path):
    """Everything a user can get wrong in mission/ raises mission.errors.InputError (a ValueError)."""
    from mission.errors import InputError
    from mission.missions import read_mission_file
    from mission.baselines import baseline

    assert issubclass(InputError, ValueError)
    bad_file = tmp_path / "m.json"
    bad_file.write_text("{}")
    cases = [lambda: Scenario(grid_size=1), lambda: Scenario(airframe={"mass_kg": -1.0}),
             lambda: Scenario.from_json("{"), lambda: Scenario.from_dict({"wings": 3}),
             lambda: presets.get("no-such-preset"), lambda: presets.apply_overrides(Scenario(), ["battery"]),
             lambda: read_mission_file(bad_file), lambda: read_mission_file(tmp_path / "missing.json"),
             lambda: baseline(Scenario(), "greedy", missions=1)]
    for case in cases:
        with pytest.raises(InputError):
            case()
