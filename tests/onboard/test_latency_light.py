"""wire.framing.decode_light reads the frames the autopilot link reads as a tuple of their fields
(onboard/link.py LIGHT_TYPES) instead of pymavlink's message objects: for every message type
without string fields, signed or not, truncated or not, the fields, source, component, sequence
and bytes must be pymavlink's, a corrupted frame refused exactly when pymavlink refuses it, and a
FrameReader with light types must count every datagram of junk, damaged and good frames as one
without, frame for frame."""
from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink
from test_latency_wire import _fields, _pair  # the sibling test: random fields, links

from onboard.link import LIGHT_TYPES
from wire.framing import FrameReader, decode, decode_light
from wire.packing import pack_frame

NO_STRINGS = frozenset(c.id for c in mavlink.mavlink_map.values() if "char" not in c.fieldtypes)


def _same(light, full, raw) -> None:
    assert light.get_type() == full.get_type() and light.get_msgId() == full.get_msgId()
    assert (light.get_srcSystem(), light.get_srcComponent(), light.get_seq()) == \
        (full.get_srcSystem(), full.get_srcComponent(), full.get_seq())
    assert light.get_msgbuf() is raw
    for name in full.fieldnames:
        a, b = getattr(light, name), getattr(full, name)
        assert type(a) is type(b) and a == b, (full.get_type(), name)


@pytest.mark.parametrize("signed", [False, True])
def test_every_type_without_strings_reads_as_pymavlink_decodes_it(signed):
    assert LIGHT_TYPES <= NO_STRINGS
    rng = np.random.default_rng(8)
    _, mav = _pair(signed)
    for cls in sorted(mavlink.mavlink_map.values(), key=lambda c: c.id):
        for trial in range(3):
            raw = bytearray(pack_frame(mav, cls, _fields(cls, rng, zero=trial == 0)))
            mav.seq = (mav.seq + 1) % 256
            light = decode_light(raw, NO_STRINGS)
            if cls.id not in NO_STRINGS:
                assert light is None
                continue
            _same(light, mavlink.MAVLink(None).decode(bytearray(raw)), raw)


def _outcome(fn, raw):
    try:
        m = fn(bytearray(raw))
    except Exception:  # noqa: BLE001 - whatever pymavlink raises: the frame is refused
        return "refused"
    return None if m is None else (m.get_type(), [getattr(m, n) for n in m.fieldnames])


def test_corrupted_frames_are_refused_alike():
    rng = np.random.default_rng(9)
    _, mav = _pair(True)
    for cls in sorted((mavlink.mavlink_map[i] for i in NO_STRINGS), key=lambda c: c.id)[::2]:
        raw = bytearray(pack_frame(mav, cls, _fields(cls, rng, zero=False)))
        for _ in range(6):
            bad = bytearray(raw)
            i = int(rng.integers(1, len(bad)))
            bad[i] ^= 1 << int(rng.integers(0, 8))
            got = _outcome(lambda r: decode_light(r, NO_STRINGS), bad)
            if got is None:  # not for the light path (another id or a length decode refuses): decode's answer
                continue
            assert got == _outcome(lambda r: decode(mavlink.MAVLink(None), r), bad), (cls.msgname, i)


@pytest.mark.parametrize("signed", [False, True])
@pytest.mark.parametrize("mavlink1", [False, True])
def test_a_reader_with_light_types_counts_and_reads_as_one_without(signed, mavlink1):
    rng = np.random.default_rng(10)
    key, mav = (b"k" * 32, _pair(True)[1]) if signed else (None, _pair(False)[1])
    if signed:
        from wire.signing import sign_outgoing
        sign_outgoing(mav, key, link_id=7)
    v1 = mavlink.MAVLink(None, srcSystem=3, srcComponent=1)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    types = [mavlink.mavlink_map[i] for i in sorted(LIGHT_TYPES)] + [mavlink.MAVLink_named_value_int_message,
                                                                     mavlink.MAVLink_statustext_message]
    stats = [Counter(), Counter()]
    readers = [FrameReader(key, mavlink1=mavlink1, stats=stats[0], light=LIGHT_TYPES),
               FrameReader(key, mavlink1=mavlink1, stats=stats[1])]
    for _ in range(300):
        parts = []
        for _ in range(int(rng.integers(1, 6))):
            cls = types[int(rng.integers(0, len(types)))]
            frame = bytearray(pack_frame(mav, cls, _fields(cls, rng, zero=rng.random() < 0.2)))
            mav.seq = (mav.seq + 1) % 256
            r = rng.random()
            if r < 0.15:
                frame[int(rng.integers(1, len(frame)))] ^= 0x10  # damaged
            elif r < 0.25:
                frame = frame[: int(rng.integers(1, len(frame)))]  # cut short
            elif r < 0.3:
                frame = bytearray(rng.integers(0, 256, size=int(rng.integers(1, 40)), dtype=np.uint8).tobytes())
            elif r < 0.35:
                frame = bytearray(mavlink.MAVLink_heartbeat_message(1, 2, 3, 4, 5, 3).pack(v1))
            parts.append(bytes(frame))
        data = b"".join(parts)
        got = [reader.read(data, mav.signing.timestamp) for reader in readers]
        assert len(got[0]) == len(got[1])
        for a, b in zip(*got):
            assert a.raw == b.raw and a.msg.get_type() == b.msg.get_type()
            assert [getattr(a.msg, n) for n in b.msg.fieldnames] == [getattr(b.msg, n) for n in b.msg.fieldnames]
    assert stats[0] == stats[1]
    assert stats[0]["frames"] > 500 and stats[0]["bad_crc"] > 0
