"""The decision loop of one drone's companion computer.

Phases: CONNECT (hear the own vehicle, every vehicle's position and battery, the task
board) -> TAKEOFF (GUIDED, arm, take off; each command re-sent until acknowledged) ->
WAIT_START (every drone airborne; the mission clock starts on a shared step boundary) ->
MISSION (one decision per simulated time step) -> RETURN (RTL and land) -> DONE.
A failsafe (FAILSAFE phase) holds for ``hold_s`` and then returns.

One decision: the world model's state -> ``mission.encoder.encode`` -> the runtime's
Q-values -> argmax -> the shield -> a MAVLink command; one JSON log line.

Failsafes (docs/onboard.md):
* telemetry older than ``stale_periods`` periods of its stream -> hold this step (a
  position target at the current cell; the old target is never re-sent); stale for
  ``stale_return_steps`` steps in a row -> hold, then return;
* no heartbeat from the own vehicle for ``heartbeat_timeout_s`` -> hold, then return;
* an exception, non-finite Q-values, or a mission that does not fit the bundle -> hold,
  then return;
* the vehicle switching itself to RTL or LAND (its own failsafes) -> follow it home.
All times are simulated seconds on :class:`~onboard.clock.SimClock`, so an accelerated
fleet behaves as a real one would. The few wall-clock bounds (connect timeout, the run's
timeout) read that clock's wall source, so a test that gives the link a manual clock
drives the whole loop with :meth:`Agent.tick` (docs/onboard.md, "Simulated time").
"""
from __future__ import annotations

import math
import time
import traceback
from collections import Counter
from enum import Enum

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from mission import Action
from mission.loopguard import MissionStallCounter
from wire.fleetnet import ACTION_NAME, HOLD_ACTION, PARK_ACTION, RESERVE_NAME
from wire.ids import CommandState, CopterMode

from .decision import decide
from .link import Link
from .log import DecisionLog
from .settings import AgentConfig  # declared there; imported from here by older code
from .shield import Shield, Verdict
from .vehicle import Pending, Vehicle
from .world import BundleMismatch, WorldModel, WorldState


class Phase(str, Enum):
    CONNECT = "connect"
    TAKEOFF = "takeoff"
    WAIT_START = "wait_start"
    MISSION = "mission"
    FAILSAFE = "failsafe"
    RETURN = "return"
    DONE = "done"
    ABORTED = "aborted"


S = mavlink2
#: STATUSTEXT severity of each phase entered (docs/onboard.md, "What the operator sees")
PHASE_SEVERITY = {"connect": S.MAV_SEVERITY_INFO, "takeoff": S.MAV_SEVERITY_NOTICE, "wait_start": S.MAV_SEVERITY_INFO,
                  "mission": S.MAV_SEVERITY_NOTICE, "failsafe": S.MAV_SEVERITY_CRITICAL,
                  "return": S.MAV_SEVERITY_NOTICE, "done": S.MAV_SEVERITY_INFO, "aborted": S.MAV_SEVERITY_ERROR}


#: phase -> the method that ticks it
_TICK = {p.value: f"_tick_{p.value}" for p in Phase}


class Agent:
    def __init__(self, runtime, drone: int, link: Link, log: DecisionLog | None = None,
                 config: AgentConfig | None = None, fleet=None):
        """``fleet``: an ``onboard.fleetlink.FleetLink`` when ``link`` is the own flight controller
        only (the peers and the task progress then come over the fleet network)."""
        self.rt, self.s, self.drone, self.link = runtime, runtime.scenario, drone, link
        self.fleet = fleet
        self.cfg = cfg = config or AgentConfig()
        self.log = log or DecisionLog(None)
        self.dt = self.s.step_seconds
        self.max_steps = cfg.max_steps or self.s.max_steps
        self.hold_s = self.dt if cfg.hold_s is None else cfg.hold_s
        self.world = WorldModel(self.s, drone, cfg.stale_periods * cfg.position_period_s,
                                cfg.stale_periods * cfg.battery_period_s, peers_may_age=fleet is not None)
        self.shield = Shield(self.s, cfg.margin, adaptive=getattr(cfg, "reserve", "adaptive") == "adaptive")
        self.vehicle = Vehicle(link, self.s, cfg.retry_s)
        self.phase = Phase.CONNECT
        self.reason = ""
        self.epoch: float | None = None
        self.step = -1
        self.counts: Counter = Counter()
        self.stale_run = 0
        self.done_seen_at: float | None = None
        self._pending: Pending | None = None
        self._queue: list[str] = []
        self._phase_since = 0.0
        self._next_heartbeat = 0.0
        self._next_setpoint = math.inf
        self._last_state: WorldState | None = None
        self.wall = link.clock.source  # the wall clock: real, or a test's manual clock
        self._started_wall = self.wall.monotonic()
        self.stop_requested: str | None = None  # set from a signal handler: end the loop cleanly
        self._landed_at: float | None = None
        self._refusal: Pending | None = None  # RTL sent when another companion is found in the air
        self._refuse_since: float | None = None
        self._refuse_wall = 0.0
        self._announced = False
        self._return_energy = self.s.return_energy_table.tolist()  # _tell reads one entry per decision
        # the loop guard the bundle was judged with: a mission that stops making progress is flown
        # by the planner from then on (mission.loopguard); a bundle without one flies the network alone
        limit = getattr(runtime, "stall_limit", None)  # a wrapped runtime (a test's) may have none
        self.guard = None if limit is None else MissionStallCounter(limit)

    # ------------------------------------------------------------------ main loop
    @property
    def finished(self) -> bool:
        return self.phase in (Phase.DONE, Phase.ABORTED)

    def run(self, wall_timeout_s: float | None = None) -> dict:
        deadline = None if wall_timeout_s is None else self.wall.monotonic() + wall_timeout_s
        try:
            while not self.finished:
                if deadline is not None and self.wall.monotonic() > deadline:
                    self._end(Phase.ABORTED, "wall-clock timeout")
                    break
                if self.stop_requested:
                    self._end(Phase.ABORTED, f"stopped ({self.stop_requested})")
                    break
                if self.fleet is None:
                    self.link.poll(timeout=self._wait_s())
                else:
                    self._poll_both(self._wait_s())
                self.tick()
        finally:
            summary = self.finish()
        return summary

    def _poll_both(self, timeout: float) -> None:
        import select

        try:
            ready, _, _ = select.select([self.link.sock, self.fleet.sock], [], [], timeout)
        except (OSError, ValueError):
            return
        if self.link.sock in ready:
            self.link.poll()
        if self.fleet.sock in ready:
            self.fleet.poll()

    def say(self, severity: int, text: str) -> None:
        """A STATUSTEXT for the operator (over the vehicle link, so a ground station behind it sees it)."""
        self.link.statustext(severity, f"c{self.drone}: {text}")

    def finish(self) -> dict:
        """The summary, also written as the log's last line (call once, when the loop ends)."""
        summary = self.summary()
        self.log.write({"summary": summary})
        return summary

    def _wait_s(self) -> float:
        """How long the socket may block: until the next step boundary or setpoint, within [0.5, 20] ms."""
        now = self.link.clock.now()
        events = [self._next_heartbeat, self._next_setpoint]
        if self.epoch is not None:
            events.append(self.epoch + (self.step + 1) * self.dt)
        soon = min(events) - now
        return min(max(self.link.clock.wall_for(max(soon, 0.0)), 0.0005), 0.02)

    @property
    def link_lost_s(self) -> float:
        """Vehicle silent this long: its own failsafe has taken it home (AgentConfig)."""
        c = self.cfg
        return c.heartbeat_timeout_s + c.vehicle_fs_timeout_s + c.vehicle_fs_loiter_s

    def tick(self) -> None:
        """One pass: the phase's work (in the mission, the step's decision and its command),
        then what keeps the links alive. The command goes out first: the probe, the heartbeat
        and the fleet publications (five signed frames) wait until it has left, as nothing the
        decision reads depends on them (docs/benchmarks.md, issue 27's latency)."""
        now = self.link.clock.now()
        if self.link.one_brain.conflict is not None and not self.finished:
            return self._refuse(now)
        synced = self.link.clock.synced
        if self.fleet is not None and synced:
            self.fleet.take_in(now)  # the own vehicle's task units onto the board the decision reads
        try:
            getattr(self, _TICK[self.phase._value_])(now)  # _value_: without Enum's property call
        except BundleMismatch as exc:
            self._failsafe(f"bundle mismatch: {exc}", now)
        except Exception as exc:  # a bug or a hostile input must never leave the drone unattended
            self.counts["exceptions"] += 1
            self.log.write({"t": now, "error": repr(exc), "traceback": traceback.format_exc(limit=4)})
            self._failsafe(f"exception: {exc!r}", now)
        if synced:
            self._keep_alive(now)

    def _keep_alive(self, now: float) -> None:
        """The one-brain probe, our heartbeat and the fleet publication (with its note for the operator)."""
        self.link.one_brain.probe(now, self.link.ping)  # a twin hears our vehicle's answers (onboard/one_brain.py)
        if now >= self._next_heartbeat:
            self.link.heartbeat()
            self._next_heartbeat = now + 1.0
        if self.fleet is not None:
            note = self.fleet.tick(now)
            if note is not None:
                self.log.write({"t": round(now, 3), "note": note})
                self.say(S.MAV_SEVERITY_WARNING if "silent" in note else S.MAV_SEVERITY_INFO, note)

    def _enter(self, phase: Phase, reason: str, now: float) -> None:
        self.phase, self.reason, self._phase_since = phase, reason, now
        self.log.write({"t": round(now, 3), "phase": phase.value, "reason": reason})
        self.say(PHASE_SEVERITY[phase.value], f"{phase.value}: {reason}")

    def _end(self, phase: Phase, reason: str) -> None:
        self._enter(phase, reason, self.link.clock.now())

    # ------------------------------------------------------------------ phases before the mission
    def _tick_connect(self, now: float) -> None:
        link = self.link
        if self.wall.monotonic() - self._started_wall > self.cfg.connect_timeout_wall_s:
            heard = "no fleet heard" if self.fleet is None else f"no heartbeat from the vehicle on {self.link.url}"
            self._end(Phase.ABORTED, f"{heard} within {self.cfg.connect_timeout_wall_s:g} s")
            return
        if not (link.clock.synced and link.own.heartbeat_at is not None and link.peer is not None):
            return
        if any(v.position_at is None or v.battery_at is None for v in link.vehicles.values()):
            return
        if not link.tasks.complete():
            return
        try:
            self.world.tasks(link)
        except BundleMismatch as exc:  # on the ground: refuse to take off at all
            self._enter(Phase.ABORTED, f"bundle mismatch: {exc}", now)
            return
        if link.own.armed and -link.own.down > 0.5 * self.s.altitude_m:
            self._enter(Phase.WAIT_START, "already airborne", now)
        else:
            self._queue = self._stream_requests() + ["guided", "arm", "takeoff"]
            self._enter(Phase.TAKEOFF, "fleet heard", now)

    def _stream_requests(self) -> list:
        """The message rates this companion asks of its vehicle (MAV_CMD_SET_MESSAGE_INTERVAL), as
        ArduPilot expects of a companion rather than relying on SRn_ stream defaults."""
        M = mavlink2
        rates = [(M.MAVLINK_MSG_ID_HEARTBEAT, self.cfg.heartbeat_hz)]
        if self.fleet is not None:  # our own vehicle only: everything the world model reads of it
            rates += [(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 1.0 / self.cfg.position_period_s),
                      (M.MAVLINK_MSG_ID_BATTERY_STATUS, 1.0 / self.cfg.battery_period_s),
                      (M.MAVLINK_MSG_ID_SYSTEM_TIME, 1.0), (M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 1.0),
                      (M.MAVLINK_MSG_ID_CAMERA_CAPTURE_STATUS, 1.0 / self.cfg.position_period_s)]
        return [("rate", mid, hz) for mid, hz in rates]

    def _tick_takeoff(self, now: float) -> None:
        if now - self._phase_since > self.cfg.takeoff_timeout_s:
            return self._abort_or_return("takeoff timed out", now)
        if self._queue:
            if self._pending is None:
                item = self._queue[0]
                if isinstance(item, tuple):  # ("rate", message id, Hz)
                    self._pending = self.vehicle.message_interval(item[1], item[2])
                else:
                    make = {"guided": lambda: self.vehicle.set_mode(CopterMode.GUIDED),
                            "arm": self.vehicle.arm, "takeoff": self.vehicle.takeoff}[item]
                    self._pending = make()
            status = self._pending.tick(now)
            if status is CommandState.ACKED:
                self._queue.pop(0)
                self._pending = None
            elif status in (CommandState.REJECTED, CommandState.GAVE_UP) and isinstance(self._queue[0], tuple):
                item = self._queue.pop(0)  # not fatal: the default streams still work (a stock rate or 1 Hz)
                self._pending = None
                self.log.write({"t": round(now, 3), "note": f"rate request for message {item[1]} {status}"})
            elif status in (CommandState.REJECTED, CommandState.GAVE_UP):
                own = self.link.own
                climbing = own.landed_state in (mavlink2.MAV_LANDED_STATE_TAKEOFF, mavlink2.MAV_LANDED_STATE_IN_AIR)
                if self._queue[0] == "takeoff" and own.armed and (climbing or -own.down > 0.2):
                    self._queue.pop(0)  # the refusal answered a re-sent copy: the first one is flying us up
                    self._pending = None
                elif self._queue[0] == "takeoff" and status is CommandState.REJECTED and now - self._pending.first_at < 3.0:
                    pass  # telemetry may not show the climb yet: give it a moment before giving up
                else:
                    self._abort_or_return(f"{self._queue[0]} {status} (result {self._pending.result})", now)
            return
        if -self.link.own.down >= 0.95 * self.s.altitude_m:
            self._enter(Phase.WAIT_START, "at altitude", now)

    def _abort_or_return(self, reason: str, now: float) -> None:
        own = self.link.own
        if own.armed and -own.down > 0.5:
            self._enter_return(reason, now)
        else:
            self._enter(Phase.ABORTED, reason, now)

    def _tick_wait_start(self, now: float) -> None:
        if self.epoch is None:
            ready = all(-v.down >= 0.9 * self.s.altitude_m for v in self.link.vehicles.values())
            if self.cfg.start_at is not None:
                self.epoch = self.cfg.start_at
            elif ready or now - self._phase_since > self.cfg.start_timeout_s:
                # the next boundary of the fleet's step grid a quarter step ahead: every companion sees
                # the same telemetry at about the same time, so they all pick the same boundary
                self.epoch = math.ceil((now + 0.25 * self.dt) / self.dt) * self.dt
                self.log.write({"t": round(now, 3), "epoch": self.epoch, "all_airborne": ready})
        if self.epoch is not None and now >= self.epoch:
            self._enter(Phase.MISSION, "mission clock started", now)
            self._tick_mission(now)

    # ------------------------------------------------------------------ the mission
    def _tick_mission(self, now: float) -> None:
        own = self.link.own
        if own.age(now, "heartbeat") > self.cfg.heartbeat_timeout_s:
            return self._failsafe(f"no vehicle heartbeat for {self.cfg.heartbeat_timeout_s:g} s", now)
        if own.custom_mode in (CopterMode.RTL, CopterMode.LAND):
            return self._enter_return(f"vehicle switched itself to {CopterMode(own.custom_mode).name}", now)
        if own.custom_mode == CopterMode.LOITER:
            return self._failsafe("vehicle switched itself to LOITER", now)
        board = self.link.tasks
        if board.complete() and board.count == self.s.n_tasks and not any(board.remaining.values()):
            self.done_seen_at = now
            return self._enter_return("all tasks done", now)
        n = int((now - self.epoch) // self.dt)
        if n >= self.max_steps:
            return self._enter_return(f"step cap {self.max_steps} reached", now)
        if n > self.step:
            t0 = time.perf_counter()  # telemetry in (already parsed by poll) -> command out
            state = self.world.observe(self.link, now)
            if not state.ok and now < self.epoch + (n + self.cfg.decide_grace) * self.dt:
                return  # a short stall (ours or the fleet's): wait a moment for fresh telemetry
            if n > self.step + 1 and self.step >= 0:
                self.counts["missed_steps"] += n - self.step - 1
            self.step = n
            self._decide(n, now, state, t0)
            self._next_setpoint = now + self.dt / self.cfg.setpoints_per_step
        elif now >= self._next_setpoint:
            self.vehicle.stream(now)
            self._next_setpoint = now + self.dt / self.cfg.setpoints_per_step

    def _decide(self, n: int, now: float, state: WorldState, t0: float) -> None:
        k = self.drone
        if not state.ok:
            self.stale_run += 1
            self.counts["holds"] += 1
            self.vehicle.set_capture(False, now)
            self.vehicle.hold_here(state.pos[k])
            self.world.commit(state, int(Action.HOVER))
            self._record(n, now, state, None, None, int(Action.HOVER), f"hold: {state.problem}", t0)
            self._tell(state, HOLD_ACTION, now)
            self.say(S.MAV_SEVERITY_WARNING, f"hold: {state.problem}")
            if self.stale_run >= self.cfg.stale_return_steps:
                self._failsafe(f"telemetry unfit for {self.stale_run} steps", now)
            return
        self.stale_run = 0
        d = decide(self.rt, self.shield, self.s, k, state, self.guard)  # onboard/decision.py, shared with ground/replay.py
        q, chosen, executed, verdict = d.q, d.chosen, d.executed, d.verdict
        if d.why == "planner" and "loop_guard_step" not in self.counts:
            self.counts["loop_guard_step"] = n
            self.say(S.MAV_SEVERITY_WARNING, f"loop guard: no task unit done in {self.guard.limit} steps, "
                                             f"the planner flies the rest")
        if d.why == "non-finite":
            self._record(n, now, state, q.tolist(), None, int(Action.HOVER), "non-finite Q-values")
            self._tell(state, HOLD_ACTION, now)
            return self._failsafe("non-finite Q-values", now)
        if d.why == "park":
            self._record(n, now, state, q, chosen, int(Action.HOVER), "park: battery at the landing reserve at the base")
            self._tell(state, PARK_ACTION, now)
            left = int(state.remaining.sum())
            if left:  # the pack cannot do more safely: say so (docs/onboard.md, "The adaptive reserve")
                self.counts["tasks_left_at_park"] = left
                self.say(S.MAV_SEVERITY_WARNING, f"home with {left} task units left: reserve x{state.drain_ratio:.2f}")
            return self._enter_return("parked: battery at the landing reserve"
                                      + (f", {left} task units left (drain ratio {state.drain_ratio:.2f})" if left else ""), now)
        cell = state.pos[k] if state.plain is None else state.plain[2][k]  # the same two ints
        self.vehicle.apply(cell, executed, now)
        self.world.commit(state, executed)
        if self.fleet is not None:
            self.fleet.progress.decided(cell, executed, now)
        self._tell(state, executed, now)
        self._last_state = state
        self.counts["decisions"] += 1
        if verdict is Verdict.RESERVE:
            self.counts["vetoes"] += 1
            self.say(S.MAV_SEVERITY_WARNING, f"shield veto: {Action(chosen).name} -> {Action(executed).name}")
        elif verdict is Verdict.CLIPPED:
            self.counts["clipped"] += 1
        self._record(n, now, state, q, chosen, executed,
                     f"loop guard, the planner: {verdict.value}" if d.why == "planner" else verdict, t0)

    def _record(self, n: int, now: float, state: WorldState, q, chosen, executed: int, reason: str | Verdict,
                t0: float | None = None) -> None:
        """The decision's log line (``q``: Q-values, rounded to 5 digits unless already a list;
        ``t0``: its start, for ``latency_ms``). Built only when a log is written: at K = 26 the
        state alone is a few hundred numbers to round and list, on every decision."""
        if self.log.path is None:
            return
        if isinstance(reason, Verdict):  # the shield's verdict: its text, made only for a log
            reason = reason.value
        record = {"t": round(now, 3), "step": n, "drone": self.drone, "state": state.to_log(),
                  "q": None if q is None else (q if isinstance(q, list) else np.round(q, 5).tolist()),
                  "chosen": chosen, "executed": executed, "reason": reason}
        if t0 is not None:
            record["latency_ms"] = round((time.perf_counter() - t0) * 1e3, 4)
        self.log.write(record)

    def _tell(self, state: WorldState, action: int, now: float) -> None:
        """Once per decision, NAMED_VALUE_FLOAT to the operator: the action (HOLD_ACTION, PARK_ACTION
        for a hold or a park) and the battery units above the return reserve. The tlog keeps them
        stamped with the decision's instant, which is where ground/replay.py rebuilds it."""
        k = self.drone
        if state.plain is not None:  # Python numbers: the arrays' values, the same float subtraction
            (x, y), battery = state.plain[2][k], state.plain[4][k]
        else:
            (x, y), battery = (int(c) for c in state.pos[k]), float(state.battery[k])
        reserve = battery - self._return_energy[x * self.s.grid_size + y]
        self.link.named_float(ACTION_NAME, action, now)
        self.link.named_float(RESERVE_NAME, round(reserve, 3), now)

    # ------------------------------------------------------------------ one companion per drone
    def _refuse(self, now: float) -> None:
        """Another companion flies this drone (onboard/one_brain.py): command nothing more.
        On the ground it never arms; in the air it asks once for the vehicle's own RTL (the
        same request from both brains, so they cannot fight over it), then ends."""
        why = f"refusing to command drone {self.drone}: {self.link.one_brain.conflict}"
        own = self.link.own
        if self._refuse_since is None:
            self._refuse_since, self._refuse_wall = now, self.wall.monotonic()
            self.log.write({"t": round(now, 3), "one_brain": self.link.one_brain.to_log()})
            self.vehicle.stop()
        if not self._announced:
            # announce ourselves (a heartbeat, not a command) so the twin refuses too, whoever heard
            # whom first; it needs our vehicle's address, so wait a moment for it if need be
            self._announced = self.link.heartbeat()
            waited_wall = self.wall.monotonic() - self._refuse_wall
            if (not self._announced and now - self._refuse_since < self.cfg.heartbeat_timeout_s
                    and waited_wall < self.cfg.connect_timeout_wall_s):
                return
        if self._refusal is None:
            if not (own.armed and -own.down > 0.5) or own.custom_mode in (CopterMode.RTL, CopterMode.LAND):
                return self._enter(Phase.ABORTED, why, now)
            self._refusal = self.vehicle.return_to_launch()
        if self._refusal.tick(now) is not CommandState.WAITING or own.custom_mode in (CopterMode.RTL, CopterMode.LAND):
            self._enter(Phase.ABORTED, f"{why}; the vehicle is on its own RTL", now)

    # ------------------------------------------------------------------ failsafe and return
    def _failsafe(self, reason: str, now: float) -> None:
        if self.phase in (Phase.FAILSAFE, Phase.RETURN, Phase.DONE, Phase.ABORTED):
            return
        if self.phase in (Phase.CONNECT, Phase.TAKEOFF) and not self.link.own.armed:
            return self._enter(Phase.ABORTED, reason, now)
        self.counts["failsafes"] += 1
        self.vehicle.stop()
        self.vehicle.set_capture(False, now)
        self._pending = self.vehicle.set_mode(CopterMode.LOITER)  # hold: the vehicle keeps its position
        self._enter(Phase.FAILSAFE, reason, now)

    def _tick_failsafe(self, now: float) -> None:
        if self.link.own.age(now, "heartbeat") > self.link_lost_s:
            return self._enter(Phase.ABORTED, f"{self.reason}; vehicle silent for {self.link_lost_s:g} s: "
                               "its own link failsafe has taken it home", now)
        if self.link.own.custom_mode in (CopterMode.RTL, CopterMode.LAND):
            return self._enter_return(f"{self.reason}; vehicle already returning", now)
        if self._pending is not None and self._pending.tick(now) is not CommandState.WAITING:
            self._pending = None
        self.vehicle.set_capture(False, now)
        if now - self._phase_since >= self.hold_s:
            self._enter_return(f"{self.reason}; held {self.hold_s:g} s", now)

    def _enter_return(self, reason: str, now: float) -> None:
        self.vehicle.stop()
        self.vehicle.set_capture(False, now)
        self._pending = None
        self._enter(Phase.RETURN, reason, now)

    def _tick_return(self, now: float) -> None:
        own = self.link.own
        self.vehicle.set_capture(False, now)
        # touching down in RTL/LAND counts at once: the fleet (or a real pilot) may power down on landing
        on_ground = -own.down < 0.1 and (own.landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND or not own.armed
                                         or own.custom_mode in (CopterMode.RTL, CopterMode.LAND))
        if on_ground and math.hypot(own.north, own.east) < self.s.cell_size_m / 2:
            self._landed_at = now if self._landed_at is None else self._landed_at
            # the summary reports the vehicle as it is: wait for its disarm (immediate after an RTL landing)
            if not own.armed or own.age(now, "heartbeat") > self.cfg.heartbeat_timeout_s:
                return self._enter(Phase.DONE, f"landed home ({self.reason})", now)
            if now - self._landed_at >= self.cfg.disarm_wait_s:
                return self._enter(Phase.DONE, f"landed home ({self.reason}); vehicle still armed", now)
            return
        self._landed_at = None
        if own.age(now, "heartbeat") > self.link_lost_s:
            return self._enter(Phase.ABORTED, f"{self.reason}; vehicle silent for {self.link_lost_s:g} s: "
                               "its own link failsafe has taken it home", now)
        if now - self._phase_since > self.cfg.return_timeout_s:
            return self._enter(Phase.ABORTED, f"not landed {self.cfg.return_timeout_s:g} s after return began", now)
        if own.custom_mode in (CopterMode.RTL, CopterMode.LAND) and own.age(now, "heartbeat") < 2.0:
            self._pending = None  # the vehicle is on its way: nothing more to send
            return
        if self._pending is None or self._pending.tick(now) in (CommandState.GAVE_UP, CommandState.REJECTED):
            self._pending = self.vehicle.return_to_launch()  # keep asking (a blackout may be on)
            self._pending.tick(now)

    def _tick_done(self, now: float) -> None:  # pragma: no cover - the loop exits first
        pass

    _tick_aborted = _tick_done

    # ------------------------------------------------------------------ summary
    def summary(self) -> dict:
        own = self.link.own
        now = self.link.clock.now()
        return {
            "drone": self.drone, "phase": self.phase.value, "reason": self.reason,
            "ok": self.phase == Phase.DONE,
            "sim_time_s": round(now, 3), "epoch_s": self.epoch,
            "steps_decided": self.step + 1 if self.step >= 0 else 0,
            "done_seen_at_s": self.done_seen_at,
            "done_step": (None if self.done_seen_at is None or self.epoch is None
                          else math.ceil((self.done_seen_at - self.epoch) / self.dt - 1e-6)),
            "counts": dict(self.counts),
            "battery_units": (None if own.battery_at is None else round(self.world.battery_units(own.energy_consumed_hj), 3)),
            "position_ned": [own.north, own.east, own.down],
            # None when its heartbeat is stale: the last word may no longer be true
            "armed": own.armed if own.age(now, "heartbeat") <= self.cfg.heartbeat_timeout_s else None,
            "one_brain": self.link.one_brain.to_log(),
            "clock_rate": round(self.link.clock.rate, 4),
            "link": dict(self.link.stats),
            "shield_margin": self.shield.margin,
            "reserve": self.world.reserve.to_log() if self.shield.adaptive else "nominal",
        }
