"""The fleet network's message set and what a companion shows the operator
(docs/mavlink.md, "The fleet network", "What the operator sees").

On the fleet network every companion (system k+1, component 191) shares what the policy
needs of its own drone, in standard messages where one fits:
* HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER), 1 Hz: it is alive;
* LOCAL_POSITION_NED, its vehicle's, re-sent as each new one arrives (the grid cell);
* BATTERY_STATUS, its vehicle's (``energy_consumed`` in hJ: the battery units);
* NAMED_VALUE_INT ``D{j}`` = the units of task j this drone has completed (a running total,
  so a lost message is repaired by the next): at once for a task whose total changed, and at
  1 Hz for every task with a nonzero total (zero is every receiver's default).
No standard message carries per-task progress; every other field is the standard one.
The task list itself is the mission file every companion is given.

To the operator (the vehicle link, so any ground station behind it sees it): STATUSTEXT on
every phase change, veto, hold and failsafe, and per decision NAMED_VALUE_FLOAT ``ACTION``
(the executed action 0..9; -1 a hold, -2 parked) and ``RESERVE`` (battery units above the
return reserve).
"""
from __future__ import annotations

import re

from pymavlink.dialects.v20 import common as mavlink

DONE_PATTERN = re.compile(r"D([0-9]{1,3})")
ACTION_NAME, RESERVE_NAME = "ACTION", "RESERVE"
HOLD_ACTION, PARK_ACTION = -1, -2
#: how often a companion re-sends its task totals (simulated Hz), besides at once on a change
DONE_HZ = 1.0


def done_name(j: int) -> str:
    return f"D{j}"


def task_of(name: str) -> int | None:
    """``D{j}`` -> j, else None."""
    m = DONE_PATTERN.fullmatch(name)
    return None if m is None else int(m.group(1))


def done_fields(time_boot_ms: int, done, only=None) -> list[tuple]:
    """The fields (time_boot_ms, name, value) of NAMED_VALUE_INT ``D{j}`` for every task j (or the
    tasks in ``only``) of the totals ``done``: what a companion packs straight into frames."""
    ms = int(time_boot_ms) & 0xFFFFFFFF
    tasks = range(len(done)) if only is None else only
    return [(ms, done_name(j).encode(), int(done[j])) for j in tasks]


def encode_done(time_boot_ms: int, done, only=None) -> list:
    """:func:`done_fields` as pymavlink messages."""
    return [mavlink.MAVLink_named_value_int_message(*f) for f in done_fields(time_boot_ms, done, only)]
