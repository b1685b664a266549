"""One companion per drone (docs/reliability.md, "One companion per drone"): a companion
that hears another component 191 on its system id, or whose vehicle acknowledges commands
it did not send, refuses to command the vehicle, says why and ends non-zero; two that
start at once both refuse, and the vehicle never takes off or is handed to its own RTL."""
from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as M

from mission import presets
from onboard.clock import SimClock
from onboard.link import Link
from onboard.log import DecisionLog
from onboard.loop import Agent, AgentConfig
from onboard.one_brain import OneBrain
from onboard.runtime import load_bundle
from support.radio import FakeRadio, pump
from support.simflight import SimFlight, drain, memory_link

ARM = M.MAV_CMD_COMPONENT_ARM_DISARM


# ------------------------------------------------------------------ the evidence, one by one
def test_an_ack_for_a_command_never_sent_is_a_second_brain():
    ob = OneBrain(1)
    ob.ack(ARM, M.MAV_RESULT_ACCEPTED, target_system=1, target_component=191, now=3.0)
    assert ob.conflict and "COMPONENT_ARM_DISARM" in ob.conflict and ob.evidence["foreign_ack"] == 1


def test_acks_that_answer_our_own_copies_are_not():
    ob = OneBrain(1)
    for i in range(3):  # three copies sent (retries on a lossy link)
        ob.sent(ARM, now=1.0 + 0.2 * i)
    for i in range(5):  # answered, some twice (a link that duplicates commands on the way up)
        ob.ack(ARM, M.MAV_RESULT_ACCEPTED, target_system=1, target_component=191, now=1.5 + 0.2 * i)
    ob.ack(ARM, M.MAV_RESULT_IN_PROGRESS, target_system=1, target_component=191, now=40.0)  # not final
    ob.ack(ARM, M.MAV_RESULT_ACCEPTED, target_system=255, target_component=190, now=40.0)  # a ground station's
    assert ob.conflict is None
    ob.ack(ARM, M.MAV_RESULT_ACCEPTED, target_system=1, target_component=191, now=40.0)  # ours, but never sent lately
    assert ob.conflict is not None


def test_only_pings_with_our_nonce_are_ours():
    ob = OneBrain(1, nonce=0xABCD)
    t, seq = ob.next_ping()
    assert t >> 32 == 0xABCD and seq == 1
    ob.ping(t, 1, 191)
    ob.ping(t, 1, 191)  # duplicated
    ob.ping((0x1234 << 32) | 1, 2, 191)  # another drone's companion: not addressed to us
    assert ob.conflict is None
    ob.ping((0x1234 << 32) | 1, 1, 191)
    assert ob.conflict and ob.evidence == {"foreign_ping": 1}


def test_the_link_reports_another_component_191_on_its_system_id():
    link = Link(0, 2, "udpin:127.0.0.1:0", clock=SimClock(1.0))
    radio = FakeRadio(link.address, 2)
    try:
        radio.vehicle(1, 1.0, 0, 0, 10, hj=0)
        radio.raw(M.MAVLink_heartbeat_message(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                              M.MAV_STATE_ACTIVE, 3).pack(M.MAVLink(None, 2, 191)))
        pump(link)
        assert link.one_brain.conflict is None  # drone 1's companion is not ours
        radio.raw(M.MAVLink_heartbeat_message(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                              M.MAV_STATE_ACTIVE, 3).pack(M.MAVLink(None, 1, 191)))
        pump(link)
        assert link.one_brain.conflict and "component 191" in link.one_brain.conflict
    finally:
        radio.close()
        link.close()


# ------------------------------------------------------------------ whole flights
@pytest.fixture(scope="module")
def rts(untrained_bundle):
    path = untrained_bundle("tiny", seed=3).path
    return [load_bundle(path, drone=k) for k in range(2)], path


def _second_brain(flight: SimFlight, rt, log_path, config: AgentConfig) -> tuple[Agent, Link]:
    """Another `modn onboard` for drone 0 on the same fleet network."""
    s = rt.scenario
    link = memory_link(flight.net, flight.clock, 0, s.n_drones, 1.0)
    flight.fleet.outs.append(link.address)
    return Agent(rt, 0, link, DecisionLog(str(log_path)), config), link


def _tick(agent: Agent, link: Link):
    drain(link)
    if not agent.finished:
        agent.tick()


def test_two_companions_started_at_once_both_refuse_and_the_vehicle_stays_on_the_ground(tmp_path, rts):
    runtimes, _ = rts
    cfg = AgentConfig(max_steps=6)
    flight = SimFlight(runtimes, log_dir=tmp_path, config=cfg)
    twin, link = _second_brain(flight, runtimes[0], tmp_path / "twin.jsonl", cfg)
    flight.hooks.append(lambda f: _tick(twin, link))
    try:
        flight.run_until(lambda: flight.agents[0].finished and twin.finished, 60.0)
        first, second = flight.agents[0].summary(), twin.summary()
        for sm in (first, second):
            assert sm["phase"] == "aborted" and not sm["ok"], sm
            assert "refusing to command drone 0" in sm["reason"] and sm["one_brain"]["conflict"]
        assert not flight.fleet.vehicles[0].armed and flight.fleet.vehicles[0].landed  # never took off
        assert flight.agents[1].phase.value != "aborted"  # drone 1's companion is alone and flies on
    finally:
        flight.close()
        link.close()


def test_a_second_companion_joining_in_flight_makes_both_refuse_and_the_vehicle_returns(tmp_path, rts):
    runtimes, _ = rts
    cfg = AgentConfig(max_steps=40)
    flight = SimFlight(runtimes, log_dir=tmp_path, config=cfg)
    try:
        assert flight.run_until(lambda: flight.agents[0].phase.value == "mission", 120.0)
        twin, link = _second_brain(flight, runtimes[0], tmp_path / "twin.jsonl", cfg)
        flight.hooks.append(lambda f: _tick(twin, link))
        assert flight.run_until(lambda: flight.agents[0].finished and twin.finished, 60.0)
        for sm in (flight.agents[0].summary(), twin.summary()):
            assert sm["phase"] == "aborted" and "refusing to command drone 0" in sm["reason"], sm
        v = flight.fleet.vehicles[0]
        assert flight.run_until(lambda: v.landed, 200.0)  # its own RTL brought it home
        assert v.mode.name in ("RTL", "LAND") or not v.armed
    finally:
        flight.close()


def test_the_fleet_report_shows_the_refusal(tmp_path, rts):
    from ground.report import mission_report

    runtimes, _ = rts
    cfg = AgentConfig(max_steps=6)
    flight = SimFlight(runtimes, log_dir=tmp_path, config=cfg)
    twin, link = _second_brain(flight, runtimes[0], tmp_path / "twin.jsonl", cfg)
    flight.hooks.append(lambda f: _tick(twin, link))
    summaries, truth, _ = flight.run(sim_s=120.0)
    link.close()
    s = runtimes[0].scenario
    sim = {"completed": False, "steps": None}
    report = mission_report(s, truth, summaries, sim, 0.0, 1.0, None, 1.0, tmp_path, 4.0,
                            [0 if sm["ok"] else 1 for sm in summaries])
    assert report["onboard"][0]["exit_code"] == 1 and "another companion" in report["onboard"][0]["reason"]
    assert not report["ok"]


def test_without_forwarded_heartbeats_the_vehicles_acks_give_the_second_brain_away(tmp_path, rts):
    """A router that does not forward heartbeats: the joiner still hears the vehicle answer
    pings it never sent (mid-mission, when only unacknowledged position targets flow)."""
    runtimes, _ = rts
    cfg = AgentConfig(max_steps=40)
    flight = SimFlight(runtimes, log_dir=tmp_path, config=cfg)
    flight.fleet._forward = lambda raw, source: None
    try:
        assert flight.run_until(lambda: flight.agents[0].phase.value == "mission", 120.0)
        twin, link = _second_brain(flight, runtimes[0], tmp_path / "twin.jsonl", cfg)
        flight.hooks.append(lambda f: _tick(twin, link))
        assert flight.run_until(lambda: twin.finished, 60.0)
        sm = twin.summary()
        assert sm["phase"] == "aborted" and "companion_heard" not in sm["one_brain"]["evidence"], sm
        assert flight.run_until(lambda: flight.agents[0].finished, 30.0)
        assert "refusing to command drone 0" in flight.agents[0].reason
    finally:
        flight.close()


# ------------------------------------------------------------------ as processes: the example
def test_two_modn_onboard_processes_for_one_drone_both_refuse_and_exit_non_zero(rts, tmp_path):
    """Two `modn onboard --drone 0` against a `modn sitl` fleet on loopback: neither flies."""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    _, bundle = rts
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}

    def start(*args):
        return subprocess.Popen([sys.executable, "-m", "modn", *args], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, env=env)

    from wire.address import free_udp_port

    ports = [free_udp_port(), free_udp_port()]
    # the fleet first (on a loaded machine its start-up must not eat the companions' connect timeout)
    fleet = start("sitl", "--scenario", "tiny", "--seed", "3", "--speed", "2", "--duration", "300",
                  "--report", str(tmp_path / "truth.json"), *[a for port in ports for a in ("--out", f"udp:127.0.0.1:{port}")])
    agents = []
    try:
        assert json.loads(fleet.stdout.readline())["event"] == "started"
        agents = [start("onboard", "--bundle", str(bundle), "--drone", "0", "--connect", f"udpin:127.0.0.1:{port}",
                        "--speed", "2", "--timeout", "90") for port in ports]
        results = [p.communicate(timeout=120) for p in agents]
        for p, (out, err) in zip(agents, results):
            summary = json.loads(out.strip().splitlines()[-1])["summary"]
            assert p.returncode == 1 and summary["phase"] == "aborted", (summary, err[-500:])
            assert "refusing to command drone 0" in err and "refusing to command drone 0" in summary["reason"], summary
        # (the processes start seconds apart on a loaded machine: the first may already be in the air,
        # then both refuse and the vehicle flies its own RTL, as in the in-flight test above)
    finally:
        for p in agents + [fleet]:
            if p.poll() is None:
                p.terminate()
                try:
                    p.communicate(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
