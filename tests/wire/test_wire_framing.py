"""wire.framing: datagrams of real pymavlink frames -> decoded frames, every drop counted by reason."""
from __future__ import annotations

import hashlib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v10 import common as M1
from pymavlink.dialects.v20 import common as M

from wire.framing import DROP_REASONS, MAX_DATAGRAM, FrameReader, pack_datagrams
from wire.signing import NEW_STREAM_WINDOW, signing_timestamp

KEY = hashlib.sha256(b"wire tests").digest()
OTHER = hashlib.sha256(b"someone else").digest()


def encoder(sysid=1, compid=1, key=None, timestamp=None, link_id=0):
    mav = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        mav.signing.secret_key, mav.signing.sign_outgoing = key, True
        mav.signing.link_id = link_id
        mav.signing.timestamp = signing_timestamp() if timestamp is None else timestamp
    return mav


def pack(mav, msg) -> bytes:
    buf = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return bytes(buf)


def position(x: float, dialect=M):
    return dialect.MAVLink_local_position_ned_message(1000, x, 2.0, -10.0, 0, 0, 0)


def mavlink1_frame(x: float) -> bytes:
    return pack(M1.MAVLink(None, srcSystem=1, srcComponent=1), position(x, M1))


def test_several_unsigned_frames_in_one_datagram_all_come_out_in_order():
    mav = encoder()
    frames = [pack(mav, position(float(i))) for i in range(5)] + [pack(mav, M.MAVLink_heartbeat_message(2, 3, 0, 4, 4, 3))]
    reader = FrameReader()
    out = reader.read(b"".join(frames))
    assert [f.msg.get_type() for f in out] == ["LOCAL_POSITION_NED"] * 5 + ["HEARTBEAT"]
    assert [f.msg.x for f in out[:5]] == [0.0, 1.0, 2.0, 3.0, 4.0]
    assert [f.raw for f in out] == frames  # the bytes as received, for re-checking or logging
    assert reader.stats == {"datagrams": 1, "frames": 6}


def test_garbage_truncation_bad_crc_mavlink1_and_unknown_ids_are_counted_and_skipped():
    mav = encoder()
    good = pack(mav, position(7.0))
    bad_crc = bytearray(pack(mav, position(8.0)))
    bad_crc[-1] ^= 0xFF
    v1 = mavlink1_frame(9.0)
    assert v1[0] == 0xFE
    unknown = bytearray(pack(mav, position(10.0)))
    unknown[7:10] = (60000).to_bytes(3, "little")  # a message id no dialect defines (CRC no longer matters)
    truncated = pack(mav, position(11.0))[:-3]
    data = b"\x00\x01junk" + bytes(bad_crc) + v1 + good + bytes(unknown) + truncated
    reader = FrameReader()
    out = reader.read(data)
    assert [f.msg.x for f in out] == [7.0]
    s = reader.stats
    assert s["garbage_bytes"] >= 6 and s["bad_crc"] >= 1 and s["mavlink1"] == 1 and s["truncated"] >= 1
    assert s["unknown_msgid"] == 1
    assert s["frames"] == 1 and s["datagrams"] == 1
    # nothing carries over: the next datagram starts clean
    assert [f.msg.x for f in reader.read(good)] == [7.0]


def test_a_vehicle_reader_accepts_mavlink1_like_ardupilot():
    v1 = mavlink1_frame(9.0)
    out = FrameReader(mavlink1=True).read(v1 + pack(encoder(), position(1.0)))
    assert [f.msg.x for f in out] == [9.0, 1.0]


def test_signed_reader_drops_unsigned_wrong_key_replayed_and_stale_frames_with_reasons():
    reader = FrameReader(KEY)
    own = signing_timestamp()
    good = encoder(key=KEY, timestamp=own)
    first = pack(good, position(1.0))
    data = pack(encoder(), position(2.0)) + pack(encoder(key=OTHER, timestamp=own), position(3.0)) + first
    assert [f.msg.x for f in reader.read(data, own)] == [1.0]
    assert [f.msg.x for f in reader.read(first, own)] == []  # the same frame again: a replay
    old = pack(encoder(sysid=2, key=KEY, timestamp=own - NEW_STREAM_WINDOW - 100), position(4.0))
    assert reader.read(old, own) == []  # a new stream starting more than a minute behind our clock
    s = reader.stats
    assert (s["unsigned"], s["bad_signature"], s["replayed"], s["stale"], s["frames"]) == (1, 1, 1, 1, 1)
    assert reader.checker.counts["good"] == 1
    assert set(s) - {"datagrams", "frames"} <= set(DROP_REASONS)


def test_a_forged_frame_with_a_huge_timestamp_does_not_lock_the_sender_out():
    reader = FrameReader(KEY)
    own = signing_timestamp()
    forged = bytearray(pack(encoder(key=KEY, timestamp=own + 10**9), position(1.0)))
    forged[-1] ^= 1  # the signature no longer verifies, the timestamp is far in the future
    assert reader.read(bytes(forged), own) == []
    assert [f.msg.x for f in reader.read(pack(encoder(key=KEY, timestamp=own + 1), position(2.0)), own)] == [2.0]
    assert reader.stats["bad_signature"] == 1


def test_streams_are_per_link_system_and_component():
    reader = FrameReader(KEY)
    own = signing_timestamp()
    a = pack(encoder(sysid=1, key=KEY, timestamp=own), position(1.0))
    b = pack(encoder(sysid=2, key=KEY, timestamp=own), position(2.0))  # same timestamp, other stream
    c = pack(encoder(sysid=1, key=KEY, timestamp=own, link_id=5), position(3.0))
    assert [f.msg.x for f in reader.read(a + b + c, own)] == [1.0, 2.0, 3.0]
    assert len(reader.checker.streams) == 3


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.binary(max_size=600), st.integers(0, 600))
def test_any_bytes_around_a_good_frame_never_raise_and_never_hide_it(noise, cut):
    good = pack(encoder(), position(5.0))
    reader = FrameReader()
    out = reader.read(noise[:cut] + good)
    assert out[-1].raw == good  # a false start in the noise fails its CRC and the reader resynchronises
    assert reader.stats["datagrams"] == 1
    # after a garbage datagram, a clean one is read whole
    assert [f.raw for f in reader.read(good)] == [good]


def test_pack_datagrams_keeps_whole_frames_under_the_limit():
    mav = encoder()
    frames = [pack(mav, position(float(i))) for i in range(100)]
    grams = pack_datagrams(frames)
    assert all(len(g) <= MAX_DATAGRAM for g in grams) and b"".join(grams) == b"".join(frames)
    reader = FrameReader()
    assert sum(len(reader.read(g)) for g in grams) == 100 and reader.stats["frames"] == 100
    assert pack_datagrams([]) == [] and pack_datagrams([b"x" * 2000]) == [b"x" * 2000]


def _per_byte_reference(data: bytes):
    """The reader's rule written the slow way: look for a frame at every byte, one byte on."""
    from wire.framing import FrameReader

    ref = FrameReader()
    frames, i = [], 0
    while i < len(data):
        flen = ref._frame_length(data, i)
        if flen is None:
            i += 1
            continue
        was_frame, frame = ref.read_one(data[i:i + flen])
        if frame is not None:
            frames.append(bytes(frame.raw))
        i += flen if was_frame else 1
    return frames, ref.stats


@pytest.mark.parametrize("seed", range(4))
def test_junk_between_frames_is_skipped_in_one_search_with_the_same_frames_and_counts(seed):
    """A flood of random bytes (docs/security.md) is skipped to the next possible frame start
    at once; the frames read and the bytes counted as garbage are those of a byte-by-byte scan."""
    import random

    from pymavlink.dialects.v20 import common as mavlink2

    from wire.framing import FrameReader, StreamReader

    rng = random.Random(seed)
    mav = mavlink2.MAVLink(None, srcSystem=3, srcComponent=191)
    parts = []
    for k in range(60):
        parts.append(rng.randbytes(rng.randint(0, 80)))
        if k % 7 == 0:
            parts.append(bytes((0xFD,)) + rng.randbytes(rng.randint(0, 20)))  # a false start
        parts.append(mav.named_value_int_encode(k, b"D1", k).pack(mav))
    data = b"".join(parts)
    reader = FrameReader()
    got = [bytes(f.raw) for f in reader.read(data)]
    frames, counts = _per_byte_reference(data)
    assert got == frames and len(got) >= 50
    counts["datagrams"] = 1
    assert reader.stats == counts and reader.stats["garbage_bytes"] > 1000
    # the same bytes as a stream, in pieces: the same frames (a false start near the end waits
    # for the bytes it claims, so the stream ends on zeros that complete it)
    stream = StreamReader(FrameReader())
    tail = data + bytes(300)
    pieces = [tail[i:i + 97] for i in range(0, len(tail), 97)]
    assert [bytes(f.raw) for p in pieces for f in stream.read(p)] == got
