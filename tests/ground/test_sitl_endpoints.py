"""`modn sitl --serial | --tcp`: each vehicle on its own endpoint with stock messages only,
plus the fleet network (docs/sitl.md, "One endpoint per vehicle"), read with pymavlink's own
serial and TCP connections as a companion or MAVProxy would."""
from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from ground.harness import read_json_line  # noqa: E402
from wire.address import free_udp_port  # noqa: E402


def _start(tmp_path, *flags):
    net = free_udp_port()
    p = subprocess.Popen([sys.executable, "-m", "modn", "sitl", "--scenario", "tiny", "--speed", "5", "--duration", "60",
                          "--fleet-net", f"127.0.0.1:{net}", "--report", str(tmp_path / "r.json"), *flags],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    line = read_json_line(p.stdout, time.monotonic() + 30)
    assert line and line["event"] == "started", p.stderr.read1(4000) if line is None else line
    return p, line


def _heard(conn, seconds: float) -> list:
    out, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        m = conn.recv_match(blocking=True, timeout=0.2)
        if m is not None and m.get_type() != "BAD_DATA":
            out.append(m)
    return out


@pytest.mark.parametrize("kind", ["--serial", "--tcp"])
@pytest.mark.slow
def test_each_vehicle_on_its_own_endpoint_sends_only_its_own_stock_messages(tmp_path, kind):
    p, start = _start(tmp_path, kind)
    try:
        urls = start["autopilot"]
        assert len(urls) == 2
        if kind == "--serial":
            device, baud = urls[1].rsplit(":", 1)
            assert os.path.exists(device)
            conn = mavutil.mavlink_connection(device, baud=int(baud), source_system=2, source_component=191)
        else:
            assert urls[1].startswith("tcp:127.0.0.1:")
            conn = mavutil.mavlink_connection(urls[1], source_system=2, source_component=191)
        try:
            msgs = _heard(conn, 3.0)
        finally:
            conn.close()
        assert msgs and {m.get_srcSystem() for m in msgs} == {2}  # vehicle 2 only, on vehicle 2's line
        kinds = {m.get_type() for m in msgs}
        assert {"HEARTBEAT", "LOCAL_POSITION_NED", "BATTERY_STATUS"} <= kinds
        assert "NAMED_VALUE_INT" not in kinds  # no stock autopilot sends a task board
        # the fleet network: a broadcast hub between the companions, not echoing the sender
        host, port = start["fleet_network"].split(":")[1:]
        a, b = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
        for s in (a, b):
            s.settimeout(2.0)
            s.sendto(b"hello", (host, int(port)))
        time.sleep(0.2)
        a.sendto(b"from a", (host, int(port)))
        got = set()
        for _ in range(2):
            try:
                got.add(b.recvfrom(100)[0])
            except socket.timeout:
                break
        assert b"from a" in got
        a.close()
        b.close()
    finally:
        p.terminate()
        p.wait(15)
        p.stdout.close()
        p.stderr.close()


def test_a_busy_fleet_network_port_is_one_line(tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        r = subprocess.run([sys.executable, "-m", "modn", "sitl", "--scenario", "tiny", "--tcp", "--duration", "1",
                            "--fleet-net", f"127.0.0.1:{port}", "--report", str(tmp_path / "r.json")],
                           capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--fleet-net" in r.stderr and "Traceback" not in r.stderr, r.stderr
