"""onboard/peer_check.py: each rule of what a peer may claim (docs/security.md, "Plausibility"),
and the fleet link's use of it: a quarantined peer is planned as out of the mission, a released
one comes back with its checked state, and the own vehicle's battery is never a peer's word."""
from __future__ import annotations

import hashlib

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from mission import presets
from mission.geo import cell_to_ned
from onboard.clock import SimClock
from onboard.fleetlink import FleetLink
from onboard.link import Link
from onboard.peer_check import PeerCheck
from sitl_bridge.clock import ManualClock
from wire.signing import sign_outgoing

S = presets.get("paper-fixed")  # 5x5 cells of 20 m, step 2.83 s, 10 m/s
TASKS = np.array([[1, 1], [1, 3], [3, 1], [3, 3]])
LENGTHS = np.array([5, 5, 5, 5])
DT = S.step_seconds


def _ned(x, y):
    n, e = cell_to_ned(S, x, y)
    return float(n), float(e), -S.altitude_m


def test_positions_move_at_most_one_cell_per_step_inside_the_fence():
    c = PeerCheck(S, TASKS, LENGTHS)
    assert c.position(2, *_ned(4, 4), 0, now=0.0)
    assert c.position(2, *_ned(3, 3), 1000, now=DT)            # a diagonal in one step
    assert not c.position(2, *_ned(1, 1), 2000, now=2 * DT)    # two cells in one step
    assert c.stats["implausible_move"] == 1
    assert c.position(2, *_ned(1, 1), 3000, now=4 * DT)        # ... in three steps: fine
    assert not c.position(2, 5000.0, 0.0, -10.0, 4000, now=9 * DT)  # far outside the grid
    assert not c.position(2, float("nan"), 0.0, -10.0, 4000, now=9 * DT)
    assert c.stats["implausible_position"] == 2
    assert not c.position(2, *_ned(1, 1), 2500, now=10 * DT)   # older than the last applied
    assert c.stats["stale_values"] == 1


def test_batteries_never_rise_and_drain_no_faster_than_a_drone_can():
    c = PeerCheck(S, TASKS, LENGTHS)
    assert c.battery(2, 1000, 90, now=0.0)
    assert c.battery(2, 1000, 90, now=0.5) == 1                 # the same again: nothing new
    assert not c.battery(2, 0, 100, now=1.0)                     # a full battery in flight
    assert c.stats["battery_rose"] == 1
    assert not c.battery(2, 10**6, 0, now=2.0)                   # empty in a second
    assert c.stats["implausible_drain"] == 1
    assert c.battery(2, 1050, 89, now=3.0)


def test_task_totals_rise_only_as_earned_at_the_task_cell():
    c = PeerCheck(S, TASKS, LENGTHS)
    c.position(2, *_ned(4, 4), 0, now=0.0)
    assert not c.total(2, 0, 5, now=1.0)                         # the forgery: all at once, from home
    assert c.stats["implausible_total"] == 1
    for i in range(1, 4):                                         # fly to task 0's cell (1, 1): three steps
        c.position(2, *_ned(4 - i, 4 - i), 1000 * i, now=i * DT)
    assert not c.total(2, 0, 1, now=3 * DT + 0.1)                # just arrived: nothing earned yet
    c.position(2, *_ned(1, 1), 4000, now=4 * DT)                 # one step there
    assert c.total(2, 0, 1, now=4 * DT + 0.1)
    assert not c.total(2, 0, 3, now=4 * DT + 0.2)                # two units in one step
    c.position(2, *_ned(1, 1), 5000, now=5 * DT)
    c.position(2, *_ned(1, 1), 6000, now=6 * DT)
    assert c.total(2, 0, 3, now=6 * DT + 0.1)                     # a lost message repaired by the next
    assert c.total(2, 0, 2, now=6 * DT + 0.2) == 1                # a total never falls: a repeat
    assert not c.total(2, 1, 1, now=6 * DT + 0.3)                 # another task, never visited


def _frame(mav, msg) -> bytes:
    raw = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return raw


def test_one_numbering_per_id_and_a_strike_rate_quarantines():
    c = PeerCheck(S, TASKS, LENGTHS)
    mav = mavlink.MAVLink(None, srcSystem=2, srcComponent=191)
    raw = _frame(mav, mav.heartbeat_encode(18, 8, 0, 0, 4))
    assert c.frame(2, 0, raw, now=0.0)
    c.commit()
    assert not c.frame(2, 0, raw, now=0.1) and c.stats["duplicate"] == 1
    assert not c.frame(2, 200, b"other", now=0.2) and c.stats["seq_jump"] == 1
    assert not c.frame(2, 0, b"other", now=0.3) and c.stats["two_sources"] == 1
    assert c.frame(2, 1, b"battery", now=0.35) and c.battery(2, 10_000, 50, now=0.35)
    c.commit()
    for i in range(5):  # a liar on the stream's next number each time, with impossible claims
        assert c.frame(2, 2, b"lie", now=0.4 + 0.1 * i)
        assert not c.battery(2, 0, 100, now=0.4 + 0.1 * i)
    assert c.quarantined() == [2] and c.stats["quarantines"] == 1
    assert not c.trusted(2, now=5.0)
    assert c.trusted(2, now=12.0) and c.stats["releases"] == 1  # 10 s without a strike


def test_a_stranger_numbering_its_own_frames_never_takes_the_stream_over():
    c = PeerCheck(S, TASKS, LENGTHS)
    c.frame(2, 10, b"a", now=0.0)
    c.commit()
    c.position(2, *_ned(4, 4), 0, now=0.0)
    for i in range(40):  # a stranger whose numbers sweep past ours, telling lies
        if c.frame(2, (5 + i) % 256, bytes([i]), now=0.01 * i):
            assert not c.position(2, *_ned(0, 0), 10 + i, now=0.01 * i)
    assert c.tracks[2].seq == 10 and not c.quarantined()


def _fleet_link(key=None):
    clock = ManualClock()
    own = Link(0, S.n_drones, "udpin:127.0.0.1:0", own_only=True, flag="--autopilot", signing_key=key,
               clock=SimClock(1.0, source=clock))
    own.clock.observe(0.0)
    fl = FleetLink(0, S, "udpout:127.0.0.1:9", own, TASKS, LENGTHS)
    return clock, own, fl


def test_a_quarantined_peer_is_out_of_the_mission_and_the_own_battery_is_never_a_peers_word():
    clock, own, fl = _fleet_link()
    try:
        own.own.energy_consumed_hj, own.own.battery_at = 500, 0.0
        p = mavlink.MAVLink(None, srcSystem=2, srcComponent=191)
        fl.feed(_frame(p, p.local_position_ned_encode(0, *_ned(3, 3), 0, 0, 0)))
        fl.feed(_frame(p, p.battery_status_encode(0, 0, 1, 32767, [65535] * 10, -1, -1, 300, 90)))
        assert own.vehicles[2].energy_consumed_hj == 300
        us = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)  # someone speaking as us
        fl.feed(_frame(us, us.battery_status_encode(0, 0, 1, 32767, [65535] * 10, -1, -1, 0, 100)))
        assert own.own.energy_consumed_hj == 500 and fl.stats["own_id_claimed"] == 1
        for i in range(6):  # the stream's next number each time, a battery that refills: strikes
            clock.advance(0.1)
            p.seq = 2
            fl.feed(_frame(p, p.battery_status_encode(0, 0, 1, 32767, [65535] * 10, -1, -1, 0, 100)))
        assert fl.check.quarantined() == [2]
        fl.feed(_frame(p, p.heartbeat_encode(18, 8, 0, 0, 4)))
        v = own.vehicles[2]
        assert (v.north, v.east) == (0.0, 0.0) and v.energy_consumed_hj * 100 / S.joules_per_unit >= S.battery
        assert "quarantined" in (fl.tick(clock.monotonic()) or "")
        clock.advance(11.0)  # quiet: released with its checked state
        fl.feed(_frame(p, p.battery_status_encode(0, 0, 1, 32767, [65535] * 10, -1, -1, 320, 89)))
        assert fl.check.quarantined() == [] and v.energy_consumed_hj == 320
        assert (round(v.north), round(v.east)) == tuple(round(c) for c in _ned(3, 3)[:2])
    finally:
        fl.close()
        own.close()


def test_a_half_configured_fleet_says_so():
    key = hashlib.sha256(b"k").digest()
    clock, own, keyed = _fleet_link(key)
    try:
        p = mavlink.MAVLink(None, srcSystem=2, srcComponent=191)  # a peer started without the key
        keyed.feed(_frame(p, p.heartbeat_encode(18, 8, 0, 0, 4)))
        assert keyed.stats["unsigned"] == 1 and keyed.stats.get("rx_heartbeat", 0) == 0
        assert "unsigned frames refused" in keyed.tick(1.0)
    finally:
        keyed.close()
        own.close()
    clock, own, bare = _fleet_link(None)
    try:
        p = mavlink.MAVLink(None, srcSystem=2, srcComponent=191)
        sign_outgoing(p, key, 2)
        bare.feed(_frame(p, p.heartbeat_encode(18, 8, 0, 0, 4)))
        assert "we have no key" in bare.tick(1.0)
    finally:
        bare.close()
        own.close()
