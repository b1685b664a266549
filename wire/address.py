"""The one grammar of link addresses, for every command that takes one (docs/mavlink.md,
"Addresses"), and free ports for tests and one-machine flights.

    serial   DEVICE:BAUD or DEVICE,BAUD (pymavlink's spelling)   /dev/ttyACM0:115200
    tcp      tcp:HOST:PORT        connect to a TCP server (e.g. a MAVLink router)
    udpin    udpin:HOST:PORT      listen on HOST:PORT, reply to whoever sent
    udpout   udpout:HOST:PORT     send to HOST:PORT (``udp:`` is the same, as in ArduPilot's --out)
    bare     HOST:PORT or PORT    whatever kind the flag defines as its default

A command names the kinds it accepts; anything else is an :class:`InputError` that names
the flag, the text and the expected form.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from enum import Enum

from mission.errors import InputError

from .sockets import free_udp_port  # noqa: F401 -- made in wire/sockets.py; imported from here by older code

#: baud rates a serial link may use (the standard ones ArduPilot's SERIALn_BAUD offers)
BAUD_RATES = (9600, 19200, 38400, 57600, 100000, 111100, 115200, 230400, 256000, 460800, 500000, 921600,
              1500000, 2000000)


#: default endpoints of `modn sitl` (docs/mavlink.md, "Default endpoints"): ground stations
#: listen on 14550 (QGroundControl, MAVProxy), drone k's companion on 14551 + k, and the
#: fleet network (the companions' peer traffic with --serial/--tcp/--udp-each) on 14600.
#: Every port of ours is named here and only here (a simulated flight's memory network
#: uses the same numbers, so its logs read like a real flight's).
LOOPBACK = "127.0.0.1"
GCS_PORT = 14550
COMPANION_BASE_PORT = 14551
FLEET_NET_PORT = 14600


def companion_port(drone: int) -> int:
    return COMPANION_BASE_PORT + drone


def gcs_address(host: str = LOOPBACK) -> tuple[str, int]:
    return host, GCS_PORT


def fleet_net_address(host: str = LOOPBACK) -> str:
    """`modn sitl --fleet-net`'s default, HOST:PORT."""
    return f"{host}:{FLEET_NET_PORT}"


class Kind(str, Enum):
    SERIAL = "serial"
    TCP = "tcp"
    UDPIN = "udpin"
    UDPOUT = "udpout"

    def __str__(self) -> str:
        return self.value


_SPELLING = {Kind.SERIAL: "DEVICE:BAUD", Kind.TCP: "tcp:HOST:PORT", Kind.UDPIN: "udpin:HOST:PORT",
             Kind.UDPOUT: "udpout:HOST:PORT"}
_PREFIX = {"tcp": Kind.TCP, "udpin": Kind.UDPIN, "udpout": Kind.UDPOUT, "udp": Kind.UDPOUT}
_HOST = re.compile(r"[A-Za-z0-9._-]+")


@dataclass(frozen=True)
class Address:
    kind: Kind
    host: str = ""      # network kinds
    port: int = 0
    device: str = ""    # serial
    baud: int = 0

    @property
    def hostport(self) -> tuple[str, int]:
        return self.host, self.port

    def url(self) -> str:
        """The address in pymavlink's ``mavutil.mavlink_connection`` spelling."""
        if self.kind is Kind.SERIAL:
            return f"{self.device},{self.baud}"
        return f"{self.kind.value}:{self.host}:{self.port}"

    def __str__(self) -> str:
        return f"{self.device}:{self.baud}" if self.kind is Kind.SERIAL else self.url()


def parse_address(text: str, flag: str, kinds: tuple[Kind, ...] = tuple(Kind), bare: Kind | None = None,
                  port_zero: bool = False, default_host: str = "127.0.0.1") -> Address:
    """Parse ``text`` given to ``flag`` into an :class:`Address` of one of ``kinds``.

    ``bare``: the kind of a text without a prefix (HOST:PORT or PORT), None = a prefix is
    required. ``port_zero``: port 0 (any free port, for a socket we bind) is allowed.
    An empty host means ``default_host``.
    """
    expected = ", ".join(_SPELLING[k] for k in kinds)
    if bare is not None:
        expected += ", HOST:PORT or PORT"

    def bad(why: str) -> InputError:
        return InputError(f"{flag} {text!r}: {why} (expected {expected}; see docs/mavlink.md)")

    if not isinstance(text, str) or not text.strip():
        raise bad("empty address")
    text = text.strip()
    prefix, sep, rest = text.partition(":")
    kind = _PREFIX.get(prefix.lower()) if sep else None
    if kind is None:
        if _looks_serial(text):
            if Kind.SERIAL not in kinds:
                raise bad("serial is not accepted here")
            return _serial(text, bad)
        if bare is None:
            raise bad("no known kind (tcp:, udpin:, udpout:)" if sep else "not an address")
        kind, rest = bare, text
    if kind not in kinds:
        raise bad(f"{kind.value} is not accepted here")
    host, sep, port_text = rest.rpartition(":")
    if not sep:
        if bare is None:
            raise bad("HOST:PORT expected after the prefix")
        host, port_text = "", rest  # a bare PORT: on the default host
    host = host or default_host
    if not _HOST.fullmatch(host):
        raise bad(f"host {host!r} is not a host name or IPv4 address")
    if not port_text.isdigit():
        raise bad(f"port {port_text!r} is not a number")
    port = int(port_text)
    lowest = 0 if port_zero else 1
    if not lowest <= port <= 65535:
        raise bad(f"port must be in {lowest}..65535")
    return Address(kind, host=host, port=port)


def _looks_serial(text: str) -> bool:
    """A device path (``/dev/...``, ``COM3``) followed by a baud rate."""
    device = re.split(r"[:,](?=\d+$)", text)[0]
    return device.startswith(("/", ".")) or re.fullmatch(r"COM\d+", device, re.IGNORECASE) is not None


def _serial(text: str, bad) -> Address:
    m = re.fullmatch(r"(.+?)[:,](\d+)", text)
    if m is None:
        raise bad("a serial device needs its baud rate, DEVICE:BAUD")
    baud = int(m.group(2))
    if baud not in BAUD_RATES:
        raise bad(f"baud {baud} is not one of {', '.join(map(str, BAUD_RATES))}")
    return Address(Kind.SERIAL, device=m.group(1), baud=baud)

