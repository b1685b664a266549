"""Each simulated vehicle on its own endpoint, plus the fleet network, as a drone team has them
(docs/sitl.md, "One endpoint per vehicle").

On a real vehicle the companion is wired to its own flight controller (a serial port such as
ArduPilot's TELEM2, or a router's TCP/UDP port) and shares what its peers need over a separate
fleet network (a mesh radio). This module gives the simulated fleet the same shape, the way
mavlink-router sits between an autopilot and its clients:

* :class:`VehicleRouter` takes the fleet's traffic (it is one of the fleet's ``outs``) and puts
  each vehicle's frames on that vehicle's own endpoint only: a UDP socket sending to the
  companion's address (like one SITL instance's ``--out``), a TCP server (like SITL's port
  5760), or a pseudo-terminal pair (``os.openpty``: the companion opens the printed device
  path as a serial port). What arrives on vehicle k's endpoint goes back to the fleet. Only
  what a stock ArduCopter sends passes: the fleet's NAMED_VALUE_INT task board does not.
  ``gcs``: every frame both ways is also forwarded to a ground station (and what it sends
  goes to the fleet), as mavlink-router's extra endpoints do.
* :class:`FleetNetwork` is the fleet network: a UDP hub that forwards every datagram to every
  other address it has heard from, like a broadcast radio that does not echo the sender.

Both run as one thread (``RouterThread``) against the wall clock, or are pumped by a test on
a manual clock over an in-memory network (``pump()``; UDP endpoints only). ``tlog``: every
frame they carry, as the fleet's .tlog (wire/tlog.py).
"""
from __future__ import annotations

import errno
import os
import select
import socket
import threading
import tty
from collections import Counter

from pymavlink.dialects.v20 import common as mavlink

from wire.framing import frame_length, frame_route, pack_datagrams, split_frames
from wire.signing import carries_key
from wire.sockets import FLEET_BUFFER_BYTES, tcp_ready, tcp_server, udp_socket

#: what the fleet sends that no stock ArduCopter does (docs/mavlink.md, "Task progress")
NOT_STOCK = frozenset({mavlink.MAVLINK_MSG_ID_NAMED_VALUE_INT})
MAX_PEERS = 64


def _udp(bind=("127.0.0.1", 0)) -> socket.socket:
    return udp_socket(bind, buffer_bytes=FLEET_BUFFER_BYTES)


class _Splitter:
    """Whole frames out of a byte stream (a frame may arrive in pieces)."""

    def __init__(self) -> None:
        self.buf = bytearray()

    def frames(self, data: bytes) -> list[bytes]:
        buf = self.buf
        buf += data
        out, i = [], 0
        while i < len(buf):
            if buf[i] not in (0xFD, 0xFE):
                i += 1
                continue
            flen = frame_length(buf, i)
            if flen is None or i + flen > len(buf):
                break
            out.append(bytes(buf[i:i + flen]))
            i += flen
        del buf[:i]
        if len(buf) > 4096:
            buf.clear()
        return out


class _Outbox:
    """What a byte-stream endpoint (TCP, serial) has not written yet: a full kernel buffer takes
    part of a write, the rest waits for the next chance, so a frame is never cut (as a UART's
    transmit buffer). Bounded: past ``limit`` bytes whole new frames are dropped and counted."""

    def __init__(self, stats: Counter, limit: int = 1 << 16) -> None:
        self.buf, self.stats, self.limit = bytearray(), stats, limit

    def add(self, frames: list[bytes]) -> None:
        for f in frames:
            if len(self.buf) + len(f) > self.limit:
                self.stats["dropped_frames"] += 1
            else:
                self.buf += f

    def flush(self, write) -> None:
        """``write(bytes) -> int`` writes what the kernel takes now (raises BlockingIOError when full)."""
        while self.buf:
            try:
                n = write(bytes(self.buf))
            except (BlockingIOError, InterruptedError):
                return
            if not n:
                return
            del self.buf[:n]


class UdpEndpoint:
    """Vehicle k on a UDP socket of its own: sends to ``to`` (the companion's udpin) and to whoever
    has sent it something."""

    kind = "udp"

    def __init__(self, to: tuple[str, int] | None = None, sock=None) -> None:
        self.sock = sock if sock is not None else _udp()
        self.peers: list = [tuple(to)] if to is not None else []

    def address(self) -> str:
        """The URL the companion gives ``--autopilot``: it listens where we send."""
        if self.peers:
            return "udpin:%s:%d" % self.peers[0][:2]
        return "udpout:%s:%d" % self.sock.getsockname()[:2]

    def fds(self):
        return [self.sock]

    def send(self, frames: list[bytes]) -> None:
        for d in pack_datagrams(frames):
            for p in self.peers:
                try:
                    self.sock.sendto(d, p)
                except OSError:
                    pass

    def receive(self, ready) -> list[bytes]:
        out = []
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:
                continue
            if addr not in self.peers and len(self.peers) < MAX_PEERS:
                self.peers.append(addr)
            out.extend(split_frames(data))

    def close(self) -> None:
        self.sock.close()


class TcpEndpoint:
    """Vehicle k as a TCP server on loopback (one client at a time; a new one replaces it)."""

    kind = "tcp"

    def __init__(self, host: str = "127.0.0.1", port: int = 0) -> None:
        self.server = tcp_server(host, port)
        self.client: socket.socket | None = None
        self.split = _Splitter()
        self.stats: Counter = Counter()
        self.outbox = _Outbox(self.stats)

    def address(self) -> str:
        return "tcp:%s:%d" % self.server.getsockname()[:2]

    def fds(self):
        return [self.server] + ([self.client] if self.client is not None else [])

    def send(self, frames: list[bytes]) -> None:
        if self.client is None:
            return
        self.outbox.add(frames)
        self.flush()

    def flush(self) -> None:
        if self.client is None:
            return
        try:
            self.outbox.flush(self.client.send)
        except OSError:
            self._drop_client()

    def _drop_client(self) -> None:
        if self.client is not None:
            self.client.close()
        self.client = None
        self.split = _Splitter()
        self.outbox.buf.clear()  # a new client starts on a frame boundary

    def receive(self, ready) -> list[bytes]:
        if self.server in ready:
            try:
                conn, _ = self.server.accept()
                self._drop_client()
                self.client = tcp_ready(conn)
            except OSError:
                pass
        if self.client is None or self.client not in ready:
            return []
        try:
            data = self.client.recv(65535)
        except (BlockingIOError, InterruptedError):
            return []
        except OSError:
            data = b""
        if not data:
            self._drop_client()
            return []
        return self.split.frames(data)

    def close(self) -> None:
        self._drop_client()
        self.server.close()


class PtyEndpoint:
    """Vehicle k behind a pseudo-terminal pair: the companion opens ``device`` as a serial port
    (any baud; a pty has none). We keep the device end open too, so the line stays up while the
    companion is not there yet (what we send then is dropped, as on an unread serial line)."""

    kind = "serial"

    def __init__(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)  # no echo, no line editing: a byte pipe like a UART
        os.set_blocking(self.master, False)
        self.device = os.ttyname(self.slave)
        self.split = _Splitter()
        self.stats: Counter = Counter()
        self.outbox = _Outbox(self.stats)

    def address(self) -> str:
        return f"{self.device}:57600"

    def fileno(self) -> int:
        return self.master

    def fds(self):
        return [self]

    def send(self, frames: list[bytes]) -> None:
        self.outbox.add(frames)
        self.flush()

    def _write(self, data: bytes) -> int:
        try:
            return os.write(self.master, data)
        except OSError as exc:
            if exc.errno in (errno.EAGAIN, errno.EIO):  # full, or nobody has the device open yet
                raise BlockingIOError from None
            raise

    def flush(self) -> None:
        self.outbox.flush(self._write)

    def receive(self, ready) -> list[bytes]:
        if self not in ready:
            return []
        try:
            data = os.read(self.master, 65535)
        except OSError:
            return []
        return self.split.frames(data)

    def close(self) -> None:
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass


class VehicleRouter:
    """The fleet's traffic split onto one endpoint per vehicle (and a ground station, if any)."""

    def __init__(self, fleet_address: tuple[str, int], endpoints: list, sock=None,
                 gcs: tuple[str, int] | None = None, tlog=None, now=None) -> None:
        self.fleet_address = tuple(fleet_address)
        self.endpoints = endpoints
        self.sock = sock if sock is not None else _udp()  # our side of the fleet's radio network
        self.gcs_sock = _udp() if gcs is not None and sock is None else None
        self.gcs = tuple(gcs) if gcs is not None else None
        self.tlog, self.now = tlog, now
        self.stats: Counter = Counter()

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()[:2]

    def fds(self) -> list:
        out = [self.sock] + ([self.gcs_sock] if self.gcs_sock is not None else [])
        for e in self.endpoints:
            out.extend(e.fds())
        return out

    def _log(self, frames) -> None:
        if self.tlog is not None:
            t = None if self.now is None else self.now()
            for f in frames:
                if not carries_key(f):  # SETUP_SIGNING holds a key in clear: never in a log
                    self.tlog.write(f, t)

    def _to_gcs(self, frames: list[bytes]) -> None:
        if self.gcs is None or not frames:
            return
        for d in pack_datagrams(frames):
            try:
                (self.gcs_sock or self.sock).sendto(d, self.gcs)
            except OSError:
                self.stats["gcs_errors"] += 1

    def _to_fleet(self, frames: list[bytes]) -> None:
        if self.fleet_address[1] == 0:
            return  # the fleet is not running yet
        for d in pack_datagrams(frames):
            try:
                self.sock.sendto(d, self.fleet_address)
            except OSError:
                self.stats["fleet_errors"] += 1

    def pump(self, ready=None) -> None:
        ready = self.fds() if ready is None else ready
        if self.sock in ready or ready is None:
            per: dict[int, list[bytes]] = {}
            while True:
                try:
                    data, addr = self.sock.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    continue
                if tuple(addr[:2]) != self.fleet_address[:2]:
                    self.stats["strangers"] += 1  # only the fleet speaks for the vehicles
                    continue
                for f in split_frames(data):
                    sysid, _comp, msgid = frame_route(f)
                    if msgid in NOT_STOCK:
                        self.stats["not_stock"] += 1
                        continue
                    per.setdefault(sysid, []).append(f)
            for sysid, frames in per.items():
                if 1 <= sysid <= len(self.endpoints):
                    self.endpoints[sysid - 1].send(frames)
                    self._log(frames)
                    self._to_gcs(frames)
        for e in self.endpoints:
            if hasattr(e, "flush"):
                e.flush()  # what a full stream buffer held back last time
            frames = e.receive(ready)
            if frames:
                self._log(frames)
                self._to_fleet(frames)
                self._to_gcs(frames)
        if self.gcs_sock is not None and self.gcs_sock in ready:
            while True:
                try:
                    data, _ = self.gcs_sock.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    continue
                self._to_fleet(split_frames(data))

    def describe(self) -> list[str]:
        return [e.address() for e in self.endpoints]

    def close(self) -> None:
        for e in self.endpoints:
            e.close()
        self.sock.close()
        if self.gcs_sock is not None:
            self.gcs_sock.close()


class FleetNetwork:
    """The fleet network: every datagram to every other address heard (a broadcast radio).

    ``key``: the fleet's signing key. A radio forwards what it hears whatever it is (each
    companion checks, docs/security.md), but with a key the hub checks every frame too (its
    own streams, verify then record) and counts by verdict and sender address, so a station
    that sends unsigned or wrongly signed frames -- a companion started without the key, or
    with another -- is named once on ``warn`` (the CLI's stderr) instead of flying blind."""

    def __init__(self, sock=None, bind=("127.0.0.1", 0), tlog=None, now=None, gcs=None, key=None,
                 warn=None) -> None:
        self.sock = sock if sock is not None else _udp(bind)
        self.peers: list = []
        self.tlog, self.now = tlog, now
        self.gcs = tuple(gcs) if gcs is not None else None
        self.stats: Counter = Counter()
        self.checker = None
        if key is not None:
            from wire.signing import SignatureChecker

            self.checker = SignatureChecker(key)
        self.warn, self.warned = warn, set()

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()[:2]

    def fds(self) -> list:
        return [self.sock]

    def pump(self, ready=None) -> None:
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue
            self.stats["datagrams"] += 1
            if self.checker is not None:
                self._watch(data, addr)
            if addr not in self.peers:
                if len(self.peers) >= MAX_PEERS:
                    self.stats["refused_peers"] += 1
                    continue
                self.peers.append(addr)
            for p in self.peers:
                if p != addr:
                    try:
                        self.sock.sendto(data, p)
                    except OSError:
                        self.stats["errors"] += 1
            if self.gcs is not None:
                try:
                    self.sock.sendto(data, self.gcs)
                except OSError:
                    pass
            if self.tlog is not None:
                t = None if self.now is None else self.now()
                for f in split_frames(data):
                    if not carries_key(f):
                        self.tlog.write(f, t)

    def _watch(self, data: bytes, addr) -> None:
        from wire.signing import signing_timestamp

        for f in split_frames(data):
            verdict = self.checker.verdict(f, signing_timestamp()).value
            self.stats[f"signing_{verdict}"] += 1
            if verdict in ("unsigned", "bad_signature") and (addr, verdict) not in self.warned:
                self.warned.add((addr, verdict))
                if self.warn is not None:
                    self.warn(f"fleet network: {verdict.replace('_', ' ')} frames from {addr[0]}:{addr[1]} "
                              "(a station without the fleet's signing key, or with another); its peers refuse them")

    def close(self) -> None:
        self.sock.close()


class RouterThread:
    """Runs routers (VehicleRouter, FleetNetwork) on the wall clock until stopped."""

    def __init__(self, *routers) -> None:
        self.routers = routers
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="sitl-endpoints", daemon=True)

    def start(self) -> "RouterThread":
        self._thread.start()
        return self

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                fds = [fd for r in self.routers for fd in r.fds()]
                waiting = any(getattr(e, "outbox", None) is not None and e.outbox.buf
                              for r in self.routers for e in getattr(r, "endpoints", ()))
                ready, _, _ = select.select(fds, [], [], 0.005 if waiting else 0.05)
                if ready or waiting:
                    for r in self.routers:
                        r.pump(ready)
        except BaseException as exc:  # surfaced by the owner
            self.error = exc

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        self._thread.join(timeout)


def make_endpoints(kind: str, n: int, companion_ports: list[int] | None = None, host: str = "127.0.0.1") -> list:
    """``n`` vehicle endpoints of one kind: "udp" (sending to ``companion_ports``), "tcp" (servers on
    free ports) or "serial" (pseudo-terminal pairs)."""
    if kind == "udp":
        if companion_ports is None or len(companion_ports) != n:
            raise ValueError("udp endpoints need one companion port per vehicle")
        return [UdpEndpoint(to=(host, p)) for p in companion_ports]
    if kind == "tcp":
        return [TcpEndpoint(host) for _ in range(n)]
    if kind == "serial":
        return [PtyEndpoint() for _ in range(n)]
    raise ValueError(f"unknown endpoint kind {kind!r}")


class SitlEndpoints:
    """The per-vehicle endpoints and the fleet network of one running fleet, on their own thread:
    ``start`` before the fleet (the companions connect to the endpoints), ``attach(fleet)`` once it
    runs, ``stop`` at the end."""

    def __init__(self, kind: str, n: int, companion_ports: list[int] | None = None,
                 fleet_net: tuple[str, int] = ("127.0.0.1", 0), gcs: tuple[str, int] | None = None,
                 tlog_path=None, key: bytes | None = None, warn=None) -> None:
        from wire.tlog import TlogWriter

        self.tlog = TlogWriter(tlog_path) if tlog_path is not None else None
        self.router = VehicleRouter(("0.0.0.0", 0), make_endpoints(kind, n, companion_ports), gcs=gcs, tlog=self.tlog)
        self.hub = FleetNetwork(bind=fleet_net, tlog=self.tlog, gcs=gcs, key=key, warn=warn)
        self.thread = RouterThread(self.router, self.hub)

    def start(self) -> "SitlEndpoints":
        self.thread.start()
        return self

    @property
    def address(self) -> tuple[str, int]:
        """Where the fleet must send (one of its ``outs``)."""
        return self.router.address

    def attach(self, fleet_address: tuple[str, int]) -> None:
        self.router.fleet_address = tuple(fleet_address)

    def vehicle_urls(self) -> list[str]:
        return self.router.describe()

    def fleet_url(self) -> str:
        return "udpout:%s:%d" % self.hub.address

    def stop(self) -> None:
        self.thread.stop()
        self.router.close()
        self.hub.close()
        if self.tlog is not None:
            self.tlog.close()
