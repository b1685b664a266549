"""Baselines, the PettingZoo adapter and the `modn baseline` command."""
import json
import subprocess
import sys

import numpy as np
import pytest

from mission import presets
from mission.baselines import baseline, planner_policy, run_missions
from mission.missions import Missions, sample_missions


def test_planner_needs_eight_steps_on_the_fixed_scenario():
    r = baseline(presets.get("paper-fixed"), "planner", missions=5, seed=0)
    assert r.success_rate == 1.0 and r.mean_steps == 8 and r.median_steps == 8


def test_planner_handles_more_tasks_than_drones_and_flies_home():
    s = presets.get("paper-random").replace(n_drones=2, n_tasks=5)
    res = run_missions(s, sample_missions(s, 20, 1), planner_policy)
    assert res["success"].all()


def test_random_play_is_worse_than_the_planner():
    s = presets.get("paper-fixed")
    rand, plan = baseline(s, "random", 100, 0), baseline(s, "planner", 100, 0)
    assert rand.mean_steps > 10 * plan.mean_steps and rand.success_rate < 1.0
    assert baseline(s, "random", 100, 0) == rand  # seeded


def test_missions_from_a_seed_are_valid_and_differ_by_seed():
    s = presets.get("grid-8")
    a, b = sample_missions(s, 50, 1), sample_missions(s, 50, 2)
    a.check(s)
    assert not np.array_equal(a.task_xy, b.task_xy)
    assert a.lengths.min() >= 1 and a.lengths.max() <= 5


def test_mission_file_round_trip_and_bad_file():
    s = presets.get("paper-random")
    m = sample_missions(s, 1, 4)
    s2, m2 = Missions.from_json(m.to_json(s))
    assert s2 == s and np.array_equal(m2.task_xy, m.task_xy) and np.array_equal(m2.lengths, m.lengths)
    with pytest.raises(ValueError, match="mission file"):
        Missions.from_json('{"tasks": []}')
    bad = json.loads(m.to_json(s))
    bad["tasks"][0]["cell"] = [4, 4]
    with pytest.raises(ValueError, match="base station"):
        Missions.from_json(json.dumps(bad))


def test_pettingzoo_api_and_seed_tests():
    pytest.importorskip("pettingzoo")
    from pettingzoo.test import parallel_api_test, parallel_seed_test
    from adapters.pettingzoo_env import MissionParallelEnv

    parallel_api_test(MissionParallelEnv(presets.get("paper-fixed")), num_cycles=700)
    parallel_seed_test(lambda: MissionParallelEnv(presets.get("paper-random")))


def modn(*args):
    return subprocess.run([sys.executable, "-m", "modn", *args], capture_output=True, text=True, timeout=120)


def test_modn_baseline_json_for_every_preset(capsys):
    from modn.cli import main

    for name in presets.names():
        for policy in ("random", "planner"):
            assert main(["baseline", "--scenario", name, "--policy", policy, "--missions", "3", "--json"]) == 0
            doc = json.loads(capsys.readouterr().out)
            assert set(doc) == {"scenario", "policy", "missions", "success_rate", "mean_steps", "median_steps", "mean_energy_used"}
            assert doc["scenario"] == name and doc["missions"] == 3


def test_modn_baseline_runs_as_a_command():
    out = modn("baseline", "--scenario", "paper-fixed", "--missions", "5")
    assert out.returncode == 0 and "| paper-fixed | planner | 5 | 100.0 % | 8.0 |" in out.stdout


@pytest.mark.parametrize("args, message", [
    (["--scenario", "nope"], "unknown scenario"),
    (["--set", "battery=-1"], "'battery'"),
    (["--set", "battry=1"], "unknown scenario field"),
    (["--missions", "0"], "missions must be >= 1"),
    (["--policy", "smart"], "invalid choice"),
])
def test_modn_baseline_rejects_bad_flags_clearly(args, message, capsys):
    from modn.cli import main

    with pytest.raises(SystemExit) as exit_:
        main(["baseline", *args])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and message in err and "Traceback" not in err
