"""The companion's MAVLink 2 link: one UDP socket, typed telemetry, optional signing.

Contract: docs/mavlink.md, coded in wire/. The companion of drone k speaks as system k+1,
component 191, listens on ``udpin:HOST:PORT`` and hears every vehicle of the fleet.
Datagrams are split into frames and signatures checked by ``wire.framing.FrameReader``
(every bad byte or frame counted by reason in ``Link.stats``); this module turns the
frames into typed telemetry and the task board, and sends.
"""
from __future__ import annotations

import math
import select
import socket
import time
from collections import Counter
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from mission.errors import InputError
from wire.address import Kind, free_udp_port, parse_address  # noqa: F401  (free_udp_port: onboard/fly.py)
from wire.framing import FrameReader
from wire.ids import COMPANION_COMPONENT, MAX_VEHICLES, POSITION_ONLY_MASK, VEHICLE_COMPONENT, sysid_of
from wire.signing import load_key, sign_outgoing
from wire.taskboard import TaskBoard, message_name

from .clock import SimClock
from .one_brain import OneBrain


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
                 clock: SimClock | None = None, link_id: int | None = None):
        if not 0 <= drone < n_vehicles <= MAX_VEHICLES:
            raise InputError(f"drone {drone} is not one of the {n_vehicles} vehicles")
        self.drone, self.sysid, self.n_vehicles = drone, sysid_of(drone), n_vehicles
        self.clock = clock or SimClock()
        host, port = parse_url(url)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.setblocking(False)
        self.address = self.sock.getsockname()
        self.peer: tuple[str, int] | None = None  # where our vehicle's valid frames come from
        self.mav = mavlink2.MAVLink(None, srcSystem=self.sysid, srcComponent=COMPANION_COMPONENT)
        self._key = load_key(signing_key) if signing_key is not None else None
        self.stats: Counter = Counter()
        self.reader = FrameReader(self._key, stats=self.stats)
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
        accepted = 0
        try:
            ready, _, _ = select.select([self.sock], [], [], max(timeout, 0.0))
        except (OSError, ValueError):
            return 0
        if not ready:
            return 0
        for _ in range(max_datagrams):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. ICMP port unreachable surfaced on a UDP socket
                self.stats["socket_errors"] += 1
                continue
            accepted += self.feed(data, addr)
        return accepted

    def feed(self, data: bytes, addr=None) -> int:
        """Parse one datagram; every bad byte or frame is counted and dropped. Returns frames accepted."""
        now_wall = time.monotonic()
        accepted = 0
        for frame in self.reader.read(data, self.mav.signing.timestamp):
            if self._key is not None:  # our signing clock never runs behind what we verified
                self.mav.signing.timestamp = max(self.mav.signing.timestamp, self.reader.checker.newest)
            if self._accept(frame.msg, addr, now_wall):
                accepted += 1
        return accepted

    def _accept(self, msg, addr, now_wall: float) -> bool:
        """Route a decoded frame into typed telemetry; values that cannot be true are dropped."""
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        v = self.vehicles.get(src)
        if src == self.sysid and comp == COMPANION_COMPONENT:  # never our own echo: another brain
            self.one_brain.companion_frame(msg.get_type())
        if v is None or comp != VEHICLE_COMPONENT:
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
            v.position_at = now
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
            return self._task_value(msg, now)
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
        self.stats[f"rx_{kind.lower()}"] += 1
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
    def send(self, msg) -> bool:
        """Pack and send one message to our vehicle's address (nothing is sent before we heard it)."""
        if self.peer is None:
            self.stats["tx_no_peer"] += 1
            return False
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        try:
            self.sock.sendto(buf, self.peer)
        except OSError:
            self.stats["tx_errors"] += 1
            return False
        self.stats[f"tx_{msg.get_type().lower()}"] += 1
        return True

    def ping(self) -> bool:
        """The one-brain probe (onboard/one_brain.py): a PING our vehicle answers to us alone."""
        time_usec, seq = self.one_brain.next_ping()
        return self.send(self.mav.ping_encode(time_usec, seq, 0, 0))

    def sim_ms(self) -> int:
        return max(0, int(self.clock.now() * 1000)) & 0xFFFFFFFF

    def heartbeat(self) -> bool:
        return self.send(self.mav.heartbeat_encode(
            mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, mavlink2.MAV_STATE_ACTIVE))

    def command(self, command: int, *params: float) -> bool:
        p = list(params) + [0.0] * (7 - len(params))
        sent = self.send(self.mav.command_long_encode(self.sysid, VEHICLE_COMPONENT, command, 0, *p))
        if sent:
            self.one_brain.sent(command, self.clock.now())
        return sent

    def position_target(self, north: float, east: float, down: float) -> bool:
        if not all(math.isfinite(c) for c in (north, east, down)):
            raise ValueError("position target must be finite")
        return self.send(self.mav.set_position_target_local_ned_encode(
            self.sim_ms(), self.sysid, VEHICLE_COMPONENT, mavlink2.MAV_FRAME_LOCAL_NED, POSITION_ONLY_MASK,
            north, east, down, 0, 0, 0, 0, 0, 0, 0, 0))

