"""`modn fly`: the fleet and K onboard agents.

The flights that test what the agents decide run in one process on one manual clock
(``fly_mission(..., simulated=True)``, ground/simflight.py): deterministic, no reruns.
Real time over loopback with agent *processes* (what `modn fly` runs) is smoke-tested
through the CLI: it flies, signs, reports, and fails cleanly on bad input.

Fast: a random-weight bundle with a small battery — the shield (and the vehicles' own
failsafes) bring every drone home with no reserve violation; bad input fails cleanly.
Slow: a bundle trained on paper-fixed completes the mission with everyone home, with 20 %
packet loss on every link, and a 10 s blackout makes the drones hold, then return.
"""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from ground.fly import fly_mission


def test_random_weights_the_shield_brings_everyone_home(tmp_path, low_battery_unguarded):
    # the default margin holds a landing's energy, so the shield binds before the autopilot's battery failsafe
    r = fly_mission(low_battery_unguarded, max_steps=30, log_dir=tmp_path, simulated=True)
    assert r["drones_home"] == r["n_drones"] == 2
    assert r["reserve_violations"] == 0 and not r["fleet"]["violations"]
    assert all(e > 0 for e in r["energy_left"])
    assert sum(o["vetoes"] for o in r["onboard"]) > 0  # the shield really had work to do
    assert r["simulation"]["reserve_violations"] == 0
    lines = [json.loads(x) for x in open(tmp_path / "drone0.jsonl")]
    lines += [json.loads(x) for x in open(tmp_path / "drone1.jsonl")]
    assert any(x.get("reason") == "shield: return reserve" for x in lines)


def test_random_weights_with_the_loop_guard_the_planner_finishes_and_the_shield_still_holds(tmp_path, low_battery_bundle):
    """The bundle's loop guard hands the stalled random networks to the planner in flight, as the
    simulation of the same mission does; the shield filters the planner too: home, no violation."""
    r = fly_mission(low_battery_bundle, max_steps=30, log_dir=tmp_path, simulated=True)
    assert r["drones_home"] == r["n_drones"] == 2 and r["reserve_violations"] == 0 and not r["fleet"]["violations"]
    handed = [o["loop_guard_step"] for o in r["onboard"]]
    assert all(step is not None for step in handed) and r["simulation"]["loop_guard_step"] is not None
    assert r["tasks_done"] == r["simulation"]["tasks_done"], r


def test_a_simulated_flight_is_the_same_every_time(tmp_path, low_battery_bundle):
    """One manual clock for fleet and agents: the same mission, faults and seed give the same report."""
    runs = [fly_mission(low_battery_bundle, max_steps=12, faults="drop=10", seed=2, log_dir=tmp_path / f"r{i}",
                        simulated=True) for i in range(2)]
    for r in runs:
        r.pop("wall_s")
        r.pop("logs")
    assert runs[0] == runs[1]
    assert runs[0]["clock"] == "manual" and sum(o["steps_decided"] for o in runs[0]["onboard"]) > 0


def test_cli_errors_are_clean(tmp_path, low_battery_bundle):
    def modn(*args):
        return subprocess.run([sys.executable, "-m", "modn", "fly", *args], capture_output=True, text=True, timeout=60)

    p = modn("--bundle", str(tmp_path / "missing"))
    assert p.returncode == 2 and "bundle" in p.stderr
    p = modn("--bundle", str(low_battery_bundle), "--faults", "drop=250")
    assert p.returncode == 2 and "drop" in p.stderr
    p = modn("--bundle", str(low_battery_bundle), "--scenario", "paper-fixed")
    assert p.returncode == 2 and "scenario" in p.stderr
    (tmp_path / "m.json").write_text("{not json")
    p = modn("--bundle", str(low_battery_bundle), "--mission", str(tmp_path / "m.json"))
    assert p.returncode == 2 and "mission file" in p.stderr


@pytest.mark.slow
def test_trained_policy_completes_everyone_home(tmp_path, trained_bundle):
    p = subprocess.run([sys.executable, "-m", "modn", "fly", "--bundle", str(trained_bundle), "--scenario", "paper-fixed",
                        "--logs", str(tmp_path), "--json"], capture_output=True, text=True, timeout=300)
    r = json.loads(p.stdout)
    assert p.returncode == 0, r
    assert r["completed"] and r["drones_home"] == 4 and r["reserve_violations"] == 0
    assert r["simulation"]["completed"] and r["steps_match"], (r["steps"], r["simulation"]["steps"])


@pytest.mark.slow
def test_twenty_percent_packet_loss_still_completes(tmp_path, trained_bundle):
    r = fly_mission(trained_bundle, faults="drop=20", log_dir=tmp_path, simulated=True)
    assert r["completed"] and r["drones_home"] == 4 and r["reserve_violations"] == 0, r
    assert sum(l["down"]["dropped"] + l["up"]["dropped"] for l in r["fleet"]["links"].values()) > 100


@pytest.mark.slow
def test_ten_second_blackout_holds_then_returns(tmp_path, trained_bundle):
    # the mission clock starts at ~14.1 s; the blackout covers the middle of the mission
    r = fly_mission(trained_bundle, faults="blackout=26-36", log_dir=tmp_path, simulated=True)
    assert r["drones_home"] == 4 and r["reserve_violations"] == 0, r
    for k in range(4):
        phases = [x for x in map(json.loads, open(tmp_path / f"drone{k}.jsonl")) if "phase" in x]
        names = [x["phase"] for x in phases]
        assert "failsafe" in names and names[-2:] == ["return", "done"], names
        assert "heartbeat" in next(x for x in phases if x["phase"] == "failsafe")["reason"]


@pytest.mark.slow
def test_cli_smoke_json(tmp_path, low_battery_bundle):
    p = subprocess.run([sys.executable, "-m", "modn", "fly", "--bundle", str(low_battery_bundle), "--max-steps", "3",
                        "--speed", "20", "--sign", "--logs", str(tmp_path), "--json"], capture_output=True, text=True, timeout=120)
    r = json.loads(p.stdout)
    assert p.returncode == (0 if r["ok"] else 1)
    assert r["drones_home"] == 2 and r["reserve_violations"] == 0 and r["simulation"]["steps"] == 3
    assert all(o["steps_decided"] == 3 and o["bad_frames"] == 0 for o in r["onboard"])
    assert all(v["good"] > 0 and v["bad_signature"] == 0 for v in r["fleet"]["signing"].values())
    assert not (tmp_path / "signing.key").exists()  # the key lived only as long as the flight
