"""The simulated fleet: K vehicles behind one UDP socket on loopback, one scheduler
thread on the simulated clock.

Like ArduPilot SITL with ``--out``: everything the vehicles send goes to every
endpoint in ``outs`` (and to any address that has sent the fleet a packet, as
MAVProxy's udpin does), and what arrives is routed by ``target_system``. Each
vehicle has its own MAVLink object (its own sequence numbers and signing state) and
its own radio link with its own faults. Outgoing packets due in the same tick are
packed into datagrams of at most 1400 bytes, as ArduPilot's UDP ports do; every
MAVLink parser (pymavlink, MAVSDK, QGroundControl) reads several packets per datagram.

    fleet = Fleet(scenario, missions, speed=10, outs=[("127.0.0.1", 14550)])
    fleet.start(); ...; truth = fleet.stop()  # or fleet.report() while it runs

In real time (the CLI) a scheduler thread runs the fleet against the wall clock. Given a
manual clock (``start(source=ManualClock(), sock=...)``) there is no thread: the caller
advances the clock and calls :meth:`Fleet.pump`, so a test flies the fleet and its
companions in one thread, step by step (docs/sitl.md, "Simulated time").
"""
from __future__ import annotations

import heapq
import itertools
import random
import select
import socket
import threading
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from mission import Missions, Scenario, sample_missions
from mission.errors import InputError
from mission.settings import check_speed
from wire.framing import MAX_DATAGRAM, FrameReader, pack_datagrams
from wire.ids import COMPANION_COMPONENT, VEHICLE_COMPONENT, LinkDirection
from wire.signing import Verdict, load_key, sign_outgoing, signing_timestamp
from wire.sockets import FLEET_BUFFER_BYTES, udp_socket

from .clock import SimClock
from .commands import CommandHandler
from .faults import Link, LinkFaultSpec, parse_faults
from .telemetry import DEFAULT_RATES_HZ, Telemetry
from .truth import ground_truth
from .vehicle import Vehicle, VehicleConfig
from .world import World

MAX_PEERS = 16
QUEUE_RESOLUTION_S = 0.005  # wall seconds: how finely delayed packets are released
def _resolve(host: str) -> str:
    """An IPv4 address for ``host``, looked up once (not on every sendto)."""
    try:
        return socket.gethostbyname(str(host))
    except OSError:
        raise InputError(f"--out host {host!r} cannot be resolved to an IPv4 address") from None


class _Collector:
    """File-like sink: MAVLink.send() writes each packed packet here."""

    def __init__(self) -> None:
        self.packets: list[bytes] = []

    def write(self, data: bytes) -> None:
        self.packets.append(bytes(data))


class _Member:
    """A vehicle with its MAVLink endpoint state."""

    def __init__(self, vehicle: Vehicle, telemetry: Telemetry, link: Link, key: bytes | None) -> None:
        self.v, self.tm, self.link = vehicle, telemetry, link
        self.cmd = CommandHandler(vehicle, telemetry)
        self.out = _Collector()
        self.mav = mavlink.MAVLink(self.out, srcSystem=vehicle.sysid, srcComponent=VEHICLE_COMPONENT)
        self.rejected = 0  # packets that failed the signature check
        # incoming: a reader per vehicle, so each has its own signing streams (verify, then record);
        # MAVLink 1 accepted as ArduPilot does. Outgoing: pymavlink signs.
        self.reader = FrameReader(key, mavlink1=True)
        self.checker = self.reader.checker
        if key is not None:
            sign_outgoing(self.mav, key, link_id=0)

    def encode(self, msgs: list) -> list[bytes]:
        for m in msgs:
            self.mav.send(m)
        packets, self.out.packets = self.out.packets, []
        return packets


class Fleet:
    """K simulated ArduCopter vehicles (system ids 1..K) on one UDP socket."""

    def __init__(self, scenario: Scenario, missions: Missions | None = None, *, seed: int = 0, speed: float = 1.0,
                 outs: list[tuple[str, int]] | None = None, bind: tuple[str, int] = ("127.0.0.1", 0),
                 faults: str | dict[int, LinkFaultSpec] | None = None, signing_key: bytes | str | Path | None = None,
                 vehicle_config: VehicleConfig | None = None, rates_hz: dict[int, float] | None = None) -> None:
        self.scenario = scenario
        self.seed = seed
        self.missions = missions if missions is not None else sample_missions(scenario, 1, seed)
        self.world = World(scenario, self.missions)
        self.speed = check_speed(speed)  # the one speed rule (mission/settings.py)
        self.outs = [(_resolve(h), int(p)) for h, p in (outs or [])]
        self.bind = bind
        self.key = load_key(signing_key) if signing_key is not None else None
        fault_specs = faults if isinstance(faults, dict) else parse_faults(faults, scenario.n_drones)
        self.fault_specs = fault_specs
        rates = dict(DEFAULT_RATES_HZ)
        rates.update(rates_hz or {})
        self.max_rate = max([hz for hz in rates.values() if hz > 0] + [1.0])
        self.vehicle_config = vehicle_config or VehicleConfig()
        self.clock: SimClock | None = None
        self.members: list[_Member] = []
        self._rates = rates_hz
        self.peers: list[tuple[str, int]] = []
        self.lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._started = False
        self._router = None  # the manual (pumped) scheduler's parser
        self._next_tick = 0.0  # simulated time of the pumped scheduler's next telemetry tick
        self._sock: socket.socket | None = None
        self._queue: list = []  # (deliver_at, seq, kind, member index, bytes)
        self._seq = itertools.count()
        self._t = 0.0
        self.first_takeoff: float | None = None
        self.error: BaseException | None = None
        self.cpu_s = 0.0  # thread CPU time of the scheduler (benchmarks)
        self._final: dict | None = None

    # ------------------------------------------------------------------ lifecycle
    @property
    def address(self) -> tuple[str, int]:
        if self._sock is None:
            raise RuntimeError("the fleet is not started")
        return self._sock.getsockname()[:2]

    @property
    def vehicles(self) -> list[Vehicle]:
        return [m.v for m in self.members]

    def start(self, source=None, sock=None) -> "Fleet":
        """Bind and run. ``source``: a manual wall clock (``sitl_bridge.clock.ManualClock``) -> no
        scheduler thread, the caller drives :meth:`pump`; ``sock``: a socket-like object to use
        instead of binding a UDP socket (an in-memory network in tests)."""
        if self._started:
            raise RuntimeError("the fleet is already started")
        if sock is None:
            try:
                sock = udp_socket(self.bind, buffer_bytes=FLEET_BUFFER_BYTES)
            except OSError as exc:
                raise InputError(f"cannot bind the fleet's UDP socket to {self.bind[0]}:{self.bind[1]}: {exc.strerror}") from None
        self._sock = sock
        self.clock = SimClock(self.speed, source)
        for k in range(self.scenario.n_drones):
            v = Vehicle(k, self.scenario, self.world, self.vehicle_config)
            spec = self.fault_specs.get(k + 1, LinkFaultSpec())
            v.drain_factor = spec.drain
            link = Link(spec, random.Random(f"{self.seed}-{k + 1}"))
            self.members.append(_Member(v, Telemetry(v, self.world, self.clock.unix0, self._rates), link, self.key))
        self._started = True
        if source is None:
            self._thread = threading.Thread(target=self._run, name="sitl-fleet", daemon=True)
            self._thread.start()
        else:
            self._router = self._new_router()
        return self

    def stop(self, timeout: float = 5.0) -> dict:
        """Stop the scheduler, close the socket; returns the final ground truth (sitl_bridge/truth.py)."""
        if not self._started:
            raise RuntimeError("the fleet is not started")
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
        with self.lock:
            if self._final is None:
                self._final = self._report_locked()
            if self._sock is not None:
                self._sock.close()
        return self._final

    def __enter__(self) -> "Fleet":
        return self.start()

    def __exit__(self, *exc) -> None:
        if self._started and self._final is None:
            self.stop()

    def now(self) -> float:
        return self.clock.now() if self.clock else 0.0

    def describe(self) -> dict:
        """What a ground station or companion needs to connect (the CLI's start line)."""
        host, port = self.address
        return {
            "event": "started", "fleet": f"{host}:{port}", "speed": self.speed,
            "scenario": self.scenario.name, "seed": self.seed,
            "vehicles": [{"sysid": m.v.sysid, "compid": VEHICLE_COMPONENT, "drone": m.v.index,
                          "address": f"{host}:{port}",  # every vehicle speaks from the fleet's socket
                          "companion_compid": COMPANION_COMPONENT} for m in self.members],
            "outs": [f"{h}:{p}" for h, p in self.outs],
            "tasks": [{"cell": list(t.cell), "length": t.length} for t in self.world.tasks],
            "signing": self.key is not None,
        }

    def snapshot(self) -> tuple[float, list[float]]:
        """Simulated time now and every vehicle's energy used (J), brought up to this instant."""
        with self.lock:
            now = self.clock.now()
            self._advance(now)
            return now, [m.v.battery.used_j for m in self.members]

    def report(self) -> dict:
        """The raw ground truth (a snapshot while running, the final one after stop); ground/report.py
        turns it into the report document."""
        with self.lock:
            return self._final if self._final is not None else self._report_locked()

    def _report_locked(self) -> dict:
        now = self._t
        links = {str(m.v.sysid): {LinkDirection.UP.value: m.link.up.to_dict(),
                                  LinkDirection.DOWN.value: m.link.down.to_dict()} for m in self.members}
        signing = None
        if self.key is not None:
            signing = {str(m.v.sysid): {k: m.checker.counts.get(k, 0)
                                        for k in (verdict.value for verdict in Verdict)}
                       for m in self.members}
        return ground_truth(self.world, self.vehicles, now, self.clock.wall_elapsed() if self.clock else 0.0,
                            self.speed, self.first_takeoff, links, signing, self.seed)

    # ------------------------------------------------------------------ the scheduler
    def _tick_wall(self) -> float:
        """Wall seconds between telemetry ticks: half the fastest stream's period, at most 50 ms."""
        return min(0.05, 0.5 / (self.speed * self.max_rate))

    @staticmethod
    def _new_router():
        return FrameReader(mavlink1=True)  # splits and decodes for routing; each vehicle checks signatures

    def pump(self) -> None:
        """One pass of the scheduler at the clock's time now (the manual mode of ``start``):
        take every waiting packet, release the delayed ones that are due, send the telemetry
        that is due. Same steps as the thread's loop, without waiting."""
        if self._router is None:
            raise RuntimeError("pump() drives a fleet started with a manual clock")
        if self._stop.is_set():
            return
        with self.lock:
            now = self.clock.now()
            self._receive_all(self._router)
            self._deliver_due(now)
            if now >= self._next_tick:
                self._tick(now)
                self._next_tick = now + self._tick_wall() * self.speed

    def _run(self) -> None:
        tick_wall = self._tick_wall()
        next_tick = time.monotonic()
        cpu0 = time.thread_time()
        router = self._new_router()
        try:
            while not self._stop.is_set():
                wall = time.monotonic()
                if wall >= next_tick:
                    with self.lock:
                        self._tick(self.clock.now())
                    next_tick = max(next_tick + tick_wall, wall)
                wake = next_tick
                if self._queue:  # delayed packets: on time to QUEUE_RESOLUTION_S, not one wake-up each
                    due = wall + self.clock.wall_delay(self._queue[0][0] - self.clock.now())
                    wake = min(wake, max(due, wall + QUEUE_RESOLUTION_S))
                ready, _, _ = select.select([self._sock], [], [], max(0.0, wake - time.monotonic()))
                if ready:
                    with self.lock:
                        self._receive_all(router)
                if self._queue and self._queue[0][0] <= self.clock.now():
                    with self.lock:
                        now = self.clock.now()
                        self._advance(now)
                        self._deliver_due(now)
        except BaseException as exc:  # surfaced by report() users and the CLI
            self.error = exc
            raise
        finally:
            self.cpu_s = time.thread_time() - cpu0

    def _advance(self, now: float) -> None:
        dt = now - self._t
        if dt <= 0:
            return
        for m in self.members:  # system-id order: the first drone gets the last unit (docs/sitl.md, "What a vehicle does")
            m.v.advance(dt, now)
            m.v.check(now)
            if self.first_takeoff is None and m.v.airborne:
                self.first_takeoff = now
        self._t = now

    def _tick(self, now: float) -> None:
        self._advance(now)
        self._deliver_due(now)
        if self.key is not None:
            ts = signing_timestamp()
            for m in self.members:
                m.mav.signing.timestamp = max(m.mav.signing.timestamp, ts)
        batch: list[bytes] = []
        for i, m in enumerate(self.members):
            if m.link.muted(now):
                m.link.down.muted += len(m.tm.due(now))  # the schedule moves on; nothing leaves
                continue
            self._send(i, m.encode(m.tm.due(now)), now, batch)
        self._flush(batch)

    def _send(self, i: int, packets: list[bytes], now: float, batch: list[bytes]) -> None:
        link = self.members[i].link
        for p in packets:
            for t in link.schedule(now, LinkDirection.DOWN):
                if t <= now:
                    batch.append(p)
                else:
                    heapq.heappush(self._queue, (t, next(self._seq), LinkDirection.DOWN, i, p))

    def _flush(self, batch: list[bytes]) -> None:
        if not batch:
            return
        dests = self.outs + self.peers
        for d in pack_datagrams(batch, MAX_DATAGRAM):
            for addr in dests:
                try:
                    self._sock.sendto(d, addr)
                except OSError:
                    pass  # like a radio: nobody listening, a full receiver, no route -> lost

    def _deliver_due(self, now: float) -> None:
        batch: list[bytes] = []
        while self._queue and self._queue[0][0] <= now:
            _, _, kind, i, data = heapq.heappop(self._queue)
            if kind is LinkDirection.DOWN:
                batch.append(data)
            else:
                self._handle(i, data, now, batch)
        self._flush(batch)

    def _receive_all(self, router) -> None:
        now = self.clock.now()
        self._advance(now)  # apply commands to the state as of their arrival
        batch: list[bytes] = []
        for _ in range(256):
            try:
                data, addr = self._sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionResetError:
                continue
            if addr not in self.outs and addr not in self.peers and len(self.peers) < MAX_PEERS:
                self.peers.append(addr)
            for frame in router.read(data):
                msg, raw = frame.msg, frame.raw
                if msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() != VEHICLE_COMPONENT:
                    self._forward(raw, addr)
                for i in self._targets(msg):
                    for t in self.members[i].link.schedule(now, LinkDirection.UP):
                        if t <= now:
                            self._handle(i, raw, now, batch)
                        else:
                            heapq.heappush(self._queue, (t, next(self._seq), LinkDirection.UP, i, raw))
        self._flush(batch)

    def _forward(self, raw: bytes, source) -> None:
        """A companion's (or ground station's) HEARTBEAT goes on to every other endpoint, as
        ArduPilot's MAVLink routing forwards broadcast messages to every link but the one
        they came from: so a second companion on one system id hears the first
        (onboard/one_brain.py)."""
        for addr in self.outs + self.peers:
            if addr != source:
                try:
                    self._sock.sendto(raw, addr)
                except OSError:
                    pass

    def _targets(self, msg) -> list[int]:
        ts = getattr(msg, "target_system", None)
        if ts is None:  # heartbeats: the companion of the vehicle with the same system id
            ts = msg.get_srcSystem() if msg.get_type() == "HEARTBEAT" else -1
            return [ts - 1] if 1 <= ts <= len(self.members) else []
        if ts == 0:
            return list(range(len(self.members)))
        return [ts - 1] if 1 <= ts <= len(self.members) else []

    def _handle(self, i: int, raw: bytes, now: float, batch: list[bytes]) -> None:
        """One packet reaches vehicle i: its own reader checks the signature, then it acts."""
        m = self.members[i]
        frames = m.reader.read(raw, m.mav.signing.timestamp)
        if m.checker is not None and not frames:
            m.rejected += 1
            return
        for msg in (f.msg for f in frames):
            if m.cmd.addressed(msg):
                replies = m.cmd.handle(msg, now)
                if replies:
                    self._send(i, m.encode(replies), now, batch)
