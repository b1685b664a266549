"""The companion's MAVLink 2 link: one UDP socket, typed telemetry, optional signing.

Contract: docs/mavlink.md, coded in wire/. The companion of drone k speaks as system k+1,
component 191. Two ways to use it (docs/onboard.md, "Links"):
* the fleet's one radio network (``--connect udpin:HOST:PORT``): it hears every vehicle and
  their task board;
* its own flight controller only (``--autopilot URL``, ``own_only=True``): any address kind
  (``onboard/transport.py``), only a stock ArduCopter's messages; the peers and the task
  progress then come from the fleet network (``onboard/fleetlink.py``).
Datagrams are split into frames and signatures checked by ``wire.framing.FrameReader``
(every bad byte or frame counted by reason in ``Link.stats``); this module turns the
frames into typed telemetry and the task board, and sends.
"""
from __future__ import annotations

import math
import time
from collections import Counter
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from mission.errors import InputError
from wire.address import Kind, parse_address
from wire.framing import FrameReader, StreamReader
from wire.ids import COMPANION_COMPONENT, MAX_VEHICLES, POSITION_ONLY_MASK, VEHICLE_COMPONENT, sysid_of
from wire.packing import PLANS, pack_frame, plan
from wire.signing import carries_key, load_key, sign_outgoing
from wire.sockets import udp_socket
from wire.taskboard import TaskBoard, message_name

from .clock import SimClock
from .one_brain import OneBrain
from .transport import drain, open_transport


NAMED_VALUE_FLOAT = mavlink2.MAVLink_named_value_float_message
#: the companion's HEARTBEAT fields (type, autopilot, base mode, custom mode, state, MAVLink version 3)
COMPANION_HEARTBEAT = (mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0,
                       mavlink2.MAV_STATE_ACTIVE, 3)


#: what _accept reads of a vehicle, read as light messages (wire.framing.decode_light: a tuple of
#: the fields, not pymavlink's message and header objects); the task board's NAMED_VALUE_INT
#: (string names) is decoded by pymavlink
LIGHT_TYPES = frozenset((mavlink2.MAVLINK_MSG_ID_HEARTBEAT, mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME,
                         mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink2.MAVLINK_MSG_ID_BATTERY_STATUS,
                         mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, mavlink2.MAVLINK_MSG_ID_CAMERA_CAPTURE_STATUS,
                         mavlink2.MAVLINK_MSG_ID_PING, mavlink2.MAVLINK_MSG_ID_COMMAND_ACK))
#: message type -> its "rx_<type>" counter name (made once per type, not per frame)
_RX_COUNTER: dict[str, str] = {}


def parse_url(url: str) -> tuple[str, int]:
    """``udpin:HOST:PORT`` (the contract's way for a companion to listen) -> (host, port)."""
    return parse_address(url, "--connect", kinds=(Kind.UDPIN,), port_zero=True).hostport


@dataclass
class VehicleTelemetry:
    """What the companion knows about one vehicle. Times are simulated seconds (our SimClock)."""

    sysid: int
    heartbeat_at: float | None = None
    custom_mode: int = -1
    armed: bool = False
    system_status: int = 0
    north: float = math.nan
    east: float = math.nan
    down: float = math.nan
    position_at: float | None = None
    energy_consumed_hj: int = -1
    battery_remaining_pct: int = -1
    battery_at: float | None = None
    landed_state: int = 0  # MAV_LANDED_STATE_UNDEFINED until EXTENDED_SYS_STATE arrives
    position_ms: int = -1  # the vehicle's time_boot_ms of the position (the fleet network relays it)
    image_count: int = -1  # CAMERA_CAPTURE_STATUS: task units its payload completed
    image_ms: int = -1

    def age(self, now: float, what: str) -> float:
        t = getattr(self, f"{what}_at")
        return math.inf if t is None else now - t


@dataclass
class Ack:
    command: int
    result: int
    at: float


class Link:
    """The companion's end of the fleet's radio network (one UDP socket on loopback)."""

    def __init__(self, drone: int, n_vehicles: int, url: str, signing_key: bytes | None = None,
                 clock: SimClock | None = None, link_id: int | None = None, own_only: bool = False,
                 flag: str = "--connect", tlog=None, sock=None):
        """``sock``: an already bound, non-blocking socket-like object (``recvfrom``, ``sendto``,
        ``getsockname``, ``close``) to use instead of opening ``url``'s, e.g. an endpoint of the
        in-memory network of a simulated flight (ground/simflight.py); then :meth:`feed` is how
        datagrams come in (:meth:`poll` selects on a real socket)."""
        if not 0 <= drone < n_vehicles <= MAX_VEHICLES:
            raise InputError(f"drone {drone} is not one of the {n_vehicles} vehicles")
        self.drone, self.sysid, self.n_vehicles = drone, sysid_of(drone), n_vehicles
        self.clock = clock or SimClock()
        self.own_only, self.url, self.tlog = own_only, url, tlog
        if sock is not None:
            self.sock = sock
        elif own_only:  # any kind of address: serial, TCP, UDP either way
            self.sock = open_transport(url, flag)
        else:
            try:
                self.sock = udp_socket(parse_url(url))
            except OSError as exc:  # the port is taken, the address is not ours
                raise InputError(f"{flag} {url}: {exc.strerror}") from None
        self.address = self.sock.getsockname()
        self.peer: tuple[str, int] | None = None  # where our vehicle's valid frames come from
        self.mav = mavlink2.MAVLink(None, srcSystem=self.sysid, srcComponent=COMPANION_COMPONENT)
        self._key = load_key(signing_key) if signing_key is not None else None
        self.stats: Counter = Counter()
        self.reader = FrameReader(self._key, stats=self.stats, light=LIGHT_TYPES)
        self.stream = StreamReader(self.reader) if getattr(self.sock, "stream", False) else None
        if self._key is not None:
            sign_outgoing(self.mav, self._key, self.sysid if link_id is None else link_id)
        self.vehicles = {sysid_of(i): VehicleTelemetry(sysid_of(i)) for i in range(n_vehicles)}
        self.tasks = TaskBoard()
        self.acks: list[Ack] = []
        self.one_brain = OneBrain(self.sysid)  # a second companion on our system id (onboard/one_brain.py)

    def __repr__(self) -> str:  # never show the key
        return f"Link(drone={self.drone}, address={self.address}, signed={self._key is not None})"

    @property
    def own(self) -> VehicleTelemetry:
        return self.vehicles[self.sysid]

    def close(self) -> None:
        self.sock.close()

    # ------------------------------------------------------------------ receive
    def poll(self, timeout: float = 0.0, max_datagrams: int = 256) -> int:
        """Read every waiting datagram (waiting up to ``timeout`` s for the first). Returns frames accepted."""
        return drain(self.sock, self.feed, self.stats, timeout, max_datagrams)

    def feed(self, data: bytes, addr=None) -> int:
        """Parse one datagram; every bad byte or frame is counted and dropped. Returns frames accepted."""
        now_wall = time.monotonic()  # a simulated flight's clock overrides it (onboard/clock.py, SimClock.wall)
        accepted = 0
        frames = (self.stream or self.reader).read(data, self.mav.signing.timestamp)
        if frames and self._key is not None:
            # our signing clock never runs behind what we verified (read() verified every frame
            # already, so once per datagram is what once per frame came to)
            self.mav.signing.timestamp = max(self.mav.signing.timestamp, self.reader.checker.newest)
        for frame in frames:
            if self._accept(frame.msg, addr, now_wall):
                accepted += 1
            if self.tlog is not None and not carries_key(frame.raw):  # SETUP_SIGNING: never a key in a log
                self.tlog.write(frame.raw, self.clock.now(now_wall))
        return accepted

    def _accept(self, msg, addr, now_wall: float) -> bool:
        """Route a decoded frame into typed telemetry; values that cannot be true are dropped."""
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        v = self.vehicles.get(src)
        if src == self.sysid and comp == COMPANION_COMPONENT:  # never our own echo: another brain
            self.one_brain.companion_frame(msg.get_type())
        if v is None or comp != VEHICLE_COMPONENT or (self.own_only and src != self.sysid):
            self.stats["foreign"] += 1  # other companions, ground stations, or spoofed ids
            return False
        kind = msg.get_type()
        if kind == "SYSTEM_TIME":
            if src == self.sysid:
                if not self.clock.observe(msg.time_boot_ms / 1000.0, now_wall):
                    self.stats["invalid_values"] += 1
                    return False
        elif kind == "LOCAL_POSITION_NED":
            if not all(math.isfinite(c) and abs(c) < 1e5 for c in (msg.x, msg.y, msg.z)):
                self.stats["invalid_values"] += 1
                return False
            if src == self.sysid:  # a second source of simulated time (4 Hz), never moving the clock back
                self.clock.observe(msg.time_boot_ms / 1000.0, now_wall, weak=True)
        now = self.clock.now(now_wall)
        if kind == "HEARTBEAT":
            if msg.type == mavlink2.MAV_TYPE_GCS or msg.autopilot == mavlink2.MAV_AUTOPILOT_INVALID:
                self.stats["foreign"] += 1
                return False
            v.heartbeat_at = now
            v.custom_mode = int(msg.custom_mode)
            v.armed = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
            v.system_status = int(msg.system_status)
            if src == self.sysid and addr is not None:
                self.peer = addr
        elif kind == "LOCAL_POSITION_NED":
            v.north, v.east, v.down = msg.x, msg.y, msg.z
            v.position_at, v.position_ms = now, int(msg.time_boot_ms)
        elif kind == "BATTERY_STATUS":
            if msg.energy_consumed < 0:
                self.stats["invalid_values"] += 1  # -1 = "not provided": no battery units without it
                return False
            v.energy_consumed_hj = int(msg.energy_consumed)
            v.battery_remaining_pct = int(msg.battery_remaining)
            v.battery_at = now
        elif kind == "EXTENDED_SYS_STATE":
            v.landed_state = int(msg.landed_state)
        elif kind == "NAMED_VALUE_INT":
            if self.own_only:  # no stock autopilot sends a task board; the fleet network carries progress
                self.stats["ignored_named_values"] += 1
                return False
            return self._task_value(msg, now)
        elif kind == "CAMERA_CAPTURE_STATUS":
            count = getattr(msg, "image_count", 0)
            if not 0 <= count <= 1_000_000 or src != self.sysid or count < v.image_count:
                self.stats["invalid_values"] += 1  # a count never falls
                return False
            v.image_count, v.image_ms = int(count), int(msg.time_boot_ms)
        elif kind == "PING":
            if src != self.sysid:
                return False
            self.one_brain.ping(msg.time_usec, msg.target_system, msg.target_component)
        elif kind == "COMMAND_ACK":
            if src != self.sysid:
                return False
            self.one_brain.ack(int(msg.command), int(msg.result), int(msg.target_system), int(msg.target_component), now)
            self.acks.append(Ack(int(msg.command), int(msg.result), now))
            del self.acks[:-64]
        counter = _RX_COUNTER.get(kind)
        if counter is None:
            counter = _RX_COUNTER[kind] = f"rx_{kind.lower()}"
        self.stats[counter] += 1
        return True

    def _task_value(self, msg, now: float) -> bool:
        refused = self.tasks.apply(message_name(msg), msg.value, msg.time_boot_ms, now)
        if refused is not None:
            self.stats[refused] += 1
            return False
        self.stats["rx_named_value_int"] += 1
        return True

    def acks_for(self, command: int, since: float) -> list[Ack]:
        return [a for a in self.acks if a.command == command and a.at >= since]

    # ------------------------------------------------------------------ send
    def send(self, msg, at: float | None = None) -> bool:
        """Pack and send one message to our vehicle's address (nothing is sent before we heard it)."""
        if self.peer is None:
            self.stats["tx_no_peer"] += 1
            return False
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return self._out(buf, f"tx_{msg.get_type().lower()}", at)

    def send_fields(self, cls, fields, at: float | None = None) -> bool:
        """:meth:`send` of ``cls(*fields)``, packed by wire/packing.py (the same bytes, without
        pymavlink's per-frame objects): the sends of every decision."""
        if self.peer is None:
            self.stats["tx_no_peer"] += 1
            return False
        mav = self.mav
        buf = pack_frame(mav, cls, fields)
        mav.seq = (mav.seq + 1) % 256
        return self._out(buf, (PLANS.get(cls) or plan(cls)).counter, at)

    def _out(self, buf: bytes, counter: str, at: float | None) -> bool:
        try:
            self.sock.sendto(buf, self.peer)
        except OSError:  # BlockingIOError included: a full serial or TCP buffer drops, as a radio does
            self.stats["tx_errors"] += 1
            return False
        if self.tlog is not None and not carries_key(buf):
            self.tlog.write(buf, self.clock.now() if at is None else at)
        self.stats[counter] += 1
        return True

    def statustext(self, severity: int, text: str) -> bool:
        """A line for the operator (MAV_SEVERITY_*), at most 50 characters as the message holds."""
        return self.send(self.mav.statustext_encode(severity, text[:50].encode()))

    def named_float(self, name: str, value: float, at: float) -> bool:
        """NAMED_VALUE_FLOAT stamped with the decision's simulated time ``at`` (the tlog too: replay
        takes the decision's instant from it)."""
        return self.send_fields(NAMED_VALUE_FLOAT, (int(at * 1000) & 0xFFFFFFFF, name.encode(), float(value)), at=at)

    def ping(self) -> bool:
        """The one-brain probe (onboard/one_brain.py): a PING our vehicle answers to us alone."""
        time_usec, seq = self.one_brain.next_ping()
        return self.send_fields(mavlink2.MAVLink_ping_message, (time_usec, seq, 0, 0))

    def sim_ms(self) -> int:
        return max(0, int(self.clock.now() * 1000)) & 0xFFFFFFFF

    def heartbeat(self) -> bool:
        return self.send_fields(mavlink2.MAVLink_heartbeat_message, COMPANION_HEARTBEAT)

    def command(self, command: int, *params: float) -> bool:
        p = list(params) + [0.0] * (7 - len(params))
        sent = self.send(self.mav.command_long_encode(self.sysid, VEHICLE_COMPONENT, command, 0, *p))
        if sent:
            self.one_brain.sent(command, self.clock.now())
        return sent

    def position_target(self, north: float, east: float, down: float) -> bool:
        if not (math.isfinite(north) and math.isfinite(east) and math.isfinite(down)):
            raise ValueError("position target must be finite")
        return self.send_fields(mavlink2.MAVLink_set_position_target_local_ned_message, (
            self.sim_ms(), self.sysid, VEHICLE_COMPONENT, mavlink2.MAV_FRAME_LOCAL_NED, POSITION_ONLY_MASK,
            north, east, down, 0, 0, 0, 0, 0, 0, 0, 0))

