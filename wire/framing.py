"""Datagram -> verified MAVLink frames, every dropped byte or frame counted by reason
(docs/mavlink.md, "Datagrams"). The companion link and the simulated fleet both read with it.

Why our own splitter instead of feeding pymavlink's stream parser:
* a UDP datagram holds whole frames, so nothing may carry over from one datagram to the
  next (garbage in one datagram cannot corrupt the next frame), and no parser state has
  to be reset by hand;
* every way a frame can be bad is counted separately (garbage bytes, truncated, bad CRC,
  MAVLink 1, unknown message id, and with a key: unsigned, bad signature, replayed,
  stale), which the tests and the reports show;
* the signature is checked by :class:`wire.signing.SignatureChecker` (verify, then record).
pymavlink still does the decoding and the CRC (``MAVLink.decode``, with CRC_EXTRA).
"""
from __future__ import annotations

from collections import Counter, OrderedDict
from collections.abc import Callable
from operator import itemgetter
from typing import NamedTuple

from pymavlink.dialects.v20 import common as mavlink

from .packing import HEADER_V2, crc16
from .signing import SIGNATURE_LEN, SignatureChecker, Verdict

MAGIC_V2, MAGIC_V1 = mavlink.PROTOCOL_MARKER_V2, mavlink.PROTOCOL_MARKER_V1
MAGIC_V2_BYTE, MAGIC_V1_BYTE = bytes((MAGIC_V2,)), bytes((MAGIC_V1,))
HEADER_LEN_V2, HEADER_LEN_V1, CRC_LEN = 10, 6, 2
#: what ArduPilot's UDP ports put in one datagram at most (several whole frames)
MAX_DATAGRAM = 1400
#: every counter name FrameReader uses for a dropped byte or frame (the reports sum them)
DROP_REASONS = ("garbage_bytes", "truncated", "bad_crc", "mavlink1", "unknown_msgid",
                "unsigned", "bad_signature", "replayed", "stale")


#: decoded frames kept for the other readers of this process (FrameReader._decode): the readers
#: of one broadcast frame all read it within one tick of the simulated fleet, a few dozen frames
#: for 26 drones; 4096 (about 4 MB) leaves room for bursts and duplicates, such as a flood's
#: thousands of frames per datagram burst, which every companion of a simulated fleet reads in turn
DECODE_CACHE_FRAMES = 4096
#: an OrderedDict: dropping its oldest entry is O(1) (a dict's first entry after many deletions
#: is found by scanning past them: ~6 us per drop once the cache is full, on every new frame)
_DECODED: OrderedDict[bytes, object] = OrderedDict()


class DecodePlan(NamedTuple):
    """How pymavlink's ``MAVLink.decode`` turns one message type's payload into its message,
    worked out once per type instead of once per frame."""

    cls: type
    unpack: Callable       # the type's struct unpack of a payload of exactly ``size`` bytes
    unpack_from: Callable  # the same, of ``size`` bytes of a buffer from an offset
    size: int
    crc_extra: bytes
    fields: Callable       # the unpacked tuple -> the constructor's arguments (wire order -> field order)
    strings: tuple         # the arguments that are bytes, which decode strips of trailing NULs


_PLANS: dict[int, DecodePlan | None] = {}


def _decode_plan(msgid: int) -> DecodePlan | None:
    cls = mavlink.mavlink_map.get(msgid)
    if cls is None:
        return None
    orders, lengths = list(cls.orders), list(cls.lengths)
    if sum(lengths) == len(lengths):  # no arrays: a permutation of the unpacked values
        pick = itemgetter(*orders) if len(orders) > 1 else (lambda t, i=orders[0]: (t[i],))
    else:
        spans = [(sum(lengths[:o]), lengths[o]) for o in orders]

        def pick(t, spans=spans):
            return [t[tip] if n == 1 or isinstance(t[tip], bytes) else list(t[tip:tip + n]) for tip, n in spans]
    size = cls.unpacker.size
    zero = list(pick(cls.unpacker.unpack(bytes(size))))
    strings = tuple(i for i, v in enumerate(zero) if isinstance(v, bytes))
    return DecodePlan(cls, cls.unpacker.unpack, cls.unpacker.unpack_from, size, bytes((cls.crc_extra,)), pick, strings)


def _plan_of(msgid: int) -> DecodePlan | None:
    """The decode plan of a message id (made on first use; None for an id the dialect lacks)."""
    plan = _PLANS.get(msgid, False)
    if plan is False:
        plan = _PLANS[msgid] = _decode_plan(msgid)
    return plan


def _checked_values(raw: bytearray, plan: DecodePlan, msgid: int, mlen: int) -> tuple[tuple, int]:
    """The unpacked payload of a whole frame whose length was checked, and its CRC; a bad CRC
    raises pymavlink's MAVError (as its decode does)."""
    end = HEADER_LEN_V2 + mlen
    crc = raw[end] | raw[end + 1] << 8
    # the CRC and struct read the bytearray's slices as they are (no bytes() copy of each first)
    if crc != crc16(raw[1:end] + plan.crc_extra) and not mavlink.MAVLINK_IGNORE_CRC:
        raise mavlink.MAVError(f"invalid MAVLink CRC in msgID {msgid}")
    if mlen < plan.size:  # MAVLink 2 truncated the trailing zeros
        return plan.unpack(raw[HEADER_LEN_V2:end] + bytes(plan.size - mlen)), crc
    return plan.unpack_from(raw, HEADER_LEN_V2), crc


def decode(decoder, raw: bytearray):
    """``decoder.decode(raw)`` (pymavlink), the same message with the same attributes, from a
    per-type plan: a decode is most of what a received frame costs (~20 us in pymavlink's
    generic code, ~5 us here). MAVLink 1, unknown ids and a decoder that checks signatures
    itself go to pymavlink; tests/onboard/test_latency_wire.py compares the two on every type."""
    if raw[0] != MAGIC_V2 or decoder.signing.secret_key is not None or len(raw) < HEADER_LEN_V2 + CRC_LEN:
        return decoder.decode(raw)
    _, mlen, incompat, compat, seq, src, comp, low, high = HEADER_V2.unpack_from(raw)
    msgid = low | high << 16
    plan = _plan_of(msgid)
    signature = SIGNATURE_LEN if incompat & mavlink.MAVLINK_IFLAG_SIGNED else 0
    if plan is None or mlen != len(raw) - (HEADER_LEN_V2 + CRC_LEN + signature):
        return decoder.decode(raw)  # pymavlink's own answer: MAVLink_unknown, or its length error
    values, crc = _checked_values(raw, plan, msgid, mlen)
    if signature:
        decoder.signing.sig_count += 1
    end = HEADER_LEN_V2 + mlen
    args = plan.fields(values)
    if plan.strings:
        args = list(args)
        for i in plan.strings:
            args[i] = args[i].rstrip(b"\x00")
    m = plan.cls(*args)
    m._signed = False
    m._msgbuf = raw
    m._payload = raw[6:end]  # sic: pymavlink slices the payload from byte 6 for MAVLink 2 too
    m._crc = crc
    m._header = mavlink.MAVLink_header(msgid, incompat, compat, mlen, seq, src, comp)
    return m


def light_class(cls) -> type:
    """A tuple-backed stand-in for pymavlink message class ``cls`` (no strings among its fields):
    its fields by name (``msg.x``), ``get_type()``, ``get_srcSystem()``, ``get_srcComponent()``,
    ``get_seq()``, ``get_msgbuf()`` -- what a link reads of a message -- built with one tuple
    instead of a message and a header object."""
    n = len(cls.fieldnames)
    ns = {"__slots__": (), "msgname": cls.msgname, "id": cls.id, "fieldnames": cls.fieldnames,
          "get_type": lambda self, t=cls.msgname: t, "get_msgId": lambda self, i=cls.id: i,
          "get_srcSystem": lambda self, i=n: self[i], "get_srcComponent": lambda self, i=n + 1: self[i],
          "get_seq": lambda self, i=n + 2: self[i], "get_msgbuf": lambda self, i=n + 3: self[i],
          "__repr__": lambda self: f"{self.msgname}{dict(zip(self.fieldnames, self))}"}
    # the fields last: a field named like a class attribute (RAW_IMU's ``id``) reads as the field,
    # as on a pymavlink message, whose instance attribute hides its class's
    ns.update({name: property(itemgetter(i)) for i, name in enumerate(cls.fieldnames)})
    return type(f"Light{cls.__name__}", (tuple,), ns)


_LIGHT: dict[int, tuple | None] = {}


def decode_light(raw: bytearray, types: frozenset):
    """The fields of one whole MAVLink 2 frame of a type in ``types`` (message ids without string
    fields) as a :func:`light_class` message, with :func:`decode`'s checks (length, CRC: a bad one
    raises as decode does) and values (the same unpack and field order); None for any other frame
    (decode it then). Unlike decode it leaves the decoder's own ``sig_count`` alone (nothing reads
    it: FrameReader's decoder only decodes). tests/onboard/test_latency_light.py compares the two."""
    if raw[0] != MAGIC_V2 or len(raw) < HEADER_LEN_V2 + CRC_LEN:
        return None
    msgid = raw[7] | raw[8] << 8 | raw[9] << 16
    if msgid not in types:
        return None
    entry = _LIGHT.get(msgid)
    if entry is None:
        plan = _plan_of(msgid)
        if plan is None or plan.strings:
            return None
        entry = _LIGHT[msgid] = (plan, light_class(plan.cls))
    plan, light = entry
    mlen = raw[1]
    if mlen != len(raw) - (HEADER_LEN_V2 + CRC_LEN + (SIGNATURE_LEN if raw[2] & mavlink.MAVLINK_IFLAG_SIGNED else 0)):
        return None  # decode's length error, from pymavlink
    values, _ = _checked_values(raw, plan, msgid, mlen)
    return tuple.__new__(light, (*plan.fields(values), raw[5], raw[6], raw[4], raw))


class Frame(NamedTuple):  # a tuple: one is made per frame on the hot path
    msg: object      # the decoded pymavlink message (a decode_light one for a reader's light types)
    raw: bytearray   # the frame's bytes as received (signature included)


def _next_magic(data, start: int, end: int) -> int:
    """Where the next MAGIC_V2 or MAGIC_V1 byte is in ``data[start:end]``, or ``end``."""
    a, b = data.find(MAGIC_V2_BYTE, start, end), data.find(MAGIC_V1_BYTE, start, end)
    if a < 0:
        return end if b < 0 else b
    return a if b < 0 or a < b else b


class FrameReader:
    """Splits datagrams into decoded frames. With ``key``, only frames whose signature
    verifies (and are fresh) come out. ``mavlink1=True`` also accepts MAVLink 1 frames
    (a vehicle, like ArduPilot, answers both; the companion speaks MAVLink 2 only).
    ``stats`` counts 'datagrams', 'frames' and every reason a byte or frame was dropped."""

    def __init__(self, key: bytes | None = None, mavlink1: bool = False, stats: Counter | None = None,
                 light: frozenset = frozenset()) -> None:
        """``light``: message ids (without string fields) read as :func:`decode_light` messages, not
        pymavlink's (a link that reads a few fields of a few types, onboard/link.py)."""
        self.light = light
        self.checker = SignatureChecker(key) if key is not None else None
        self.mavlink1 = mavlink1
        self.stats: Counter = Counter() if stats is None else stats  # a caller may share its own counters
        self._decoder = mavlink.MAVLink(None)  # decodes only; it never holds the key (the checker does)

    def __repr__(self) -> str:  # never show the key
        return f"FrameReader(signed={self.checker is not None}, mavlink1={self.mavlink1})"

    def read(self, data: bytes, own_timestamp: int = 0) -> list[Frame]:
        """Every good frame of one datagram, in order. ``own_timestamp`` is the receiver's
        signing clock (a new signed stream may start at most one minute behind it)."""
        self.stats["datagrams"] += 1
        if isinstance(data, memoryview):
            data = data.tobytes()  # searched with bytes.find below
        out: list[Frame] = []
        i, n = 0, len(data)
        view = memoryview(data)
        while i < n:
            if data[i] != MAGIC_V2 and data[i] != MAGIC_V1:
                # junk: on to the next byte that may start a frame, in one search, not one
                # Python step per byte (a flood of random bytes, docs/security.md); the same count
                j = _next_magic(data, i + 1, n)
                self.stats["garbage_bytes"] += j - i
                i = j
                continue
            flen = self._frame_length(data, i)
            if flen is None:
                i += 1  # resynchronise on the next byte
                continue
            raw = bytearray(view[i:i + flen])  # one copy; pymavlink's decode wants a bytearray
            if self.checker is not None:
                # verify before decoding: a forged or unsigned frame costs one hash (~1 us), not a
                # decode (~10 us), so a flood of them cannot eat the step (docs/security.md)
                verdict = self.checker.verdict(raw, own_timestamp)
                if verdict is not Verdict.GOOD:
                    if not crc_ok(raw):  # not a frame at all: resynchronise on the next byte
                        self.stats["bad_crc"] += 1
                        i += 1
                        continue
                    self.stats[verdict._value_] += 1  # the counter's name (without Enum's property call)
                    i += flen
                    continue
            try:  # both check length and CRC (neither modifies raw)
                msg = decode_light(raw, self.light) if self.light else None
                if msg is None:
                    msg = self._decode(raw)
            except Exception:  # MAVError, struct errors: anything a hostile frame provokes
                self.stats["bad_crc"] += 1
                i += 1
                continue
            i += flen
            if isinstance(msg, mavlink.MAVLink_unknown):
                self.stats["unknown_msgid"] += 1
                continue
            self.stats["frames"] += 1
            out.append(Frame(msg, raw))
        return out

    def read_one(self, raw: bytes, own_timestamp: int = 0) -> tuple[bool, Frame | None]:
        """Exactly one frame that starts at ``raw[0]`` and fills ``raw`` (a stream reader found its
        bounds): (whether it was a frame at all, the frame if it is good). Not a frame (bad CRC):
        the caller resynchronises on the next byte."""
        flen = self._frame_length(raw, 0)
        if flen is None or flen != len(raw):
            return False, None
        frame = bytearray(raw)
        if self.checker is not None:  # verify before decoding, as in read()
            verdict = self.checker.verdict(frame, own_timestamp)
            if verdict is not Verdict.GOOD:
                if not crc_ok(frame):
                    self.stats["bad_crc"] += 1
                    return False, None
                self.stats[verdict._value_] += 1
                return True, None
        try:
            msg = decode_light(frame, self.light) if self.light else None
            if msg is None:
                msg = self._decode(frame)
        except Exception:  # as in read(): anything a hostile frame provokes
            self.stats["bad_crc"] += 1
            return False, None
        if isinstance(msg, mavlink.MAVLink_unknown):
            self.stats["unknown_msgid"] += 1
            return True, None
        self.stats["frames"] += 1
        return True, Frame(msg, frame)

    def _decode(self, raw: bytearray):
        """pymavlink's decode of one whole frame, shared by every reader of this process: a frame
        broadcast to K companions flown in one process (ground/simflight.py, `modn fly`) is decoded
        once, not K times. The key is the whole frame, CRC and signature included, so a frame that
        differs in any byte is decoded afresh; readers only read the message, never change it."""
        key = bytes(raw)
        msg = _DECODED.get(key)
        if msg is None:
            msg = decode(self._decoder, raw)
            if len(_DECODED) >= DECODE_CACHE_FRAMES:
                _DECODED.popitem(last=False)  # the oldest entry
            _DECODED[key] = msg
        return msg

    def _frame_length(self, data: bytes, i: int) -> int | None:
        """The length of the frame starting at ``data[i]``, or None (counted) if none starts there."""
        n, magic = len(data), data[i]
        if magic == MAGIC_V1:
            if not self.mavlink1:
                self.stats["mavlink1"] += 1  # MAVLink 2 only
                return None
            if n - i < HEADER_LEN_V1 + CRC_LEN:
                self.stats["truncated"] += 1
                return None
            flen = HEADER_LEN_V1 + data[i + 1] + CRC_LEN
        elif magic == MAGIC_V2 and n - i >= HEADER_LEN_V2 + CRC_LEN:
            incompat = data[i + 2]
            if incompat & ~mavlink.MAVLINK_IFLAG_SIGNED:
                self.stats["garbage_bytes"] += 1  # an incompatibility flag we do not know: not a frame
                return None
            flen = HEADER_LEN_V2 + data[i + 1] + CRC_LEN + (SIGNATURE_LEN if incompat & mavlink.MAVLINK_IFLAG_SIGNED else 0)
        else:
            self.stats["garbage_bytes"] += 1
            return None
        if i + flen > n:
            self.stats["truncated"] += 1
            return None
        return flen


def crc_ok(raw) -> bool:
    """Whether a whole MAVLink frame's checksum holds (pymavlink's C CRC, with the message's
    CRC_EXTRA), without decoding it: what tells a refused frame from bytes that only look like one."""
    if len(raw) >= HEADER_LEN_V2 + CRC_LEN and raw[0] == MAGIC_V2:
        msgid, end = raw[7] | raw[8] << 8 | raw[9] << 16, HEADER_LEN_V2 + raw[1]
    elif len(raw) >= HEADER_LEN_V1 + CRC_LEN and raw[0] == MAGIC_V1:
        msgid, end = raw[5], HEADER_LEN_V1 + raw[1]
    else:
        return False
    info = mavlink.mavlink_map.get(msgid)
    if info is None or end + CRC_LEN > len(raw):
        return False
    return mavlink.x25crc(bytes(raw[1:end]) + bytes([info.crc_extra])).crc == (raw[end] | raw[end + 1] << 8)


def pack_datagrams(packets: list[bytes], max_bytes: int = MAX_DATAGRAM) -> list[bytes]:
    """Whole frames packed in order into datagrams of at most ``max_bytes`` (a longer frame goes alone)."""
    datagrams, cur, size = [], [], 0
    for p in packets:
        if size + len(p) > max_bytes and cur:
            datagrams.append(b"".join(cur))
            cur, size = [], 0
        cur.append(p)
        size += len(p)
    if cur:
        datagrams.append(b"".join(cur))
    return datagrams


def frame_length(data, i: int) -> int | None:
    """The length of the MAVLink frame whose magic byte is ``data[i]``, from its header alone
    (no CRC check), or None if no whole header starts there. Routers use it to split."""
    n = len(data)
    if data[i] == MAGIC_V2 and n - i >= HEADER_LEN_V2:
        signed = data[i + 2] & mavlink.MAVLINK_IFLAG_SIGNED
        return HEADER_LEN_V2 + data[i + 1] + CRC_LEN + (SIGNATURE_LEN if signed else 0)
    if data[i] == MAGIC_V1 and n - i >= HEADER_LEN_V1:
        return HEADER_LEN_V1 + data[i + 1] + CRC_LEN
    return None


def frame_route(raw) -> tuple[int, int, int]:
    """(source system, source component, message id) of one whole frame, from its header."""
    if raw[0] == MAGIC_V2:
        return raw[5], raw[6], raw[7] | raw[8] << 8 | raw[9] << 16
    return raw[3], raw[4], raw[5]


def split_frames(data: bytes) -> list[bytes]:
    """The whole frames of one datagram by their headers (bytes that start none are skipped);
    what a router does before it forwards frames one by one, without decoding them."""
    out, i, n = [], 0, len(data)
    while i < n:
        flen = frame_length(data, i)
        if flen is None or i + flen > n:
            i += 1
            continue
        out.append(bytes(data[i:i + flen]))
        i += flen
    return out


class StreamReader:
    """Frames out of a byte stream (serial, TCP): unlike a datagram, a frame may arrive in
    pieces, so the incomplete tail waits for the next read. Whole frames go through the
    ``FrameReader`` (same checks, same counters); a frame that fails its CRC resynchronises
    on the next byte, as a serial parser must. The buffer is bounded: a stream of garbage
    is counted, never stored."""

    MAX_BUFFER = 4096

    def __init__(self, reader: FrameReader) -> None:
        self.reader, self.stats = reader, reader.stats
        self._buf = bytearray()

    def read(self, data: bytes, own_timestamp: int = 0) -> list[Frame]:
        buf = self._buf
        buf += data
        out: list[Frame] = []
        i, n = 0, len(buf)
        while i < n:
            if buf[i] != MAGIC_V2 and buf[i] != MAGIC_V1:
                j = _next_magic(buf, i + 1, n)  # junk up to the next byte that may start a frame
                self.stats["garbage_bytes"] += j - i
                i = j
                continue
            flen = frame_length(buf, i)
            if flen is None or i + flen > n:
                break  # wait for the rest
            was_frame, frame = self.reader.read_one(bytes(buf[i:i + flen]), own_timestamp)
            if not was_frame:
                i += 1  # not a frame after all: resynchronise on the next byte
                continue
            if frame is not None:
                out.append(frame)
            i += flen
        del buf[:i]
        if len(buf) > self.MAX_BUFFER:
            self.stats["garbage_bytes"] += len(buf)
            buf.clear()
        return out
