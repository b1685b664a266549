"""Try to make a drained drone fall, and fail to (docs/onboard.md, "The adaptive reserve").

The fleet flies packs that drain 1.3, 1.6 and 2.0 times faster than the energy model says
(`--faults drain=F`) with batteries as tight as the mission allows (the `-tight` presets), on
the one-process manual clock (ground/simflight.py: deterministic and load-independent). The
policy is the planner as a runtime (ground/planner_runtime.py): it never looks at its battery,
so every drone that comes home does so because the shield sent it. The ground truth is the
fleet's: a reserve violation is a drone in the air below its return energy or with an empty
pack; a pack below zero is a fall.
"""
from __future__ import annotations

import numpy as np
import pytest

from ground.fly import fly_mission
from ground.harness import mission_epoch
from ground.planner_runtime import PlannerRuntime
from ground.replay import replay
from ground.report import mission_steps, reserve_violations
from mission import presets
from onboard.loop import AgentConfig
from onboard.reserve import ReserveEstimator, ratio_bound_exact
from support.simflight import SimFlight


#: K = 26 flies in 15-80 s on the manual clock: the slow tier
GRID8 = pytest.param("grid-8-tight", marks=pytest.mark.slow)


def _fly(preset: str, drain: float, reserve: str = "adaptive", seed: int = 0) -> dict:
    s = presets.get(preset)
    cfg = AgentConfig(start_at=mission_epoch(s))
    cfg.reserve = reserve
    flight = SimFlight([PlannerRuntime(s, (k,)) for k in range(s.n_drones)], config=cfg, seed=seed,
                       faults=None if drain == 1.0 else f"drain={drain}", links="vehicle")
    summaries, truth, _ = flight.run(sim_s=mission_epoch(s) + s.max_steps * s.step_seconds + 300)
    steps = mission_steps(truth, mission_epoch(s), s.step_seconds)
    return {"violations": reserve_violations(truth), "below_zero": sum(d["battery_units"] < 0 for d in truth["drones"]),
            "home": sum(bool(d["at_home"]) for d in truth["drones"]), "n": s.n_drones,
            "tasks_done": truth["tasks_done"], "steps": None if steps is None else round(steps, 2),
            "reasons": [sm["reason"] for sm in summaries], "summaries": summaries}


@pytest.mark.parametrize("preset", ["paper-fixed-tight", GRID8])
@pytest.mark.parametrize("drain", [1.3, 1.6, 2.0])
def test_a_drained_fleet_comes_home_and_says_what_it_left(preset, drain):
    r = _fly(preset, drain)
    assert r["violations"] == 0 and r["below_zero"] == 0, r
    assert r["home"] == r["n"], r["reasons"]
    s = presets.get(preset)
    if r["tasks_done"] < s.n_tasks:  # the pack could not do it all: drones park with work left and say so
        assert any("task units left" in why for why in r["reasons"]), r["reasons"]
    for sm in r["summaries"]:
        assert sm["reserve"]["drain_ratio"] > 1.25, sm["reserve"]  # above the prior: it saw the pack drain fast
        if sm["steps_decided"] >= 5:  # past the prior's two hover steps: the data's bound covers the drain
            assert sm["reserve"]["drain_ratio"] >= drain, sm["reserve"]


def test_the_nominal_shield_lets_a_drained_pack_fall():
    """The harness can see a fall: the shield that trusts the model loses drones at 2.0x."""
    r = _fly("paper-fixed-tight", 2.0, reserve="nominal")
    assert r["below_zero"] > 0 and r["violations"] > 0, r


@pytest.mark.parametrize("preset", ["paper-fixed-tight", GRID8])
def test_with_an_exact_model_the_mission_is_the_nominal_one(preset):
    a, n = _fly(preset, 1.0), _fly(preset, 1.0, reserve="nominal")
    assert a["tasks_done"] == n["tasks_done"] == presets.get(preset).n_tasks
    assert a["steps"] == n["steps"] and a["violations"] == n["violations"] == 0
    for sm in a["summaries"]:
        assert 1.0 <= sm["reserve"]["drain_ratio"] < 1.1, sm["reserve"]


def test_replay_rebuilds_every_decision_of_a_drained_flight(tmp_path, low_battery_bundle):
    """The learned ratio comes from logged data only, so a replay vetoes exactly as the flight did."""
    r = fly_mission(low_battery_bundle, max_steps=40, faults="drain=1.3", seed=1, log_dir=tmp_path, simulated=True)
    assert r["reserve_violations"] == 0
    for k in range(2):
        rep = replay(tmp_path / f"drone{k}.tlog", low_battery_bundle)
        assert rep["decisions"] >= 3 and rep["agree"] == rep["decisions"], rep["first_divergence"]


def test_the_bound_is_prudent_before_data_and_never_below_one():
    s = presets.get("paper-fixed")
    est = ReserveEstimator(s)
    assert est.ratio > 1.0  # the prior, before the first decision
    used = np.array([0.0, 5.0, 50.0, 500.0])
    r = ratio_bound_exact(s, used)
    assert np.all(r >= 1.0) and np.all(np.diff(r) < 0) and r[-1] < 1.01
