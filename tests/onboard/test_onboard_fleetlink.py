"""The companion's two links (docs/onboard.md, "Links"): the carriers of onboard/transport.py
on real sockets and pseudo-terminals, and the fleet network of onboard/fleetlink.py: what it
takes from peers, what it refuses and counts, and how the own task units are credited."""
from __future__ import annotations

import fcntl
import os
import socket
import time
import tty

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from mission import Action, presets
from mission.errors import InputError
from onboard.clock import SimClock
from onboard.fleetlink import FleetLink, MissionBoard, OwnProgress
from onboard.link import Link
from onboard.transport import open_transport
from sitl_bridge.clock import ManualClock


def test_a_serial_device_that_does_not_exist_or_is_busy_is_one_line():
    with pytest.raises(InputError, match="does not exist") as e:
        open_transport("/dev/does-not-exist-modn:57600", "--autopilot")
    assert "\n" not in str(e.value)
    master, slave = os.openpty()
    try:
        tty.setraw(slave)
        path = os.ttyname(slave)
        first = open_transport(f"{path}:115200", "--autopilot")
        with pytest.raises(InputError, match="busy"):
            open_transport(f"{path}:115200", "--autopilot")
        first.close()
    finally:
        os.close(master)
        os.close(slave)
    with pytest.raises(InputError, match="baud"):
        open_transport("/dev/ttyUSB0:12345", "--autopilot")


def test_a_tcp_server_that_refuses_is_one_line():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # nothing listens there once closed
    from onboard import transport

    t0 = time.monotonic()
    with pytest.raises(InputError, match="cannot connect"):
        transport.TcpTransport(transport.parse_address(f"tcp:127.0.0.1:{port}", "--autopilot"), "--autopilot",
                               connect_s=0.3)
    assert time.monotonic() - t0 < 5


def test_a_pty_carries_frames_both_ways_in_pieces():
    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    s = presets.get("tiny")
    link = Link(0, s.n_drones, f"{path}:57600", own_only=True, flag="--autopilot",
                clock=SimClock(1.0, source=ManualClock()))
    try:
        mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        hb = mav.heartbeat_encode(2, 3, 0, 4, 4).pack(mav)
        os.write(master, b"\x55\xaa" + hb[:5])
        link.poll(0.5)
        os.write(master, hb[5:])
        link.poll(0.5)
        assert link.stats["rx_heartbeat"] == 1 and link.stats["garbage_bytes"] == 2
        assert link.own.custom_mode == 4 and link.peer is not None
        link.heartbeat()
        out = os.read(master, 1024)
        assert out[0] == 0xFD and out[5:7] == bytes([1, 191])
    finally:
        link.close()
        os.close(master)
        os.close(slave)


def _peer(sysid: int):
    return mavlink.MAVLink(None, srcSystem=sysid, srcComponent=191)


def _pack(mav, msg) -> bytes:
    """One frame as a sender packs it: numbered one after the other (onboard/peer_check.py)."""
    buf = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return buf


def test_the_fleet_link_takes_peers_and_refuses_what_cannot_be_true():
    s = presets.get("tiny")  # 2 drones, 3x3 cells of 20 m: cell (0, 0) is 40 m north, 40 m west of home
    clock = ManualClock()
    own = Link(0, s.n_drones, "udpin:127.0.0.1:0", own_only=True, flag="--autopilot", clock=SimClock(1.0, source=clock))
    hub = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    hub.bind(("127.0.0.1", 0))
    task_xy, lengths = np.array([[0, 0], [0, 2]]), np.array([3, 3])[: s.n_tasks]
    task_xy = task_xy[: s.n_tasks]
    fl = FleetLink(0, s, "udpout:127.0.0.1:%d" % hub.getsockname()[1], own, task_xy, lengths)
    own.clock.observe(0.0)  # simulated time = the manual clock from here on
    try:
        p = _peer(2)
        good = [p.local_position_ned_encode(1000, 5.0, -5.0, -10.0, 0, 0, 0),
                p.battery_status_encode(0, 0, 1, 32767, [65535] * 10, -1, -1, 40, 90)]
        stranger = _peer(7)
        bad = [p.named_value_int_encode(1000, b"D0", 99),             # more units than the task has
               p.named_value_int_encode(1000, b"D9", 1),              # a task the mission has not
               p.local_position_ned_encode(900, float("nan"), 0, 0, 0, 0, 0),
               p.named_value_int_encode(1000, b"D0", 2)]              # units never earned: not at the task
        for m in good + bad:
            fl.feed(_pack(p, m))
        fl.feed(_pack(stranger, stranger.named_value_int_encode(1000, b"D0", 3)))  # a drone outside the scenario
        v = own.vehicles[2]
        assert (v.north, v.east, v.energy_consumed_hj) == (5.0, -5.0, 40)
        assert fl.board.done[1].tolist()[0] == 0 and fl.board.remaining[0] == 3
        assert fl.stats["unknown_drone"] == 1 and fl.stats["invalid_values"] == 3
        assert fl.stats["implausible_total"] == 1 and fl.unknown_drones == {7}
        # the peer flies to task 0's cell (two steps, in time) and captures there for two steps
        dt = s.step_seconds
        for i, (north, east) in enumerate([(20.0, -20.0), (40.0, -40.0), (40.0, -40.0), (40.0, -40.0)]):
            clock.advance(dt)
            fl.feed(_pack(p, p.local_position_ned_encode(2000 + 1000 * i, north, east, -10.0, 0, 0, 0)))
        fl.feed(_pack(p, p.named_value_int_encode(6000, b"D0", 2)))
        assert fl.board.done[1][0] == 2 and fl.board.remaining[0] == 1
        fl.feed(_pack(p, p.named_value_int_encode(6001, b"D0", 1)))  # a running total never falls
        assert fl.board.done[1][0] == 2
        # the fleet network goes quiet: the last peer state stands, and the link says so once
        t = clock.monotonic()
        assert fl.tick(t + 0.5) is None
        assert "silent" in fl.tick(t + 4.5) and fl.tick(t + 5.0) is None
        assert (v.north, v.east) == (40.0, -40.0)
        fl.feed(_pack(p, p.heartbeat_encode(18, 8, 0, 0, 4)))
        assert fl.heard_at[2] >= 0
    finally:
        fl.close()
        own.close()
        hub.close()


def test_own_units_go_to_the_task_being_captured_at_the_vehicle_stamp():
    s = presets.get("paper-fixed")
    task_xy = np.array([[1, 1], [1, 3], [3, 1], [3, 3]])
    prog = OwnProgress(s, task_xy)
    board = MissionBoard(s, task_xy, np.array([5, 5, 5, 5]))
    row = board.done[0]
    dt = s.step_seconds
    assert not prog.update(0, 0.0, board, 0)  # the count before the first decision is the baseline
    prog.decided((1, 1), int(Action.EXECUTE), 10.0)
    assert prog.update(1, 10.0 + 0.9 * dt, board, 0) and row.tolist() == [1, 0, 0, 0]
    prog.decided((1, 1), int(Action.RIGHT), 10.0 + dt)       # a move: stop capturing
    prog.decided((1, 3), int(Action.EXECUTE), 10.0 + 2 * dt)
    # the last unit at (1, 1), heard only after the next capture began (its stamp is older)
    assert prog.update(2, 10.0 + 0.95 * dt, board, 0) and row.tolist() == [2, 0, 0, 0]
    assert prog.update(3, 10.0 + 2.9 * dt, board, 0) and row.tolist() == [2, 1, 0, 0]
    assert board.remaining == {0: 3, 1: 4, 2: 5, 3: 5}


def test_a_capture_that_stops_counting_units_marks_its_task_exhausted():
    """A peer finished the task and we never heard it (lost frames, a quarantined peer): our own
    payload then stops counting. Units earlier in the same capture must not hide that: 2.5 steps
    without a unit and the task shows none left, so the drone moves on instead of capturing at
    an empty task until its step cap (found by a flood of junk on an unsigned fleet network)."""
    s = presets.get("paper-fixed")
    task_xy = np.array([[1, 1], [1, 3], [3, 1], [3, 3]])
    board = MissionBoard(s, task_xy, np.array([5, 5, 5, 5]))
    prog = OwnProgress(s, task_xy, board)
    dt = s.step_seconds
    prog.update(0, 0.0, board, 0)
    prog.decided((3, 3), int(Action.EXECUTE), 10.0)
    assert prog.update(1, 10.0 + 0.9 * dt, board, 0)  # one unit of ours; the peers' four unheard
    for k in range(1, 3):
        prog.decided((3, 3), int(Action.EXECUTE), 10.0 + k * dt)
        assert board.remaining[3] == 4  # still capturing within 2.5 steps of the last unit
    prog.decided((3, 3), int(Action.EXECUTE), 10.0 + 3.5 * dt)
    assert board.remaining[3] == 0 and board.remaining[0] == 5
    # a capture that keeps counting is never called exhausted
    fresh = MissionBoard(s, task_xy, np.array([5, 5, 5, 5]))
    prog = OwnProgress(s, task_xy, fresh)
    prog.update(0, 0.0, fresh, 0)
    for k in range(5):
        prog.decided((1, 1), int(Action.EXECUTE), 10.0 + k * dt)
        prog.update(k + 1, 10.0 + (k + 0.9) * dt, fresh, 0)
        assert fresh.remaining[0] == 4 - k


def test_a_vehicle_that_never_sends_a_heartbeat_is_never_commanded(tmp_path, untrained_bundle):
    from onboard.loop import Agent, Phase
    from onboard.runtime import load_bundle

    b = untrained_bundle("tiny")
    rt = load_bundle(b.path, drone=0)
    s = rt.scenario
    clock = ManualClock()
    link = Link(0, s.n_drones, "udpin:127.0.0.1:0", own_only=True, flag="--autopilot", clock=SimClock(1.0, source=clock))
    hub = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    hub.bind(("127.0.0.1", 0))
    fl = FleetLink(0, s, "udpout:127.0.0.1:%d" % hub.getsockname()[1], link, np.array([[0, 0], [0, 2]]),
                   np.array([3, 3]))
    agent = Agent(rt, 0, link, None, fleet=fl)
    try:
        for _ in range(40):
            clock.advance(1.0)
            link.poll(0.0)
            agent.tick()
        assert agent.phase is Phase.ABORTED and "no heartbeat from the vehicle on udpin:127.0.0.1:0" in agent.reason
        sent = [k for k in link.stats if k.startswith("tx_") and k != "tx_no_peer"]
        assert not sent, sent  # nothing was sent to a vehicle never heard (tx_no_peer counts the refusals)
    finally:
        fl.close()
        link.close()
        hub.close()
