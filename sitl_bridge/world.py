"""Ground truth the fleet holds: where the tasks are, how much of each is left, and the
rule that turns capture time into completed units.

A vehicle capturing (MAV_CMD_IMAGE_START_CAPTURE) within ``cell_size_m / 4`` of an
unfinished task's centre completes one unit for each ``step_seconds`` of continuous
capture there. A unit is credited once the session reaches ``(n - tolerance)`` steps,
so a companion that captures for one time step on a slightly jittery clock still gets
its unit. Vehicles are credited in system-id order within one tick, so when one unit is
left and two drones execute it, the first one gets it (docs/mission.md, "Step semantics").
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mission import Missions, Scenario
from mission.geo import cell_to_ned

CAPTURE_TOLERANCE = 0.1  # of a step: timing slack on the capture session


@dataclass
class Task:
    index: int
    cell: tuple[int, int]
    length: int
    north: float
    east: float
    remaining: int = field(init=False)
    done_at_s: float | None = None

    def __post_init__(self) -> None:
        self.remaining = self.length


@dataclass
class CaptureSession:
    task: int  # task index the session counts for
    seconds: float = 0.0
    credited: int = 0


class World:
    def __init__(self, scenario: Scenario, missions: Missions, tolerance: float = CAPTURE_TOLERANCE) -> None:
        missions.check(scenario)
        if len(missions) != 1:
            raise ValueError(f"the fleet flies one mission at a time (got {len(missions)})")
        self.scenario = scenario
        self.tolerance = float(tolerance)
        xy, lengths = missions.task_xy[0], missions.lengths[0]
        north, east = cell_to_ned(scenario, xy[:, 0], xy[:, 1])
        self.tasks = [Task(j, (int(x), int(y)), int(n), float(no), float(ea))
                      for j, ((x, y), n, no, ea) in enumerate(zip(xy, lengths, north, east))]
        self._north = np.asarray(north, float)
        self._east = np.asarray(east, float)
        self.version = 0  # bumped on every change, so telemetry sends progress at once

    def task_near(self, north: float, east: float) -> int | None:
        """Index of the task whose centre is within cell/4 of (north, east), if any."""
        d2 = (self._north - north) ** 2 + (self._east - east) ** 2
        j = int(np.argmin(d2))
        return j if d2[j] <= (self.scenario.cell_size_m / 4) ** 2 else None

    def credit(self, session: CaptureSession, dt: float, now: float) -> int:
        """Add ``dt`` seconds of capture to a session; returns the units completed now."""
        task = self.tasks[session.task]
        session.seconds += dt
        step = self.scenario.step_seconds
        earned = 0
        while task.remaining > 0 and session.seconds >= (session.credited + 1 - self.tolerance) * step:
            session.credited += 1
            task.remaining -= 1
            earned += 1
            if task.remaining == 0:
                task.done_at_s = now
        if earned:
            self.version += 1
        return earned

    @property
    def all_done(self) -> bool:
        return all(t.remaining == 0 for t in self.tasks)

    def done_at(self) -> float | None:
        if not self.all_done:
            return None
        return max(t.done_at_s or 0.0 for t in self.tasks)
