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
  (k+1, 191) for a command this companion did not send at all within the last
  ``window_s`` (counting copies would not do: a link that duplicates a command on its
  way up makes the vehicle answer twice).

* **Its vehicle answers pings it did not send**: every ``probe_s`` the companion sends a
  MAVLink PING (target 0/0) whose ``time_usec`` carries a random nonce of its own; the
  vehicle answers it addressed to (k+1, 191). An answer with another nonce is a twin's.
  This works mid-mission, when only unacknowledged position targets flow, when a router
  does not forward heartbeats, and when two companions start at the same instant (each
  hears the other's answers); lost, late, duplicated or reordered answers carry our own
  nonce, so a bad radio link never looks like a second brain.

Acknowledgements addressed to someone else (a ground station) are another operator, not
a second brain, and are ignored here. The loop refuses to command the vehicle as soon
as :attr:`OneBrain.conflict` is set (onboard/loop.py).
"""
from __future__ import annotations

import secrets
from collections import Counter

from pymavlink.dialects.v20 import common as mavlink2

from wire.ids import COMPANION_COMPONENT

#: acknowledgements that answer one copy of a command (IN_PROGRESS precedes the final one)
_NOT_FINAL = (mavlink2.MAV_RESULT_IN_PROGRESS,)


class OneBrain:
    """The evidence of a second companion on this drone's system id."""

    def __init__(self, sysid: int, window_s: float = 30.0, probe_s: float = 2.0, nonce: int | None = None):
        self.sysid, self.window_s, self.probe_s = sysid, window_s, probe_s
        self.nonce = secrets.randbits(32) if nonce is None else nonce & 0xFFFFFFFF
        self.conflict: str | None = None  # why we must not command (the first evidence)
        self.evidence: Counter = Counter()
        self._last_sent: dict[int, float] = {}  # command -> when we last sent a copy
        self._pings = 0
        self._next_probe = 0.0

    def _found(self, kind: str, why: str) -> None:
        self.evidence[kind] += 1
        if self.conflict is None:
            self.conflict = why

    def sent(self, command: int, now: float) -> None:
        """We sent one copy of COMMAND_LONG ``command``."""
        self._last_sent[command] = now

    def companion_frame(self, msg_type: str) -> None:
        """A frame from (our system id, component 191) that we did not send."""
        self._found("companion_heard", f"another companion (system {self.sysid}, component "
                    f"{COMPANION_COMPONENT}) is on this drone's link: heard its {msg_type}")

    def _ours(self, target_system: int, target_component: int) -> bool:
        return (target_system, target_component) == (self.sysid, COMPANION_COMPONENT)

    def ack(self, command: int, result: int, target_system: int, target_component: int, now: float) -> None:
        """A COMMAND_ACK from our vehicle: it must answer a command we sent lately."""
        if not self._ours(target_system, target_component) or result in _NOT_FINAL:
            return
        last = self._last_sent.get(command)
        if last is not None and now - last <= self.window_s:
            return
        name = mavlink2.enums["MAV_CMD"].get(command)
        label = name.name if name is not None else str(command)
        self._found("foreign_ack", f"the vehicle acknowledged a {label} this companion did not send: "
                    f"another companion is commanding it as system {self.sysid}")

    def next_ping(self) -> tuple[int, int]:
        """(time_usec, seq) of our next probe: the nonce in the high 32 bits, a counter below."""
        self._pings += 1
        return (self.nonce << 32) | (self._pings & 0xFFFFFFFF), self._pings & 0xFFFFFFFF

    def ping(self, time_usec: int, target_system: int, target_component: int) -> None:
        """A PING answer from our vehicle."""
        if self._ours(target_system, target_component) and (int(time_usec) >> 32) != self.nonce:
            self._found("foreign_ping", f"the vehicle answered a ping this companion did not send: another "
                        f"companion is on system {self.sysid}")

    def probe(self, now: float, send) -> None:
        """Call ``send()`` (one PING from :meth:`next_ping`) every ``probe_s``."""
        if now >= self._next_probe and send():
            self._next_probe = now + self.probe_s

    def to_log(self) -> dict:
        return {"conflict": self.conflict, "evidence": dict(self.evidence)}
