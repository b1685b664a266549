"""wire/packing.py packs the onboard sends without pymavlink's per-frame objects: every message
type of the dialect, with random field values, zero payloads (MAVLink 2 truncation) and
signing on or off, must give pymavlink's own bytes, and leave the signing clock where
pymavlink leaves it, so frames packed either way interleave on one link.

And wire/framing.py decodes frames from a per-type plan instead of pymavlink's generic decode:
for every message type of the dialect, signed or not, truncated (MAVLink 2's trailing zeros)
or not, the message must carry the same attributes, and a corrupted frame must be refused
exactly when pymavlink refuses it."""
from __future__ import annotations

import hashlib

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from wire.framing import decode
from wire.packing import pack_frame, plan
from wire.signing import sign_outgoing

INTS = {"uint8_t": (0, 2**8), "int8_t": (-2**7, 2**7), "uint16_t": (0, 2**16), "int16_t": (-2**15, 2**15),
        "uint32_t": (0, 2**32), "int32_t": (-2**31, 2**31), "uint64_t": (0, 2**63), "int64_t": (-2**63, 2**63)}


def _value(kind: str, rng, zero: bool):
    if kind == "char":
        return b"" if zero else bytes(rng.integers(65, 91, size=1))
    if kind in ("float", "double"):
        return 0.0 if zero else float(np.float32(rng.normal() * 100))
    lo, hi = INTS[kind]
    return 0 if zero else int(rng.integers(lo, hi, dtype=np.int64 if hi <= 2**63 else np.uint64))


def _fields(cls, rng, zero: bool) -> list:
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    out = []
    for name, kind in zip(cls.fieldnames, cls.fieldtypes):
        n = lengths[name]
        if n and kind == "char":
            out.append(b"" if zero else bytes(rng.integers(65, 91, size=int(rng.integers(1, n + 1)))))
        elif n:
            out.append([_value(kind, rng, zero) for _ in range(n)])
        else:
            out.append(_value(kind, rng, zero))
    return out


def _pair(signed: bool):
    mavs = [mavlink.MAVLink(None, srcSystem=7, srcComponent=191) for _ in range(2)]
    if signed:
        for m in mavs:
            sign_outgoing(m, hashlib.sha256(b"test key").digest(), link_id=7)
            m.signing.timestamp = 123456789
    return mavs


@pytest.mark.parametrize("signed", [False, True])
def test_every_message_type_packs_as_pymavlink_does(signed):
    rng = np.random.default_rng(3)
    ref, ours = _pair(signed)
    types = sorted(mavlink.mavlink_map.values(), key=lambda c: c.id)
    assert len(types) > 200
    for cls in types:
        for trial in range(4):
            fields = _fields(cls, rng, zero=trial == 0)
            want = cls(*fields).pack(ref)
            got = pack_frame(ours, cls, fields)
            assert got == want, (cls.msgname, trial)
            for m in (ref, ours):
                m.seq = (m.seq + 1) % 256
            assert ours.signing.timestamp == ref.signing.timestamp
    assert plan(mavlink.MAVLink_heartbeat_message).counter == "tx_heartbeat"


def test_packed_frames_decode_and_verify():
    from wire.framing import FrameReader

    key = hashlib.sha256(b"test key").digest()
    _, mav = _pair(True)
    reader = FrameReader(key)
    frame = pack_frame(mav, mavlink.MAVLink_named_value_float_message, [1234, b"RESERVE", 2.5])
    (got,) = reader.read(frame, mav.signing.timestamp)
    assert (got.msg.get_type(), got.msg.name, got.msg.value, got.msg.time_boot_ms) == ("NAMED_VALUE_FLOAT", "RESERVE", 2.5, 1234)

def _attrs(m) -> list:
    """Every attribute of a message and of its header, in order (the order is pymavlink's too)."""
    d = dict(vars(m))
    d["_header"] = list(vars(d["_header"]).items())
    return list(d.items())


def _outcome(decoder, raw: bytearray):
    try:
        return _attrs(decoder.decode(bytearray(raw)) if decoder is not None else decode(mavlink.MAVLink(None), raw))
    except Exception:
        return "refused"


@pytest.mark.parametrize("signed", [False, True])
def test_every_message_type_decodes_as_pymavlink_does(signed):
    rng = np.random.default_rng(5)
    _, mav = _pair(signed)
    ref, ours = mavlink.MAVLink(None), mavlink.MAVLink(None)
    for cls in sorted(mavlink.mavlink_map.values(), key=lambda c: c.id):
        for trial in range(3):
            raw = bytearray(pack_frame(mav, cls, _fields(cls, rng, zero=trial == 0)))
            mav.seq = (mav.seq + 1) % 256
            want, got = ref.decode(bytearray(raw)), decode(ours, bytearray(raw))
            assert type(got) is type(want) and _attrs(got) == _attrs(want), cls.msgname
    assert ours.signing.sig_count == ref.signing.sig_count


def test_corrupted_frames_are_refused_alike():
    rng = np.random.default_rng(6)
    _, mav = _pair(False)
    for cls in sorted(mavlink.mavlink_map.values(), key=lambda c: c.id)[::3]:
        raw = bytearray(pack_frame(mav, cls, _fields(cls, rng, zero=False)))
        for _ in range(4):
            bad = bytearray(raw)
            i = int(rng.integers(1, len(bad)))
            bad[i] ^= 1 << int(rng.integers(0, 8))
            assert _outcome(None, bad) == _outcome(mavlink.MAVLink(None), bad), (cls.msgname, i)
