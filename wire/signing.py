"""MAVLink 2 signing (docs/mavlink.md, "Signing"): one key loader, one signing clock and
one signature check, used by the companion link and the simulated vehicles alike.

Why our own check instead of pymavlink's: pymavlink records a stream's timestamp *before*
it verifies the signature, so one forged frame with a huge timestamp would lock the real
sender out. Here the signature is verified first and only a verified frame moves its
stream's timestamp. Rules of the MAVLink 2 signing spec: unsigned frames are rejected; a
frame whose timestamp is not above its stream's last one is a replay; a new stream is
accepted only if its timestamp is at most one minute behind the receiver's own signing
clock. Outgoing frames are signed by pymavlink (:func:`sign_outgoing`).
"""
from __future__ import annotations

import hashlib
import os
import time
from collections import Counter
from enum import Enum
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from mission.errors import InputError

KEY_BYTES = 32
#: signing timestamps count 10 us ticks since 2015-01-01 00:00 UTC
SIGNING_EPOCH_UNIX = 1420070400
TICKS_PER_SECOND = 100_000
#: a new stream may start at most one minute before the receiver's own signing clock
NEW_STREAM_WINDOW = 60 * TICKS_PER_SECOND
SIGNED_FLAG = mavlink.MAVLINK_IFLAG_SIGNED
SIGNATURE_LEN = 13  # link id (1), timestamp (6), signature (6)


def signing_timestamp(unix_s: float | None = None) -> int:
    """The signing clock: 10 us ticks since 2015-01-01 (wall clock), never negative
    (a clock set before 2015 gives 0, which pymavlink could not pack as unsigned)."""
    t = time.time() if unix_s is None else unix_s
    return int((max(t, SIGNING_EPOCH_UNIX) - SIGNING_EPOCH_UNIX) * TICKS_PER_SECOND)


def load_key(key: bytes | str | Path, what: str = "signing key") -> bytes:
    """A 32-byte key: the bytes themselves, or the path of a file holding 32 raw bytes or
    64 hex digits (surrounding whitespace allowed). The key is never printed."""
    if isinstance(key, (bytes, bytearray)):
        if len(key) != KEY_BYTES:
            raise InputError(f"a MAVLink {what} is {KEY_BYTES} bytes, got {len(key)} bytes")
        return bytes(key)
    try:
        raw = Path(key).read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read {what} file {key}: {exc.strerror}") from None
    if len(raw) == KEY_BYTES:
        return raw
    try:
        decoded = bytes.fromhex(raw.strip().decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        decoded = b""
    if len(decoded) != KEY_BYTES:
        raise InputError(f"{what} file {key}: expected 32 raw bytes or 64 hex digits, found {len(raw)} bytes")
    return decoded


def random_key() -> bytes:
    return os.urandom(KEY_BYTES)


def sign_outgoing(mav, key: bytes, link_id: int) -> None:
    """Make pymavlink sign every frame ``mav`` packs, starting at the signing clock's now."""
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.link_id = link_id
    mav.signing.timestamp = signing_timestamp()


class Verdict(str, Enum):
    """The outcome of checking one frame; the values are the counter names."""

    GOOD = "good"
    UNSIGNED = "unsigned"
    BAD_SIGNATURE = "bad_signature"
    REPLAYED = "replayed"  # not newer than its stream's last verified frame
    STALE = "stale"        # a new stream more than NEW_STREAM_WINDOW behind our own clock


class SignatureChecker:
    """Verify-then-record signature check of whole MAVLink 2 frames, with counts per verdict."""

    def __init__(self, key: bytes) -> None:
        self.key = load_key(key)
        self.streams: dict[tuple[int, int, int], int] = {}  # (link id, system, component) -> last timestamp
        self.counts: Counter = Counter()
        self.newest = 0  # the highest verified timestamp (a receiver's clock never runs behind it)

    def __repr__(self) -> str:  # never show the key
        return f"SignatureChecker(streams={len(self.streams)})"

    def verdict(self, frame: bytes, own_timestamp: int) -> Verdict:
        v = self._verdict(frame, own_timestamp)
        self.counts[v.value] += 1
        return v

    def check(self, frame: bytes, own_timestamp: int) -> bool:
        """True if ``frame`` (one whole MAVLink packet) is signed with the key and fresh."""
        return self.verdict(frame, own_timestamp) is Verdict.GOOD

    def _verdict(self, raw: bytes | bytearray, own_timestamp: int) -> Verdict:
        if len(raw) < 12 + SIGNATURE_LEN or raw[0] != mavlink.PROTOCOL_MARKER_V2 or not raw[2] & SIGNED_FLAG:
            return Verdict.UNSIGNED
        if hashlib.sha256(self.key + bytes(raw[:-6])).digest()[:6] != bytes(raw[-6:]):
            return Verdict.BAD_SIGNATURE
        link_id = raw[-SIGNATURE_LEN]
        stamp = int.from_bytes(raw[-12:-6], "little")
        stream = (link_id, raw[5], raw[6])  # link id, source system, source component
        last = self.streams.get(stream)
        if last is not None and stamp <= last:
            return Verdict.REPLAYED
        if last is None and stamp + NEW_STREAM_WINDOW < own_timestamp:
            return Verdict.STALE
        self.streams[stream] = stamp
        self.newest = max(self.newest, stamp)
        return Verdict.GOOD
