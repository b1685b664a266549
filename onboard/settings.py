"""Every setting of a companion computer, declared once (mission/settings.py): the decision
loop's timing and safety (:class:`AgentConfig`) and what `modn onboard` adds around it
(:class:`CompanionRun`). Flags, their --help, their checks and the table in docs/onboard.md
("Flags") come from these declarations. Times are simulated seconds unless named wall.

A new `modn onboard` flag is a new field here with ``cli=True`` (the default); a loop setting
that code sets but no flag exposes has ``cli=False`` and is checked all the same.
"""
from __future__ import annotations

from dataclasses import dataclass

from mission.settings import setting, speed_setting, validate

DAY_S = 86_400.0


def _loop(default, doc: str, **spec):
    """A loop setting without a flag of its own."""
    return setting(default, doc, cli=False, **spec)


@dataclass
class AgentConfig:
    """Timing and safety settings of the loop (simulated seconds unless named wall)."""

    position_period_s: float = _loop(0.25, "LOCAL_POSITION_NED stream period (the fleet's default 4 Hz)",
                                     unit="s", low=0, high=60, low_open=True)
    battery_period_s: float = _loop(1.0, "BATTERY_STATUS stream period (1 Hz)", unit="s", low=0, high=60, low_open=True)
    stale_periods: float = _loop(3.0, "telemetry older than this many periods of its stream -> hold",
                                 unit="periods", low=1, high=100)
    stale_return_steps: int = _loop(5, "held this many steps in a row for stale data -> return",
                                    unit="steps", low=1, high=10_000)
    heartbeat_timeout_s: float = _loop(5.0, "no vehicle heartbeat this long -> hold, then return",
                                       unit="s", low=0, high=3600, low_open=True)
    # at 1 Hz, 20 % loss loses 5 in a row every ~50 min of flight; at 2 Hz 10 in a row, ~2 months
    heartbeat_hz: float = _loop(2.0, "heartbeat rate asked of the own vehicle (SET_MESSAGE_INTERVAL)",
                                unit="Hz", low=0, high=50, low_open=True)
    hold_s: float | None = _loop(None, "failsafe hold before returning", unit="s", low=0, high=3600,
                                 none_means="one time step")
    margin: float | None = setting(None, "shield margin above the return reserve", unit="energy units",
                                   low=0, high=1e9, none_means="one hover step, p_hover",
                                   why="a scenario's battery is at most 1e9 units")
    reserve: str = setting("adaptive", "the shield's return reserve: adaptive learns in flight how much faster than "
                           "modelled the pack drains and keeps the reserve for that (docs/onboard.md, "
                           "\"The adaptive reserve\"); nominal trusts the energy model as it is",
                           choices=("adaptive", "nominal"))
    decide_grace: float = _loop(0.35, "of a step: how long a decision may wait for fresh telemetry",
                                unit="steps", low=0, high=1, high_open=True)
    setpoints_per_step: int = _loop(8, "the current setpoint is streamed this often per step", low=1, high=1000)
    retry_s: float = _loop(0.2, "COMMAND_LONG re-send interval until its ACK", unit="s", low=0, high=60, low_open=True)
    start_at: float | None = setting(None, "simulated time at which the mission clock starts", unit="s",
                                     metavar="SECONDS", low=0, high=1e9,
                                     none_means="the next step boundary once all fly")
    start_timeout_s: float = _loop(60.0, "start anyway if some drone is not airborne by then",
                                   unit="s", low=0, high=DAY_S, low_open=True)
    takeoff_timeout_s: float = _loop(60.0, "the take-off must finish within this", unit="s",
                                     low=0, high=DAY_S, low_open=True)
    return_timeout_s: float = _loop(600.0, "RTL + landing must finish within this", unit="s",
                                    low=0, high=DAY_S, low_open=True)
    # the vehicle's own companion-link failsafe (docs/mavlink.md): silent FS_GCS_TIMEOUT -> LOITER,
    # then this long -> RTL. Once the vehicle has been silent for both and our heartbeat
    # timeout, it is flying home on its own whatever we send: give up then, not after return_timeout_s
    vehicle_fs_timeout_s: float = _loop(5.0, "the vehicle's FS_GCS_TIMEOUT", unit="s", low=0, high=3600, low_open=True)
    vehicle_fs_loiter_s: float = _loop(10.0, "the vehicle's LOITER before its RTL", unit="s", low=0, high=3600)
    disarm_wait_s: float = _loop(15.0, "landed: wait this long for the vehicle's disarm before DONE",
                                 unit="s", low=0, high=3600)
    max_steps: int | None = setting(None, "step cap", unit="steps", low=1, high=10**9,
                                    none_means="the scenario's max_steps")
    connect_timeout_wall_s: float = _loop(30.0, "no fleet heard within this many wall seconds -> give up",
                                          unit="wall s", low=0, high=DAY_S, low_open=True)

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class CompanionRun:
    """What `modn onboard` sets around the loop: which drone, the fleet's clock, the wall bound."""

    drone: int = setting(None, "this drone's index k (0-based; its system id is k+1)", low=0, high=249,
                         required=True, why="MAVLink system ids end at 250, docs/mavlink.md")
    speed: float | None = speed_setting(None, "the fleet's time acceleration, if known",
                                        none_means="measured from its timestamps")
    timeout: float | None = setting(None, "give up after this many wall-clock seconds", unit="wall s",
                                    metavar="SECONDS", low=0, high=1e7, low_open=True,
                                    none_means="bounded by simulated-time limits only")

    def __post_init__(self) -> None:
        validate(self)
