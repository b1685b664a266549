"""The decision loop against the real simulated fleet (sitl_bridge.Fleet) over loopback UDP:
take-off, one logged decision per step, return and landing; the failsafes (non-finite
Q-values, a link blackout, a mission that does not fit the bundle); garbage on the link."""
from __future__ import annotations

import json
import random
import threading
import time

import numpy as np
import pytest

from mission import presets, sample_missions
from onboard.clock import SimClock
from onboard.link import Link
from onboard.log import DecisionLog
from onboard.loop import Agent, AgentConfig
from onboard.runtime import load_bundle
from sitl_bridge.fleet import Fleet
from support.radio import FakeRadio

# real-time MAVLink over loopback on a shared 2-core machine: a starved thread can miss a
# timing bound now and then; a failure that repeats three times is a real one
pytestmark = pytest.mark.flaky(reruns=2)

SPEED = 20.0


@pytest.fixture(scope="module")
def tiny_bundle(tmp_path_factory):
    from export.bundle_writer import export_untrained

    out = tmp_path_factory.mktemp("bundles") / "tiny"
    export_untrained(presets.get("tiny"), out, seed=3)
    return out


def fly(tmp_path, runtimes, fleet_scenario=None, faults=None, cfg=None, noise=None, wall_s=40.0):
    """K agents (threads) and a fleet; returns (summaries, fleet report, log records per drone)."""
    s = runtimes[0].scenario
    fs = fleet_scenario or s
    links = [Link(k, s.n_drones, "udpin:127.0.0.1:0", clock=SimClock(SPEED)) for k in range(s.n_drones)]
    logs = [DecisionLog(str(tmp_path / f"drone{k}.jsonl")) for k in range(s.n_drones)]
    agents = [Agent(rt, k, links[k], logs[k], cfg or AgentConfig(max_steps=6)) for k, rt in enumerate(runtimes)]
    summaries = [None] * len(agents)

    def go(k):
        summaries[k] = agents[k].run(wall_timeout_s=wall_s)

    threads = [threading.Thread(target=go, args=(k,), daemon=True) for k in range(len(agents))]
    fleet = Fleet(fs, sample_missions(fs, 1, 0), speed=SPEED, outs=[l.address for l in links], faults=faults)
    fleet.start()
    for t in threads:
        t.start()
    stop_noise = threading.Event()
    if noise is not None:
        nt = threading.Thread(target=noise, args=([l.address for l in links], stop_noise), daemon=True)
        nt.start()
    try:
        for t in threads:
            t.join(wall_s + 5)
        end = time.monotonic() + 3  # the agents saw the touch-down; give the fleet a moment to record it
        while time.monotonic() < end and not all(v.landed for v in fleet.vehicles):
            time.sleep(0.02)
    finally:
        stop_noise.set()
        truth = fleet.stop()
        for l, g in zip(links, logs):
            l.close()
            g.close()
    records = [[json.loads(line) for line in open(tmp_path / f"drone{k}.jsonl")] for k in range(len(agents))]
    return summaries, truth, records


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


def test_a_reach_features_bundle_decides_on_the_reach_segment_in_flight(tmp_path):
    """The onboard loop encodes the optional reach segment from telemetry exactly as the
    trainer's environment does: every logged decision's Q-values are the bundle's Q-values
    of mission.encoder's observation of the logged state and the mission's task cells."""
    from export.bundle_writer import export_untrained
    from mission.encoder import encode

    s = presets.get("tiny").replace(reach_features=True, name="tiny-reach")
    export_untrained(s, tmp_path / "bundle", seed=3)
    rts = [load_bundle(tmp_path / "bundle", drone=k) for k in range(2)]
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
    summaries, truth, records = fly(tmp_path, rts, faults="blackout=30-40", cfg=AgentConfig(max_steps=40), wall_s=60)
    for recs, sm in zip(records, summaries):
        fs = [r for r in recs if r.get("phase") == "failsafe"]
        assert fs and "heartbeat" in fs[0]["reason"]
        assert sm["ok"]
    assert truth["all_home"] and not truth["violation_counts"].get("below_return_reserve")
    assert all(d["landed"] for d in truth["drones"])


def test_a_mission_that_does_not_fit_the_bundle_never_takes_off(tmp_path, tiny_bundle):
    rts = [load_bundle(tiny_bundle, drone=k) for k in range(2)]
    other = presets.get("tiny").replace(n_tasks=3, task_cells=(0, 6, 1))
    summaries, truth, _ = fly(tmp_path, rts, fleet_scenario=other, wall_s=10)
    for sm in summaries:
        assert sm["phase"] == "aborted" and "bundle mismatch" in sm["reason"]
    assert not any(d["armed"] for d in truth["drones"]) and all(d["landed"] for d in truth["drones"])


def garbage(addresses, stop):
    """Random bytes and mutated copies of real frames, sprayed at every companion."""
    rng = random.Random(5)
    radio = FakeRadio(addresses[0], 2)
    from pymavlink.dialects.v20 import common as M
    templates = [radio.frame(1, M.MAVLink_local_position_ned_message(1, 0.0, -40.0, -10.0, 0, 0, 0)),
                 radio.frame(2, M.MAVLink_named_value_int_message(1, b"T0_REM", 0)),
                 radio.frame(1, M.MAVLink_heartbeat_message(2, 3, 0x81, 6, 4, 3))]
    try:
        while not stop.is_set():
            for addr in addresses:
                if rng.random() < 0.5:
                    data = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 60)))
                else:
                    data = bytearray(rng.choice(templates))
                    data[rng.randrange(len(data))] ^= rng.randint(1, 255)
                radio.sock.sendto(bytes(data), addr)
            time.sleep(0.001)
    finally:
        radio.close()


def test_garbage_on_the_link_changes_nothing(tmp_path, tiny_bundle):
    rts = [load_bundle(tiny_bundle, drone=k) for k in range(2)]
    summaries, truth, records = fly(tmp_path, rts, noise=garbage)
    for sm in summaries:
        assert sm["ok"] and not sm["counts"].get("exceptions")
        assert sm["link"]["bad_crc"] + sm["link"]["garbage_bytes"] > 100
    assert truth["all_home"] and not truth["violation_counts"]
    # the garbage came from a stranger's address: the companion kept talking to its vehicle only
    assert all(len([r for r in recs if "step" in r]) == 6 for recs in records)
