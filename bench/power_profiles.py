"""Companion-computer power profiles and the energy arithmetic of one onboard decision.

A profile is a board's power at idle and under CPU load (watts at its 5 V input) and a
speed factor: how many times longer than on the host that measured the latency the same
single-threaded numpy decision takes on that board (the built-in factors assume an x86-64
server core as that host, docs/bench.md). Every figure carries its source; ``estimate`` marks the
ones that are not a published measurement (the speed factors all are: nobody here ran
modn on those boards). Override any of them with ``modn bench --profile``.

Energy per decision is charged conservatively at the board's *active* power for the
whole decision (as if nothing else ran); the board's idle draw during the rest of the
step is reported separately as its standing draw, the number that actually matters.
"""
from __future__ import annotations

from dataclasses import dataclass

from mission import Scenario
from mission.errors import InputError


@dataclass(frozen=True)
class PowerProfile:
    name: str
    active_w: float
    idle_w: float
    speed_factor: float
    source: str
    estimate: str  # which figures are estimates ("" = none)

    def validate(self) -> None:
        if not (self.active_w > 0 and self.idle_w >= 0 and self.speed_factor > 0):
            raise InputError(f"power profile {self.name!r}: need active_w > 0, idle_w >= 0, speed_factor > 0")
        if self.idle_w > self.active_w:
            raise InputError(f"power profile {self.name!r}: idle_w ({self.idle_w}) exceeds active_w ({self.active_w})")


PROFILES: tuple[PowerProfile, ...] = (
    PowerProfile(
        "raspberry-pi-4", active_w=6.4, idle_w=2.7, speed_factor=6.0,
        source=("Raspberry Pi 4 Model B at its USB-C input: idle 540 mA = 2.7 W, 4-core stress 1280 mA = 6.4 W "
                "(RasPi.TV / Jeff Geerling's published Pi 4 measurements); chipwired.com's 36 readings agree "
                "(idle 2.2-3.0 W, high load 5.1-6.3 W)."),
        estimate=("speed_factor: Cortex-A72 at 1.5-1.8 GHz vs an x86-64 server core as the measuring host, from single-core benchmark "
                  "ratios (about 5-7x); not measured")),
    PowerProfile(
        "raspberry-pi-5", active_w=8.0, idle_w=3.0, speed_factor=2.5,
        source=("Raspberry Pi 5 idle about 3 W at the input (u-labs.de measurement on Raspberry Pi OS 12; "
                "fromdev.com 2025: 3.0-3.5 W); full CPU load 7-9 W in published reviews."),
        estimate="active_w (8 W, middle of the reviews' range); speed_factor (Cortex-A76 2.4 GHz vs an x86-64 server core, ~2-3x); not measured"),
    PowerProfile(
        "jetson-orin-nano-15w", active_w=15.0, idle_w=4.0, speed_factor=3.0,
        source=("NVIDIA Jetson Orin Nano 8 GB, nvpmodel 15 W mode (modes 7 W / 15 W; 6x Cortex-A78AE): active = "
                "the mode's power budget, an upper bound. Idle: NVIDIA developer forum, a stripped-down board "
                "measured 2.6 W at the carrier input with a Joulescope; a stock dev kit idles higher."),
        estimate="idle_w (4 W for a stock dev kit); speed_factor (A78AE at 1.5 GHz vs an x86-64 server core, CPU inference, ~3x); not measured"),
)


def profile_by_name(name: str) -> PowerProfile:
    for p in PROFILES:
        if p.name == name:
            return p
    raise InputError(f"unknown power profile {name!r}; known: {', '.join(p.name for p in PROFILES)}")


def parse_profile(text: str) -> PowerProfile:
    """'NAME=ACTIVE_W,IDLE_W,SPEED_FACTOR' (a user's own board, marked as user-given)."""
    try:
        name, values = text.split("=", 1)
        active, idle, speed = (float(v) for v in values.split(","))
    except ValueError:
        raise InputError(f"--profile {text!r} must look like NAME=ACTIVE_W,IDLE_W,SPEED_FACTOR, e.g. myboard=5,2,3") from None
    p = PowerProfile(name.strip(), active, idle, speed, source="given on the command line", estimate="user-given")
    p.validate()
    return p


def decision_energy(profile: PowerProfile, scenario: Scenario, decision_s_here: float,
                    mission_steps: float) -> dict:
    """What one decision, and the board itself, cost next to flying, on ``profile``.

    decision_s_here: the median decision latency measured on this machine (seconds);
    mission_steps: the length of a mission in steps (e.g. the planner's mean).
    """
    step_s = scenario.step_seconds
    flight_step_j = scenario.hover_watts * step_s       # hover power x step time
    on_board_s = decision_s_here * profile.speed_factor
    decision_j = profile.active_w * on_board_s
    battery_j = scenario.battery_wh * 3600.0
    mission_s = mission_steps * step_s
    cap_s = scenario.max_steps * step_s
    return {
        "profile": profile.name,
        "active_w": profile.active_w,
        "idle_w": profile.idle_w,
        "speed_factor": profile.speed_factor,
        "decision_ms_on_board": on_board_s * 1e3,
        "decision_share_of_step_pct": 100.0 * on_board_s / step_s,
        "energy_per_decision_mj": decision_j * 1e3,
        "flight_energy_per_step_j": flight_step_j,
        "inference_over_flight_ppm": 1e6 * decision_j / flight_step_j,
        "standing_draw_share_of_hover_pct": 100.0 * profile.idle_w / scenario.hover_watts,
        "standing_battery_pct_per_mission": 100.0 * profile.idle_w * mission_s / battery_j,
        "standing_battery_pct_at_step_cap": 100.0 * profile.idle_w * cap_s / battery_j,
        "inference_battery_pct_per_mission": 100.0 * decision_j * mission_steps / battery_j,
        "source": profile.source,
        "estimate": profile.estimate,
    }

