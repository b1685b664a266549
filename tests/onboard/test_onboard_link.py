"""The companion's link over a real loopback UDP socket: typed telemetry, bad frames
counted and dropped, signing (unsigned, wrongly signed and replayed frames rejected)."""
from __future__ import annotations

import os
import random

import pytest
from pymavlink.dialects.v20 import common as M

from onboard.clock import SimClock
from onboard.link import Link, parse_url
from support.radio import FakeRadio, pump
from wire.ids import COMPANION_COMPONENT
from wire.signing import load_key




@pytest.fixture
def pair():
    link = Link(0, 2, "udpin:127.0.0.1:0", clock=SimClock(1.0))
    radio = FakeRadio(link.address, 2)
    yield link, radio
    radio.close()
    link.close()


def test_typed_telemetry_for_every_vehicle(pair):
    link, radio = pair
    radio.vehicle(1, 12.0, 5.0, -20.0, 10.0, hj=42)
    radio.vehicle(2, 12.0, -3.0, 1.0, 9.0, hj=7, mode=6, armed=False)
    radio.tasks(1, 12.0, [6, 8], [5, 3])
    pump(link)
    v1, v2 = link.vehicles[1], link.vehicles[2]
    assert (v1.north, v1.east, v1.down) == (5.0, -20.0, -10.0)
    assert v1.energy_consumed_hj == 42 and v1.armed and v1.custom_mode == 4
    assert v2.custom_mode == 6 and not v2.armed and v2.energy_consumed_hj == 7
    assert link.tasks.complete() and link.tasks.cells == {0: 6, 1: 8} and link.tasks.remaining == {0: 5, 1: 3}
    assert link.clock.synced and 11.9 <= link.clock.now() < 13.0
    assert v1.age(link.clock.now(), "position") < 1.0
    assert link.peer == radio.sock.getsockname()


def test_commands_go_to_own_vehicle_as_component_191(pair):
    link, radio = pair
    radio.vehicle(1, 1.0, 0, 0, 10, hj=0)
    pump(link)
    link.position_target(10.0, -20.0, -10.0)
    link.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    got = [m for m in radio.received() if not isinstance(m, tuple)]
    assert [m.get_type() for m in got] == ["SET_POSITION_TARGET_LOCAL_NED", "COMMAND_LONG"]
    for m in got:
        assert m.get_srcSystem() == 1 and m.get_srcComponent() == COMPANION_COMPONENT
        assert m.target_system == 1 and m.target_component == 1
    assert got[0].type_mask == 0x0DF8 and (got[0].x, got[0].y, got[0].z) == (10.0, -20.0, -10.0)


def test_nothing_is_sent_before_the_vehicle_is_heard(pair):
    link, radio = pair
    assert not link.heartbeat()
    assert radio.received() == []


def test_garbage_bad_crc_and_mavlink1_are_counted_and_dropped(pair):
    link, radio = pair
    good = radio.frame(1, M.MAVLink_local_position_ned_message(1000, 1.0, 2.0, -3.0, 0, 0, 0))
    bad = bytearray(good)
    bad[12] ^= 0xFF  # payload byte: CRC no longer matches
    v1 = M.MAVLink(None, 1, 1)
    mav1 = M.MAVLink_heartbeat_message(2, 3, 0, 0, 0, 3).pack(v1, force_mavlink1=True)
    radio.raw(b"\x00\x01garbage" + bytes(bad) + mav1 + good)  # one datagram: the good frame still gets through
    pump(link)
    assert link.stats["bad_crc"] >= 1 and link.stats["garbage_bytes"] >= 9 and link.stats["mavlink1"] >= 1
    assert link.vehicles[1].north == 1.0
    assert link.stats["rx_local_position_ned"] == 1


def test_values_that_cannot_be_true_are_refused(pair):
    link, radio = pair
    radio.send(1, M.MAVLink_local_position_ned_message(1000, float("nan"), 0.0, -3.0, 0, 0, 0))
    radio.send(1, M.MAVLink_local_position_ned_message(1000, 1e9, 0.0, -3.0, 0, 0, 0))
    radio.send(1, M.MAVLink_battery_status_message(0, 0, 0, 0, [65535] * 10, 0, 0, -1, 90))
    radio.send(2, M.MAVLink_named_value_int_message(1000, b"TASKS", 0))
    radio.send(2, M.MAVLink_named_value_int_message(1000, b"T3_REM", -4))
    pump(link)
    assert link.stats["invalid_values"] == 5
    assert link.vehicles[1].position_at is None and link.vehicles[1].battery_at is None
    assert link.tasks.count is None and link.tasks.remaining == {}


def test_foreign_senders_are_ignored(pair):
    link, radio = pair
    gcs = M.MAVLink(None, 255, 190)
    radio.raw(M.MAVLink_local_position_ned_message(1, 9.0, 9.0, 9.0, 0, 0, 0).pack(gcs))
    other = M.MAVLink(None, 9, 1)  # a system id outside the fleet
    radio.raw(M.MAVLink_heartbeat_message(2, 3, 0, 4, 4, 3).pack(other))
    pump(link)
    assert link.stats["foreign"] == 2 and link.vehicles[1].position_at is None


def test_an_older_task_value_never_overwrites_a_newer_one(pair):
    link, radio = pair
    radio.send(1, M.MAVLink_named_value_int_message(2000, b"T0_REM", 2))
    radio.send(1, M.MAVLink_named_value_int_message(1000, b"T0_REM", 5))
    pump(link)
    assert link.tasks.remaining[0] == 2 and link.stats["stale_task_values"] == 1


def test_url_and_key_files(tmp_path):
    assert parse_url("udpin:127.0.0.1:14550") == ("127.0.0.1", 14550)
    for bad in ("udpout:127.0.0.1:1", "udpin:127.0.0.1", "tcp:x:1", "udpin:h:notaport"):
        with pytest.raises(ValueError):
            parse_url(bad)
    key = os.urandom(32)
    (tmp_path / "raw").write_bytes(key)
    (tmp_path / "hex").write_text(key.hex() + "\n")
    (tmp_path / "short").write_bytes(b"123")
    for name in ("raw", "hex", "short"):
        (tmp_path / name).chmod(0o600)  # a key file only its owner reads (wire/signing.py)
    assert load_key(str(tmp_path / "raw")) == key == load_key(str(tmp_path / "hex"))
    with pytest.raises(ValueError, match="32 raw bytes"):
        load_key(str(tmp_path / "short"))
    with pytest.raises(ValueError, match="cannot read"):
        load_key(str(tmp_path / "missing"))


def test_signing_rejects_unsigned_wrongly_signed_and_replayed_frames():
    key = os.urandom(32)
    link = Link(0, 1, "udpin:127.0.0.1:0", signing_key=key, clock=SimClock(1.0))
    good = FakeRadio(link.address, 1, key=key)
    plain = FakeRadio(link.address, 1)
    wrong = FakeRadio(link.address, 1, key=os.urandom(32))
    try:
        plain.send(1, M.MAVLink_local_position_ned_message(1, 1.0, 0, 0, 0, 0, 0))
        wrong.send(1, M.MAVLink_local_position_ned_message(1, 2.0, 0, 0, 0, 0, 0))
        pump(link)
        assert link.vehicles[1].position_at is None
        assert link.stats["unsigned"] == 1 and link.stats["bad_signature"] == 1
        frame = good.send(1, M.MAVLink_local_position_ned_message(1, 3.0, 0, 0, 0, 0, 0))
        pump(link)
        assert link.vehicles[1].north == 3.0
        good.raw(frame)  # the same signed frame again: a replay
        pump(link)
        assert link.stats["replayed"] == 1 and link.stats["rx_local_position_ned"] == 1
        # a forged frame with a far-future timestamp must not lock the real sender out
        wrong.mavs[1].signing.timestamp = 2**47
        wrong.send(1, M.MAVLink_local_position_ned_message(1, 4.0, 0, 0, 0, 0, 0))
        good.send(1, M.MAVLink_local_position_ned_message(1, 5.0, 0, 0, 0, 0, 0))
        pump(link)
        assert link.vehicles[1].north == 5.0
        # what the companion sends is signed with the key
        good.send(1, M.MAVLink_heartbeat_message(2, 3, 0, 4, 4, 3))
        pump(link)
        assert link.heartbeat()
        buf = None
        import select
        r, _, _ = select.select([good.sock], [], [], 0.5)
        assert r
        buf, _ = good.sock.recvfrom(2048)
        assert buf[2] & M.MAVLINK_IFLAG_SIGNED
        assert key.hex() not in repr(link) and key.hex() not in str(dict(link.stats))
    finally:
        for r in (good, plain, wrong):
            r.close()
        link.close()


def test_ten_thousand_random_and_mutated_frames_do_not_crash_or_command(pair):
    link, radio = pair
    rng = random.Random(7)
    templates = [
        radio.frame(1, M.MAVLink_heartbeat_message(2, 3, 0x81, 4, 4, 3)),
        radio.frame(1, M.MAVLink_local_position_ned_message(1000, 1.0, 2.0, -10.0, 0, 0, 0)),
        radio.frame(2, M.MAVLink_battery_status_message(0, 0, 0, 0, [65535] * 10, 0, 0, 100, 90)),
        radio.frame(1, M.MAVLink_named_value_int_message(1000, b"T0_REM", 3)),
        radio.frame(1, M.MAVLink_command_ack_message(400, 0)),
        radio.frame(2, M.MAVLink_system_time_message(0, 1000)),
    ]
    for i in range(10_000):
        if i % 2:
            data = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 80)))
            if rng.random() < 0.5:
                data = b"\xfd" + data
        else:
            data = bytearray(rng.choice(templates))
            for _ in range(rng.randint(1, 4)):
                data[rng.randrange(len(data))] ^= rng.randint(1, 255)  # always a real change
            if rng.random() < 0.3:
                data = data[: rng.randrange(1, len(data))]
        link.feed(bytes(data), ("127.0.0.1", 9))
    # nothing garbled reached the telemetry, and the link never sent anything
    assert link.stats["datagrams"] == 10_000
    assert link.stats["rx_local_position_ned"] + link.stats["rx_heartbeat"] + link.stats["rx_battery_status"] == 0
    assert link.peer is None
    assert radio.received() == []
