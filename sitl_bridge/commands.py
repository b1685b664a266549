"""What a vehicle does with what it hears: COMMAND_LONG / COMMAND_INT (each answered with
COMMAND_ACK, anything unknown UNSUPPORTED), SET_MODE, GUIDED position targets, and the
minimal parameter and mission-list answers that keep ground stations from hanging.

Messages reach a vehicle only if their target_system is its system id (or 0); a
target_component other than 0 or 1 (the autopilot) is someone else's and ignored.
"""
from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from mission.geo import latlon_to_ned
from wire.ids import COMPANION_COMPONENT, POSITION_IGNORED_BITS, VEHICLE_COMPONENT, CopterMode

from .ardupilot import FORCE_DISARM, HOME_ALT_AMSL_M
from .telemetry import Telemetry
from .vehicle import Vehicle

M = mavlink
SET_MODE_MSG_ID = M.MAVLINK_MSG_ID_SET_MODE  # ArduCopter acks SET_MODE with command = 11


def parameters(v: Vehicle) -> dict[str, float]:
    """A small, real-named ArduCopter parameter table describing this vehicle."""
    s, c = v.s, v.cfg
    return {
        "SYSID_THISMAV": v.sysid, "SYSID_MYGCS": 255, "FRAME_CLASS": 1, "FRAME_TYPE": 1,
        "BATT_MONITOR": 4, "BATT_CAPACITY": round(v.battery.capacity_mah), "BATT_FS_LOW_ACT": 2,
        "FS_GCS_ENABLE": 1, "FS_GCS_TIMEOUT": c.link_timeout_s, "FENCE_ENABLE": 1, "FENCE_ACTION": 1,
        "FENCE_ALT_MAX": c.fence_alt_max_m, "RTL_ALT": s.altitude_m * 100, "WPNAV_SPEED": s.speed_mps * 100,
        "WPNAV_SPEED_UP": c.climb_mps * 100, "WPNAV_SPEED_DN": c.descent_mps * 100, "LAND_SPEED": c.land_mps * 100,
        "DISARM_DELAY": c.disarm_delay_s,
    }


class CommandHandler:
    def __init__(self, vehicle: Vehicle, telemetry: Telemetry) -> None:
        self.v, self.tm = vehicle, telemetry
        self.params = parameters(vehicle)
        self.handlers = {
            "HEARTBEAT": self._heartbeat,
            "COMMAND_LONG": self._command_long,
            "COMMAND_INT": self._command_int,
            "SET_MODE": self._set_mode_msg,
            "SET_POSITION_TARGET_LOCAL_NED": self._target_local,
            "SET_POSITION_TARGET_GLOBAL_INT": self._target_global,
            "PARAM_REQUEST_LIST": self._param_list,
            "PARAM_REQUEST_READ": self._param_read,
            "PARAM_SET": self._param_set,
            "MISSION_REQUEST_LIST": self._mission_list,
            "MISSION_COUNT": self._mission_upload,
            "MISSION_CLEAR_ALL": self._mission_clear,
            "PING": self._ping,
        }

    def addressed(self, msg) -> bool:
        """True if this vehicle should act on ``msg``."""
        ts = getattr(msg, "target_system", None)
        if ts is None:
            return msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == self.v.sysid
        if ts not in (0, self.v.sysid):
            return False
        return getattr(msg, "target_component", 0) in (0, VEHICLE_COMPONENT)

    def handle(self, msg, now: float) -> list:
        """Act on one message addressed to this vehicle; returns the replies."""
        fn = self.handlers.get(msg.get_type())
        if fn is None:
            return []
        if msg.get_srcSystem() == self.v.sysid and msg.get_srcComponent() == COMPANION_COMPONENT:
            self.v.heard_companion(now)  # heartbeat, setpoint or command: the companion is alive
        return fn(msg, now)

    # ------------------------------------------------------------------ commands
    def _ack(self, msg, command: int, result: int):
        return M.MAVLink_command_ack_message(command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())

    def _heartbeat(self, msg, now):
        return []

    def _ping(self, msg, now):
        """A ping request (target 0/0) is answered to its sender, as ArduPilot does. On the
        simulated shared network only this vehicle's own system answers it, so one
        companion's ping does not make every vehicle of the fleet reply."""
        if (msg.target_system, msg.target_component) != (0, 0) or msg.get_srcSystem() != self.v.sysid:
            return []
        return [M.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent())]

    def _command_long(self, msg, now):
        p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        return self._command(msg, msg.command, p, now, frame=None)

    def _command_int(self, msg, now):
        p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z]
        return self._command(msg, msg.command, p, now, frame=msg.frame)

    def _command(self, msg, cmd: int, p: list, now: float, frame) -> list:
        v, extra = self.v, []
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            result = v.arm(now) if p[0] >= 0.5 else v.disarm(force=int(p[1]) == FORCE_DISARM)
        elif cmd == M.MAV_CMD_DO_SET_MODE:
            result = (v.set_mode(int(p[1]), now) if int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                      else M.MAV_RESULT_UNSUPPORTED)
        elif cmd == M.MAV_CMD_NAV_TAKEOFF:
            result = v.takeoff(float(p[6]), now)
        elif cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result = v.set_mode(CopterMode.RTL, now)
        elif cmd == M.MAV_CMD_NAV_LAND:
            result = v.set_mode(CopterMode.LAND, now)
        elif cmd == M.MAV_CMD_IMAGE_START_CAPTURE:
            result = v.start_capture()
        elif cmd == M.MAV_CMD_IMAGE_STOP_CAPTURE:
            result = v.stop_capture()
        elif cmd == M.MAV_CMD_REQUEST_MESSAGE:
            builder = self.tm.builders.get(int(p[0]))
            result = M.MAV_RESULT_ACCEPTED if builder else M.MAV_RESULT_UNSUPPORTED
            extra = [builder(now)] if builder else []
        elif cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result, extra = M.MAV_RESULT_ACCEPTED, [self.tm.autopilot_version(now)]
        elif cmd == M.MAV_CMD_GET_HOME_POSITION:
            result, extra = M.MAV_RESULT_ACCEPTED, [self.tm.home_position(now)]
        elif cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            ok = self.tm.set_interval(int(p[0]), float(p[1]))
            result = M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_UNSUPPORTED
        elif cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(p[0])
            result = M.MAV_RESULT_ACCEPTED if mid in self.tm.builders else M.MAV_RESULT_UNSUPPORTED
            extra = [M.MAVLink_message_interval_message(mid, self.tm.interval_us(mid) if mid in self.tm.interval else 0)]
        elif cmd == M.MAV_CMD_DO_REPOSITION and frame is not None:
            result = self._reposition(p, frame)
        else:
            result = M.MAV_RESULT_UNSUPPORTED
        return [self._ack(msg, cmd, result)] + extra

    def _reposition(self, p, frame) -> int:
        """QGC's 'go to location' (COMMAND_INT, lat/lon in 1e7 degrees)."""
        if self.v.mode != CopterMode.GUIDED:
            self.v.set_mode(CopterMode.GUIDED, 0.0)
        alt = self._relative_alt(float(p[6]), frame)
        north, east = latlon_to_ned(self.v.s, p[4] / 1e7, p[5] / 1e7)
        return M.MAV_RESULT_ACCEPTED if self.v.goto(float(north), float(east), alt) else M.MAV_RESULT_FAILED

    @staticmethod
    def _relative_alt(alt: float, frame: int) -> float:
        if frame in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT):
            return alt - HOME_ALT_AMSL_M
        return alt

    def _set_mode_msg(self, msg, now):
        if not msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return [self._ack(msg, SET_MODE_MSG_ID, M.MAV_RESULT_UNSUPPORTED)]
        return [self._ack(msg, SET_MODE_MSG_ID, self.v.set_mode(msg.custom_mode, now))]

    # ------------------------------------------------------------------ GUIDED targets (not acked, as ArduCopter)
    def _target_local(self, msg, now):
        if msg.type_mask & POSITION_IGNORED_BITS:
            return []  # velocity / acceleration control is not simulated
        v = self.v
        if msg.coordinate_frame == M.MAV_FRAME_LOCAL_NED:
            north, east, down = msg.x, msg.y, msg.z
        elif msg.coordinate_frame == M.MAV_FRAME_LOCAL_OFFSET_NED:
            north, east, down = v.north + msg.x, v.east + msg.y, -v.alt + msg.z
        elif msg.coordinate_frame == M.MAV_FRAME_BODY_OFFSET_NED:
            c, s = math.cos(v.heading), math.sin(v.heading)
            north, east, down = v.north + c * msg.x - s * msg.y, v.east + s * msg.x + c * msg.y, -v.alt + msg.z
        else:
            return []
        v.goto(north, east, -down)
        return []

    def _target_global(self, msg, now):
        if msg.type_mask & POSITION_IGNORED_BITS:
            return []
        if msg.coordinate_frame not in (M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                        M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_RELATIVE_ALT):
            return []
        north, east = latlon_to_ned(self.v.s, msg.lat_int / 1e7, msg.lon_int / 1e7)
        self.v.goto(float(north), float(east), self._relative_alt(msg.alt, msg.coordinate_frame))
        return []

    # ------------------------------------------------------------------ parameters and mission list
    def _param_value(self, index: int):
        name = list(self.params)[index]
        return M.MAVLink_param_value_message(name.encode(), float(self.params[name]), M.MAV_PARAM_TYPE_REAL32,
                                             len(self.params), index)

    def _param_list(self, msg, now):
        return [self._param_value(i) for i in range(len(self.params))]

    def _param_read(self, msg, now):
        names = list(self.params)
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id.decode().rstrip("\x00")
        if msg.param_index >= 0:
            return [self._param_value(msg.param_index)] if msg.param_index < len(names) else []
        return [self._param_value(names.index(name))] if name in self.params else []

    def _param_set(self, msg, now):
        """Stored and echoed, so ground stations see their write; the simulation's behaviour
        is configured by the scenario and the fleet, not by parameters."""
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id.decode().rstrip("\x00")
        if name not in self.params or name == "SYSID_THISMAV":
            return []
        self.params[name] = float(msg.param_value)
        return [self._param_value(list(self.params).index(name))]

    def _mission_list(self, msg, now):
        return [M.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(), 0, msg.mission_type)]

    def _mission_upload(self, msg, now):
        return [M.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                              M.MAV_MISSION_UNSUPPORTED, msg.mission_type)]

    def _mission_clear(self, msg, now):
        return [M.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                              M.MAV_MISSION_ACCEPTED, msg.mission_type)]
