"""wire/tlog.py and the stream side of wire/framing.py: what a companion logs and how it reads
a serial or TCP byte stream (docs/mavlink.md, "tlogs")."""
from __future__ import annotations

import struct

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from mission.errors import InputError
from wire.framing import FrameReader, StreamReader, frame_route, split_frames
from wire.tlog import TlogWriter, read_tlog


def _frames(n: int, sysid: int = 3) -> list[bytes]:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
    out = []
    for i in range(n):
        out.append(mav.heartbeat_encode(2, 3, 0, i, 4).pack(mav))
        mav.seq = (mav.seq + 1) % 256
    return out


def test_a_tlog_reads_back_and_pymavlink_reads_it(tmp_path):
    path = tmp_path / "a.tlog"
    w = TlogWriter(path, offset_s=1_700_000_000.0)
    frames = _frames(5)
    for i, f in enumerate(frames):
        w.write(f, i * 0.5)
    w.close()
    records, note = read_tlog(path)
    assert note is None and [r.frame for r in records] == frames
    assert records[1].usec - records[0].usec == 500_000
    assert struct.unpack(">Q", path.read_bytes()[:8])[0] == 1_700_000_000_000_000
    log = mavutil.mavlink_connection(str(path), dialect="common")  # pymavlink's own tlog reader
    got = [log.recv_match(type="HEARTBEAT") for _ in range(5)]
    assert [m.custom_mode for m in got] == list(range(5))
    assert abs(got[0]._timestamp - 1_700_000_000.0) < 1e-3


def test_a_tlog_cut_mid_frame_keeps_its_whole_records(tmp_path):
    path = tmp_path / "cut.tlog"
    w = TlogWriter(path)
    for f in _frames(3):
        w.write(f)
    w.close()
    data = path.read_bytes()
    path.write_bytes(data[:-5])
    records, note = read_tlog(path)
    assert len(records) == 2 and "cut mid-frame" in note
    (tmp_path / "junk.tlog").write_bytes(b"\x00" * 8 + b"hello world, not mavlink")
    with pytest.raises(InputError, match="not a tlog"):
        read_tlog(tmp_path / "junk.tlog")
    with pytest.raises(InputError, match="cannot read tlog"):
        read_tlog(tmp_path / "missing.tlog")


def test_a_stream_in_pieces_with_garbage_gives_every_frame_once():
    frames = _frames(6)
    stream = b"\x00\x13garbage" + frames[0] + frames[1][:7]
    rest = frames[1][7:] + b"\xfd\x01" + frames[2] + b"".join(frames[3:])
    reader = StreamReader(FrameReader())
    got = reader.read(stream) + reader.read(rest[:3]) + reader.read(rest[3:])
    assert [bytes(f.raw) for f in got] == frames
    assert reader.stats["garbage_bytes"] > 0 and reader.stats["frames"] == 6


def test_garbage_at_a_wrong_baud_rate_is_counted_never_stored():
    import random

    reader = StreamReader(FrameReader())
    rng = random.Random(4)
    for _ in range(50):
        reader.read(bytes(rng.randrange(256) for _ in range(512)))
    assert len(reader._buf) <= StreamReader.MAX_BUFFER
    assert reader.stats["garbage_bytes"] > 10_000
    assert reader.read(_frames(1)[0])  # and the next good frame still comes through


def test_split_frames_routes_by_header():
    a, b = _frames(1, sysid=2)[0], _frames(1, sysid=4)[0]
    parts = split_frames(b"\x01" + a + b)
    assert parts == [a, b]
    assert frame_route(parts[1])[:2] == (4, 1) and frame_route(parts[1])[2] == mavlink.MAVLINK_MSG_ID_HEARTBEAT
