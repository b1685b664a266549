"""The optimum expert (mission/expert.py) and multiagent rollout (mission/rollout.py)."""
from __future__ import annotations

import numpy as np
import pytest

from mission import MissionEnv, optimum, presets, sample_missions
from mission.baselines import planner_policy, run_missions
from mission.errors import InputError
from mission.expert import OptimumExpert, check_expert, solve_state
from mission.rollout import rollout_policy


@pytest.mark.parametrize("name", ["paper-fixed", "paper-random", "density-2", "tiny"])
def test_expert_flies_the_proven_optimum(name):
    s = presets.get(name)
    m = sample_missions(s, 60, np.random.default_rng(3))
    flown = run_missions(s, m, OptimumExpert(s).actions)
    np.testing.assert_array_equal(flown["steps"], optimum.optimal_rollout(s, m)["steps"])


def test_expert_from_mid_mission_states_loses_exactly_one_step_per_step():
    """From any state (drones scattered, tasks part done) the re-solved optimum falls by one
    with every joint action the expert takes: the expert is optimal from where it is, not
    only from the base."""
    s = presets.get("paper-random")
    rng = np.random.default_rng(11)
    env = MissionEnv(s, num_envs=20, autoreset=False)
    env.reset(seed=5)
    for _ in range(3):  # scatter the drones and eat some units with random play
        env.step(rng.integers(0, 10, (20, 4)))
    expert = OptimumExpert(s)
    left = [solve_state(s, env.pos[e], env.task_xy[e], env.remaining[e])[0] for e in range(20)]
    for t in range(1, 30):
        env.step(expert.actions(env))
        for e in range(20):
            if env.active[e]:
                assert solve_state(s, env.pos[e], env.task_xy[e], env.remaining[e])[0] == left[e] - t
    assert not env.active.any()


def test_expert_refuses_what_it_cannot_teach_and_names_the_alternatives():
    with pytest.raises(InputError, match="--expert planner.*--profile fast"):
        check_expert(presets.get("grid-8"))
    tight = presets.get("paper-random").replace(battery=40.0)  # the battery binds on the relaxed optimum
    with pytest.raises(InputError, match="battery binds.*--profile fast"):
        check_expert(tight)


def test_rollout_never_loses_to_the_planner_and_gains_on_average():
    s = presets.get("paper-random")
    m = sample_missions(s, 150, np.random.default_rng(8))
    base, better = run_missions(s, m, planner_policy), run_missions(s, m, rollout_policy(planner_policy))
    assert better["success"].all()
    assert (better["steps"] <= base["steps"]).all() and better["steps"].mean() < base["steps"].mean()
    assert (better["steps"] >= optimum.optimal_rollout(s, m)["steps"]).all()
