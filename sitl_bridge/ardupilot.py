"""What makes a simulated vehicle look like ArduCopter to a ground station: flight
mode numbers, heartbeat flags, sensor bits, the capability bits and a small,
real-named parameter table. Numbers are ArduCopter's (Copter 4.x)."""
from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from wire.ids import CopterMode  # the mode numbers are the contract's (docs/mavlink.md); import it from wire


#: modes that simply hold position in the air (no pilot sticks in a simulation)
HOLD_MODES = frozenset({CopterMode.STABILIZE, CopterMode.ALT_HOLD, CopterMode.LOITER, CopterMode.BRAKE})
#: ArduCopter refuses to arm in these
NO_ARM_MODES = frozenset({CopterMode.RTL, CopterMode.LAND})

#: Copter 4.5.7 in AUTOPILOT_VERSION's encoding (major << 24 | minor << 16 | patch << 8 | FIRMWARE_VERSION_TYPE_OFFICIAL)
FLIGHT_SW_VERSION = (4 << 24) | (5 << 16) | (7 << 8) | 255

CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMPASS_CALIBRATION
)

S = mavlink
SENSORS_PRESENT = (
    S.MAV_SYS_STATUS_SENSOR_3D_GYRO | S.MAV_SYS_STATUS_SENSOR_3D_ACCEL | S.MAV_SYS_STATUS_SENSOR_3D_MAG
    | S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | S.MAV_SYS_STATUS_SENSOR_GPS
    | S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | S.MAV_SYS_STATUS_AHRS | S.MAV_SYS_STATUS_SENSOR_BATTERY
    | S.MAV_SYS_STATUS_PREARM_CHECK | S.MAV_SYS_STATUS_GEOFENCE
)
SENSOR_BATTERY = S.MAV_SYS_STATUS_SENSOR_BATTERY
SENSOR_GEOFENCE = S.MAV_SYS_STATUS_GEOFENCE

#: the force-disarm magic number of MAV_CMD_COMPONENT_ARM_DISARM param2
FORCE_DISARM = 21196

#: ArduCopter's home altitude in ArduPilot SITL (metres above mean sea level)
HOME_ALT_AMSL_M = 584.0


def base_mode(mode: CopterMode, armed: bool) -> int:
    """HEARTBEAT base_mode the way ArduCopter fills it."""
    flags = S.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | S.MAV_MODE_FLAG_STABILIZE_ENABLED
    if mode in (CopterMode.GUIDED, CopterMode.RTL, CopterMode.LAND):
        flags |= S.MAV_MODE_FLAG_GUIDED_ENABLED
    if armed:
        flags |= S.MAV_MODE_FLAG_SAFETY_ARMED
    return flags
