"""Who is who and what the numbers mean on the link (docs/mavlink.md, "Who is who", "Commands")."""
from __future__ import annotations

from enum import Enum, IntEnum

from pymavlink.dialects.v20 import common as mavlink

#: the vehicle's own autopilot (MAV_COMP_ID_AUTOPILOT1)
VEHICLE_COMPONENT = mavlink.MAV_COMP_ID_AUTOPILOT1  # 1
#: drone k's companion computer, `modn onboard` (MAV_COMP_ID_ONBOARD_COMPUTER)
COMPANION_COMPONENT = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
#: a ground station
GCS_SYSTEM, GCS_COMPONENT = 255, 190
#: the most vehicles one network addresses (system ids 1..250; 255 is the ground station)
MAX_VEHICLES = 250

#: SET_POSITION_TARGET_*: use the position only, ignore velocity, acceleration, yaw and yaw rate
POSITION_ONLY_MASK = 0x0DF8
#: SET_POSITION_TARGET_* type_mask bits saying x, y or z is ignored (then it is not a position target)
POSITION_IGNORED_BITS = 0b111


def sysid_of(drone: int) -> int:
    """Drone k (0-based scenario index) is system k + 1."""
    return drone + 1


class CopterMode(IntEnum):
    """ArduCopter custom_mode numbers (Copter 4.x) the contract and the simulated vehicles use."""

    STABILIZE = 0
    ALT_HOLD = 2
    GUIDED = 4
    LOITER = 5
    RTL = 6
    LAND = 9
    BRAKE = 17


class LinkDirection(str, Enum):
    """A packet's way over one vehicle's radio link: 'up' to the vehicle, 'down' from it.
    A str enum so reports and fault specs keep their plain words."""

    UP = "up"
    DOWN = "down"

    def __str__(self) -> str:
        return self.value


class CommandState(str, Enum):
    """Where one acknowledged COMMAND_LONG stands (onboard/vehicle.py ``Pending.tick``)."""

    WAITING = "waiting"    # sent (or about to be), no final answer yet
    ACKED = "acked"        # accepted (or in progress)
    REJECTED = "rejected"  # a final refusal (anything but TEMPORARILY_REJECTED)
    GAVE_UP = "gave_up"    # sent ``tries`` times without an answer

    def __str__(self) -> str:
        return self.value
