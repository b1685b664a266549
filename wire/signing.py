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
import stat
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
_sha256 = hashlib.sha256


def signing_timestamp(unix_s: float | None = None) -> int:
    """The signing clock: 10 us ticks since 2015-01-01 (wall clock), never negative
    (a clock set before 2015 gives 0, which pymavlink could not pack as unsigned)."""
    t = time.time() if unix_s is None else unix_s
    return int((max(t, SIGNING_EPOCH_UNIX) - SIGNING_EPOCH_UNIX) * TICKS_PER_SECOND)


def load_key(key: bytes | str | Path, what: str = "signing key", flag: str | None = None) -> bytes:
    """A 32-byte key: the bytes themselves, or the path of a file holding 32 raw bytes or
    64 hex digits (surrounding whitespace allowed). As ssh does with its private keys, a file
    that its group or others may read or write is refused (``chmod 600`` it; ``modn keygen``
    writes it so). Every refusal is one line naming the file (and ``flag``, if given); the key
    itself is never printed."""
    where = f"{flag}: " if flag else ""
    if isinstance(key, (bytes, bytearray)):
        if len(key) != KEY_BYTES:
            raise InputError(f"{where}a MAVLink {what} is {KEY_BYTES} bytes, got {len(key)} bytes")
        return bytes(key)
    raw = _read_private(Path(key), what, where)
    if len(raw) == KEY_BYTES:
        return raw
    try:
        decoded = bytes.fromhex(raw.strip().decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        decoded = b""
    if len(decoded) != KEY_BYTES:
        raise InputError(f"{where}{what} file {key}: expected 32 raw bytes or 64 hex digits, found {len(raw)} bytes")
    return decoded


def _read_private(path: Path, what: str, where: str) -> bytes:
    """The bytes of a key file only its owner may use (read through one descriptor, so the mode
    checked is the mode of the file read)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError as exc:
        raise InputError(f"{where}cannot read {what} file {path}: {exc.strerror}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise InputError(f"{where}{what} file {path}: not a regular file")
        if st.st_mode & 0o077:
            raise InputError(f"{where}{what} file {path} is open to group or others (mode {st.st_mode & 0o777:o}): "
                             f"chmod 600 {path}, as ssh asks of its keys")
        try:
            return os.read(fd, 4096)
        except OSError as exc:
            raise InputError(f"{where}cannot read {what} file {path}: {exc.strerror}") from None
    finally:
        os.close(fd)


def write_key(path: str | Path, key: bytes) -> None:
    """Write a new key file readable by its owner only (mode 0600 from its creation: never an
    instant readable by others); an existing file is never overwritten."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise InputError(f"--out {path}: exists; a key is never overwritten (remove it first)") from None
    except OSError as exc:
        raise InputError(f"--out {path}: cannot create it: {exc.strerror}") from None
    with os.fdopen(fd, "wb") as f:
        f.write(load_key(key))
        os.fchmod(f.fileno(), 0o600)  # whatever the umask


def carries_key(raw) -> bool:
    """Whether a whole frame is SETUP_SIGNING (message 256), which holds a secret key in clear:
    tlog writers leave it out, so a key never lands in a log."""
    # MAVLink 1 cannot carry a message id above 255
    return len(raw) > 9 and raw[0] == mavlink.PROTOCOL_MARKER_V2 and \
        (raw[7] | raw[8] << 8 | raw[9] << 16) == mavlink.MAVLINK_MSG_ID_SETUP_SIGNING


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
        self.counts[v._value_] += 1  # the member's value, without the ``value`` property's Python call
        return v

    def check(self, frame: bytes, own_timestamp: int) -> bool:
        """True if ``frame`` (one whole MAVLink packet) is signed with the key and fresh."""
        return self.verdict(frame, own_timestamp) is Verdict.GOOD

    def _verdict(self, raw: bytes | bytearray, own_timestamp: int) -> Verdict:
        if len(raw) < 12 + SIGNATURE_LEN or raw[0] != mavlink.PROTOCOL_MARKER_V2 or not raw[2] & SIGNED_FLAG:
            return Verdict.UNSIGNED
        # one hash of key + frame up to the signature, compared with its 6 bytes (a bytearray's
        # slice compares with bytes by content)
        if _sha256(self.key + raw[:-6]).digest()[:6] != raw[-6:]:
            return Verdict.BAD_SIGNATURE
        stamp = int.from_bytes(raw[-12:-6], "little")
        stream = (raw[-SIGNATURE_LEN], raw[5], raw[6])  # link id, source system, source component
        last = self.streams.get(stream)
        if last is not None and stamp <= last:
            return Verdict.REPLAYED
        if last is None and stamp + NEW_STREAM_WINDOW < own_timestamp:
            return Verdict.STALE
        self.streams[stream] = stamp
        if stamp > self.newest:  # noqa: PLR1730 - max() without the call
            self.newest = stamp
        return Verdict.GOOD
