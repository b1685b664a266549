"""Test support for the onboard tests (tests/onboard/, moved from tests/test_onboard_fakes.py): a scripted radio that sends fleet-like MAVLink frames
from one real UDP socket on loopback (the fleet's shape: every vehicle's frames from one
socket), and reads what the companion sends back. No physics: tests script the values."""
from __future__ import annotations

import select
import socket
import time

from pymavlink.dialects.v20 import common as mavlink2

from wire import taskboard
from wire.ids import VEHICLE_COMPONENT
from wire.signing import sign_outgoing

M = mavlink2


class FakeRadio:
    def __init__(self, target: tuple[str, int], n_vehicles: int, key: bytes | None = None):
        self.target = target
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.mavs = {}
        for sysid in range(1, n_vehicles + 1):
            mav = M.MAVLink(None, srcSystem=sysid, srcComponent=VEHICLE_COMPONENT)
            if key is not None:
                sign_outgoing(mav, key, link_id=sysid)
            self.mavs[sysid] = mav
        self._rx = M.MAVLink(None)

    def close(self) -> None:
        self.sock.close()

    def frame(self, sysid: int, msg) -> bytes:
        mav = self.mavs[sysid]
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        return buf

    def send(self, sysid: int, msg) -> bytes:
        buf = self.frame(sysid, msg)
        self.sock.sendto(buf, self.target)
        return buf

    def raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.target)

    # a vehicle's state, in the contract's messages
    def vehicle(self, sysid: int, t_s: float, north: float, east: float, alt: float, hj: int,
                mode: int = 4, armed: bool = True) -> None:
        ms = int(t_s * 1000)
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
        self.send(sysid, M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, base, mode,
                                                     M.MAV_STATE_ACTIVE, 3))
        self.send(sysid, M.MAVLink_system_time_message(0, ms))
        self.send(sysid, M.MAVLink_local_position_ned_message(ms, north, east, -alt, 0, 0, 0))
        self.send(sysid, M.MAVLink_battery_status_message(0, 0, 0, 0, [65535] * 10, 0, 0, hj, 90))

    def tasks(self, sysid: int, t_s: float, cells: list[int], remaining: list[int]) -> None:
        for msg in taskboard.encode(int(t_s * 1000), zip(cells, remaining)):
            self.send(sysid, msg)

    def received(self, wait_s: float = 0.05) -> list:
        """Every message the companion sent us since the last call."""
        out = []
        ready, _, _ = select.select([self.sock], [], [], wait_s)
        while ready:
            try:
                data, _ = self.sock.recvfrom(65535)
            except BlockingIOError:
                break
            try:
                out.extend(self._rx.parse_buffer(data) or [])
            except Exception:
                out.append(("unparseable", data))
        return out


def pump(link, seconds: float = 0.1) -> None:
    """Let the companion's link read whatever arrived for ``seconds`` of wall time."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        link.poll(0.01)
