"""A plain pymavlink companion for the fleet: what the tests and the benchmark fly with.

One ``udpin`` socket on loopback hears every vehicle (docs/mavlink.md); the pilot
speaks as each drone's companion (system id k, ``wire.ids.COMPANION_COMPONENT``) with its
own MAVLink encoder per drone, answers nothing and keeps only the latest message of each
type per vehicle. It is deliberately simple: the real companion is ``onboard/``.

The network and the clock are a *port*: :class:`UdpPort` (a real socket, the real clock)
or :class:`SimPort` (a memory endpoint of a ``ground.simflight.SimFlight``, whose manual
clock moves only when the pilot waits), so the same scripted flight runs over loopback in
real time or deterministically on simulated time (docs/sitl.md, "Simulated time").
"""
from __future__ import annotations

import os
import socket
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from mission import Scenario  # noqa: E402
from mission.geo import cell_to_ned  # noqa: E402
from wire.ids import (COMPANION_COMPONENT, GCS_COMPONENT, GCS_SYSTEM, POSITION_ONLY_MASK,  # noqa: E402
                      VEHICLE_COMPONENT, CopterMode)
from wire.signing import sign_outgoing as sign_outgoing_frames  # noqa: E402  (the parameter is sign_outgoing)

M = mavlink


class _Sink:
    def __init__(self, pilot: "ScriptedPilot") -> None:
        self.pilot = pilot

    def write(self, data: bytes) -> None:
        self.pilot.raw_send(bytes(data))


class UdpPort:
    """The real network: pymavlink's ``udpin`` connection on loopback and the real clock."""

    def __init__(self, port: int, key: bytes | None = None) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=GCS_SYSTEM,
                                               source_component=GCS_COMPONENT, dialect="common")
        self.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)  # ride out pauses of a busy host
        if key is not None:  # verify what the vehicles send
            self.conn.setup_signing(key, sign_outgoing=False, allow_unsigned_callback=lambda m, i: False)

    @staticmethod
    def monotonic() -> float:
        return time.monotonic()

    def receive(self, wait: float) -> list:
        """Every message waiting, after waiting up to ``wait`` wall seconds for the first."""
        msgs = []
        msg = self.conn.recv_match(blocking=wait > 0, timeout=max(0.0, wait))
        while msg is not None:
            msgs.append(msg)
            msg = self.conn.recv_match(blocking=False)
        return msgs

    def write(self, data: bytes) -> None:
        self.conn.write(data)  # udpin: to every address heard from (the fleet)

    def close(self) -> None:
        self.conn.close()


class SimPort:
    """A memory endpoint of a SimFlight (one the fleet sends to): waiting is stepping the
    flight, so the pilot's clock is the flight's manual clock and nothing depends on the host."""

    def __init__(self, flight, endpoint, key: bytes | None = None) -> None:
        from .simflight import FLEET_ADDRESS

        self.flight, self.sock, self.fleet_address = flight, endpoint, FLEET_ADDRESS
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True  # a frame that fails the checks is BAD_DATA, as pymavlink's udpin gives
        if key is not None:  # verify what the vehicles send (as UdpPort's setup_signing does)
            self.parser.signing.secret_key = key
            self.parser.signing.allow_unsigned_callback = lambda m, i: False

    def monotonic(self) -> float:
        return self.flight.clock.monotonic()

    def receive(self, wait: float) -> list:
        if wait > 0 and not self.sock.pending():
            self.flight.step()  # one step of the manual clock: the fleet runs, then we read
        msgs = []
        while self.sock.pending():
            data, _ = self.sock.recvfrom()
            msgs.extend(self.parser.parse_buffer(data) or [])
        return msgs

    def write(self, data: bytes) -> None:
        self.sock.sendto(data, self.fleet_address)

    def close(self) -> None:
        self.sock.close()


class ScriptedPilot:
    def __init__(self, port: int | None, n_vehicles: int, key: bytes | None = None,
                 compid: int = COMPANION_COMPONENT, sign_outgoing: bool | None = None, speed: float = 1.0,
                 net: UdpPort | SimPort | None = None) -> None:
        """``port``: the loopback UDP port to listen on (a :class:`UdpPort`), unless ``net`` is given."""
        self.net = net if net is not None else UdpPort(port, key)
        self.n = n_vehicles
        self.latest: dict[int, dict[str, object]] = {k: {} for k in range(1, n_vehicles + 1)}
        self.acks: list = []
        self.texts: list[tuple[int, str]] = []
        self.text_times: list[float] = []  # simulated arrival time of each STATUSTEXT
        self.progress: dict[str, int] = {}
        self.counts: dict[tuple[int, str], int] = {}
        self.speed = speed
        self.sim_ms = 0
        self._offset = -float("inf")
        self.sent: list[bytes] = []  # every packet sent, for replay tests
        self.keepalive: list[int] = []  # sysids whose companion heartbeat this pilot sends at 1 Hz (sim)
        self._next_beat = 0.0
        sink = _Sink(self)
        self.mavs = {}
        for k in range(1, n_vehicles + 1):
            mav = mavlink.MAVLink(sink, srcSystem=k, srcComponent=compid)
            if key is not None and (sign_outgoing is None or sign_outgoing):
                sign_outgoing_frames(mav, key, link_id=0)
            self.mavs[k] = mav

    def close(self) -> None:
        self.net.close()

    def monotonic(self) -> float:
        """The pilot's wall clock (the real one, or a simulated flight's manual clock)."""
        return self.net.monotonic()

    # ------------------------------------------------------------------ receiving
    def raw_send(self, data: bytes) -> None:
        self.sent.append(data)
        self.net.write(data)

    def pump(self, duration: float = 0.0) -> None:
        """Read everything that arrives for ``duration`` wall seconds (at least once)."""
        end = self.monotonic() + duration
        while True:
            for msg in self.net.receive(max(0.0, min(0.05, end - self.monotonic())) if duration > 0 else 0.0):
                self._store(msg)
            self._beat()
            if self.monotonic() >= end:
                return

    def _store(self, msg) -> None:
        t, sysid = msg.get_type(), msg.get_srcSystem()
        if t == "BAD_DATA":
            return
        self.counts[(sysid, t)] = self.counts.get((sysid, t), 0) + 1
        if sysid in self.latest:
            self.latest[sysid][t] = msg
        if t == "COMMAND_ACK":
            self.acks.append(msg)
        elif t == "STATUSTEXT":
            self.texts.append((sysid, msg.text))
            self.text_times.append(self.sim_time())
        elif t == "NAMED_VALUE_INT":
            self.progress[msg.name] = msg.value
        if hasattr(msg, "time_boot_ms"):
            # simulated time = wall * speed + offset; every packet arrives after it was stamped,
            # so the largest offset seen is the least delayed (and never runs backwards)
            self.sim_ms = max(self.sim_ms, msg.time_boot_ms)
            self._offset = max(self._offset, msg.time_boot_ms / 1000.0 - self.monotonic() * self.speed)

    def _beat(self) -> None:
        wall = self.monotonic()
        if self.keepalive and wall >= self._next_beat:
            self._next_beat = wall + 1.0 / self.speed
            for k in self.keepalive:
                self.heartbeat(k)

    def wait(self, cond, timeout: float) -> bool:
        end = self.monotonic() + timeout
        while self.monotonic() < end:
            self.pump(0.02)
            if cond():
                return True
        return cond()

    def get(self, sysid: int, msg_type: str):
        return self.latest[sysid].get(msg_type)

    def sim_time(self, speed: float | None = None) -> float:
        """Simulated seconds now, estimated from the timestamps heard and the wall clock."""
        if self._offset == -float("inf"):
            return 0.0
        return self.monotonic() * self.speed + self._offset

    # ------------------------------------------------------------------ sending
    def heartbeat(self, sysid: int) -> None:
        self.mavs[sysid].heartbeat_send(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)

    def command(self, sysid: int, cmd: int, *params: float, timeout: float = 2.0, retries: int = 3) -> int | None:
        """COMMAND_LONG and wait for its COMMAND_ACK; returns MAV_RESULT (None: no answer)."""
        p = list(params) + [0.0] * (7 - len(params))
        for attempt in range(retries):
            start = len(self.acks)
            self.mavs[sysid].command_long_send(sysid, VEHICLE_COMPONENT, cmd, attempt, *p)
            ok = self.wait(lambda: any(a.get_srcSystem() == sysid and a.command == cmd for a in self.acks[start:]),
                           timeout)
            if ok:
                return next(a.result for a in self.acks[start:] if a.get_srcSystem() == sysid and a.command == cmd)
        return None

    def set_mode(self, sysid: int, mode: CopterMode, **kw) -> int | None:
        return self.command(sysid, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(mode), **kw)

    def arm(self, sysid: int, **kw) -> int | None:
        return self.command(sysid, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, **kw)

    def takeoff(self, sysid: int, alt: float, **kw) -> int | None:
        return self.command(sysid, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt, **kw)

    def goto_ned(self, sysid: int, north: float, east: float, alt: float) -> None:
        self.mavs[sysid].set_position_target_local_ned_send(
            0, sysid, VEHICLE_COMPONENT, M.MAV_FRAME_LOCAL_NED, POSITION_ONLY_MASK, north, east, -alt, 0, 0, 0, 0, 0, 0, 0, 0)

    def goto_cell(self, sysid: int, s: Scenario, x: int, y: int) -> None:
        n, e = cell_to_ned(s, x, y)
        self.goto_ned(sysid, float(n), float(e), s.altitude_m)

    def capture(self, sysid: int, on: bool, wait_ack: bool = True) -> int | None:
        cmd = M.MAV_CMD_IMAGE_START_CAPTURE if on else M.MAV_CMD_IMAGE_STOP_CAPTURE
        if wait_ack:
            return self.command(sysid, cmd)
        self.mavs[sysid].command_long_send(sysid, VEHICLE_COMPONENT, cmd, 0, 0, 0, 0, 0, 0, 0, 0)
        return None

    # ------------------------------------------------------------------ common sequences
    def take_off_all(self, s: Scenario, sysids=None, timeout: float = 30.0) -> None:
        """GUIDED, arm and take off every vehicle; wait until all hold at altitude."""
        sysids = list(sysids or range(1, self.n + 1))
        if not self.wait(lambda: all(self.get(k, "HEARTBEAT") for k in sysids), timeout):
            raise TimeoutError("not every vehicle was heard")
        for k in sysids:
            if k not in self.keepalive:
                self.keepalive.append(k)
            self.heartbeat(k)
            for step, fn in (("GUIDED", lambda: self.set_mode(k, CopterMode.GUIDED)), ("arm", lambda: self.arm(k)),
                             ("takeoff", lambda: self.takeoff(k, s.altitude_m))):
                result = fn()
                if result != M.MAV_RESULT_ACCEPTED:
                    raise RuntimeError(f"vehicle {k}: {step} answered {result}")

        def up() -> bool:
            for k in sysids:
                pos = self.get(k, "LOCAL_POSITION_NED")
                if pos is None or abs(-pos.z - s.altitude_m) > 0.05:
                    return False
            return True

        if not self.wait(up, timeout):
            raise TimeoutError("vehicles did not reach the flight altitude")
