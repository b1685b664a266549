"""Telemetry logs (.tlog), the MAVLink world's flight log, read by MAVProxy, MAVExplorer,
Mission Planner, QGroundControl and pymavlink's ``mavlogdump.py`` (docs/mavlink.md, "tlogs").

The format is pymavlink's: each MAVLink frame, exactly as sent or received, after an 8-byte
big-endian timestamp in microseconds since the Unix epoch. Nothing else: no header, no index.
"""
from __future__ import annotations

import struct
import time
from pathlib import Path
from typing import Iterator, NamedTuple

from mission.errors import InputError

from .framing import MAGIC_V1, MAGIC_V2, frame_length

_STAMP = struct.Struct(">Q")


class TlogWriter:
    """Appends frames to one .tlog. ``flush_every`` frames (and at close) reach the disk, so a
    companion that loses power keeps all but the last few frames."""

    def __init__(self, path, flush_every: int = 64, offset_s: float | None = None) -> None:
        """``offset_s``: Unix seconds that ``write``'s ``t`` counts from (a companion stamps frames with
        its simulated clock, which runs from the fleet's start); None: ``t`` is Unix seconds itself."""
        self.path = Path(path)
        self.offset_s = offset_s
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._f = open(self.path, "ab")
        except OSError as exc:
            raise InputError(f"cannot write tlog {path}: {exc.strerror}") from None
        self.flush_every, self._n, self.frames = flush_every, 0, 0

    def write(self, frame: bytes, t: float | None = None) -> None:
        if t is None:
            unix_s = time.time()
        else:
            unix_s = t + (self.offset_s or 0.0)
        usec = int(round(unix_s * 1e6))
        self._f.write(_STAMP.pack(max(usec, 0)) + frame)  # one buffered write per frame
        self.frames += 1
        self._n += 1
        if self._n >= self.flush_every:
            self._f.flush()
            self._n = 0

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()


class TlogRecord(NamedTuple):
    usec: int
    frame: bytes


def read_tlog(path) -> tuple[list[TlogRecord], str | None]:
    """Every whole record of a .tlog, and why reading stopped early (None: it did not).
    A file cut mid-frame (a crash, a full disk) gives its complete records and a note; a file
    that is not a tlog at all is an InputError."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read tlog {path}: {exc.strerror}") from None
    out: list[TlogRecord] = []
    i, n = 0, len(data)
    while i < n:
        if n - i < 9:
            if not out:
                raise InputError(f"{path} is not a tlog ({n} bytes, not one timestamped frame)")
            return out, f"cut after {len(out)} frames ({n - i} stray bytes at the end)"
        if data[i + 8] not in (MAGIC_V1, MAGIC_V2):
            if not out:
                raise InputError(f"{path} is not a tlog (no MAVLink frame after the first 8-byte timestamp)")
            return out, f"unreadable from byte {i} on, after {len(out)} frames"
        flen = frame_length(data, i + 8)
        if flen is None or i + 8 + flen > n:
            if not out:
                raise InputError(f"{path} is not a tlog (its first frame is cut short)")
            return out, f"cut mid-frame after {len(out)} frames"
        out.append(TlogRecord(_STAMP.unpack_from(data, i)[0], data[i + 8:i + 8 + flen]))
        i += 8 + flen
    return out, None


def iter_tlog(path) -> Iterator[TlogRecord]:
    records, _ = read_tlog(path)
    yield from records
