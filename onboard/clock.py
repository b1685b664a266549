"""Simulated time as the fleet keeps it, tracked from its stamps.

The fleet stamps every message with simulated time (docs/mavlink.md: SYSTEM_TIME at 1 Hz,
``time_boot_ms`` elsewhere), and with ``--speed X`` that time runs X times faster than the
wall clock. The companion decides once per simulated time step, so it needs simulated
"now" between stamps: the newest stamp plus the monotonic wall time since, times the rate.
The rate is the given speed, or (without one) measured over the longest baseline seen.
Stamps that jump far ahead or run back are refused, so one corrupt frame cannot move the
clock; "now" never runs backwards.

The wall clock is a *source*, any object with ``monotonic()`` (default: the real one). A
simulated flight in one process (tests) gives the fleet and every agent one manual clock
(``sitl_bridge.clock.ManualClock``); then every wall reading comes from that source, also
the ones a caller passes in (the link stamps arrivals with ``time.monotonic()``), so the
flight does not depend on how fast the host runs (docs/onboard.md, "Simulated time").
"""
from __future__ import annotations

import math
import time

from mission.settings import check_speed

#: a stamp more than this far ahead of our estimate is refused (simulated seconds).
MAX_JUMP_S = 120.0
#: a stamp this far behind our estimate is refused (reordering on loopback is far smaller).
MAX_BACK_S = 5.0


class _RealTime:
    @staticmethod
    def monotonic() -> float:
        return time.monotonic()


class SimClock:
    def __init__(self, speed: float | None = None, source=None):
        if speed is not None:
            speed = check_speed(speed)  # the one speed rule (mission/settings.py)
        self.speed_hint = speed
        self.rate = speed or 1.0
        self._anchor: tuple[float, float] | None = None  # (sim seconds, wall seconds)
        self._first: tuple[float, float] | None = None
        self._last = -math.inf
        self.refused = 0
        self._manual = source is not None  # a given source overrides the wall readings passed in
        self.source = source if source is not None else _RealTime()

    def wall(self, wall: float | None = None) -> float:
        """The wall reading to use: the source's when one was given, else ``wall`` or the real clock."""
        if self._manual or wall is None:
            return self.source.monotonic()
        return wall

    @property
    def synced(self) -> bool:
        return self._anchor is not None

    def observe(self, sim_s: float, wall: float | None = None, weak: bool = False) -> bool:
        """Take one stamp (simulated seconds) received at monotonic ``wall``. False if refused."""
        wall = self.wall(wall)
        if not (math.isfinite(sim_s) and 0 <= sim_s < 1e7):
            self.refused += 1
            return False
        if self._anchor is None:
            self._anchor = self._first = (sim_s, wall)
            return True
        predicted = self.now(wall)
        if sim_s > predicted + MAX_JUMP_S or sim_s < predicted - MAX_BACK_S:
            self.refused += 1
            return False
        if weak and sim_s < self._anchor[0]:
            return True
        if self.speed_hint is None and wall - self._first[1] > 0.5:
            self.rate = max((sim_s - self._first[0]) / (wall - self._first[1]), 1e-3)
        self._anchor = (sim_s, wall)
        return True

    def now(self, wall: float | None = None) -> float:
        """Simulated seconds now (0 before the first stamp); never decreases."""
        if self._anchor is None:
            return 0.0
        wall = self.wall(wall)
        t = self._anchor[0] + (wall - self._anchor[1]) * self.rate
        self._last = max(self._last, t)
        return self._last

    def wall_for(self, sim_dt: float) -> float:
        """Wall seconds that ``sim_dt`` simulated seconds take at the current rate."""
        return sim_dt / self.rate
