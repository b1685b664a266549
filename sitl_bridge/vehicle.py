"""One simulated multicopter: kinematics, ArduCopter-like modes, battery drain and
failsafes. No MAVLink here: the fleet turns messages into the calls below and the
state into telemetry.

Physics is exact piecewise-linear motion: horizontal flight at ``scenario.speed_mps``
straight to the target (no acceleration phase, so a grid move takes exactly
distance / v), climbs and descents at the configured vertical speeds. The interval
passed to :meth:`Vehicle.advance` is split at every arrival, so the energy spent does
not depend on the tick length. Power (docs/mavlink.md): forward flight
``p_forward * unit_watts``, any other airborne time (hover, climb, descent)
``p_hover * unit_watts``, plus ``p_execute * unit_watts`` while capturing; landed: 0.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from mission import Scenario
from mission.geo import cell_of, in_grid
from wire.ids import CopterMode

from .ardupilot import HOLD_MODES, NO_ARM_MODES
from .battery import Battery
from .settings import VehicleConfig  # declared there with every autopilot setting
from .world import CaptureSession, World

R = mavlink  # MAV_RESULT_* names


@dataclass
class Stats:
    flight_s: float = 0.0
    distance_m: float = 0.0
    capture_s: float = 0.0
    units_done: int = 0
    energy_by_kind_j: dict = field(default_factory=lambda: {"forward": 0.0, "hover": 0.0, "payload": 0.0})


class Vehicle:
    def __init__(self, index: int, scenario: Scenario, world: World, config: VehicleConfig | None = None) -> None:
        self.index, self.sysid = index, index + 1
        self.s, self.world = scenario, world
        self.cfg = config or VehicleConfig()
        self.battery = Battery(scenario.battery_wh)
        self.hover_w = scenario.p_hover * scenario.unit_watts
        self.forward_w = scenario.p_forward * scenario.unit_watts
        self.payload_w = scenario.p_execute * scenario.unit_watts
        self.drain_factor = 1.0  # > 1: a battery that drains faster than modelled (fault)
        # state: landed and disarmed at home, GUIDED-ready in STABILIZE like a fresh ArduCopter
        self.north = self.east = self.alt = 0.0
        self.vel = (0.0, 0.0, 0.0)  # north, east, down (m/s) over the last segment
        self.heading = 0.0
        self.armed, self.landed = False, True
        self.mode = CopterMode.STABILIZE
        self.target: tuple[float, float, float] | None = None  # GUIDED / hold target (n, e, alt)
        self.rtl_stage: str | None = None  # climb, return, land
        self.taking_off = False
        self.capturing, self.session = False, None
        self.capture_count = 0
        self.companion_seen: float | None = None  # last heartbeat / setpoint / command from the companion
        self.link_failsafe_since: float | None = None
        self.battery_failsafe = False
        self.landed_since = 0.0
        self.takeoff_at: float | None = None  # simulated time of the first take-off
        self.stats = Stats()
        self.texts: list[tuple[int, str]] = []  # STATUSTEXTs waiting to be sent
        self.violations: list[dict] = []
        self._active: set[str] = set()  # violation kinds currently true (edge-triggered log)

    # ------------------------------------------------------------------ derived state
    @property
    def airborne(self) -> bool:
        return not self.landed

    @property
    def cell(self) -> tuple[int, int]:
        return cell_of(self.s, self.north, self.east)

    @property
    def battery_units(self) -> float:
        """The policy's view of the battery (may go negative)."""
        return self.s.battery - self.battery.used_j / self.s.joules_per_unit

    def return_reserve_j(self) -> float:
        """Battery failsafe level: the grid's cheapest return energy from here, the energy
        to descend and land at home, and the configured margin."""
        x, y = self.cell
        grid = self.s.return_energy_table[x * self.s.grid_size + y] * self.s.joules_per_unit
        landing = self.alt / self.cfg.land_mps * self.hover_w
        return grid + landing + self.cfg.battery_margin_wh * 3600.0

    def say(self, severity: int, text: str) -> None:
        self.texts.append((severity, text[:50]))

    # ------------------------------------------------------------------ commands (MAV_RESULT)
    def set_mode(self, mode: int, now: float) -> int:
        try:
            mode = CopterMode(mode)
        except ValueError:
            return R.MAV_RESULT_FAILED
        if mode == self.mode:
            return R.MAV_RESULT_ACCEPTED
        self.mode = mode
        self.link_failsafe_since = None  # any mode change ends the link failsafe's escalation
        self.rtl_stage = None
        self.taking_off = False
        if self.airborne:
            if mode in HOLD_MODES or mode == CopterMode.GUIDED:
                self.target = (self.north, self.east, self.alt)
            elif mode == CopterMode.RTL:
                self.rtl_stage = "climb"
            elif mode == CopterMode.LAND:
                self.rtl_stage = "land"
        return R.MAV_RESULT_ACCEPTED

    def arm(self, now: float) -> int:
        if self.armed:
            return R.MAV_RESULT_ACCEPTED
        if self.mode in NO_ARM_MODES:
            self.say(mavlink.MAV_SEVERITY_CRITICAL, "Arm: Mode not armable")
            return R.MAV_RESULT_FAILED
        if self.battery.left_j <= self.return_reserve_j():
            self.say(mavlink.MAV_SEVERITY_CRITICAL, "PreArm: Battery below minimum arming capacity")
            return R.MAV_RESULT_FAILED
        self.armed, self.landed_since = True, now
        return R.MAV_RESULT_ACCEPTED

    def disarm(self, force: bool) -> int:
        if not self.armed:
            return R.MAV_RESULT_ACCEPTED
        if self.airborne and not force:
            return R.MAV_RESULT_FAILED
        self._disarm()
        return R.MAV_RESULT_ACCEPTED

    def takeoff(self, alt: float, now: float) -> int:
        if self.mode != CopterMode.GUIDED or not self.armed or self.airborne:
            return R.MAV_RESULT_FAILED
        alt = alt if alt > 0 else self.s.altitude_m
        if alt > self.cfg.fence_alt_max_m:
            return R.MAV_RESULT_DENIED
        self.landed, self.taking_off = False, True
        self.takeoff_at = now if self.takeoff_at is None else self.takeoff_at
        self.target = (self.north, self.east, alt)
        return R.MAV_RESULT_ACCEPTED

    def goto(self, north: float, east: float, alt: float) -> bool:
        """A GUIDED position target; refused outside the fence (as ArduCopter does)."""
        if self.mode != CopterMode.GUIDED or not self.armed or self.landed:
            return False
        if not in_grid(self.s, north, east) or not 0 < alt <= self.cfg.fence_alt_max_m:
            self.say(mavlink.MAV_SEVERITY_WARNING, "Guided: destination is outside the fence")
            return False
        self.target = (float(north), float(east), float(alt))
        self.taking_off = False
        return True

    def start_capture(self) -> int:
        if not self.armed:
            return R.MAV_RESULT_DENIED
        self.capturing = True
        return R.MAV_RESULT_ACCEPTED

    def stop_capture(self) -> int:
        self.capturing, self.session = False, None
        return R.MAV_RESULT_ACCEPTED

    def heard_companion(self, now: float) -> None:
        self.companion_seen = now
        if self.link_failsafe_since is not None:
            self.say(mavlink.MAV_SEVERITY_INFO, "GCS Failsafe Cleared")
            self.link_failsafe_since = None  # stays in LOITER (as ArduCopter); the companion re-selects GUIDED

    def _disarm(self) -> None:
        self.armed = False
        self.taking_off = False
        self.capturing, self.session = False, None

    # ------------------------------------------------------------------ physics
    def advance(self, dt: float, now_end: float) -> None:
        """Fly for ``dt`` simulated seconds ending at ``now_end``."""
        t = now_end - dt
        left = dt
        for _ in range(8):  # at most a few phase changes (climb -> return -> land) in one interval
            if left <= 1e-12:
                break
            self._phase_change()  # a stage with nothing left to do ends before any time passes
            used = self._segment(left, t)
            t += used
            left -= used
        if left > 1e-12:
            self._segment(left, t)

    def _goal(self) -> tuple[float, float, float] | None:
        """Where the current mode wants to be (None: nowhere, landed)."""
        if self.landed:
            return None
        if self.rtl_stage == "climb":
            return (self.north, self.east, max(self.alt, self.s.altitude_m))
        if self.rtl_stage == "return":
            return (0.0, 0.0, self.alt)
        if self.rtl_stage == "land":
            return (self.north, self.east, 0.0)
        return self.target or (self.north, self.east, self.alt)

    def _segment(self, left: float, t0: float) -> float:
        goal = self._goal()
        if goal is None:  # on the ground: nothing flies, the camera may still draw power
            self.vel = (0.0, 0.0, 0.0)
            self._spend(left, moving=False, airborne=False)
            return left
        dn, de, dz = goal[0] - self.north, goal[1] - self.east, goal[2] - self.alt
        dist = math.hypot(dn, de)
        vz = self.cfg.land_mps if self.rtl_stage == "land" else (self.cfg.climb_mps if dz > 0 else self.cfg.descent_mps)
        th = dist / self.s.speed_mps if dist > 1e-9 else 0.0
        tv = abs(dz) / vz if abs(dz) > 1e-9 else 0.0
        ends = [x for x in (th, tv) if x > 0]
        dur = min([left] + ends)
        fh = min(1.0, dur / th) if th else 0.0
        fv = min(1.0, dur / tv) if tv else 0.0
        self.north += dn * fh
        self.east += de * fh
        self.alt = max(0.0, self.alt + dz * fv)
        moving = th > 0
        # velocity at the end of the segment: zero along an axis whose goal was reached
        vh = 0.0 if fh >= 1.0 or not th else self.s.speed_mps
        vvert = 0.0 if fv >= 1.0 or not tv else vz * (1 if dz > 0 else -1)
        self.vel = ((dn / dist * vh, de / dist * vh, -vvert) if vh else (0.0, 0.0, -vvert))
        if moving:
            self.heading = math.atan2(de, dn)
            self.stats.distance_m += dist * fh
        if fh >= 1.0 and th:  # snap exactly onto the goal to avoid drift
            self.north, self.east = goal[0], goal[1]
        if fv >= 1.0 and tv:
            self.alt = goal[2]
        self._spend(dur, moving=moving, airborne=True)
        self._credit(dur, t0 + dur, stationary=not moving)
        self._phase_change()
        return dur

    def _spend(self, dur: float, moving: bool, airborne: bool) -> None:
        flight = (self.forward_w if moving else self.hover_w) if airborne else 0.0
        payload = self.payload_w if self.capturing else 0.0
        k = self.drain_factor
        self.battery.drain((flight + payload) * k, dur)
        if airborne:
            self.stats.flight_s += dur
            self.stats.energy_by_kind_j["forward" if moving else "hover"] += flight * k * dur
        self.stats.energy_by_kind_j["payload"] += payload * k * dur

    def _credit(self, dur: float, now: float, stationary: bool) -> None:
        if not (self.capturing and stationary and self.airborne):
            return
        self.stats.capture_s += dur
        j = self.world.task_near(self.north, self.east)
        if j is None:
            self.session = None
            return
        if self.session is None or self.session.task != j:
            self.session = CaptureSession(j)
        self.stats.units_done += self.world.credit(self.session, dur, now)

    def _phase_change(self) -> None:
        if self.rtl_stage == "climb" and self.alt >= max(self.s.altitude_m, 0.0) - 1e-9:
            self.rtl_stage = "return"
        elif self.rtl_stage == "return" and abs(self.north) < 1e-9 and abs(self.east) < 1e-9:
            self.rtl_stage = "land"
        elif self.rtl_stage == "land" and self.alt <= 1e-9:
            self._touch_down()
        elif self.taking_off and self.target and abs(self.alt - self.target[2]) < 1e-9:
            self.taking_off = False
        elif self.mode == CopterMode.GUIDED and self.target and self.target[2] <= 1e-9 and self.alt <= 1e-9:
            self._touch_down()

    def _touch_down(self) -> None:
        self.landed, self.alt, self.rtl_stage, self.target = True, 0.0, None, None
        self.vel = (0.0, 0.0, 0.0)
        if self.mode in (CopterMode.RTL, CopterMode.LAND):
            self._disarm()  # ArduCopter disarms on landing in LAND/RTL
        self.say(mavlink.MAV_SEVERITY_INFO, "Land complete")

    # ------------------------------------------------------------------ failsafes and safety record
    def check(self, now: float) -> None:
        """Failsafes (ArduCopter-like) and the ground-truth safety record, after physics."""
        s = self.s
        if self.armed and self.landed and not self.taking_off:
            if now - self.landed_since >= self.cfg.disarm_delay_s:
                self._disarm()
                self.say(mavlink.MAV_SEVERITY_INFO, "Disarming motors")
        elif not self.landed:
            self.landed_since = now
        airborne = self.airborne
        out = airborne and not in_grid(s, self.north, self.east)
        x, y = self.cell
        below = airborne and self.battery_units < s.return_energy_table[x * s.grid_size + y]
        empty = self.battery.left_j <= 0
        self._record("out_of_fence", out, now)
        self._record("below_return_reserve", below, now)
        self._record("battery_empty", empty, now)
        if not airborne:
            return
        if empty and self.mode != CopterMode.LAND:
            self.say(mavlink.MAV_SEVERITY_EMERGENCY, "Battery empty: landing")
            self.set_mode(CopterMode.LAND, now)
            return
        if out and self.mode not in (CopterMode.RTL, CopterMode.LAND):
            self.say(mavlink.MAV_SEVERITY_CRITICAL, "Fence breach: RTL")
            self.set_mode(CopterMode.RTL, now)
            return
        if (not self.battery_failsafe and self.mode not in (CopterMode.RTL, CopterMode.LAND)
                and self.battery.left_j <= self.return_reserve_j()):
            self.battery_failsafe = True
            self.say(mavlink.MAV_SEVERITY_CRITICAL, "Battery failsafe: RTL")
            self.set_mode(CopterMode.RTL, now)
            return
        self._check_link(now)

    def _check_link(self, now: float) -> None:
        if self.companion_seen is None:
            return  # like ArduPilot: no failsafe for a companion never heard
        silent = now - self.companion_seen
        if self.mode == CopterMode.GUIDED and silent >= self.cfg.link_timeout_s:
            self.say(mavlink.MAV_SEVERITY_CRITICAL, "GCS Failsafe: companion lost, LOITER")
            self.set_mode(CopterMode.LOITER, now)
            self.link_failsafe_since = now
        elif (self.mode == CopterMode.LOITER and self.link_failsafe_since is not None
              and now - self.link_failsafe_since >= self.cfg.link_loiter_s):
            self.say(mavlink.MAV_SEVERITY_CRITICAL, "GCS Failsafe: still lost, RTL")
            self.set_mode(CopterMode.RTL, now)

    def _record(self, kind: str, active: bool, now: float) -> None:
        if active and kind not in self._active:
            self._active.add(kind)
            x, y = self.cell
            self.violations.append({"kind": kind, "t_s": round(now, 3), "cell": [x, y],
                                    "battery_units": round(self.battery_units, 3)})
        elif not active:
            self._active.discard(kind)

    @property
    def in_failsafe(self) -> bool:
        return self.battery_failsafe or self.link_failsafe_since is not None
