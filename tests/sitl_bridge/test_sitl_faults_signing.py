"""Fault injection and signing, observed from the network side: the fleet and a scripted
pilot on simulated time over the memory network (ground/testing.py), deterministic."""
from __future__ import annotations

import hashlib

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from mission import presets
from ground.simflight import FLEET_ADDRESS
from ground.testing import simulated_fleet_and_pilot
from support.simflight import SimFlight
from wire.ids import COMPANION_COMPONENT, GCS_COMPONENT, GCS_SYSTEM, CopterMode

M = mavlink
K6 = presets.get("density-6")


def test_each_link_fault_behaves_as_configured():
    speed = 10.0
    faults = ("2:drop=50;3:delay=2;4:dup=100;5:reorder=50,reorder_s=1;6:blackout=3-6;1:mute=20")
    flight = SimFlight([], fleet_scenario=K6, listeners=[("127.0.0.1", 14550)], speed=speed, dt=0.005, faults=faults)
    parser, packets = M.MAVLink(None), []
    parser.robust_parsing = True

    def listen(fl):
        while fl.listeners[0].pending():
            packets.extend(parser.parse_buffer(fl.listeners[0].recvfrom()[0]) or [])

    flight.hooks.append(listen)
    assert flight.run_until(lambda: flight.now() >= 26.0, 30.0)  # 26 simulated seconds
    report = flight.fleet.report()
    flight.close()
    by = {k: [m for m in packets if m.get_srcSystem() == k and m.get_type() != "BAD_DATA"] for k in range(1, 7)}
    hb = {k: sum(m.get_type() == "HEARTBEAT" for m in by[k]) for k in by}
    # 1: fine until it stops answering at 20 s: nothing stamped later arrives
    t1 = [m.time_boot_ms for m in by[1] if hasattr(m, "time_boot_ms")]
    assert max(t1) < 20_000 and max(t1) > 19_000
    # 2: about half of everything lost
    assert 0.35 < len(by[2]) / len(by[1]) * (max(t1) / 26_000) < 0.65
    assert report["links"]["2"]["down"]["dropped"] > 0
    # 3: every packet two simulated seconds late: the newest stamp trails vehicle 4's by ~2 s
    newest3 = max(m.time_boot_ms for m in by[3] if hasattr(m, "time_boot_ms"))
    newest4 = max(m.time_boot_ms for m in by[4] if hasattr(m, "time_boot_ms"))
    assert 1500 <= newest4 - newest3 <= 2500
    # 4: every packet twice (same sequence number)
    seqs4 = [m.get_seq() for m in by[4]]
    assert len(seqs4) >= 2 * len(set(seqs4)) - 2 and hb[4] >= 2 * hb[1] - 2
    # 5: packets overtaken: sequence numbers arrive out of order
    seqs5 = [m.get_seq() for m in by[5]]
    assert sum(1 for a, b in zip(seqs5, seqs5[1:]) if (b - a) % 256 > 128) >= 5
    # 6: nothing stamped inside the blackout window
    t6 = np.array([m.time_boot_ms for m in by[6] if hasattr(m, "time_boot_ms")])
    assert not np.any((t6 >= 3000) & (t6 < 6000)) and np.any(t6 < 3000) and np.any(t6 >= 6000)
    assert report["links"]["6"]["down"]["blacked_out"] > 0


def test_uplink_faults_drop_commands_and_a_muted_vehicle_ignores_everything():
    with simulated_fleet_and_pilot(K6, speed=10, faults="2:drop=100,dir=up;3:mute=0.5") as (fleet, pilot):
        assert pilot.set_mode(1, CopterMode.GUIDED) == M.MAV_RESULT_ACCEPTED
        assert pilot.set_mode(2, CopterMode.GUIDED, timeout=0.3, retries=2) is None  # uplink all lost
        assert fleet.vehicles[1].mode == CopterMode.STABILIZE
        assert pilot.get(2, "HEARTBEAT") is not None  # downlink still fine
        pilot.pump(0.1)
        assert pilot.set_mode(3, CopterMode.GUIDED, timeout=0.3, retries=2) is None  # muted
        assert fleet.vehicles[2].mode == CopterMode.STABILIZE
        report = fleet.report()
        assert report["links"]["2"]["up"]["dropped"] >= 2 and report["links"]["3"]["up"]["muted"] >= 2


KEY = hashlib.sha256(b"modn test key").digest()


def test_signed_fleet_accepts_only_correctly_signed_fresh_commands():
    with simulated_fleet_and_pilot(presets.get("tiny"), speed=10, key=KEY, hear_all=False) as (fleet, good):
        assert good.wait(lambda: good.get(1, "HEARTBEAT") is not None, 5)  # verified with the key
        # everything the vehicles send is signed
        assert all(m.get_signed() for k in (1, 2) for m in good.latest[k].values())
        assert good.set_mode(1, CopterMode.GUIDED) == M.MAV_RESULT_ACCEPTED
        assert good.arm(1) == M.MAV_RESULT_ACCEPTED
        arm_packet = good.sent[-1]
        # commands for vehicle 2, unsigned and signed with the wrong key
        for label, mav in (("unsigned", mavlink.MAVLink(None, srcSystem=2, srcComponent=COMPANION_COMPONENT)),
                           ("wrong key", mavlink.MAVLink(None, srcSystem=2, srcComponent=COMPANION_COMPONENT))):
            if label == "wrong key":
                mav.signing.secret_key, mav.signing.sign_outgoing = hashlib.sha256(b"other").digest(), True
                mav.signing.timestamp = good.mavs[2].signing.timestamp
            msg = mavlink.MAVLink_command_long_message(2, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, CopterMode.GUIDED, 0, 0, 0, 0, 0)
            good.raw_send(msg.pack(mav))
        good.pump(0.3)
        assert fleet.vehicles[1].mode == CopterMode.STABILIZE
        assert not any(a.get_srcSystem() == 2 for a in good.acks)
        # a replay of the earlier (validly signed) arm after a disarm is ignored
        assert good.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_ACCEPTED
        assert not fleet.vehicles[0].armed
        good.raw_send(arm_packet)
        good.pump(0.3)
        assert not fleet.vehicles[0].armed
        sig = fleet.report()["signing"]
        assert sig["2"]["unsigned"] >= 1 and sig["2"]["bad_signature"] >= 1 and sig["1"]["replayed"] >= 1
        assert sig["1"]["good"] >= 3


def test_a_client_without_the_key_hears_nothing_valid():
    other = hashlib.sha256(b"not it").digest()
    with simulated_fleet_and_pilot(presets.get("tiny"), speed=10, key=KEY, pilot_key=other, hear_all=False) as (
            fleet, plain):
        plain.pump(0.5)
        assert plain.counts == {}  # its parser rejects every packet: bad signature
        assert fleet.report()["sim_time_s"] >= 5.0  # while the fleet sent for five simulated seconds


def test_garbage_and_truncated_datagrams_neither_stop_the_fleet_nor_corrupt_the_next_packet():
    with simulated_fleet_and_pilot(presets.get("tiny"), speed=10) as (fleet, pilot):
        net = pilot.net.flight.net
        good = mavlink.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, CopterMode.GUIDED, 0, 0, 0, 0, 0)
        packet = good.pack(mavlink.MAVLink(None, srcSystem=GCS_SYSTEM, srcComponent=GCS_COMPONENT))
        for junk in (b"\xfd\x20\x00" + bytes(5), bytes(range(256)), packet[:-3], b"\xfd" * 40):
            net.inject(junk, FLEET_ADDRESS)
        net.inject(packet, FLEET_ADDRESS)
        assert pilot.wait(lambda: fleet.vehicles[0].mode == CopterMode.GUIDED, 3)
        assert fleet.error is None
