"""wire.address: one grammar for every address a command takes, and free ports."""
from __future__ import annotations

import socket

import pytest

from mission.errors import InputError
from wire.address import Address, Kind, free_udp_port, parse_address

ALL = tuple(Kind)


@pytest.mark.parametrize("text, kwargs, expected", [
    ("udpin:127.0.0.1:14551", {}, Address(Kind.UDPIN, "127.0.0.1", 14551)),
    ("udpin::14551", {}, Address(Kind.UDPIN, "127.0.0.1", 14551)),
    ("udpin:0.0.0.0:0", {"port_zero": True}, Address(Kind.UDPIN, "0.0.0.0", 0)),
    ("udpout:10.0.0.2:14550", {}, Address(Kind.UDPOUT, "10.0.0.2", 14550)),
    ("udp:localhost:14550", {}, Address(Kind.UDPOUT, "localhost", 14550)),  # ArduPilot's --out spelling
    ("tcp:router.local:5760", {}, Address(Kind.TCP, "router.local", 5760)),
    ("/dev/ttyACM0:115200", {}, Address(Kind.SERIAL, device="/dev/ttyACM0", baud=115200)),
    ("/dev/serial/by-id/usb-Hex_ProfiCNC-if00,57600", {},
     Address(Kind.SERIAL, device="/dev/serial/by-id/usb-Hex_ProfiCNC-if00", baud=57600)),  # pymavlink's spelling
    ("COM4:921600", {}, Address(Kind.SERIAL, device="COM4", baud=921600)),
    ("192.168.1.5:14550", {"bare": Kind.UDPOUT}, Address(Kind.UDPOUT, "192.168.1.5", 14550)),
    ("14550", {"bare": Kind.UDPOUT}, Address(Kind.UDPOUT, "127.0.0.1", 14550)),
    ("  udpin:127.0.0.1:5  ", {}, Address(Kind.UDPIN, "127.0.0.1", 5)),
])
def test_the_grammar(text, kwargs, expected):
    assert parse_address(text, "--x", **kwargs) == expected


def test_urls_in_pymavlinks_spelling():
    assert parse_address("/dev/ttyUSB0:57600", "--x").url() == "/dev/ttyUSB0,57600"
    assert parse_address("udp:h:1", "--x").url() == "udpout:h:1"
    assert str(parse_address("tcp:h:2", "--x")) == "tcp:h:2"


@pytest.mark.parametrize("text, kinds, why", [
    ("", ALL, "empty address"),
    ("udpin:127.0.0.1", ALL, "HOST:PORT expected after the prefix"),
    ("udpin:127.0.0.1:port", ALL, "port 'port' is not a number"),
    ("udpin:127.0.0.1:0", ALL, "port must be in 1..65535"),
    ("udpin:127.0.0.1:65536", ALL, "port must be in 1..65535"),
    ("udpin:bad host:1", ALL, "host 'bad host' is not a host name"),
    ("udpout:127.0.0.1:1", (Kind.UDPIN,), "udpout is not accepted here"),
    ("tcp:x:1", (Kind.UDPIN,), "tcp is not accepted here"),
    ("ftp:x:1", ALL, "no known kind"),
    ("localhost:14550", ALL, "no known kind"),  # a bare HOST:PORT only where the flag defines its kind
    ("14550", ALL, "not an address"),
    ("/dev/ttyUSB0", ALL, "needs its baud rate"),
    ("/dev/ttyUSB0:12345", ALL, "baud 12345 is not one of"),
    ("/dev/ttyUSB0:57600", (Kind.UDPIN,), "serial is not accepted here"),
])
def test_bad_addresses_are_input_errors_that_say_what_and_what_was_expected(text, kinds, why):
    with pytest.raises(InputError) as exc:
        parse_address(text, "--connect", kinds=kinds)
    msg = str(exc.value)
    assert why in msg and msg.startswith(f"--connect {text.strip()!r}" if text.strip() else "--connect ''")
    assert "expected" in msg and "\n" not in msg
    assert isinstance(exc.value, ValueError)  # InputError is a ValueError, as the CLI expects


def test_the_expected_form_lists_only_the_kinds_the_flag_takes():
    with pytest.raises(InputError, match=r"expected udpin:HOST:PORT;"):
        parse_address("tcp:h:1", "--connect", kinds=(Kind.UDPIN,))
    with pytest.raises(InputError, match=r"expected udpout:HOST:PORT, HOST:PORT or PORT;"):
        parse_address("0", "--out", kinds=(Kind.UDPOUT,), bare=Kind.UDPOUT)


def test_free_udp_port_can_be_bound():
    port = free_udp_port()
    assert 0 < port < 65536
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", port))
