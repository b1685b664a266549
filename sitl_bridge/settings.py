"""Every setting of the simulator, declared once (mission/settings.py): each vehicle's
autopilot parameters (:class:`VehicleConfig`, named after the ArduCopter parameters they stand
for) and what `modn sitl` sets for the whole fleet (:class:`SitlRun`). Flags, their --help,
their checks and the table in docs/sitl.md ("Flags") come from these declarations.

A new `modn sitl` flag is a new field here; a vehicle parameter with ``cli=False`` has no flag
and is checked all the same.
"""
from __future__ import annotations

from dataclasses import dataclass

from mission.settings import setting, speed_setting, validate

HOUR_S = 3600.0


def _param(default, doc: str, **spec):
    """An autopilot parameter without a flag of its own."""
    return setting(default, doc, cli=False, **spec)


@dataclass(frozen=True)
class VehicleConfig:
    """Autopilot settings, named after the ArduCopter parameters they stand for."""

    climb_mps: float = _param(2.5, "WPNAV_SPEED_UP", unit="m/s", low=0, high=50, low_open=True)
    descent_mps: float = _param(1.5, "WPNAV_SPEED_DN", unit="m/s", low=0, high=50, low_open=True)
    land_mps: float = _param(1.0, "LAND_SPEED (one value for the whole descent)", unit="m/s", low=0, high=50,
                             low_open=True)
    fence_alt_max_m: float = _param(100.0, "FENCE_ALT_MAX", unit="m", low=0, high=10_000, low_open=True)
    link_timeout_s: float = setting(5.0, "companion-link failsafe, like FS_GCS_TIMEOUT: silent this long -> LOITER",
                                    flag="--link-timeout", metavar="S", unit="simulated s", low=0, high=HOUR_S,
                                    low_open=True)
    link_loiter_s: float = _param(10.0, "then this long in LOITER, still silent -> RTL", unit="s", low=0,
                                  high=HOUR_S, low_open=True)
    battery_margin_wh: float = setting(0.0, "battery failsafe reserve on top of the return + landing energy",
                                       metavar="WH", unit="Wh", low=0, high=1e6)
    disarm_delay_s: float = _param(10.0, "DISARM_DELAY: armed on the ground this long -> disarm", unit="s",
                                   low=0, high=HOUR_S)

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class SitlRun:
    """What `modn sitl` sets for the whole fleet."""

    seed: int = setting(0, "seed of the mission (task cells and lengths)", low=0, high=2**32 - 1,
                        why="numpy seeds are 32-bit here")
    speed: float = speed_setting(1.0, "simulated seconds per wall second; every timestamp is simulated time")
    duration: float | None = setting(None, "stop after this many simulated seconds", unit="simulated s",
                                     metavar="SIM_S", low=0, high=1e9, low_open=True,
                                     none_means="run until SIGINT/SIGTERM")
    until_done: bool = setting(False, "stop once every task is done and every vehicle has landed")

    def __post_init__(self) -> None:
        validate(self)
