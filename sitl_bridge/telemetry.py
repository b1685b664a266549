"""What a vehicle says: MAVLink message builders from its state, and the per-message
stream schedule (rates on the simulated clock, changeable with SET_MESSAGE_INTERVAL).

Default rates are ArduCopter-like (SRn_* stream defaults, position at 4 Hz as a
companion needs). Task progress goes out as NAMED_VALUE_INT (docs/mavlink.md) at 1 Hz
and at once whenever a task's remaining length changes.
"""
from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from mission.geo import home_latlon, ned_to_latlon
from wire import taskboard

from .ardupilot import (CAPABILITIES, FLIGHT_SW_VERSION, HOME_ALT_AMSL_M, SENSOR_BATTERY, SENSOR_GEOFENCE,
                        SENSORS_PRESENT, base_mode)
from .vehicle import Vehicle
from .world import World

M = mavlink
#: message id -> default rate in Hz (simulated time)
DEFAULT_RATES_HZ = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 4.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 4.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 4.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.2,
}
PROGRESS_HZ = 1.0
PROGRESS_ID = M.MAVLINK_MSG_ID_NAMED_VALUE_INT
#: CAMERA_CAPTURE_STATUS: not streamed unless asked for (SET_MESSAGE_INTERVAL), as ArduPilot;
#: its image_count is the task units this vehicle's payload completed (docs/mavlink.md), also
#: sent at once when it changes while streamed
CAPTURE_ID = M.MAVLINK_MSG_ID_CAMERA_CAPTURE_STATUS


class Telemetry:
    """Builds one vehicle's messages; :meth:`due` returns what the schedule wants now."""

    def __init__(self, vehicle: Vehicle, world: World, unix0: float, rates_hz: dict[int, float] | None = None) -> None:
        self.v, self.world, self.unix0 = vehicle, world, unix0
        self.s = vehicle.s
        rates = dict(DEFAULT_RATES_HZ)
        rates.update(rates_hz or {})
        self.interval = {mid: (1.0 / hz if hz > 0 else None) for mid, hz in rates.items()}
        self.interval[PROGRESS_ID] = 1.0 / PROGRESS_HZ
        self.interval.setdefault(CAPTURE_ID, None)
        self.images_sent = 0
        self.next_due = {mid: 0.0 for mid in self.interval}
        self.progress_version = -1
        self.home_lat, self.home_lon = (float(x) for x in home_latlon(self.s))
        self.builders = {
            M.MAVLINK_MSG_ID_HEARTBEAT: self.heartbeat,
            M.MAVLINK_MSG_ID_SYS_STATUS: self.sys_status,
            M.MAVLINK_MSG_ID_SYSTEM_TIME: self.system_time,
            M.MAVLINK_MSG_ID_BATTERY_STATUS: self.battery_status,
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self.global_position,
            M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self.local_position,
            M.MAVLINK_MSG_ID_ATTITUDE: self.attitude,
            M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self.extended_sys_state,
            M.MAVLINK_MSG_ID_HOME_POSITION: self.home_position,
            M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self.autopilot_version,
            CAPTURE_ID: self.capture_status,
        }

    # ------------------------------------------------------------------ schedule
    def set_interval(self, msg_id: int, interval_us: float) -> bool:
        """SET_MESSAGE_INTERVAL semantics: -1 disables, 0 restores the default."""
        if msg_id not in self.builders or msg_id == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return False
        if interval_us == 0:
            hz = DEFAULT_RATES_HZ.get(msg_id, 0.0)
            self.interval[msg_id] = 1.0 / hz if hz else None
        elif interval_us < 0:
            self.interval[msg_id] = None
        else:
            self.interval[msg_id] = interval_us / 1e6
        self.next_due[msg_id] = 0.0
        return True

    def interval_us(self, msg_id: int) -> int:
        iv = self.interval.get(msg_id)
        return -1 if iv is None else int(iv * 1e6)

    def due(self, now: float) -> list:
        out = []
        for mid, iv in self.interval.items():
            if iv is None or now < self.next_due[mid]:
                continue
            # next slot on the rate's grid; a late tick skips missed slots instead of bursting
            self.next_due[mid] = max(self.next_due[mid] + iv, now + 0.5 * iv)
            if mid == PROGRESS_ID:
                out.extend(self.progress(now))
            else:
                out.append(self.builders[mid](now))
        if self.world.version != self.progress_version:  # a task changed: tell everyone at once
            out.extend(self.progress(now))
        if self.interval[CAPTURE_ID] is not None and self.v.stats.units_done != self.images_sent:
            out.append(self.capture_status(now))
        while self.v.texts:
            sev, text = self.v.texts.pop(0)
            out.append(M.MAVLink_statustext_message(sev, text.encode()))
        return out

    # ------------------------------------------------------------------ builders
    @staticmethod
    def _ms(now: float) -> int:
        return int(now * 1000) & 0xFFFFFFFF

    def heartbeat(self, now: float):
        v = self.v
        if v.battery.left_j <= 0:
            status = M.MAV_STATE_EMERGENCY
        elif v.in_failsafe:
            status = M.MAV_STATE_CRITICAL
        else:
            status = M.MAV_STATE_ACTIVE if v.armed else M.MAV_STATE_STANDBY
        return M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                           base_mode(v.mode, v.armed), int(v.mode), status, 3)

    def sys_status(self, now: float):
        b = self.v.battery
        health = SENSORS_PRESENT
        if self.v.battery_failsafe or b.left_j <= 0:
            health &= ~SENSOR_BATTERY
        if "out_of_fence" in self.v._active:
            health &= ~SENSOR_GEOFENCE
        return M.MAVLink_sys_status_message(SENSORS_PRESENT, SENSORS_PRESENT, health, 0,
                                            int(b.voltage * 1000), int(b.current_a * 100), b.remaining_pct,
                                            0, 0, 0, 0, 0, 0)

    def system_time(self, now: float):
        return M.MAVLink_system_time_message(int((self.unix0 + now) * 1e6), self._ms(now))

    def battery_status(self, now: float):
        b = self.v.battery
        cell_mv = int(b.voltage / 4 * 1000)
        voltages = [cell_mv] * 4 + [65535] * 6
        pct = b.remaining_pct
        if b.left_j <= 0:
            state = M.MAV_BATTERY_CHARGE_STATE_EMERGENCY
        elif self.v.battery_failsafe:
            state = M.MAV_BATTERY_CHARGE_STATE_LOW
        else:
            state = M.MAV_BATTERY_CHARGE_STATE_OK
        # energy_consumed in hJ is the precise carrier (docs/mavlink.md)
        return M.MAVLink_battery_status_message(0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 32767,
                                                voltages, int(b.current_a * 100), int(round(b.charge_mah)),
                                                int(round(b.used_j / 100.0)), pct, b.time_remaining_s(), state,
                                                [0, 0, 0, 0], 0, 0)

    def global_position(self, now: float):
        v = self.v
        lat, lon = ned_to_latlon(self.s, v.north, v.east)
        vn, ve, vd = v.vel
        hdg = int(math.degrees(v.heading) % 360 * 100)
        return M.MAVLink_global_position_int_message(self._ms(now), int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)),
                                                     int((HOME_ALT_AMSL_M + v.alt) * 1000), int(v.alt * 1000),
                                                     int(vn * 100), int(ve * 100), int(vd * 100), hdg)

    def local_position(self, now: float):
        v = self.v
        return M.MAVLink_local_position_ned_message(self._ms(now), v.north, v.east, -v.alt, *v.vel)

    def attitude(self, now: float):
        v = self.v
        moving = abs(v.vel[0]) + abs(v.vel[1]) > 1e-6
        pitch = -self.s.airframe.pitch_rad if moving else 0.0  # nose down in steady forward flight
        yaw = math.atan2(math.sin(v.heading), math.cos(v.heading))
        return M.MAVLink_attitude_message(self._ms(now), 0.0, pitch, yaw, 0.0, 0.0, 0.0)

    def extended_sys_state(self, now: float):
        v = self.v
        if v.landed:
            state = M.MAV_LANDED_STATE_ON_GROUND
        elif v.taking_off:
            state = M.MAV_LANDED_STATE_TAKEOFF
        elif v.rtl_stage == "land":
            state = M.MAV_LANDED_STATE_LANDING
        else:
            state = M.MAV_LANDED_STATE_IN_AIR
        return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, state)

    def home_position(self, now: float):
        return M.MAVLink_home_position_message(int(round(self.home_lat * 1e7)), int(round(self.home_lon * 1e7)),
                                               int(HOME_ALT_AMSL_M * 1000), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
                                               0.0, 0.0, 0.0, int(now * 1e6))

    def autopilot_version(self, now: float):
        zeros8 = [0] * 8
        return M.MAVLink_autopilot_version_message(CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, zeros8, zeros8, zeros8,
                                                   0x1209, 0x5740, 0x4D4F444E0000 + self.v.sysid, [0] * 18)

    def capture_status(self, now: float):
        self.images_sent = self.v.stats.units_done
        return M.MAVLink_camera_capture_status_message(self._ms(now), 1 if self.v.capturing else 0, 0, 0.0, 0, 0.0,
                                                       self.v.stats.units_done)

    def progress(self, now: float) -> list:
        """NAMED_VALUE_INT task progress: TASKS, then T{j}_CELL and T{j}_REM for every task."""
        self.progress_version = self.world.version
        n = self.s.grid_size
        # world.tasks[j].index == j (sitl_bridge/world.py), the board's task numbering
        return taskboard.encode(self._ms(now), [(taskboard.cell_index(*t.cell, n), t.remaining) for t in self.world.tasks])
