"""The pieces of simulated time: the manual clock, the fleet's pumped scheduler, the
in-memory network (ground/simflight.py flies whole missions on them; tests/onboard and
tests/ground use that)."""
from __future__ import annotations

import time

import pytest

from mission import presets
from sitl_bridge.clock import ManualClock
from sitl_bridge.fleet import Fleet
from sitl_bridge.memnet import MemoryNet


def test_a_manual_clock_moves_only_forward_and_only_when_told():
    c = ManualClock()
    c.advance(0.5)
    time.sleep(0.01)
    assert c.monotonic() == 0.5
    with pytest.raises(ValueError, match="only moves forward"):
        c.advance(-0.1)
    with pytest.raises(ValueError):
        c.advance(float("nan"))


def test_the_memory_network_delivers_in_order_and_loses_what_nobody_hears():
    net = MemoryNet()
    a, b = net.endpoint(("127.0.0.1", 1)), net.endpoint(("127.0.0.1", 2))
    for i in range(3):
        a.sendto(bytes([i]), ("127.0.0.1", 2))
    a.sendto(b"lost", ("127.0.0.1", 3))
    assert [b.recvfrom()[0] for _ in range(3)] == [b"\x00", b"\x01", b"\x02"]
    with pytest.raises(BlockingIOError):
        b.recvfrom()
    with pytest.raises(ValueError, match="already bound"):
        net.endpoint(("127.0.0.1", 1))


def test_a_pumped_fleet_follows_the_manual_clock_not_the_wall():
    s = presets.get("tiny")
    clock, net = ManualClock(), MemoryNet()
    gcs = net.endpoint(("127.0.0.1", 14550))
    fleet = Fleet(s, speed=1.0, outs=[("127.0.0.1", 14550)]).start(source=clock, sock=net.endpoint(("127.0.0.1", 5760)))
    try:
        time.sleep(0.05)
        fleet.pump()
        assert fleet.now() == 0.0
        sent = gcs.pending()
        assert sent > 0  # the first telemetry tick at t = 0
        for _ in range(50):
            clock.advance(0.02)
            fleet.pump()
        assert fleet.now() == pytest.approx(1.0) and gcs.pending() > sent
    finally:
        truth = fleet.stop()
    assert truth["sim_time_s"] == pytest.approx(1.0) and truth["wall_time_s"] == pytest.approx(1.0)


def test_pump_needs_a_fleet_started_on_a_manual_clock():
    fleet = Fleet(presets.get("tiny"), speed=1.0).start()
    try:
        with pytest.raises(RuntimeError, match="manual clock"):
            fleet.pump()
    finally:
        fleet.stop()


def test_a_flight_without_agents_feeds_its_listeners():
    from support.simflight import SimFlight

    s = presets.get("tiny")
    flight = SimFlight([], fleet_scenario=s, listeners=[("127.0.0.1", 14550)])
    assert flight.run_until(lambda: flight.now() >= 2.0, 5.0)
    from pymavlink.dialects.v20 import common as M

    parser = M.MAVLink(None)
    heard = set()
    while flight.listeners[0].pending():
        data, _ = flight.listeners[0].recvfrom()
        heard |= {(m.get_srcSystem(), m.get_type()) for m in parser.parse_buffer(data) or []}
    assert {(k, t) for k in (1, 2) for t in ("HEARTBEAT", "LOCAL_POSITION_NED", "BATTERY_STATUS")} <= heard
    truth = flight.close()
    assert not truth["all_tasks_done"] and len(truth["drones"]) == s.n_drones
