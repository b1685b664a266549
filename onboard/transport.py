"""The byte carriers of a companion's links, one per address kind (docs/mavlink.md, "Addresses"):
a UDP socket that listens (``udpin:``) or sends (``udpout:``), a TCP connection (``tcp:``,
e.g. to a MAVLink router or ArduPilot SITL's port 5760) or a serial port (``DEVICE:BAUD``,
e.g. the flight controller's TELEM2 wired to the companion).

Every carrier looks like a non-blocking UDP socket to ``onboard.link``: ``recvfrom`` gives
(bytes, where from) or raises BlockingIOError, ``sendto`` sends, ``fileno`` is select-able.
``stream`` says whether the bytes are a stream (TCP, serial: frames may arrive in pieces)
or datagrams of whole frames. Opening one that cannot work (a serial device that does not
exist or is busy, a TCP server that refuses) is a one-line InputError naming the flag.
Serial ports are set up with termios (numpy + pymavlink are the companion's only other
dependencies; pyserial is not needed).
"""
from __future__ import annotations

import errno
import fcntl
import os
import select
import socket
import termios
import time
import tty

from mission.errors import InputError
from wire.address import Address, Kind, parse_address
from wire.sockets import tcp_connect, udp_socket

#: how long a TCP connect may keep being refused before it is an error (the router may start late)
TCP_CONNECT_S = 5.0


class UdpTransport:
    """``udpin``: bind and answer whoever sent (``reply_all``: everyone heard, for a fleet
    network on a listening port); ``udpout``: send to the address, hear replies on the same socket."""

    stream = False

    def __init__(self, address: Address, flag: str, reply_all: bool = False) -> None:
        self.dest = None
        try:
            if address.kind is Kind.UDPIN:
                self.sock = udp_socket(address.hostport)
            else:
                self.dest = (socket.gethostbyname(address.host), address.port)
                local = "0.0.0.0" if not address.host.startswith("127.") else "127.0.0.1"
                self.sock = udp_socket((local, 0), broadcast=True)  # a mesh radio's broadcast address
        except OSError as exc:
            raise InputError(f"{flag} {address}: {exc.strerror}") from None
        self.reply_all = reply_all
        self.heard: list[tuple[str, int]] = []

    def fileno(self) -> int:
        return self.sock.fileno()

    def getsockname(self):
        return self.sock.getsockname()

    def recvfrom(self, n: int = 65535):
        data, addr = self.sock.recvfrom(n)
        if self.reply_all and addr not in self.heard and len(self.heard) < 64:
            self.heard.append(addr)
        return data, addr

    def sendto(self, data: bytes, addr=None) -> int:
        if self.dest is not None:
            return self.sock.sendto(data, self.dest)
        if self.reply_all:
            for a in self.heard:
                self.sock.sendto(data, a)
            return len(data)
        if addr is None:
            raise BlockingIOError("nobody heard yet")
        return self.sock.sendto(data, addr)

    def close(self) -> None:
        self.sock.close()


class TcpTransport:
    """A TCP client; a dropped connection is re-dialled (at most once a second), never fatal."""

    stream = True

    def __init__(self, address: Address, flag: str, connect_s: float = TCP_CONNECT_S) -> None:
        self.address, self.flag = address, flag
        self.name = f"tcp:{address.host}:{address.port}"
        self.disconnects = 0
        self._next_dial = 0.0
        end = time.monotonic() + connect_s
        while True:
            try:
                self.sock = tcp_connect(address.hostport, timeout=1.0)
                break
            except OSError as exc:
                if time.monotonic() >= end:
                    raise InputError(f"{flag} {address}: cannot connect ({exc.strerror or exc})") from None
                time.sleep(0.1)

    def fileno(self) -> int:
        return self.sock.fileno()

    def getsockname(self):
        return self.sock.getsockname()

    def _redial(self) -> None:
        if time.monotonic() < self._next_dial:
            return
        self._next_dial = time.monotonic() + 1.0
        try:
            sock = tcp_connect(self.address.hostport, timeout=0.2)
        except OSError:
            return
        self.sock.close()
        self.sock = sock

    def recvfrom(self, n: int = 65535):
        try:
            data = self.sock.recv(n)
        except (BlockingIOError, InterruptedError):
            raise BlockingIOError from None
        except OSError:
            data = b""
        if not data:  # the other end closed
            self.disconnects += 1
            self._redial()
            raise BlockingIOError
        return data, self.name

    def sendto(self, data: bytes, addr=None) -> int:
        try:
            return self.sock.send(data)
        except (BlockingIOError, InterruptedError):
            raise BlockingIOError from None
        except OSError:
            self._redial()
            raise BlockingIOError from None

    def close(self) -> None:
        self.sock.close()


_BAUD = {b: getattr(termios, f"B{b}") for b in (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 921600,
                                                1500000, 2000000) if hasattr(termios, f"B{b}")}


class SerialTransport:
    """A serial port in raw mode at its baud rate, locked against a second user."""

    stream = True

    def __init__(self, address: Address, flag: str) -> None:
        dev = address.device
        self.name = f"{dev}:{address.baud}"
        try:
            self.fd = os.open(dev, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except FileNotFoundError:
            raise InputError(f"{flag} {self.name}: serial device {dev} does not exist") from None
        except OSError as exc:
            raise InputError(f"{flag} {self.name}: cannot open {dev} ({exc.strerror})") from None
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(self.fd)
            raise InputError(f"{flag} {self.name}: {dev} is busy (another program has it open and locked)") from None
        try:
            tty.setraw(self.fd)
            attrs = termios.tcgetattr(self.fd)
            speed = _BAUD.get(address.baud)
            if speed is not None:
                attrs[4] = attrs[5] = speed
            attrs[2] |= termios.CLOCAL | termios.CREAD
            termios.tcsetattr(self.fd, termios.TCSANOW, attrs)
        except termios.error as exc:
            os.close(self.fd)
            raise InputError(f"{flag} {self.name}: {dev} is not a serial port ({exc.args[-1]})") from None

    def fileno(self) -> int:
        return self.fd

    def getsockname(self):
        return (self.name, 0)

    def recvfrom(self, n: int = 65535):
        try:
            data = os.read(self.fd, n)
        except BlockingIOError:
            raise
        except OSError as exc:
            if exc.errno in (errno.EAGAIN, errno.EIO):  # EIO: the other end of a pty is not open
                raise BlockingIOError from None
            raise
        if not data:
            raise BlockingIOError
        return data, self.name

    def sendto(self, data: bytes, addr=None) -> int:
        try:
            return os.write(self.fd, data)
        except OSError as exc:
            if exc.errno in (errno.EAGAIN, errno.EIO):
                raise BlockingIOError from None
            raise

    def close(self) -> None:
        try:
            os.close(self.fd)
        except OSError:
            pass


def open_transport(url: str, flag: str, kinds=tuple(Kind), reply_all: bool = False):
    """The carrier for one link address given to ``flag`` (bare HOST:PORT is not accepted)."""
    address = parse_address(url, flag, kinds=kinds, port_zero=True)
    if address.kind is Kind.SERIAL:
        return SerialTransport(address, flag)
    if address.kind is Kind.TCP:
        return TcpTransport(address, flag)
    return UdpTransport(address, flag, reply_all=reply_all)


def drain(sock, feed, stats, timeout: float = 0.0, max_datagrams: int = 256) -> int:
    """Wait up to ``timeout`` s for ``sock`` to be readable, then hand every waiting datagram
    (or stream chunk) to ``feed(data, addr)``; returns the frames it accepted. A socket error
    (e.g. ICMP port unreachable surfaced on a UDP socket) is counted in ``stats``, not raised."""
    accepted = 0
    try:
        ready, _, _ = select.select([sock], [], [], max(timeout, 0.0))
    except (OSError, ValueError):
        return 0
    if not ready:
        return 0
    for _ in range(max_datagrams):
        try:
            data, addr = sock.recvfrom(65535)
        except (BlockingIOError, InterruptedError):
            break
        except OSError:
            stats["socket_errors"] += 1
            continue
        accepted += feed(data, addr)
    return accepted
