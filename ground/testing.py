"""Helpers for tests and benchmarks of the fleet (ground side: it drives sitl_bridge with a
ground pilot): a fleet with a scripted pilot, in real time over loopback UDP
(:func:`fleet_and_pilot`) or on simulated time over the memory network
(:func:`simulated_fleet_and_pilot`, deterministic), and a raw UDP listener."""
from __future__ import annotations

import contextlib
import socket
import time

from pymavlink.dialects.v20 import common as mavlink

from wire.address import LOOPBACK, gcs_address
from wire.sockets import free_udp_port, udp_socket

from sitl_bridge.fleet import Fleet

from .pilot import ScriptedPilot, SimPort
from .simflight import SimFlight

#: where the simulated pilot listens in the memory network (no real port is bound): a ground
#: station's default port, as a real pilot would
SIM_PILOT_ADDRESS = gcs_address()
#: simulated seconds per step of a simulated pilot's flight (the real-time fleet ticks at most 50 ms apart)
SIM_STEP_S = 0.05


@contextlib.contextmanager
def fleet_and_pilot(scenario, speed=10.0, key=None, pilot_key="same", **fleet_kw):
    port = free_udp_port()
    pilot = ScriptedPilot(port, scenario.n_drones, key=key if pilot_key == "same" else pilot_key, speed=speed)
    fleet = Fleet(scenario, speed=speed, outs=[(LOOPBACK, port)], signing_key=key, **fleet_kw).start()
    try:
        assert pilot.wait(lambda: all(pilot.get(k, "HEARTBEAT") for k in range(1, scenario.n_drones + 1)), 10)
        yield fleet, pilot
    finally:
        fleet.stop()
        pilot.close()
        assert fleet.error is None


@contextlib.contextmanager
def simulated_fleet_and_pilot(scenario, speed=10.0, key=None, pilot_key="same", hear_all=True, missions=None,
                              **fleet_kw):
    """The fleet and a scripted pilot in one thread on one manual clock (ground/simflight.py):
    every wait of the pilot steps the flight by ``SIM_STEP_S`` simulated seconds, and its
    timeouts are manual-clock seconds at ``speed``, as they are wall seconds in
    :func:`fleet_and_pilot`. ``pilot.net.flight`` is the SimFlight (``.net`` to inject datagrams)."""
    flight = SimFlight([], fleet_scenario=scenario, missions=missions, listeners=[SIM_PILOT_ADDRESS],
                       speed=speed, dt=SIM_STEP_S / speed, signing_key=key, **fleet_kw)
    pkey = key if pilot_key == "same" else pilot_key
    pilot = ScriptedPilot(None, scenario.n_drones, key=pkey, speed=speed,
                          net=SimPort(flight, flight.listeners[0], pkey))
    fleet = flight.fleet
    try:
        if hear_all:
            assert pilot.wait(lambda: all(pilot.get(k, "HEARTBEAT") for k in range(1, scenario.n_drones + 1)), 10)
        yield fleet, pilot
    finally:
        flight.close()
        assert fleet.error is None


class RawListener:
    """A bare UDP socket and a pymavlink parser: every packet with its arrival time."""

    def __init__(self) -> None:
        self.sock = udp_socket((LOOPBACK, 0), timeout=0.05)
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
