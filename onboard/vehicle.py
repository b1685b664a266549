"""Commanding one vehicle over the link: acknowledged commands with bounded retries, and
the grid actions as MAVLink (docs/mavlink.md).

A COMMAND_LONG is re-sent until its COMMAND_ACK arrives (lossy links drop both ways), at
most ``tries`` times. A position target is a stream: the loop re-sends the *current*
step's setpoint a few times per step, which is not repeating an old decision.
"""
from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from mission import DISPLACEMENT, Action, Scenario
from mission.geo import cell_to_ned
from mission.grid import MOVES
from wire.ids import CommandState, CopterMode

from .link import Link

ACCEPTED = (mavlink2.MAV_RESULT_ACCEPTED, mavlink2.MAV_RESULT_IN_PROGRESS)


class Pending:
    """One COMMAND_LONG in flight: re-sent every ``retry_s`` simulated seconds until acknowledged."""

    def __init__(self, link: Link, command: int, params: tuple[float, ...], retry_s: float, tries: int):
        self.link, self.command, self.params = link, command, params
        self.retry_s, self.tries = retry_s, tries
        self.sent = 0
        self.first_at: float | None = None
        self.last_at = -np.inf
        self.result: int | None = None

    def tick(self, now: float) -> CommandState:
        """ACKED, REJECTED (a final refusal), WAITING, or GAVE_UP after ``tries`` sends."""
        if self.first_at is not None:
            # any acceptance counts: on a lossy link a re-sent command may be refused only because
            # its first copy already worked (a second TAKEOFF while climbing is FAILED)
            acks = self.link.acks_for(self.command, self.first_at)
            if any(a.result in ACCEPTED for a in acks):
                self.result = mavlink2.MAV_RESULT_ACCEPTED
                return CommandState.ACKED
            final = [a for a in acks if a.result != mavlink2.MAV_RESULT_TEMPORARILY_REJECTED]
            if final:
                self.result = final[-1].result
                return CommandState.REJECTED
        if now - self.last_at >= self.retry_s:
            if self.sent >= self.tries:
                return CommandState.GAVE_UP
            if self.link.command(self.command, *self.params):
                self.sent += 1
                self.first_at = now if self.first_at is None else self.first_at
            self.last_at = now
        return CommandState.WAITING


class Vehicle:
    """The grid's actions for drone k's vehicle, and the mode/arm/takeoff commands."""

    def __init__(self, link: Link, scenario: Scenario, retry_s: float, tries: int = 20):
        self.link, self.s, self.retry_s, self.tries = link, scenario, retry_s, tries
        self.target: tuple[float, float, float] | None = None
        self.capturing = False
        self._capture: Pending | None = None
        self._targets: dict[tuple[int, int], tuple[float, float, float]] = {}

    def command(self, command: int, *params: float) -> Pending:
        return Pending(self.link, command, params, self.retry_s, self.tries)

    def set_mode(self, mode: CopterMode) -> Pending:
        return self.command(mavlink2.MAV_CMD_DO_SET_MODE, mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(mode))

    def arm(self) -> Pending:
        return self.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def takeoff(self) -> Pending:
        return self.command(mavlink2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, self.s.altitude_m)

    def message_interval(self, msg_id: int, hz: float) -> Pending:
        return self.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)

    def return_to_launch(self) -> Pending:
        return self.command(mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH)

    def cell_target(self, x: int, y: int) -> tuple[float, float, float]:
        """The position target at cell (x, y)'s centre: mission.geo.cell_to_ned, worked out once per
        cell (numpy on one cell costs more than the decision's network does)."""
        target = self._targets.get((x, y))
        if target is None:
            north, east = cell_to_ned(self.s, x, y)
            target = self._targets[(x, y)] = (float(north), float(east), -float(self.s.altitude_m))
        return target

    def apply(self, pos: np.ndarray, action: int, now: float) -> None:
        """Fly one grid action from cell ``pos``: a move is a position target at the
        neighbour cell's centre, hover holds at this cell's centre, execute holds and captures."""
        x, y = int(pos[0]), int(pos[1])
        if action in MOVES:
            dx, dy = DISPLACEMENT[action]
            x = min(max(x + int(dx), 0), self.s.grid_size - 1)
            y = min(max(y + int(dy), 0), self.s.grid_size - 1)
        self.target = self.cell_target(x, y)
        self.link.position_target(*self.target)
        self.set_capture(action == Action.EXECUTE, now)

    def set_capture(self, on: bool, now: float) -> None:
        if on != self.capturing:
            self.capturing = on
            cmd = mavlink2.MAV_CMD_IMAGE_START_CAPTURE if on else mavlink2.MAV_CMD_IMAGE_STOP_CAPTURE
            # start: camera 0, no interval, unlimited images (the contract's payload is "on until stopped")
            self._capture = self.command(cmd, 0, 0, 0) if on else self.command(cmd, 0)
        if self._capture is not None and self._capture.tick(now) is not CommandState.WAITING:
            self._capture = None

    def hold_here(self, pos: np.ndarray) -> None:
        self.target = self.cell_target(int(pos[0]), int(pos[1]))
        self.link.position_target(*self.target)

    def stream(self, now: float) -> None:
        """Re-send the current step's setpoint and keep any capture command retrying."""
        if self.target is not None:
            self.link.position_target(*self.target)
        if self._capture is not None and self._capture.tick(now) is not CommandState.WAITING:
            self._capture = None

    def stop(self) -> None:
        """Forget the setpoint (a return or a failsafe takes over): nothing is re-sent."""
        self.target = None
