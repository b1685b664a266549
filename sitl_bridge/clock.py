"""The fleet's clock: simulated seconds since start, running ``speed`` times faster than
the wall clock. Every timestamp the fleet sends and every timeout it applies (telemetry
rates, failsafes, fault windows) is on this clock.

The wall clock is a *source*: any object with ``monotonic()``. The CLI uses the real one
(:class:`WallClock`); a test passes one :class:`ManualClock` to the fleet and to every
onboard agent (``onboard.clock.SimClock(source=...)``) and advances it step by step, so
the whole flight runs in one thread, deterministically and as fast as the CPU allows
(docs/sitl.md, "Simulated time").
"""
from __future__ import annotations

import math
import time

from mission.settings import check_speed


class WallClock:
    """The real monotonic clock."""

    @staticmethod
    def monotonic() -> float:
        return time.monotonic()


class ManualClock:
    """A wall clock that moves only when told to: ``advance(dt)``. Shared by the fleet and the
    agents of one simulated flight; it never runs backwards."""

    def __init__(self, start: float = 0.0) -> None:
        self.t = float(start)

    def monotonic(self) -> float:
        return self.t

    def advance(self, dt: float) -> float:
        if not (math.isfinite(dt) and dt >= 0):
            raise ValueError(f"a manual clock only moves forward, got dt={dt!r}")
        self.t += dt
        return self.t


class SimClock:
    def __init__(self, speed: float = 1.0, source=None) -> None:
        self.speed = check_speed(speed)  # the one speed rule (mission/settings.py)
        self.source = source if source is not None else WallClock()
        self._wall0 = self.source.monotonic()
        self.unix0 = time.time()  # SYSTEM_TIME.time_unix_usec = unix0 + simulated time

    def now(self) -> float:
        """Simulated seconds since the fleet started."""
        return (self.source.monotonic() - self._wall0) * self.speed

    def wall_elapsed(self) -> float:
        return self.source.monotonic() - self._wall0

    def wall_delay(self, sim_seconds: float) -> float:
        """Wall-clock seconds until ``sim_seconds`` of simulated time have passed."""
        return max(0.0, sim_seconds / self.speed)
