"""The fleet seen by MAVLink clients: a plain pymavlink client over real UDP on loopback
(the real-time smoke test: it waits on conditions with generous deadlines and asserts no
timing), and scripted flights on simulated time over the memory network (deterministic)."""
from __future__ import annotations

import os
import socket
import time

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from mission import presets  # noqa: E402
from mission.geo import cell_to_ned, home_latlon  # noqa: E402
from sitl_bridge import Fleet, VehicleConfig  # noqa: E402
from ground.testing import simulated_fleet_and_pilot  # noqa: E402
from wire.address import free_udp_port  # noqa: E402
from wire.ids import GCS_COMPONENT, GCS_SYSTEM, POSITION_ONLY_MASK, CopterMode  # noqa: E402

M = mavlink
S = presets.get("paper-fixed")
#: wall seconds a real-time wait may take on a loaded shared host before it counts as lost (a hang guard)
PATIENCE = 30.0


def recv(conn, msg_type, sysid, timeout=PATIENCE, cond=None):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = conn.recv_match(type=msg_type, blocking=True, timeout=0.1)
        if m is not None and m.get_srcSystem() == sysid and (cond is None or cond(m)):
            return m
    raise AssertionError(f"no {msg_type} from system {sysid}")


def collect(conn, sysid, types, timeout=PATIENCE):
    """The first message of each type in ``types`` from ``sysid`` (other traffic skipped)."""
    got, end = {}, time.monotonic() + timeout
    while time.monotonic() < end and set(types) - set(got):
        m = conn.recv_match(type=list(types), blocking=True, timeout=0.1)
        if m is not None and m.get_srcSystem() == sysid:
            got.setdefault(m.get_type(), m)
    assert set(got) == set(types), (types, got)
    return got


def ack(conn, sysid, command, timeout=PATIENCE):
    return recv(conn, "COMMAND_ACK", sysid, timeout, cond=lambda m: m.command == command).result


def _every_vehicle_streams_the_stock_set(gcs) -> None:
    seen, types = set(), {}
    end = time.monotonic() + PATIENCE
    want = {"HEARTBEAT", "SYS_STATUS", "BATTERY_STATUS", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED",
            "HOME_POSITION", "EXTENDED_SYS_STATE", "ATTITUDE", "SYSTEM_TIME", "NAMED_VALUE_INT"}
    while time.monotonic() < end and not (len(seen) == 4 and all(want <= t for t in types.values())):
        m = gcs.recv_match(blocking=True, timeout=0.1)
        if m is not None:
            seen.add(m.get_srcSystem())
            types.setdefault(m.get_srcSystem(), set()).add(m.get_type())
    assert seen == {1, 2, 3, 4}
    assert all(want <= t for t in types.values()), types


def _a_vehicle_on_the_ground_reads_as_arducopter_does(gcs) -> None:
    hb = recv(gcs, "HEARTBEAT", 2)
    assert (hb.type, hb.autopilot, hb.custom_mode) == (M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0)
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    bat = recv(gcs, "BATTERY_STATUS", 2)
    assert bat.battery_remaining == 100 and bat.energy_consumed == 0 and sum(bat.voltages[:4]) == pytest.approx(16800, abs=4)
    pos = recv(gcs, "GLOBAL_POSITION_INT", 2)
    lat, lon = home_latlon(S)
    assert (pos.lat, pos.lon, pos.relative_alt) == (round(float(lat) * 1e7), round(float(lon) * 1e7), 0)
    assert recv(gcs, "EXTENDED_SYS_STATE", 2).landed_state == M.MAV_LANDED_STATE_ON_GROUND
    assert recv(gcs, "SYS_STATUS", 2).voltage_battery == 16800


def _take_off_and_fly_one_cell(gcs, fleet) -> None:
    t = gcs.mav
    # a command for system 9 (nobody) and one for system 3 must not move system 2
    t.command_long_send(9, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    t.command_long_send(3, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, CopterMode.GUIDED, 0, 0, 0, 0, 0)
    assert ack(gcs, 3, M.MAV_CMD_DO_SET_MODE) == M.MAV_RESULT_ACCEPTED
    assert fleet.vehicles[1].mode == CopterMode.STABILIZE and not any(v.armed for v in fleet.vehicles)
    # GUIDED by SET_MODE (acked as command 11, like ArduCopter), arm, take off
    t.set_mode_send(2, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, CopterMode.GUIDED)
    assert ack(gcs, 2, 11) == M.MAV_RESULT_ACCEPTED
    t.command_long_send(2, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    assert ack(gcs, 2, M.MAV_CMD_COMPONENT_ARM_DISARM) == M.MAV_RESULT_ACCEPTED
    hb = recv(gcs, "HEARTBEAT", 2, cond=lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb.custom_mode == CopterMode.GUIDED and hb.system_status == M.MAV_STATE_ACTIVE
    assert mavutil.mode_string_v10(hb) == "GUIDED"  # pymavlink's ArduCopter mode table reads it
    t.command_long_send(2, 1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, S.altitude_m)
    assert ack(gcs, 2, M.MAV_CMD_NAV_TAKEOFF) == M.MAV_RESULT_ACCEPTED
    recv(gcs, "LOCAL_POSITION_NED", 2, cond=lambda m: abs(m.z + S.altitude_m) < 0.01)
    assert recv(gcs, "EXTENDED_SYS_STATE", 2).landed_state == M.MAV_LANDED_STATE_IN_AIR
    # fly to cell (1, 2)
    n, e = cell_to_ned(S, 1, 2)
    t.set_position_target_local_ned_send(0, 2, 1, M.MAV_FRAME_LOCAL_NED, POSITION_ONLY_MASK, n, e, -S.altitude_m,
                                         0, 0, 0, 0, 0, 0, 0, 0)
    mid = recv(gcs, "LOCAL_POSITION_NED", 2, cond=lambda m: abs(m.vx) + abs(m.vy) > 1)
    assert np.hypot(mid.vx, mid.vy) == pytest.approx(S.speed_mps, rel=1e-3)
    at = recv(gcs, "LOCAL_POSITION_NED", 2, cond=lambda m: np.hypot(m.x - n, m.y - e) < 0.01)
    assert at.vx == 0 and at.vy == 0
    gp = recv(gcs, "GLOBAL_POSITION_INT", 2)
    assert gp.relative_alt == pytest.approx(S.altitude_m * 1000, abs=1)


def _every_command_is_answered(gcs) -> None:
    """Every command gets an ACK; unknown ones UNSUPPORTED; requested messages come with it."""
    t = gcs.mav
    for cmd, params, reply in ((M.MAV_CMD_REQUEST_MESSAGE, (M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,), "AUTOPILOT_VERSION"),
                               (M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, (1,), "AUTOPILOT_VERSION"),
                               (M.MAV_CMD_GET_HOME_POSITION, (), "HOME_POSITION"),
                               (M.MAV_CMD_GET_MESSAGE_INTERVAL, (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,), "MESSAGE_INTERVAL")):
        t.command_long_send(2, 1, cmd, 0, *(list(params) + [0] * (7 - len(params))))
        got = collect(gcs, 2, ["COMMAND_ACK", reply])
        assert got["COMMAND_ACK"].command == cmd and got["COMMAND_ACK"].result == M.MAV_RESULT_ACCEPTED
        if reply == "AUTOPILOT_VERSION":
            av = got[reply]
            assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 and av.flight_sw_version >> 24 == 4
        if reply == "MESSAGE_INTERVAL":
            assert got[reply].interval_us == 250_000  # 4 Hz position by default
    for cmd, params, result in (
        (M.MAV_CMD_SET_MESSAGE_INTERVAL, (M.MAVLINK_MSG_ID_ATTITUDE, 100000), M.MAV_RESULT_ACCEPTED),
        (M.MAV_CMD_IMAGE_START_CAPTURE, (0, 0, 0), M.MAV_RESULT_ACCEPTED),
        (M.MAV_CMD_IMAGE_STOP_CAPTURE, (), M.MAV_RESULT_ACCEPTED),
        (M.MAV_CMD_REQUEST_MESSAGE, (9999,), M.MAV_RESULT_UNSUPPORTED),
        (M.MAV_CMD_USER_1, (), M.MAV_RESULT_UNSUPPORTED),
        (M.MAV_CMD_DO_SET_MODE, (1, 77), M.MAV_RESULT_FAILED),
        (M.MAV_CMD_COMPONENT_ARM_DISARM, (0,), M.MAV_RESULT_FAILED),  # no disarm in flight
        (M.MAV_CMD_NAV_RETURN_TO_LAUNCH, (), M.MAV_RESULT_ACCEPTED),
    ):
        p = list(params) + [0] * (7 - len(params))
        t.command_long_send(2, 1, cmd, 0, *p)
        assert ack(gcs, 2, cmd) == result, cmd


def _rtl_lands_home_and_parameters_answer(gcs, fleet) -> None:
    t = gcs.mav
    recv(gcs, "HEARTBEAT", 2, cond=lambda m: m.custom_mode == CopterMode.RTL)
    # RTL brings it home and lands it (disarmed on landing, like ArduCopter)
    recv(gcs, "HEARTBEAT", 2, cond=lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    v = fleet.vehicles[1]
    assert v.landed and v.cell == S.base_xy
    # parameters and the mission list answer so ground stations do not hang
    t.param_request_list_send(2, 1)
    first = recv(gcs, "PARAM_VALUE", 2)
    assert first.param_count >= 10
    t.param_request_read_send(2, 1, b"BATT_CAPACITY", -1)
    pv = recv(gcs, "PARAM_VALUE", 2, cond=lambda m: m.param_id == "BATT_CAPACITY")
    assert pv.param_value == pytest.approx(S.battery_wh / 14.8 * 1000, abs=1)
    t.mission_request_list_send(2, 1)
    assert recv(gcs, "MISSION_COUNT", 2).count == 0


@pytest.mark.slow
def test_plain_pymavlink_client_sees_every_vehicle_and_flies_one():
    port = free_udp_port()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=GCS_SYSTEM,
                                     source_component=GCS_COMPONENT, dialect="common")
    gcs.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)  # a busy test machine may pause us
    try:
        with Fleet(S, speed=6, outs=[("127.0.0.1", port)]) as fleet:
            _every_vehicle_streams_the_stock_set(gcs)
            _a_vehicle_on_the_ground_reads_as_arducopter_does(gcs)
            _take_off_and_fly_one_cell(gcs, fleet)
            _every_command_is_answered(gcs)
            _rtl_lands_home_and_parameters_answer(gcs, fleet)
    finally:
        gcs.close()


def test_battery_drains_as_the_energy_model_says_over_a_scripted_flight():
    speed = 40.0
    s = presets.get("tiny").replace(n_drones=1, n_tasks=1, task_cells=(0,), grid_size=5, task_length=1)
    # a long companion-link timeout: the pilot sends no heartbeats between its commands here
    with simulated_fleet_and_pilot(s, speed=speed, vehicle_config=VehicleConfig(link_timeout_s=600)) as (fleet, pilot):
        pilot.take_off_all(s)
        for mid in (M.MAVLINK_MSG_ID_SYSTEM_TIME, M.MAVLINK_MSG_ID_BATTERY_STATUS):
            assert pilot.command(1, M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 100_000) == M.MAV_RESULT_ACCEPTED

        def sample():
            """(simulated s, energy_consumed J) from a SYSTEM_TIME and the BATTERY_STATUS right after it."""
            n0 = pilot.counts.get((1, "BATTERY_STATUS"), 0)
            pilot.wait(lambda: pilot.counts.get((1, "BATTERY_STATUS"), 0) >= n0 + 2, 5)
            return pilot.get(1, "SYSTEM_TIME").time_boot_ms / 1000.0, pilot.get(1, "BATTERY_STATUS").energy_consumed * 100.0

        ta, ea = sample()
        legs = [(0, 0), (0, 4), (2, 2), (4, 0), (4, 4), (3, 4), (0, 0), (4, 4)] * 3
        pos = np.array(cell_to_ned(s, 4, 4), float)
        flying = 0.0
        for x, y in legs:
            target = np.array(cell_to_ned(s, x, y), float)
            pilot.goto_cell(1, s, x, y)
            flying += np.hypot(*(target - pos)) / s.speed_mps
            pos = target
            assert pilot.wait(lambda: np.hypot(pilot.get(1, "LOCAL_POSITION_NED").x - target[0],
                                               pilot.get(1, "LOCAL_POSITION_NED").y - target[1]) < 1e-3, 10)
        tb, eb = sample()
        hover_w, forward_w = s.p_hover * s.unit_watts, s.p_forward * s.unit_watts
        expected = (tb - ta) * hover_w + flying * (forward_w - hover_w)
        assert eb - ea == pytest.approx(expected, rel=0.01)
        assert expected > 20_000  # long enough that the 100 J carrier resolution is well inside 1 %
        bat = pilot.get(1, "BATTERY_STATUS")
        truth = fleet.vehicles[0].battery
        assert bat.battery_remaining == pytest.approx(100 * truth.soc, abs=1)
        assert bat.current_consumed == pytest.approx(truth.charge_mah, abs=2)
        # the companion's view of the battery in policy units (docs/mavlink.md)
        units = s.battery - bat.energy_consumed * 100 / s.joules_per_unit
        assert units == pytest.approx(fleet.vehicles[0].battery_units, abs=1.5)


def test_companion_link_failsafe_loiter_then_rtl_over_the_network():
    speed = 10.0
    with simulated_fleet_and_pilot(S, speed=speed) as (fleet, pilot):
        pilot.take_off_all(S, sysids=[1])
        pilot.goto_cell(1, S, 2, 2)
        pilot.wait(lambda: fleet.vehicles[0].cell == (2, 2), 5)
        pilot.keepalive.clear()  # the companion goes silent (its last heartbeat was < 1 s ago)
        quiet = pilot.sim_time()
        assert pilot.wait(lambda: pilot.get(1, "HEARTBEAT").custom_mode == CopterMode.LOITER, 5)
        assert pilot.get(1, "HEARTBEAT").system_status == M.MAV_STATE_CRITICAL
        assert pilot.wait(lambda: pilot.get(1, "HEARTBEAT").custom_mode == CopterMode.RTL, 5)

        def said(word):
            return next(t for (k, text), t in zip(pilot.texts, pilot.text_times) if k == 1 and word in text)

        loiter_at, rtl_at = said("LOITER"), said("RTL")
        assert 3.9 <= loiter_at - quiet <= 5.5
        assert 9.8 <= rtl_at - loiter_at <= 10.5
        assert pilot.wait(lambda: fleet.vehicles[0].landed, 10) and fleet.vehicles[0].cell == S.base_xy


@pytest.mark.slow
def test_battery_failsafe_and_faster_drain_fault_over_the_network():
    speed = 30.0
    config = VehicleConfig(link_timeout_s=600)  # this test is about the battery, not the link
    with simulated_fleet_and_pilot(S, speed=speed, faults="1:drain=5", vehicle_config=config) as (fleet, pilot):
        pilot.take_off_all(S, sysids=[1, 2])
        pilot.goto_cell(1, S, 0, 0)
        pilot.goto_cell(2, S, 0, 0)
        assert pilot.wait(lambda: pilot.get(1, "HEARTBEAT").custom_mode == CopterMode.RTL, 10)
        assert any("Battery failsafe" in text for sysid, text in pilot.texts if sysid == 1)
        assert pilot.wait(lambda: pilot.get(1, "BATTERY_STATUS").charge_state != M.MAV_BATTERY_CHARGE_STATE_OK, 2)
        assert not pilot.get(1, "SYS_STATUS").onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_BATTERY
        # the reserve was computed for the modelled drain: at 5x the pack runs dry on the way home
        assert pilot.wait(lambda: fleet.vehicles[0].landed, 10)
        report = fleet.report()
        d1, d2 = report["drones"][0], report["drones"][1]
        kinds = [v["kind"] for v in d1["violations"]]
        assert "battery_empty" in kinds and d1["mode"] == "LAND"
        # drone 2 drains as modelled: 5x less than drone 1 over the same time airborne
        assert d2["violations"] == [] and not d2["battery_failsafe"]
        ratio = d1["energy_used_j"] / d2["energy_used_j"]
        assert 2.0 < ratio <= 5.2  # 5x drain; a little more when drone 1 took off a tick earlier


def test_camera_capture_at_a_task_completes_units_and_progress_is_published():
    with simulated_fleet_and_pilot(S, speed=20) as (fleet, pilot):
        assert pilot.wait(lambda: pilot.progress.get("TASKS") == 4 and "T3_REM" in pilot.progress, 3)
        assert pilot.progress["T0_CELL"] == 6 and pilot.progress["T0_REM"] == 5
        pilot.take_off_all(S, sysids=[1])
        pilot.goto_cell(1, S, 1, 1)
        assert pilot.wait(lambda: fleet.vehicles[0].cell == (1, 1) and fleet.vehicles[0].vel == (0, 0, 0), 5)
        start = pilot.sim_time()
        assert pilot.capture(1, True) == M.MAV_RESULT_ACCEPTED
        assert pilot.wait(lambda: pilot.progress.get("T0_REM") == 3, 10)
        took = pilot.sim_time() - start
        assert 1.7 * S.step_seconds <= took <= 2.3 * S.step_seconds
        assert pilot.wait(lambda: pilot.progress.get("T0_REM") == 0, 10)
        pilot.capture(1, False)
        report = fleet.report()
        assert report["tasks"][0]["remaining"] == 0 and report["drones"][0]["units_done"] == 5
        assert report["tasks_done"] == 1
