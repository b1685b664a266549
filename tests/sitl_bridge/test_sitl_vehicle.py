"""The simulated vehicle without the network: energy per grid step, task credit,
failsafes, fence, and the fault and signing rules."""
from __future__ import annotations

import hashlib
import random

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from mission import Action, DISPLACEMENT, Missions, presets, step_energy
from mission.geo import cell_to_ned
from mission.grid import MOVES
from sitl_bridge.faults import Link, LinkFaultSpec, parse_faults
from wire.ids import COMPANION_COMPONENT, CopterMode
from wire.signing import SignatureChecker
from sitl_bridge.vehicle import Vehicle, VehicleConfig
from sitl_bridge.world import World

S = presets.get("paper-fixed")
M = mavlink


def world(s=S, cells=((1, 1), (1, 3), (3, 1), (3, 3)), length=5):
    xy = np.array([cells], dtype=np.int64)
    return World(s, Missions(xy, np.full((1, len(cells)), length, dtype=np.int64)))


def airborne(v: Vehicle, now: float = 0.0) -> float:
    """GUIDED, arm, take off and climb; returns the simulated time afterwards."""
    assert v.set_mode(CopterMode.GUIDED, now) == M.MAV_RESULT_ACCEPTED
    assert v.arm(now) == M.MAV_RESULT_ACCEPTED
    assert v.takeoff(v.s.altitude_m, now) == M.MAV_RESULT_ACCEPTED
    climb = v.s.altitude_m / v.cfg.climb_mps
    v.advance(climb + 1.0, now + climb + 1.0)
    assert v.alt == pytest.approx(v.s.altitude_m) and not v.taking_off
    return now + climb + 1.0


def fly_actions(v: Vehicle, w: World, actions, t: float, dt_split: int = 7):
    """Fly grid actions one step each (the step split into uneven ticks); returns units, t."""
    s = v.s
    pos = np.array(v.cell)
    units = 0.0
    step = s.step_seconds
    for a in actions:
        new = np.clip(pos + DISPLACEMENT[a], 0, s.grid_size - 1)
        units += float(step_energy(s, pos[None], new[None], np.array([a]))[0])
        if a in MOVES:
            n, e = cell_to_ned(s, *new)
            assert v.goto(float(n), float(e), s.altitude_m)
        if a == Action.EXECUTE and not v.capturing:
            v.start_capture()
        if a != Action.EXECUTE and v.capturing:
            v.stop_capture()
        ticks = np.diff(np.r_[0.0, np.sort(np.random.default_rng(len(actions)).random(dt_split - 1)), 1.0]) * step
        for d in ticks:
            t += d
            v.advance(d, t)
            v.check(t)
        pos = new
    return units, t


def test_each_grid_step_costs_its_units_in_joules():
    # straight, diagonal, hover and execute steps, each split into uneven ticks (hovering at the
    # base is free in the grid because a drone there is parked: the real one lands)
    for actions in ([Action.LEFT], [Action.UP_LEFT], [Action.UP, Action.HOVER], [Action.LEFT, Action.EXECUTE],
                    [Action.UP_LEFT, Action.LEFT, Action.UP, Action.EXECUTE, Action.EXECUTE, Action.DOWN_RIGHT]):
        w = world()
        v = Vehicle(0, S, w)
        t = airborne(v)
        before = v.battery.used_j
        units, t = fly_actions(v, w, actions, t)
        spent = (v.battery.used_j - before) / S.joules_per_unit
        assert spent == pytest.approx(units, rel=1e-9), actions
        assert v.battery_units == pytest.approx(S.battery - (before / S.joules_per_unit) - units)


def test_calibrated_powers_and_pack_units():
    v = Vehicle(0, S, world())
    assert v.hover_w == pytest.approx(S.hover_watts)  # hover equals the Stolaroff value
    assert v.forward_w == pytest.approx(S.forward_watts, rel=0.02)  # forward within ~1.5 % of it
    assert v.battery.capacity_wh == pytest.approx(S.battery_wh)
    assert v.battery.capacity_mah == pytest.approx(S.battery_wh / 14.8 * 1000)
    assert v.battery.voltage == pytest.approx(16.8) and v.battery.remaining_pct == 100
    # landed and disarmed: nothing drains
    v.advance(100.0, 100.0)
    assert v.battery.used_j == 0


def test_capture_completes_one_unit_per_step_and_first_drone_wins_the_last_unit():
    s = S.replace(n_tasks=1, n_drones=2, task_cells=None)
    w = World(s, Missions(np.array([[[3, 3]]]), np.array([[3]])))
    a, b = Vehicle(0, s, w), Vehicle(1, s, w)
    t = max(airborne(a), airborne(b))
    n, e = cell_to_ned(s, 3, 3)
    for v in (a, b):
        v.goto(float(n), float(e), s.altitude_m)
    for _ in range(10):  # fly there (about one step)
        t += 0.5
        for v in (a, b):
            v.advance(0.5, t)
    assert w.tasks[0].remaining == 3
    a.start_capture(), b.start_capture()
    step = s.step_seconds
    for i in range(40):  # two steps in small ticks: both get one unit, then drone 1 gets the last one first
        t += step / 20
        for v in (a, b):
            v.advance(step / 20, t)
        if i == 19:
            assert w.tasks[0].remaining == 1
    assert w.tasks[0].remaining == 0
    assert (a.stats.units_done, b.stats.units_done) == (2, 1)
    # capturing elsewhere does nothing but costs energy
    w2 = world()
    c = Vehicle(0, S, w2)
    t = airborne(c)
    c.start_capture()
    c.advance(3 * S.step_seconds, t + 3 * S.step_seconds)
    assert all(task.remaining == 5 for task in w2.tasks) and c.stats.energy_by_kind_j["payload"] > 0


def test_fence_refuses_targets_outside_the_grid():
    v = Vehicle(0, S, world())
    airborne(v)
    assert not v.goto(-30.0, 0.0, S.altitude_m)  # south of home is outside (home is the south-east corner)
    assert not v.goto(0.0, 11.0, S.altitude_m)  # so is east, beyond half a cell
    assert not v.goto(0.0, 0.0, 150.0)  # above FENCE_ALT_MAX
    assert v.goto(80.0, -80.0, S.altitude_m)  # cell (0, 0)
    assert any("fence" in t for _, t in v.texts)


def test_battery_failsafe_rtl_at_the_return_reserve_then_lands_at_home():
    v = Vehicle(0, S, world())
    t = airborne(v)
    n, e = cell_to_ned(S, 0, 0)
    v.goto(float(n), float(e), S.altitude_m)
    v.drain_factor = 40.0  # a battery draining far faster than modelled
    for _ in range(2000):
        t += 0.25
        v.advance(0.25, t)
        v.check(t)
        if v.battery_failsafe:
            break
    assert v.battery_failsafe and v.mode == CopterMode.RTL
    assert v.battery.left_j <= v.return_reserve_j() + 1
    assert any("Battery failsafe" in txt for _, txt in v.texts)
    v.drain_factor = 1.0
    for _ in range(400):
        t += 0.25
        v.advance(0.25, t)
        v.check(t)
    assert v.landed and not v.armed and v.cell == S.base_xy


def test_empty_battery_lands_where_it_is_and_is_recorded():
    v = Vehicle(0, S, world())
    t = airborne(v)
    v.drain_factor = 1e4
    v.battery_failsafe = True  # past the RTL stage already
    v.set_mode(CopterMode.LOITER, t)
    t += 1.0
    v.advance(1.0, t)
    v.check(t)
    assert v.mode == CopterMode.LAND
    kinds = [x["kind"] for x in v.violations]
    assert "battery_empty" in kinds and "below_return_reserve" in kinds


def test_companion_link_failsafe_loiter_then_rtl():
    cfg = VehicleConfig(link_timeout_s=5.0, link_loiter_s=10.0)
    v = Vehicle(0, S, world(), cfg)
    t = airborne(v)
    v.heard_companion(t)
    n, e = cell_to_ned(S, 2, 2)
    v.goto(float(n), float(e), S.altitude_m)
    last = t
    for _ in range(20):  # 4.9 s of silence: nothing happens
        t += 0.245
        v.advance(0.245, t)
        v.check(t)
    assert v.mode == CopterMode.GUIDED
    t += 0.2
    v.advance(0.2, t)
    v.check(t)
    assert v.mode == CopterMode.LOITER and t - last >= 5.0
    for _ in range(40):
        t += 0.25
        v.advance(0.25, t)
        v.check(t)
        if v.mode == CopterMode.RTL:
            break
    assert v.mode == CopterMode.RTL
    assert 10.0 <= t - (last + 5.0) <= 10.6


def test_companion_back_cancels_the_escalation_and_never_heard_means_no_failsafe():
    v = Vehicle(0, S, world())
    t = airborne(v)
    for _ in range(100):
        t += 0.5
        v.advance(0.5, t)
        v.check(t)
    assert v.mode == CopterMode.GUIDED  # a companion never heard does not trigger it (ArduPilot)
    v.heard_companion(t)
    t += 6
    v.advance(6, t)
    v.check(t)
    assert v.mode == CopterMode.LOITER
    v.heard_companion(t)
    t += 30
    v.advance(30, t)
    v.heard_companion(t)
    v.check(t)
    assert v.mode == CopterMode.LOITER  # stays: the companion re-selects GUIDED itself


def test_arming_rules_and_disarm_in_flight():
    v = Vehicle(0, S, world())
    assert v.takeoff(10, 0) == M.MAV_RESULT_FAILED  # not GUIDED, not armed
    v.set_mode(CopterMode.RTL, 0)
    assert v.arm(0) == M.MAV_RESULT_FAILED  # ArduCopter does not arm in RTL
    assert v.set_mode(99, 0) == M.MAV_RESULT_FAILED
    airborne(v)
    assert v.disarm(force=False) == M.MAV_RESULT_FAILED
    assert v.armed


def test_auto_disarm_after_landing_idle():
    v = Vehicle(0, S, world())
    v.set_mode(CopterMode.GUIDED, 0)
    v.arm(0)
    v.advance(9.9, 9.9)
    v.check(9.9)
    assert v.armed
    v.advance(0.2, 10.1)
    v.check(10.1)
    assert not v.armed


# ---------------------------------------------------------------------------- faults
def test_fault_spec_grammar_and_errors():
    spec = parse_faults("drop=5;2:blackout=30-40/50-55,dir=up;3+4:mute=60,drain=1.5", 4)
    assert spec[1].drop == 5 and spec[1].blackout == ()
    assert spec[2].blackout == ((30.0, 40.0), (50.0, 55.0)) and spec[2].dir == "up" and spec[2].drop == 5
    assert spec[3].mute == 60 and spec[4].drain == 1.5 and spec[1].mute is None
    for bad, word in (("drop=200", "drop"), ("loss=5", "KEY"), ("9:drop=1", "outside"), ("blackout=40-30", "end"),
                      ("dir=sideways", "dir"), ("drain=0", "drain"), ("x:drop=1", "system id")):
        with pytest.raises(ValueError, match=word):
            parse_faults(bad, 4)


def test_link_drop_dup_delay_reorder_blackout_mute():
    n = 20000
    link = Link(LinkFaultSpec(drop=10, dup=5), random.Random(1))
    got = [len(link.schedule(1.0, "down")) for _ in range(n)]
    assert abs(got.count(0) / n - 0.10) < 0.01
    assert abs(got.count(2) / (n - got.count(0)) - 0.05) < 0.01
    link = Link(LinkFaultSpec(delay=0.5, reorder=20, reorder_s=0.3), random.Random(2))
    times = [link.schedule(1.0, "up")[0] for _ in range(n)]
    assert set(np.round(times, 9)) == {1.5, 1.8} and abs(times.count(1.8) / n - 0.2) < 0.015
    link = Link(LinkFaultSpec(blackout=((10.0, 20.0),)), random.Random(3))
    assert link.schedule(9.99, "down") == [9.99] and link.schedule(10.0, "down") == []
    assert link.schedule(19.99, "up") == [] and link.schedule(20.0, "up") == [20.0]
    link = Link(LinkFaultSpec(drop=100, dir="up"), random.Random(4))
    assert link.schedule(0, "down") == [0] and link.schedule(0, "up") == []
    link = Link(LinkFaultSpec(mute=5.0), random.Random(5))
    assert link.schedule(4.9, "down") == [4.9] and link.schedule(5.0, "down") == [] and link.schedule(6, "up") == []
    assert link.down.muted == 1 and link.up.muted == 1


# ---------------------------------------------------------------------------- signing
def _signed(key: bytes, timestamp: int, sysid=1, compid=COMPANION_COMPONENT, link_id=0) -> bytes:
    class Sink:
        data = b""

        def write(self, b):
            Sink.data = bytes(b)

    mav = mavlink.MAVLink(Sink(), srcSystem=sysid, srcComponent=compid)
    mav.signing.secret_key, mav.signing.sign_outgoing = key, True
    mav.signing.timestamp, mav.signing.link_id = timestamp, link_id
    mav.heartbeat_send(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    return Sink.data


def test_signature_checker_rules():
    key = hashlib.sha256(b"k").digest()
    own = 10**12
    c = SignatureChecker(key)
    assert c.check(_signed(key, own), own)
    assert not c.check(_signed(key, own), own)  # the same timestamp again: a replay
    assert c.check(_signed(key, own + 1), own)
    assert not c.check(_signed(hashlib.sha256(b"other").digest(), own + 2), own)  # wrong key
    forged = bytearray(_signed(key, own + 10**9))
    forged[-1] ^= 1
    assert not c.check(bytes(forged), own)  # a forged huge timestamp does not lock the sender out
    assert c.check(_signed(key, own + 3), own)
    unsigned = bytearray()
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=COMPANION_COMPONENT)
    unsigned = mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 0, 3).pack(mav)
    assert not c.check(bytes(unsigned), own)
    assert not c.check(_signed(key, own - 61 * 100_000, compid=190), own)  # new stream too old
    assert dict(c.counts) == {"good": 3, "replayed": 1, "bad_signature": 2, "unsigned": 1, "stale": 1}


def test_fence_breach_triggers_rtl_and_is_recorded():
    v = Vehicle(0, S, world())
    t = airborne(v)
    v.east = 25.0  # pushed outside (no target can take it there: they are refused)
    v.check(t)
    assert v.mode == CopterMode.RTL and [x["kind"] for x in v.violations] == ["out_of_fence"]
    for _ in range(200):
        t += 0.25
        v.advance(0.25, t)
        v.check(t)
    assert v.landed and v.cell == S.base_xy and not v.armed
