"""One companion per drone: notice a second brain flying the same vehicle.

Two ``modn onboard`` processes for one drone both speak as (system k+1, component 191),
so the vehicle cannot tell them apart and obeys both; with two different bundles they
fight over it. Each companion therefore watches for the other (docs/reliability.md,
"One companion per drone"):

* **It hears another companion**: a frame from its own system id and component 191.
  MAVLink routers (ArduPilot's own routing, mavlink-router, MAVProxy) forward broadcast
  messages such as HEARTBEAT between links but never back to the link they came from,
  so such a frame is never our own echo.
* **Its vehicle reports commands it did not send**: a final COMMAND_ACK addressed to
  (k+1, 191) for a command this companion did not send within the last ``window_s``, or
  more distinct acknowledgements of a command than it sent copies. Copies are told
  apart by the vehicle's MAVLink sequence number, so a radio link that duplicates a
  packet (the same bytes twice) is not mistaken for a second sender.

Acknowledgements addressed to someone else (a ground station) are another operator, not
a second brain, and are ignored here. The loop refuses to command the vehicle as soon
as :attr:`OneBrain.conflict` is set (onboard/loop.py).
"""
from __future__ import annotations

from collections import Counter, deque

from pymavlink.dialects.v20 import common as mavlink2

from wire.ids import COMPANION_COMPONENT

#: acknowledgements that answer one copy of a command (IN_PROGRESS precedes the final one)
_NOT_FINAL = (mavlink2.MAV_RESULT_IN_PROGRESS,)


class OneBrain:
    """The evidence of a second companion on this drone's system id."""

    def __init__(self, sysid: int, window_s: float = 30.0):
        self.sysid, self.window_s = sysid, window_s
        self.conflict: str | None = None  # why we must not command (the first evidence)
        self.evidence: Counter = Counter()
        self._unanswered: dict[int, deque[float]] = {}  # command -> send times no ack has answered yet
        self._seen: deque[tuple[float, int, int]] = deque()  # (sim time, command, vehicle seq) of recent acks

    def _found(self, kind: str, why: str) -> None:
        self.evidence[kind] += 1
        if self.conflict is None:
            self.conflict = why

    def sent(self, command: int, now: float) -> None:
        """We sent one copy of COMMAND_LONG ``command``."""
        self._unanswered.setdefault(command, deque()).append(now)

    def companion_frame(self, msg_type: str) -> None:
        """A frame from (our system id, component 191) that we did not send."""
        self._found("companion_heard", f"another companion (system {self.sysid}, component "
                    f"{COMPANION_COMPONENT}) is on this drone's link: heard its {msg_type}")

    def ack(self, command: int, result: int, seq: int, target_system: int, target_component: int,
            now: float) -> None:
        """A COMMAND_ACK from our vehicle: it must answer one copy we sent (each copy once)."""
        if (target_system, target_component) != (self.sysid, COMPANION_COMPONENT) or result in _NOT_FINAL:
            return
        while self._seen and self._seen[0][0] < now - self.window_s:
            self._seen.popleft()
        if any(c == command and s == seq for _, c, s in self._seen):
            return  # the same packet again (a duplicating link)
        self._seen.append((now, command, seq))
        sends = self._unanswered.get(command, deque())
        while sends and sends[0] < now - self.window_s:
            sends.popleft()  # never answered (lost on the way): too old to be answered now
        if sends:
            sends.popleft()  # this ack answers our oldest unanswered copy
            return
        name = mavlink2.enums["MAV_CMD"].get(command)
        label = name.name if name is not None else str(command)
        self._found("foreign_ack", f"the vehicle acknowledged a {label} this companion did not send: "
                    f"another companion is commanding it as system {self.sysid}")

    def to_log(self) -> dict:
        return {"conflict": self.conflict, "evidence": dict(self.evidence)}
