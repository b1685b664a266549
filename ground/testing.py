"""Helpers for tests and benchmarks of the fleet (ground side: it drives sitl_bridge with a
ground pilot): a fleet with a scripted pilot, a raw UDP listener."""
from __future__ import annotations

import contextlib
import socket
import time

from pymavlink.dialects.v20 import common as mavlink

from wire.address import free_udp_port

from sitl_bridge.fleet import Fleet
from .pilot import ScriptedPilot


@contextlib.contextmanager
def fleet_and_pilot(scenario, speed=10.0, key=None, pilot_key="same", **fleet_kw):
    port = free_udp_port()
    pilot = ScriptedPilot(port, scenario.n_drones, key=key if pilot_key == "same" else pilot_key, speed=speed)
    fleet = Fleet(scenario, speed=speed, outs=[("127.0.0.1", port)], signing_key=key, **fleet_kw).start()
    try:
        assert pilot.wait(lambda: all(pilot.get(k, "HEARTBEAT") for k in range(1, scenario.n_drones + 1)), 10)
        yield fleet, pilot
    finally:
        fleet.stop()
        pilot.close()
        assert fleet.error is None


class RawListener:
    """A bare UDP socket and a pymavlink parser: every packet with its arrival time."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.packets: list[tuple[float, object]] = []

    def listen(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                data, _ = self.sock.recvfrom(65535)
            except socket.timeout:
                continue
            now = time.monotonic()
            for m in self.parser.parse_buffer(data) or []:
                self.packets.append((now, m))

    def close(self) -> None:
        self.sock.close()
