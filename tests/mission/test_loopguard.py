"""The loop guard: a mission that stops making progress is finished by the planner, and a mission
that makes progress is never touched."""
import numpy as np
import pytest

from mission import MissionEnv, presets, sample_missions
from mission.baselines import planner_policy, run_missions
from mission.grid import Action
from mission.loopguard import GuardedPolicy, MissionStallCounter, StallCounter, stall_limit


def _hover(env: MissionEnv) -> np.ndarray:
    return np.full((env.num_envs, env.scenario.n_drones), int(Action.HOVER))


def _loops_where_task0_x_is_even(env: MissionEnv) -> np.ndarray:
    """A policy of the state alone that circles for ever on some missions and flies well on the others."""
    stuck = env.task_xy[:, 0, 0] % 2 == 0
    return np.where(stuck[:, None], _hover(env), planner_policy(env))


def test_a_policy_that_never_moves_is_handed_over_after_the_limit_and_finishes():
    s = presets.get("paper-random")
    m = sample_missions(s, 100, np.random.default_rng(3))
    alone = run_missions(s, m, _hover)
    guard = GuardedPolicy(_hover, s)
    guarded = run_missions(s, m, guard)
    planner = run_missions(s, m, planner_policy)
    assert not alone["success"].any()                       # the step cap ends every mission as a failure
    assert guarded["success"].all() and guard.handovers == 100
    # hovering changes nothing on the board: the planner then flies its own mission, limit + 1 steps late
    assert np.array_equal(guarded["raw_steps"], planner["raw_steps"] + stall_limit(s) + 1)


@pytest.mark.parametrize("name", ["paper-fixed", "paper-random", "density-10"])
def test_a_mission_that_makes_progress_is_never_handed_over(name):
    s = presets.get(name)
    m = sample_missions(s, 300, np.random.default_rng(4))
    guard = GuardedPolicy(planner_policy, s, fallback=_hover)  # a handover would show: hovering never finishes
    guarded, planner = run_missions(s, m, guard, per_mission=True), run_missions(s, m, planner_policy)
    assert guard.handovers == 0
    for key in planner:
        assert np.array_equal(guarded[key], planner[key]), key


def test_the_guard_follows_the_missions_when_ended_ones_leave_the_env():
    s = presets.get("paper-random")
    m = sample_missions(s, 400, np.random.default_rng(5))
    whole, compact = GuardedPolicy(_loops_where_task0_x_is_even, s), GuardedPolicy(_loops_where_task0_x_is_even, s)
    a, b = run_missions(s, m, whole), run_missions(s, m, compact, per_mission=True)
    stuck = int((m.task_xy[:, 0, 0] % 2 == 0).sum())
    for key in a:
        assert np.array_equal(a[key], b[key]), key
    assert whole.handovers == compact.handovers == stuck > 0 and a["success"].all()


def test_the_counter_resets_on_progress_and_ignores_a_finished_board():
    c = StallCounter(limit=2)
    seen = [c.update(np.array(r)).tolist() for r in ([5, 0], [5, 0], [4, 0], [4, 0], [4, 0], [4, 0], [4, 0])]
    # mission 0: progress at the third decision resets it; at the third idle decision after it (3 > 2)
    # it is handed over, for good; mission 1: its board is finished (0 units left), never a stall
    assert seen == [[False, False]] * 5 + [[True, False]] * 2
    with pytest.raises(ValueError, match="stall limit"):
        StallCounter(0)


def test_the_one_mission_counter_of_a_companion_follows_the_same_rule():
    """MissionStallCounter (onboard, Python ints) hands over on exactly the decisions update (arrays) does."""
    rng = np.random.default_rng(5)
    for _ in range(200):
        limit = int(rng.integers(1, 6))
        steps = rng.choice([0, 0, 0, 1], size=int(rng.integers(1, 40)))   # mostly no unit done
        totals = np.maximum(int(rng.integers(0, 12)) - np.cumsum(steps), 0)
        batched, one = StallCounter(limit), MissionStallCounter(limit)
        for total in totals:
            assert one.update(int(total)) == bool(batched.update(np.array([total]))[0]), (limit, totals)
