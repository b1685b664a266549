"""A step's command leaves before the frames that only keep the links alive (onboard/loop.py,
``Agent.tick``): the one-brain probe, the heartbeat and the fleet publication wait until the
position target is out, and still go out in the same tick; the own vehicle's task units are
credited to the board before the decision reads it. Real sockets, signed and not."""
from __future__ import annotations

import hashlib
import socket
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from mission.geo import cell_to_ned
from onboard.clock import SimClock
from onboard.fleetlink import FleetLink
from onboard.link import Link
from onboard.loop import Agent, AgentConfig, Phase
from onboard.runtime import load_bundle
from wire.framing import FrameReader
from wire.signing import sign_outgoing


def _own(s, mav, t_s, cell, hj) -> bytes:
    ms = int(t_s * 1000)
    north, east = cell_to_ned(s, cell[0], cell[1])
    out = []
    for m in (M.MAVLink_heartbeat_message(2, 3, 0x81 | 0x08, 4, 4, 3), M.MAVLink_system_time_message(0, ms),
              M.MAVLink_local_position_ned_message(ms, float(north), float(east), -s.altitude_m, 0, 0, 0),
              M.MAVLink_battery_status_message(0, 0, 0, 0, [65535] * 10, 0, 0, hj, 90)):
        out.append(m.pack(mav))
        mav.seq = (mav.seq + 1) % 256
    return b"".join(out)


def _peer(s, mav, t_s, cell, hj) -> list[bytes]:
    north, east = cell_to_ned(s, cell[0], cell[1])
    out = []
    for m in (M.MAVLink_local_position_ned_message(int(t_s * 1000), float(north), float(east), -s.altitude_m, 0, 0, 0),
              M.MAVLink_battery_status_message(0, 0, 0, 0, [65535] * 10, -1, -1, hj, 90)):
        out.append(m.pack(mav))
        mav.seq = (mav.seq + 1) % 256
    return out


class _Recorder:
    """A socket whose sends are also recorded as (link, message id), in order."""

    def __init__(self, sock, name, log):
        self._sock, self._name, self._log = sock, name, log

    def sendto(self, data, *addr):
        self._log.append((self._name, data[7] | data[8] << 8 | data[9] << 16))
        return self._sock.sendto(data, *addr)

    def __getattr__(self, name):
        return getattr(self._sock, name)


@pytest.mark.parametrize("signed", [False, True])
def test_the_command_leaves_before_the_keep_alive_frames(untrained_bundle, signed):
    key = hashlib.sha256(b"order test").digest() if signed else None
    rt = load_bundle(untrained_bundle("tiny").path, drone=0)
    s = rt.scenario
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.setblocking(False)
    link = Link(0, s.n_drones, "udpin:127.0.0.1:0", clock=SimClock(1.0), own_only=True, flag="--autopilot",
                signing_key=key)
    fleet = FleetLink(0, s, "udpout:127.0.0.1:%d" % sink.getsockname()[1], link, np.array([[0, 0], [0, 2]]),
                      np.array([3, 3]))
    vehicle, peer = M.MAVLink(None, srcSystem=1, srcComponent=1), M.MAVLink(None, srcSystem=2, srcComponent=191)
    if key is not None:
        sign_outgoing(vehicle, key, 0)
        sign_outgoing(peer, key, 1)
    radio = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    agent = Agent(rt, 0, link, None, AgentConfig(max_steps=10**9, start_at=0.0, setpoints_per_step=1), fleet=fleet)
    sent, calls = [], []
    try:
        base = s.base_xy
        for step in range(4):
            t = (step + 1) * s.step_seconds + 0.01
            for f in _peer(s, peer, t, base, step):
                radio.sendto(f, fleet.sock.getsockname())
            radio.sendto(_own(s, vehicle, t, base, step), link.address)
            time.sleep(0.02)
            fleet.poll(0.1)
            link.poll(0.1)
            if step == 0:  # heard: straight into the mission, as bench_onboard.py does
                agent.epoch, agent.phase, agent.step = 0.0, Phase.MISSION, 0
                link.sock = _Recorder(link.sock, "vehicle", sent)
                fleet.sock = _Recorder(fleet.sock, "fleet", sent)
                take_in, observe = fleet.take_in, agent.world.observe
                fleet.take_in = lambda now: (calls.append("take_in"), take_in(now))[1]
                agent.world.observe = lambda *a: (calls.append("observe"), observe(*a))[1]
                continue
            del sent[:]
            agent.tick()
            assert agent.phase is Phase.MISSION, agent.reason
            assert sent[0] == ("vehicle", M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED), sent
            later = set(sent[1:])
            # the same tick still says ACTION and RESERVE, pings, beats and publishes to the fleet
            assert ("vehicle", M.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT) in later
            assert ("fleet", M.MAVLINK_MSG_ID_LOCAL_POSITION_NED) in later
            assert ("fleet", M.MAVLINK_MSG_ID_BATTERY_STATUS) in later
            if step == 1:
                assert {("vehicle", M.MAVLINK_MSG_ID_HEARTBEAT), ("fleet", M.MAVLINK_MSG_ID_HEARTBEAT),
                        ("vehicle", M.MAVLINK_MSG_ID_PING)} <= later
        assert calls[:2] == ["take_in", "observe"] and calls.count("take_in") == calls.count("observe") == 3
        assert agent.counts["decisions"] == 3
        # what went to the fleet is still signed as configured: a reader with the key takes every frame
        frames = []
        while True:
            try:
                frames.append(sink.recvfrom(65535)[0])
            except BlockingIOError:
                break
        reader = FrameReader(key)
        good = sum(len(reader.read(f)) for f in frames)
        assert frames and good == len(frames)
    finally:
        for x in (link, fleet):
            x.close()
        for x in (sink, radio):
            x.close()
