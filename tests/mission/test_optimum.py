"""The yardstick: the exact optimum on hand-solved missions and against an exhaustive search of
the real environment, the optimum never above the planner, and no policy below the lower bound."""
import subprocess
import sys

import numpy as np
import pytest

from mission import MissionEnv, Missions, presets, sample_missions
from mission.baselines import baseline, planner_policy, random_policy, run_missions
from mission.errors import InputError
from mission.grid import N_ACTIONS
from mission.optimum import lower_bound, optimal_rollout


def one_mission(cells_xy, lengths) -> Missions:
    return Missions(np.array([cells_xy], np.int64), np.array([lengths], np.int64))


def scenario(**fields):
    return presets.get("paper-fixed").replace(name="hand", task_cells=None, **fields)


# ---------------------------------------------------------------------- hand-solved missions
def test_paper_fixed_is_eight_steps():
    # four 5-unit tasks, three of them 3 steps out: in 7 steps every drone has at most 4 units of
    # execute time left after reaching a far task, 16 < 20 units; 8 steps: one drone per task
    s = presets.get("paper-fixed")
    m = sample_missions(s, 3, 0)
    r = optimal_rollout(s, m)
    assert r["optimum"].tolist() == [8, 8, 8] and r["success"].all()
    assert lower_bound(s, m).tolist() == [8, 8, 8]


def test_four_drones_share_one_task():
    # one 5-unit task next to the base: all four fly 1 step, then 4 + 1 units -> 3 steps
    s = scenario(n_tasks=1, task_length=5)
    r = optimal_rollout(s, one_mission([(3, 3)], [5]))
    assert r["optimum"].tolist() == [3] and r["raw_steps"].tolist() == [3]


def test_optimum_beats_the_planner_by_taking_a_task_on_the_way():
    # K = 2; the planner gives drone 0 both far tasks (4 + 1 + 1 + 1 = 7 steps); optimal: drone 1
    # does the near task (2 steps) and then (0, 1), 3 steps on (6); drone 0 does (0, 0) (5)
    s = scenario(n_drones=2, n_tasks=3, task_length=1)
    m = one_mission([(0, 0), (3, 3), (0, 1)], [1, 1, 1])
    assert run_missions(s, m, planner_policy)["raw_steps"].tolist() == [7]
    r = optimal_rollout(s, m)
    assert r["optimum"].tolist() == [6] and r["success"].all()


def test_one_drone_is_a_shortest_path():
    # a single drone: tour (3,3) -> (1,1) -> (0,0): 1 + 2 + 1 moves and 2 + 3 + 1 units = 10
    s = scenario(n_drones=1, n_tasks=3, task_length=3, random_lengths=True)
    r = optimal_rollout(s, one_mission([(0, 0), (3, 3), (1, 1)], [1, 2, 3]))
    assert r["optimum"].tolist() == [10]


# ---------------------------------------------------------------------- against an exhaustive search
def brute_force_optimum(s, m: Missions) -> int:
    """Breadth-first search over the joint states of the real MissionEnv (every joint action).
    A state is (cells, units left); batteries restart full at each depth, which cannot matter
    here (1800 units against a few dozen spent, checked by the optimum's own witness rollout)."""
    K = s.n_drones
    joint = np.stack(np.meshgrid(*[np.arange(N_ACTIONS)] * K, indexing="ij"), axis=-1).reshape(-1, K)
    frontier = {(tuple([s.base_index] * K), tuple(m.lengths[0].tolist()))}
    seen = set(frontier)
    for depth in range(1, 40):
        states = sorted(frontier)
        E = len(states) * len(joint)
        env = MissionEnv(s, num_envs=E, autoreset=False)
        env.reset(missions=Missions(np.repeat(m.task_xy, E, 0), np.repeat(m.lengths, E, 0)))
        env.cell = np.repeat(np.array([c for c, _ in states]), len(joint), 0)
        env.remaining = np.repeat(np.array([r for _, r in states]), len(joint), 0)
        _, _, terminated, _, info = env.step(np.tile(joint, (len(states), 1)))
        if (terminated & info["success"]).any():
            return depth
        frontier = set()
        for key in zip(map(tuple, env.cell.tolist()), map(tuple, env.remaining.tolist())):
            if key not in seen:
                seen.add(key)
                frontier.add(key)
    raise AssertionError("no finish within 40 steps")


WORLDS = {"3x3, K=2, 2 tasks": dict(n_tasks=2, task_length=3),
          "3x3, K=2, 3 tasks": dict(n_tasks=3, task_length=3),
          "4x4, K=2, 3 tasks": dict(grid_size=4, n_tasks=3, task_length=4),
          "3x3, K=1, 4 tasks": dict(n_drones=1, n_tasks=4, task_length=3)}


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("world", list(WORLDS))
def test_optimum_equals_exhaustive_search_on_tiny_worlds(world, seed):
    s = presets.get("tiny").replace(task_cells=None, random_lengths=True, **WORLDS[world])
    m = sample_missions(s, 1, seed)
    assert optimal_rollout(s, m)["optimum"][0] == brute_force_optimum(s, m)


# ---------------------------------------------------------------------- optimum vs planner vs bound
@pytest.mark.parametrize("name", ["paper-random", "paper-random-loc", "density-2", "paper-fixed@authors-code"])
def test_optimum_between_bound_and_planner(name):
    s = presets.get(name)
    m = sample_missions(s, 300, 1)
    opt = optimal_rollout(s, m)
    planner = run_missions(s, m, planner_policy)
    bound = lower_bound(s, m)
    assert opt["success"].all()
    assert np.all(opt["optimum"] == opt["raw_steps"])          # the witness flies it in exactly that many steps
    assert np.all(opt["optimum"] <= planner["raw_steps"])
    assert np.all(bound <= opt["optimum"])
    if s.task_cells is None:                                   # the planner is not optimal on random cells
        assert opt["steps"].mean() < planner["steps"].mean()


def useful_random_policy(rng):
    """Random moves, but execute wherever the drone stands on an open task: finishes far sooner
    than uniform random play, so it probes the bound harder."""
    def act(env):
        a = rng.integers(0, 8, size=(env.num_envs, env.scenario.n_drones))
        tid = np.take_along_axis(env.task_at, env.cell, axis=1)
        open_ = (tid >= 0) & (np.take_along_axis(env.remaining, np.maximum(tid, 0), axis=1) > 0)
        return np.where(open_, 9, a)
    return act


@pytest.mark.parametrize("name", ["paper-random", "density-6", "grid-6", "grid-8", "tiny"])
def test_no_policy_beats_the_bound(name):
    s = presets.get(name)
    m = sample_missions(s, 200, 2)
    bound = lower_bound(s, m)
    for policy in (planner_policy, random_policy(np.random.default_rng(0)), useful_random_policy(np.random.default_rng(1))):
        r = run_missions(s, m, policy)
        done = r["raw_steps"] > 0   # every terminated mission, successful or not
        assert np.all(r["raw_steps"][done] >= bound[done])
        assert np.all(r["steps"] >= np.minimum(bound, s.max_steps))


def test_bound_of_a_rollout_of_the_environment():
    # the env's own autoreset rollout under useful random play: every ended mission took >= its bound
    s = presets.get("grid-5")
    env = MissionEnv(s, num_envs=64)
    env.reset(seed=3)
    policy = useful_random_policy(np.random.default_rng(4))
    checked = 0
    for _ in range(400):
        m = Missions(env.task_xy.copy(), env.task_len.copy())
        _, _, terminated, _, info = env.step(policy(env))
        if terminated.any():
            assert np.all(info["steps"][terminated] >= lower_bound(s, m[terminated]))
            checked += int(terminated.sum())
    assert checked > 50


# ---------------------------------------------------------------------- refusals and the command line
def test_optimal_refuses_large_scenarios_and_binding_batteries():
    with pytest.raises(InputError, match="--policy bound"):
        optimal_rollout(presets.get("grid-8"), sample_missions(presets.get("grid-8"), 1, 0))
    s = presets.get("paper-fixed").replace(battery=40.0)   # 3 moves + 5 units = 42.5 units > 40
    with pytest.raises(InputError, match="battery binds"):
        optimal_rollout(s, sample_missions(s, 1, 0))


def test_baseline_reports_for_optimal_and_bound():
    s = presets.get("paper-random")
    opt, bound, planner = (baseline(s, p, missions=100, seed=5) for p in ("optimal", "bound", "planner"))
    assert bound.mean_steps <= opt.mean_steps <= planner.mean_steps
    assert opt.success_rate == 1.0


def test_cli_baseline_optimal_and_bound(tmp_path):
    run = lambda *a: subprocess.run([sys.executable, "-m", "modn", "baseline", *a], capture_output=True, text=True, timeout=120)
    ok = run("--scenario", "paper-random", "--policy", "optimal", "--missions", "50", "--json")
    assert ok.returncode == 0, ok.stderr
    assert '"policy": "optimal"' in ok.stdout
    bad = run("--scenario", "grid-8", "--policy", "optimal")
    assert bad.returncode == 2 and "--policy bound" in bad.stderr and "Traceback" not in bad.stderr
    bound = run("--scenario", "grid-8", "--policy", "bound", "--missions", "50")
    assert bound.returncode == 0 and "lower bounds" in bound.stdout
