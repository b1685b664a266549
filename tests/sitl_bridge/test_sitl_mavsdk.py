"""MAVSDK (a standard ground-station library, the C++ core through ctypes) treats every
simulated vehicle as an ArduPilot multicopter and flies one: discover, telemetry,
health, arm, take off, go to a location, return to launch.

MAVSDK is not a dependency of modn, so this test is skipped unless it is installed
(``pip install mavsdk``); the fleet runs as a `modn sitl` process with the project's
own interpreter (MODN_PYTHON, default: this one)."""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

mavsdk = pytest.importorskip("mavsdk")
from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.plugins.action.action import Action  # noqa: E402
from mavsdk.plugins.telemetry.telemetry import Telemetry  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def wait(cond, timeout):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.1)
    return cond()


@pytest.mark.slow
def test_mavsdk_accepts_the_fleet_and_flies_a_vehicle(tmp_path):
    from wire.address import free_udp_port

    port = free_udp_port()
    python = os.environ.get("MODN_PYTHON", sys.executable)
    report = tmp_path / "truth.json"
    fleet = subprocess.Popen([python, "-m", "modn", "sitl", "--scenario", "paper-fixed", "--speed", "4",
                              "--out", str(port), "--report", str(report)],
                             cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)), stdout=subprocess.PIPE, text=True)
    try:
        assert json.loads(fleet.stdout.readline())["event"] == "started"
        m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        m.add_any_connection(f"udpin://127.0.0.1:{port}")
        assert wait(lambda: m.system_count() == 4, 15)
        systems = {s.get_system_id(): s for s in m.get_systems()}
        assert sorted(systems) == [1, 2, 3, 4]
        for s in systems.values():
            assert int(s.autopilot_type()) == 3 and s.has_autopilot()  # ArduPilot
        tel, act = Telemetry(systems[2]), Action(systems[2])
        assert wait(lambda: tel.health().is_armable and tel.health().is_home_position_ok, 10)
        bat = tel.battery()
        assert bat.voltage_v == pytest.approx(16.8, abs=0.01) and bat.remaining_percent == pytest.approx(100)
        act.arm()
        act.set_takeoff_altitude(10.0)
        act.takeoff()
        assert wait(lambda: tel.in_air() and tel.position().relative_altitude_m > 9.9, 10)
        p = tel.position()
        north, east = 40.0, -20.0
        act.goto_location(p.latitude_deg + math.degrees(north / 6378137.0),
                          p.longitude_deg + math.degrees(east / (6378137.0 * math.cos(math.radians(p.latitude_deg)))),
                          p.absolute_altitude_m, 0.0)
        assert wait(lambda: abs(tel.position().latitude_deg - p.latitude_deg - math.degrees(north / 6378137.0)) < 1e-6, 10)
        act.return_to_launch()
        assert wait(lambda: not tel.armed(), 15)
    finally:
        fleet.terminate()
        fleet.wait(10)
    truth = json.loads(report.read_text())["drones"][1]
    assert truth["landed"] and truth["cell"] == [4, 4] and truth["distance_m"] == pytest.approx(2 * math.hypot(40, 20), rel=1e-3)
