"""Hostile MAVLink into the companion's link (docs/reliability.md, "Refused input"): 100 000
frames, mutated, truncated, random or CRC-valid with hostile field values, from the own
vehicle, other vehicles, companions and strangers. Each is accepted as a true value or
counted and dropped; nothing raises, no impossible value reaches the telemetry, and the
link's memory stays bounded."""
from __future__ import annotations

import math
import random
import struct

from hypothesis import given, settings, strategies as st
from pymavlink.dialects.v20 import common as M

from onboard.clock import SimClock
from onboard.link import Link

KINDS = [M.MAVLink_heartbeat_message, M.MAVLink_local_position_ned_message, M.MAVLink_battery_status_message,
         M.MAVLink_system_time_message, M.MAVLink_named_value_int_message, M.MAVLink_command_ack_message,
         M.MAVLink_extended_sys_state_message, M.MAVLink_ping_message, M.MAVLink_statustext_message]
FLOATS = [math.nan, math.inf, -math.inf, 1e38, -1e38, 0.0, -0.0, 1e-45, 3.5, -12.0, 1e5, 99999.0]
_INT_RANGES = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-2**15, 2**15 - 1), "uint16_t": (0, 2**16 - 1),
               "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1), "int64_t": (-2**63, 2**63 - 1),
               "uint64_t": (0, 2**64 - 1)}


def _value(rng: random.Random, kind: str, length: int):
    if kind == "char":
        return bytes(rng.getrandbits(8) for _ in range(rng.randint(0, length or 1)))
    if kind in ("float", "double"):
        one = lambda: rng.choice(FLOATS) if rng.random() < 0.5 else rng.uniform(-1e6, 1e6)  # noqa: E731
    else:
        lo, hi = _INT_RANGES[kind]
        one = lambda: rng.choice([lo, hi, 0, 1, -1 if lo < 0 else 2, rng.randint(lo, hi)])  # noqa: E731
    return [one() for _ in range(length)] if length else one()


def hostile_message(rng: random.Random):
    cls = rng.choice(KINDS)
    args = []
    for name, kind, length in zip(cls.fieldnames, cls.fieldtypes, cls.array_lengths if hasattr(cls, "array_lengths")
                                  else [0] * len(cls.fieldnames)):
        args.append(_value(rng, kind, length))
    return cls(*args)


def hostile_frames(rng: random.Random, n: int, pool_size: int = 5000):
    """``n`` frames: drawn from a pool of CRC-valid hostile frames (packing is the slow part),
    each then kept, bit-flipped, truncated, or replaced by noise."""
    senders = {(s, c): M.MAVLink(None, s, c) for s in (1, 2, 3, 255, 0) for c in (1, 191, 190, 0)}
    keys = list(senders)
    pool = []
    for _ in range(pool_size):
        mav = senders[rng.choice(keys)]
        try:
            pool.append(bytes(hostile_message(rng).pack(mav)))
        except (struct.error, OverflowError, ValueError, TypeError):
            pool.append(b"\xfd" + bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 40))))
    for _ in range(n):
        frame = bytearray(rng.choice(pool))
        how = rng.random()
        if how < 0.25:
            frame[rng.randrange(len(frame))] ^= 1 << rng.randrange(8)  # one flipped bit: CRC fails
        elif how < 0.35:
            frame = frame[: rng.randrange(len(frame))]  # truncated
        elif how < 0.45:
            frame = bytearray(rng.randbytes(rng.randint(1, 80)))  # noise
        yield bytes(frame)


def _check_telemetry(link: Link) -> None:
    for v in link.vehicles.values():
        for c in (v.north, v.east, v.down):
            assert math.isnan(c) or (math.isfinite(c) and abs(c) < 1e5)  # NaN = never heard
        assert v.battery_at is None or v.energy_consumed_hj >= 0
    assert len(link.acks) <= 64
    assert all(0 <= c < 2**31 for c in link.tasks.cells.values())


def test_a_hundred_thousand_hostile_frames_are_accepted_true_or_counted_and_dropped():
    rng = random.Random(14)
    link = Link(0, 3, "udpin:127.0.0.1:0", clock=SimClock(1.0))
    try:
        accepted, fed = 0, 0
        batch = []
        for frame in hostile_frames(rng, 100_000):
            batch.append(frame)
            if len(batch) == rng.randint(1, 8):  # several frames per datagram, like the fleet's
                accepted += link.feed(b"".join(batch), ("127.0.0.1", 9))
                fed += len(batch)
                batch = []
        if batch:
            accepted += link.feed(b"".join(batch), ("127.0.0.1", 9))
            fed += len(batch)
        assert fed == 100_000
        _check_telemetry(link)
        rx = sum(v for k, v in link.stats.items() if k.startswith("rx_"))
        assert rx == accepted > 0  # every accepted frame is counted by its type
        dropped = sum(v for k, v in link.stats.items() if not k.startswith(("rx_", "tx_")))
        assert dropped > 10_000  # and the rest by their reason
    finally:
        link.close()


@settings(max_examples=300, deadline=None, derandomize=True)
@given(st.binary(max_size=2048))
def test_any_datagram_is_parsed_or_counted(data):
    link = Link(0, 2, "udpin:127.0.0.1:0", clock=SimClock(1.0))
    try:
        link.feed(data, ("127.0.0.1", 9))
        _check_telemetry(link)
    finally:
        link.close()
