"""run_missions(per_mission=True): ended missions leave the env, the results stay the same."""
import numpy as np

from mission import presets
from mission.baselines import planner_policy
from mission.grid import Action
from mission.missions import sample_missions
from mission.rollout import run_missions


def test_dropping_ended_missions_changes_no_result_and_flies_the_slow_ones_alone():
    """A policy that loops on a few missions (the planner, except where the first task is long: there every drone
    hovers for ever) flies them to the step cap; with per_mission the others leave the env once half have ended,
    and every mission's success, steps and energy are those of the full env."""
    s = presets.get("paper-random")
    m = sample_missions(s, 300, np.random.default_rng(7))
    looping = m.lengths[:, 0] == m.lengths[:, 0].max()
    assert 0 < looping.sum() < 100

    def policy(env):
        stuck = env.task_len[:, 0] == m.lengths[:, 0].max()  # a function of each mission's own state
        a = planner_policy(env)
        a[stuck] = int(Action.HOVER)
        return a

    rows = []
    counting = lambda env: (rows.append(env.num_envs), policy(env))[1]  # noqa: E731
    full, dropped = run_missions(s, m, policy), run_missions(s, m, counting, per_mission=True)
    for key in ("success", "raw_steps", "steps", "energy_used"):
        np.testing.assert_array_equal(full[key], dropped[key])
    assert not full["success"][looping].any() and full["success"][~looping].all()
    assert (full["raw_steps"][looping] == s.max_steps).all()
    # the full env flies all 300 to the cap; here the looping ones fly on (nearly) alone
    assert rows[0] == 300 and looping.sum() <= rows[-1] <= 2 * looping.sum()
    assert sum(rows) < 2 * looping.sum() * s.max_steps < 300 * s.max_steps / 2
