"""The fleet network: what a companion shares with its peers and hears from them
(docs/mavlink.md, "The fleet network"; the message set is ``wire/fleetnet.py``).

A companion flying with only its own flight controller (``--autopilot``) still needs what the
policy knows of every peer: its cell, its battery units and the task progress. Over the fleet
network (``--fleet URL``: UDP broadcast on a mesh radio, a router, or ``modn sitl``'s fleet
endpoint) every companion relays its vehicle's LOCAL_POSITION_NED and BATTERY_STATUS and
sends its running totals of task units done (NAMED_VALUE_INT ``D{j}``). The task list is the
mission file's; remaining units = length - every drone's total.

The own totals come from the vehicle's CAMERA_CAPTURE_STATUS ``image_count`` (the units its
payload completed, asked for with SET_MESSAGE_INTERVAL): each rise is credited to the task the
companion was capturing at when the vehicle stamped it.

Peers' data are filled into the autopilot link's per-vehicle telemetry, so the world model
reads one table whichever way they came. When the fleet network falls silent the last
knowledge of the peers stands (the loop says so once; the shield's reserve rule still
decides, docs/onboard.md). Frames from a drone id outside the scenario, from another kind of
component, or with values no scenario allows are counted and dropped.
"""
from __future__ import annotations

import math
import time
from collections import Counter

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from mission import Action, Scenario
from wire.fleetnet import DONE_HZ, done_fields, task_of
from wire.framing import FrameReader, StreamReader
from wire.ids import COMPANION_COMPONENT, sysid_of
from wire.packing import PLANS, pack_frame, plan
from wire.signing import SIGNED_FLAG, carries_key, load_key, sign_outgoing
from wire.taskboard import message_name

from .link import COMPANION_HEARTBEAT, Link
from .peer_check import NEWS, SAME, PeerCheck
from .transport import drain, open_transport

#: peers unheard this long (simulated s) -> the fleet network is called silent
SILENT_S = 3.0
#: FleetLink's default key: the autopilot link's (one key file per companion, docs/security.md)
SAME_AS_AUTOPILOT = object()
#: steps of capture without a unit after which our own vehicle shows a task has none left
EXHAUST_STEPS = 2.5
#: BATTERY_STATUS cell voltages a relayed report leaves unknown (UINT16_MAX) / unset
UNKNOWN_CELLS, NO_CELLS_EXT = (65535,) * 10, (0,) * 4


class MissionBoard:
    """The task board's shape (``wire.taskboard.TaskBoard``: count, cells, remaining, complete())
    built from the mission file and every drone's totals, so the world model reads it unchanged."""

    def __init__(self, s: Scenario, task_xy: np.ndarray, lengths: np.ndarray) -> None:
        self.count = int(len(lengths))
        self.cells = {j: int(x) * s.grid_size + int(y) for j, (x, y) in enumerate(task_xy)}
        self.lengths = [int(v) for v in lengths]
        self.done = np.zeros((s.n_drones, self.count), np.int64)  # per drone, per task: units completed
        self.updated_at: float | None = None
        self.exhausted: set[int] = set()
        self._remaining: dict[int, int] | None = None

    def complete(self) -> bool:
        return True

    def exhaust(self, task: int) -> bool:
        """Our own vehicle captured at ``task`` for steps and its payload counted nothing: no
        units are left there, whatever the totals we heard say (a quarantined peer's work)."""
        if task in self.exhausted:
            return False
        self.exhausted.add(task)
        self._remaining = None
        return True

    def credit(self, drone: int, task: int, total: int) -> bool:
        """Drone ``drone`` has completed ``total`` units of ``task`` (a running total: it never falls)."""
        if total <= self.done[drone, task]:
            return False
        self.done[drone, task] = total
        self._remaining = None
        return True

    @property
    def remaining(self) -> dict[int, int]:
        if self._remaining is None:  # read several times per decision, changed a few times per mission
            total = self.done.sum(axis=0)
            self._remaining = {j: 0 if j in self.exhausted else max(0, self.lengths[j] - int(total[j]))
                               for j in range(self.count)}
        return self._remaining


class OwnProgress:
    """Task units the own vehicle completed, per task, from its image count and our captures."""

    def __init__(self, s: Scenario, task_xy: np.ndarray, board: "MissionBoard | None" = None) -> None:
        self.task_of_cell = {(int(x), int(y)): j for j, (x, y) in enumerate(task_xy)}
        self.slack_s = 0.5 * s.step_seconds
        self.exhaust_s = EXHAUST_STEPS * s.step_seconds
        self.board = board
        self.sessions: list[tuple[float, int | None]] = []  # (start, task or None = not capturing)
        self.session_units = 0  # units credited to the current capture
        self.unit_at = -math.inf  # when the last unit of the current capture was counted (stamp, s)
        self.counted = 0
        self.unattributed = 0

    def decided(self, pos, executed: int, now: float) -> None:
        task = self.task_of_cell.get((int(pos[0]), int(pos[1]))) if executed == Action.EXECUTE else None
        if not self.sessions or self.sessions[-1][1] != task:
            self.sessions.append((now, task))
            del self.sessions[:-64]
            self.session_units = 0
        elif task is not None and self.board is not None \
                and now - max(self.sessions[-1][0], self.unit_at) >= self.exhaust_s:
            # capturing for steps and the payload counted nothing since the capture began or
            # since its last unit: the task has no units left (a vehicle completes one per step
            # of capture while any remain, docs/mavlink.md), which is our own knowledge of work a
            # peer did that we did not hear of or did not trust
            self.board.exhaust(task)

    def update(self, image_count: int, stamp_s: float, board: "MissionBoard", drone: int) -> bool:
        """Credit a rise of the count to the task captured at ``stamp_s``; True if something changed."""
        if image_count <= self.counted:
            return False
        if not self.sessions:  # before our first decision: what the payload did before is not this mission's
            self.counted = image_count
            return False
        rise, self.counted = image_count - self.counted, image_count
        # the latest capture that had begun by the vehicle's stamp, with half a step of slack for the
        # two clocks: a capture on another task is always at least a move step (plus the last
        # unit's 0.1 step, docs/mavlink.md) after this one's units, so slack never picks it
        task = None
        for start, t in reversed(self.sessions):
            if t is not None and start <= stamp_s + self.slack_s:
                task = t
                break
        if task is None:
            self.unattributed += rise
            return False
        if self.sessions and self.sessions[-1][1] == task:
            self.session_units += rise
            self.unit_at = max(self.unit_at, stamp_s)
        limit = board.lengths[task]
        return board.credit(drone, task, min(limit, int(board.done[drone, task]) + rise))


class FleetLink:
    """One companion's end of the fleet network.

    ``signing_key``: the key that signs what we send and that every frame must be signed with
    (docs/security.md); by default the autopilot link's (the same key file), ``None`` for none.
    Every peer's claim goes through :class:`onboard.peer_check.PeerCheck` first, signed or not."""

    def __init__(self, drone: int, s: Scenario, url: str, autopilot: Link, task_xy, lengths, tlog=None,
                 signing_key=SAME_AS_AUTOPILOT, warn=None) -> None:
        """``warn(text)``: also tell a person (the CLI's stderr) what the operator's lines say of a
        half-configured fleet."""
        self.drone, self.s, self.sysid = drone, s, sysid_of(drone)
        self.autopilot, self.clock, self.tlog = autopilot, autopilot.clock, tlog
        self.sock = open_transport(url, "--fleet", reply_all=True)
        self.stats: Counter = Counter()
        key = autopilot._key if signing_key is SAME_AS_AUTOPILOT else signing_key
        self._key = load_key(key) if key is not None else None
        self.reader = FrameReader(self._key, stats=self.stats)
        self.stream = StreamReader(self.reader) if self.sock.stream else None
        self.mav = mavlink2.MAVLink(None, srcSystem=self.sysid, srcComponent=COMPANION_COMPONENT)
        if self._key is not None:
            sign_outgoing(self.mav, self._key, link_id=self.sysid & 0xFF)
        task_xy, lengths = np.asarray(task_xy, np.int64), np.asarray(lengths, np.int64)
        self.board = MissionBoard(s, task_xy, lengths)
        autopilot.tasks = self.board  # the world model reads the board from the link, as before
        self.progress = OwnProgress(s, task_xy, self.board)
        self.check = PeerCheck(s, task_xy, lengths, stats=self.stats)
        # a peer we no longer trust is planned as out of the mission: at home with no energy left
        self._spent_hj = int(math.ceil(s.battery * s.joules_per_unit / 100.0))
        self._out: set[int] = set()  # system ids now quarantined
        self.heard_at: dict[int, float] = {}
        self._peers = [k + 1 for k in range(s.n_drones) if k != drone]  # their system ids
        self.silent = False
        self._sent_position_ms = -1
        self._sent_battery_at: float | None = None
        self._next_done = 0.0
        self._next_beat = 0.0
        self._done_sent: list[int] | None = None
        self.unknown_drones: set[int] = set()
        self.notes: list[str] = []  # lines for the operator, handed out by tick()
        self._warned: set[str] = set()
        self.warn = warn

    def __repr__(self) -> str:  # never show the key
        return f"FleetLink(drone={self.drone}, signed={self._key is not None})"

    def close(self) -> None:
        self.sock.close()

    # ------------------------------------------------------------------ receive
    def poll(self, timeout: float = 0.0) -> int:
        return drain(self.sock, self.feed, self.stats, timeout)

    def feed(self, data: bytes, addr=None) -> int:
        now = self.clock.now(time.monotonic())
        accepted = 0
        for frame in (self.stream or self.reader).read(data, self.mav.signing.timestamp):
            if self._key is not None:  # our signing clock never runs behind what we verified
                self.mav.signing.timestamp = max(self.mav.signing.timestamp, self.reader.checker.newest)
            elif frame.raw[2] & SIGNED_FLAG:
                self._warn("signed", "fleet: peers sign, we have no key: not checked")
            if self._accept(frame, now):
                accepted += 1
            if self.tlog is not None and not carries_key(frame.raw):
                self.tlog.write(frame.raw, now)
        return accepted

    def _accept(self, frame, now: float) -> bool:
        """One frame: a ``Frame`` of our reader, or a message decoded elsewhere (ground/replay.py
        feeds a tlog's), whose packed bytes pymavlink keeps."""
        msg = getattr(frame, "msg", frame)
        raw = frame.raw if msg is not frame else bytes(msg.get_msgbuf())
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        if comp != COMPANION_COMPONENT or src == self.sysid:
            self.stats["foreign"] += 1  # our own echo, a ground station, a vehicle
            if src == self.sysid and comp == COMPANION_COMPONENT:
                self.stats["own_id_claimed"] += 1  # someone speaks as us (a twin, a liar)
            return False
        if not 1 <= src <= self.s.n_drones:
            self.stats["unknown_drone"] += 1  # a drone id outside the scenario: never part of the state
            self.unknown_drones.add(src)
            return False
        kind = msg.get_type()
        handler = self._HANDLERS.get(kind)
        if handler is None:
            self.stats["ignored"] += 1
            return False
        if not self.check.frame(src, msg.get_seq(), raw, now):
            return False  # another sender on this id, or a duplicate (peer_check.py)
        news = handler(self, src, msg, now)
        if not news:
            return False
        if news is NEWS:
            self.check.commit()  # only a frame that told something moves its stream (peer_check.py)
        else:
            self.check.repeat()
        self.heard_at[src] = now
        self.stats[f"rx_{kind.lower()}"] += 1
        return True

    # each handler: False (refused), SAME (a good frame that tells nothing new) or NEWS
    def _heartbeat(self, src: int, msg, now: float):
        self._publish(src, now, ())
        return SAME

    def _position(self, src: int, msg, now: float) -> bool:
        if not all(math.isfinite(c) and abs(c) < 1e5 for c in (msg.x, msg.y, msg.z)):
            self.stats["invalid_values"] += 1
            return False
        if not self.check.position(src, msg.x, msg.y, msg.z, msg.time_boot_ms, now):
            return False
        self._publish(src, now, ("position",))
        return NEWS

    def _battery(self, src: int, msg, now: float) -> bool:
        if not 0 <= msg.energy_consumed <= 10_000_000:
            self.stats["invalid_values"] += 1
            return False
        news = self.check.battery(src, int(msg.energy_consumed), int(msg.battery_remaining), now)
        if news:
            self._publish(src, now, ("battery",))
        return news

    def _done(self, src: int, msg, now: float) -> bool:
        j = task_of(message_name(msg))
        if j is None or j >= self.board.count or not 0 <= msg.value <= self.board.lengths[j]:
            self.stats["invalid_values"] += 1
            return False
        news = self.check.total(src, j, int(msg.value), now)
        if news is NEWS:
            self._publish(src, now, ("total",), task=j)
        return news

    _HANDLERS = {"HEARTBEAT": _heartbeat, "LOCAL_POSITION_NED": _position, "BATTERY_STATUS": _battery,
                 "NAMED_VALUE_INT": _done}

    def _publish(self, src: int, now: float, what, task: int | None = None) -> bool:
        """Copy what the checks trust of ``src`` into the world model's tables; a quarantined
        peer is shown out of the mission instead (peer_check.py), a released one as checked."""
        v, t = self.autopilot.vehicles[src], self.check.tracks[src]
        if not self.check.trusted(src, now):
            if src not in self._out:
                self._out.add(src)
                self.notes.append(f"fleet: drone {src - 1} quarantined: claims impossible")
            v.north, v.east, v.position_at = 0.0, 0.0, now  # parked at home ...
            v.energy_consumed_hj, v.battery_at = self._spent_hj, now  # ... with nothing left
            return True
        if src in self._out:
            self._out.discard(src)
            self.notes.append(f"fleet: drone {src - 1} trusted again")
            what, task = ("position", "battery", "totals"), None
        if "position" in what and t.pos is not None:
            v.north, v.east, v.down = t.pos
            v.position_at, v.position_ms = t.pos_at, t.pos_ms
        if "battery" in what and t.energy is not None:
            v.energy_consumed_hj, v.battery_remaining_pct, v.battery_at = t.energy, t.remaining_pct, t.energy_at
        if task is not None:
            self.board.credit(src - 1, task, t.totals[task])
            self.board.updated_at = now
        elif "totals" in what:
            for j, u in enumerate(t.totals):
                self.board.credit(src - 1, j, u)
        return True

    def _warn(self, key: str, text: str) -> None:
        """Once per kind: a half-configured fleet says so (docs/security.md)."""
        if key not in self._warned:
            self._warned.add(key)
            self.notes.append(text)
            if self.warn is not None:
                self.warn(text)

    # ------------------------------------------------------------------ send
    def _send(self, msg, now: float) -> None:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self._emit(buf, f"tx_{msg.get_type().lower()}", now)

    def _send_fields(self, cls, fields, now: float) -> None:
        """:meth:`_send` of ``cls(*fields)``, packed by wire/packing.py (same bytes, fewer objects)."""
        mav = self.mav
        buf = pack_frame(mav, cls, fields)
        mav.seq = (mav.seq + 1) % 256
        self._emit(buf, (PLANS.get(cls) or plan(cls)).counter, now)

    def _emit(self, buf: bytes, counter: str, now: float) -> None:
        try:
            self.sock.sendto(buf)
        except OSError:
            self.stats["tx_errors"] += 1
            return
        if self.tlog is not None:
            self.tlog.write(buf, now)
        self.stats[counter] += 1

    def take_in(self, now: float) -> None:
        """Credit the own vehicle's newly counted task units to the board (before a decision reads it)."""
        own = self.autopilot.own
        if own.image_count >= 0:
            self.progress.update(own.image_count, own.image_ms / 1000.0, self.board, self.drone)

    def tick(self, now: float) -> str | None:
        """Share what is new of the own drone (after :meth:`take_in`: its totals as credited);
        returns a line for the operator when the fleet network falls silent or comes back."""
        own = self.autopilot.own
        row = self.board.done[self.drone]
        if now >= self._next_beat:
            self._next_beat = now + 1.0
            self._send_fields(mavlink2.MAVLink_heartbeat_message, COMPANION_HEARTBEAT, now)
        if own.position_at is not None and own.position_ms != self._sent_position_ms:
            self._sent_position_ms = own.position_ms
            self._send_fields(mavlink2.MAVLink_local_position_ned_message,
                              (own.position_ms & 0xFFFFFFFF, own.north, own.east, own.down, 0, 0, 0), now)
        if own.battery_at is not None and own.battery_at != self._sent_battery_at:
            self._sent_battery_at = own.battery_at
            self._send_fields(mavlink2.MAVLink_battery_status_message, (
                0, mavlink2.MAV_BATTERY_FUNCTION_ALL, mavlink2.MAV_BATTERY_TYPE_LIPO, 32767, UNKNOWN_CELLS, -1, -1,
                own.energy_consumed_hj, own.battery_remaining_pct, 0, 0, NO_CELLS_EXT, 0, 0), now)
        totals = row.tolist()
        # a change goes out at once (only the tasks that changed); once a second the nonzero totals
        # again, so a lost one is repaired: a zero total is every peer's default, and a drone works
        # on few tasks, so this stays a handful of frames at any fleet size
        if self._done_sent is None:
            self._done_sent = [0] * len(totals)
        # the tasks whose total changed (none, found in one list comparison, on most ticks)
        due = [] if totals == self._done_sent else [j for j, (a, b) in enumerate(zip(totals, self._done_sent)) if a != b]
        if now >= self._next_done:
            self._next_done = now + 1.0 / DONE_HZ
            due = [j for j, u in enumerate(totals) if u > 0]
        if due:
            self._done_sent = totals
            for fields in done_fields(int(now * 1000), totals, only=due):  # packed straight from the fields
                self._send_fields(mavlink2.MAVLink_named_value_int_message, fields, now)
        if self._key is not None:  # .get: a Counter's missing key is a Python call (__missing__)
            if self.stats.get("unsigned"):
                self._warn("unsigned", "fleet: unsigned frames refused: a peer without a key?")
            if self.stats.get("bad_signature"):
                self._warn("bad_signature", "fleet: wrongly signed frames refused: another key?")
        note = self._silence(now)
        if note is None and self.notes:
            note = self.notes.pop(0)
        return note

    def _silence(self, now: float) -> str | None:
        peers = self._peers
        if not peers:
            return None
        heard = self.heard_at.get
        newest = max([heard(p, -math.inf) for p in peers])
        silent = now - newest > SILENT_S and newest > -math.inf
        if silent != self.silent:
            self.silent = silent
            self.stats["silences" if silent else "recoveries"] += 1
            return "fleet link silent: last peer state kept" if silent else "fleet link back"
        return None
