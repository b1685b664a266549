"""The decision loop against the real simulated fleet (sitl_bridge.Fleet), both in this
process on one manual clock (tests/support/simflight.py): take-off, one logged decision per
step, return and landing; the failsafes (non-finite Q-values, a link blackout, a mission
that does not fit the bundle); garbage on the link. Deterministic: no thread races the wall
clock, so the same flight gives the same decisions every time."""
from __future__ import annotations

import random

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from mission import Action, presets, sample_missions
from mission.loopguard import stall_limit
from onboard.loop import AgentConfig
from onboard.runtime import load_bundle
from support.simflight import SimFlight


@pytest.fixture(scope="module")
def tiny_bundle(untrained_bundle):
    return untrained_bundle("tiny", seed=3).path


def fly(tmp_path, runtimes, fleet_scenario=None, faults=None, cfg=None, noise=None, sim_s=300.0):
    """K agents and a fleet on one manual clock; returns (summaries, fleet report, log records per drone)."""
    flight = SimFlight(runtimes, log_dir=tmp_path, config=cfg or AgentConfig(max_steps=6),
                       fleet_scenario=fleet_scenario, faults=faults)
    if noise is not None:
        flight.hooks.append(noise)
    return flight.run(sim_s=sim_s)


def test_flies_takes_off_decides_each_step_and_lands_home(tmp_path, tiny_bundle):
    rts = [load_bundle(tiny_bundle, drone=k) for k in range(2)]
    summaries, truth, records = fly(tmp_path, rts)
    assert all(sm["ok"] and sm["phase"] == "done" for sm in summaries), summaries
    assert truth["all_home"] and truth["violation_counts"].get("below_return_reserve", 0) == 0
    for k, recs in enumerate(records):
        steps = [r for r in recs if "step" in r]
        assert [r["step"] for r in steps] == list(range(6))  # once per time step, none skipped
        for r in steps:
            assert {"t", "state", "q", "chosen", "executed", "reason"} <= set(r)
            assert r["state"]["pos"] and r["state"]["battery"] and r["state"]["remaining"]
            if r["reason"] == "policy":
                assert r["chosen"] == r["executed"] == int(np.argmax(r["q"]))
        assert "summary" in recs[-1]
        assert any(r.get("phase") == "return" and "step cap" in r["reason"] for r in recs)


def test_a_reach_features_bundle_decides_on_the_reach_segment_in_flight(tmp_path, untrained_bundle):
    """The onboard loop encodes the optional reach segment from telemetry exactly as the
    trainer's environment does: every logged decision's Q-values are the bundle's Q-values
    of mission.encoder's observation of the logged state and the mission's task cells."""
    from mission.encoder import encode

    made = untrained_bundle("tiny", seed=3, reach_features=True, name="tiny-reach")
    s = made.scenario
    rts = [load_bundle(made.path, drone=k) for k in range(2)]
    summaries, truth, records = fly(tmp_path, rts)
    assert all(sm["ok"] for sm in summaries), summaries
    tasks = sample_missions(s, 1, 0).task_xy[0]
    decided = 0
    for k, recs in enumerate(records):
        for r in recs:
            if r.get("reason") in ("policy", "clipped") and r.get("q") is not None:
                st = r["state"]
                obs = encode(s, tasks, np.array(st["pos"]), np.array(st["last_action"]), np.array(st["remaining"]),
                             np.array(st["battery"]))
                np.testing.assert_allclose(rts[k].q(obs), r["q"], atol=1e-4)
                decided += 1
    assert decided >= 4


class NaNRuntime:
    """A policy whose network breaks mid-flight (as a corrupt weight or a bit flip would)."""

    def __init__(self, rt, after: int):
        self.rt, self.scenario, self.calls, self.after = rt, rt.scenario, 0, after

    def q(self, obs):
        self.calls += 1
        q = self.rt.q(obs)
        return q * np.nan if self.calls > self.after else q


class RaisingRuntime(NaNRuntime):
    """A policy whose code fails mid-flight."""

    def q(self, obs):
        self.calls += 1
        if self.calls > self.after:
            raise RuntimeError("simulated fault in the policy runtime")
        return self.rt.q(obs)


def test_non_finite_q_values_or_an_exception_hold_then_return(tmp_path, tiny_bundle):
    rts = [NaNRuntime(load_bundle(tiny_bundle, drone=0), after=2), RaisingRuntime(load_bundle(tiny_bundle, drone=1), after=3)]
    summaries, truth, records = fly(tmp_path, rts, cfg=AgentConfig(max_steps=8))
    for recs, sm, why in zip(records, summaries, ("non-finite", "simulated fault")):
        phases = [r.get("phase") for r in recs if "phase" in r]
        assert phases[-3:] == ["failsafe", "return", "done"]
        assert why in next(r for r in recs if r.get("phase") == "failsafe")["reason"]
        assert sm["ok"] and sm["counts"]["failsafes"] == 1
    assert summaries[1]["counts"]["exceptions"] == 1 and any("traceback" in r for r in records[1])
    assert truth["all_home"] and not truth["violation_counts"]


def test_link_blackout_holds_then_returns_none_lost(tmp_path, tiny_bundle):
    rts = [load_bundle(tiny_bundle, drone=k) for k in range(2)]
    # the mission clock starts on the first step boundary after take-off (~8.5 s); a 10 s blackout from 30 s
    summaries, truth, records = fly(tmp_path, rts, faults="blackout=30-40", cfg=AgentConfig(max_steps=40))
    for recs, sm in zip(records, summaries):
        fs = [r for r in recs if r.get("phase") == "failsafe"]
        assert fs and "heartbeat" in fs[0]["reason"]
        assert sm["ok"]
    assert truth["all_home"] and not truth["violation_counts"].get("below_return_reserve")
    assert all(d["landed"] for d in truth["drones"])


def test_a_mission_that_does_not_fit_the_bundle_never_takes_off(tmp_path, tiny_bundle):
    rts = [load_bundle(tiny_bundle, drone=k) for k in range(2)]
    other = presets.get("tiny").replace(n_tasks=3, task_cells=(0, 6, 1))
    summaries, truth, _ = fly(tmp_path, rts, fleet_scenario=other, sim_s=60)
    for sm in summaries:
        assert sm["phase"] == "aborted" and "bundle mismatch" in sm["reason"]
    assert not any(d["armed"] for d in truth["drones"]) and all(d["landed"] for d in truth["drones"])


class Garbage:
    """Random bytes and mutated copies of real frames, sent to every companion once per step
    from a stranger's address (seeded: the same noise every run)."""

    def __init__(self, seed: int = 5):
        self.rng = random.Random(seed)
        mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
        two = M.MAVLink(None, srcSystem=2, srcComponent=1)
        self.templates = [bytes(M.MAVLink_local_position_ned_message(1, 0.0, -40.0, -10.0, 0, 0, 0).pack(mav)),
                          bytes(M.MAVLink_named_value_int_message(1, b"T0_REM", 0).pack(two)),
                          bytes(M.MAVLink_heartbeat_message(2, 3, 0x81, 6, 4, 3).pack(mav))]

    def __call__(self, flight) -> None:
        rng = self.rng
        for link in flight.links:
            if rng.random() < 0.5:
                data = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 60)))
            else:
                data = bytearray(rng.choice(self.templates))
                data[rng.randrange(len(data))] ^= rng.randint(1, 255)
            flight.net.inject(bytes(data), link.address)


def test_garbage_on_the_link_changes_nothing(tmp_path, tiny_bundle):
    rts = [load_bundle(tiny_bundle, drone=k) for k in range(2)]
    summaries, truth, records = fly(tmp_path, rts, noise=Garbage())
    for sm in summaries:
        assert sm["ok"] and not sm["counts"].get("exceptions")
        assert sm["link"]["bad_crc"] + sm["link"]["garbage_bytes"] > 100
    assert truth["all_home"] and not truth["violation_counts"]
    # the garbage came from a stranger's address: the companion kept talking to its vehicle only
    assert all(len([r for r in recs if "step" in r]) == 6 for recs in records)


def _decisions(records):
    """What a flight decided, without the measured latency (the only wall-clock value logged)."""
    return [[{k: v for k, v in r.items() if k != "latency_ms"} for r in recs if "step" in r] for recs in records]


def test_the_same_flight_twice_decides_the_same(tmp_path, tiny_bundle):
    """One manual clock drives fleet and agents: with faults drawn from the same seed, two
    flights log the same decisions, phases and times, step for step."""
    runs = []
    for i in range(2):
        out = tmp_path / f"run{i}"
        out.mkdir()
        rts = [load_bundle(tiny_bundle, drone=k) for k in range(2)]
        summaries, truth, records = fly(out, rts, faults="drop=10;dup=10", cfg=AgentConfig(max_steps=10))
        runs.append((_decisions(records), [[r for r in recs if "phase" in r] for recs in records],
                     [d["energy_used_j"] for d in truth["drones"]], truth["sim_time_s"]))
    assert runs[0] == runs[1]
    assert [len(d) for d in runs[0][0]] == [10, 10], runs[0][1]


class HoverRuntime(NaNRuntime):
    """A network that hovers for ever -- the loop a greedy fleet can fall into -- with the loop guard
    of its bundle (``stall_limit``; None: a bundle exported without one)."""

    def __init__(self, rt, stall_limit):
        super().__init__(rt, after=0)
        self.stall_limit = stall_limit

    def q(self, obs):
        return np.eye(10)[int(Action.HOVER)]


def test_the_loop_guard_hands_a_stalled_mission_to_the_planner_in_flight(tmp_path, tiny_bundle):
    """Two companions whose networks only hover: with the guard their bundle records, each hands
    its own drone to the planner after stall_limit idle decisions, and the planner finishes every
    task; without it the same flight hovers to the step cap with every task left."""
    limit = stall_limit(load_bundle(tiny_bundle).scenario)
    guarded = [HoverRuntime(load_bundle(tiny_bundle, drone=k), limit) for k in range(2)]
    (tmp_path / "guarded").mkdir(), (tmp_path / "alone").mkdir()
    summaries, truth, records = fly(tmp_path / "guarded", guarded, cfg=AgentConfig(max_steps=40))
    assert truth["tasks_done"] == 2 and truth["all_home"] and not truth["violation_counts"], truth
    for sm, recs in zip(summaries, records):
        assert sm["ok"] and sm["counts"]["loop_guard_step"] == limit + 1, sm["counts"]
        steps = [r for r in recs if "step" in r]
        assert all(r["executed"] == int(Action.HOVER) for r in steps[:limit + 1])
        assert all(r["reason"].startswith("loop guard") and r["q"] is None for r in steps[limit + 1:])
        assert any(r.get("phase") == "return" and r["reason"] == "all tasks done" for r in recs)

    alone = [HoverRuntime(load_bundle(tiny_bundle, drone=k), None) for k in range(2)]
    summaries, truth, _ = fly(tmp_path / "alone", alone, cfg=AgentConfig(max_steps=40))
    assert truth["tasks_done"] == 0 and all("loop_guard_step" not in sm["counts"] for sm in summaries)


def test_a_bundle_records_its_loop_guard_and_a_bad_one_is_refused(tmp_path, tiny_bundle):
    import json
    import shutil

    from onboard.bundle import BundleError

    rt = load_bundle(tiny_bundle)
    assert rt.stall_limit == stall_limit(rt.scenario) == 5
    for bad in ({"stall_limit": 0}, {"stall_limit": "5"}, {"stall_limit": True}, [], {"stall_limit": 10 ** 9}):
        copy = tmp_path / f"b{len(list(tmp_path.iterdir()))}"
        shutil.copytree(tiny_bundle, copy)
        m = json.loads((copy / "manifest.json").read_text())
        m["loop_guard"] = bad
        (copy / "manifest.json").write_text(json.dumps(m))
        with pytest.raises(BundleError, match="loop_guard"):
            load_bundle(copy)
