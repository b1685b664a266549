"""Task progress, the one thing no standard message carries (docs/mavlink.md, "Task progress").

Every vehicle sends NAMED_VALUE_INT ``TASKS`` (the number of tasks), then for every task j
``T{j}_CELL`` (row-major cell index x * N + y) and ``T{j}_REM`` (units left), all stamped
with simulated ``time_boot_ms``. :func:`encode` builds those messages (the fleet and the
benchmarks send them); :class:`TaskBoard` is the receiving side (the companion's link).
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Iterable

from pymavlink.dialects.v20 import common as mavlink

COUNT_NAME = "TASKS"
#: no scenario has more tasks; a bigger count or index is a broken or hostile sender
MAX_TASKS = 256
#: remaining units above this cannot be true of any scenario
MAX_REMAINING = 1_000_000
_TASK_NAME = re.compile(r"T([0-9]+)_(CELL|REM)")


def cell_name(j: int) -> str:
    return f"T{j}_CELL"


def remaining_name(j: int) -> str:
    return f"T{j}_REM"


def cell_index(x: int, y: int, grid_size: int) -> int:
    """The row-major index the board carries for grid cell (x, y)."""
    return int(x) * grid_size + int(y)


def encode(time_boot_ms: int, tasks: Iterable[tuple[int, int]]) -> list:
    """NAMED_VALUE_INT messages for the whole board: ``tasks`` yields (cell index, units left)
    for task 0, 1, ...; ``TASKS`` goes first so a receiver knows what a complete board is."""
    tasks = list(tasks)
    ms = int(time_boot_ms) & 0xFFFFFFFF
    out = [mavlink.MAVLink_named_value_int_message(ms, COUNT_NAME.encode(), len(tasks))]
    for j, (cell, remaining) in enumerate(tasks):
        out.append(mavlink.MAVLink_named_value_int_message(ms, cell_name(j).encode(), int(cell)))
        out.append(mavlink.MAVLink_named_value_int_message(ms, remaining_name(j).encode(), int(remaining)))
    return out


def message_name(msg) -> str:
    """A NAMED_VALUE_INT's name as text (pymavlink gives str or bytes, NUL-padded)."""
    name = msg.name if isinstance(msg.name, str) else msg.name.decode("ascii", "replace")
    return name.rstrip("\x00")


@dataclass
class TaskBoard:
    """Shared task progress as heard from NAMED_VALUE_INT (receiving side)."""

    count: int | None = None
    cells: dict[int, int] = field(default_factory=dict)
    remaining: dict[int, int] = field(default_factory=dict)
    stamp_ms: dict[str, int] = field(default_factory=dict)  # per name: newest time_boot_ms applied
    updated_at: float | None = None

    def complete(self) -> bool:
        return self.count is not None and all(j in self.cells and j in self.remaining for j in range(self.count))

    def apply(self, name: str, value: int, time_boot_ms: int, now: float) -> str | None:
        """Take one value; returns None if applied, else why not ('stale_task_values',
        'invalid_values' or 'unknown_names', the companion link's counter names)."""
        if self.stamp_ms.get(name, -1) > time_boot_ms:
            return "stale_task_values"  # an older value arriving late never overwrites a newer one
        value = int(value)
        if name == COUNT_NAME:
            if not 1 <= value <= MAX_TASKS:
                return "invalid_values"
            self.count = value
        else:
            m = _TASK_NAME.fullmatch(name)
            if m is None:
                return "unknown_names"
            j = int(m.group(1))
            if j >= MAX_TASKS or not 0 <= value <= MAX_REMAINING:
                return "invalid_values"
            (self.cells if m.group(2) == "CELL" else self.remaining)[j] = value
        self.stamp_ms[name] = time_boot_ms
        self.updated_at = now
        return None
