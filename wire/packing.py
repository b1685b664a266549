"""Message fields -> one MAVLink 2 frame, byte for byte as pymavlink packs it, without its
per-frame objects (docs/mavlink.md; the onboard decision's sends, docs/security.md "Latency").

pymavlink's ``msg.pack(mav)`` builds a message object, a header object, a CRC object and a
signing hash object for every frame (~12-20 us a frame here); a companion sends a handful of
frames per decision (the position target, ACTION and RESERVE, its fleet reports). This packs
the same frame from the field values with one precompiled plan per message type: the
payload by the type's own ``struct`` layout, MAVLink 2's trailing-zero truncation, the header,
the CRC with CRC_EXTRA, and when ``mav`` signs, the signature from ``mav``'s signing state,
which it advances exactly as pymavlink does (so frames packed either way interleave on one
link). tests/wire/test_latency_packing.py compares every message type of the dialect with
pymavlink's own pack.
"""
from __future__ import annotations

import hashlib
import struct
from collections.abc import Callable
from functools import cache
from operator import itemgetter
from typing import NamedTuple

from pymavlink.dialects.v20 import common as mavlink

#: the MAVLink 2 header: magic, length, incompat and compat flags, seq, sysid, compid, msgid (low 16 + high 8 bits)
HEADER_V2 = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_SIGN_HEAD = struct.Struct("<BQ")
_mcrf4xx = getattr(mavlink, "mcrf4xx", None)  # fastcrc's CRC-16/MCRF4XX, pymavlink's own when installed


class Plan(NamedTuple):
    msgid: int
    crc_extra: bytes       # the one CRC_EXTRA byte
    payload: Callable      # fields (in the type's constructor order) -> the full payload bytes
    counter: str           # "tx_<type>": the link's counter of frames of this type sent


#: plan() of every class packed so far: a dict read per frame (cheaper than the cache's call)
PLANS: dict[type, Plan] = {}
_sha256 = hashlib.sha256


@cache
def plan(cls) -> Plan:
    """How to pack a pymavlink message class: its fields in wire order, arrays spread (a
    ``char`` array is one bytes value, as pymavlink passes it)."""
    at = {f: i for i, f in enumerate(cls.fieldnames)}
    kind = dict(zip(cls.fieldnames, cls.fieldtypes))
    order = [(at[f], n if n and kind[f] != "char" else 0) for f, n in zip(cls.ordered_fieldnames, cls.array_lengths)]
    pack = cls.unpacker.pack
    if not any(n for _, n in order):
        pick = itemgetter(*[i for i, _ in order])
        if len(order) == 1:
            def payload(fields, pick=pick):
                return pack(pick(fields))
        else:
            def payload(fields, pick=pick):
                return pack(*pick(fields))
    else:
        def payload(fields):
            flat = []
            for i, n in order:
                if n:
                    part = fields[i][:n]  # an array's first n values (one slice, not n indexings) ...
                    if len(part) != n:  # ... or, too short, the IndexError the indexing raised
                        part = [fields[i][j] for j in range(n)]
                    flat.extend(part)
                else:
                    flat.append(fields[i])
            return pack(*flat)
    made = PLANS[cls] = Plan(cls.id, bytes((cls.crc_extra,)), payload, f"tx_{cls.msgname.lower()}")
    return made


def crc16(data: bytes) -> int:
    """MAVLink's X.25 checksum (CRC-16/MCRF4XX) of ``data``."""
    if _mcrf4xx is not None:
        return _mcrf4xx(data, 0xFFFF)
    return mavlink.x25crc(data).crc


def pack_frame(mav, cls, fields) -> bytes:
    """One frame of message class ``cls`` with ``fields`` (its constructor's arguments, in order,
    every one given), from ``mav``'s system, component, sequence number and signing state. The
    caller advances ``mav.seq`` afterwards, as after ``msg.pack(mav)``."""
    p = PLANS.get(cls) or plan(cls)
    body = p.payload(fields)
    n = len(body.rstrip(b"\x00")) or 1  # MAVLink 2 drops trailing zero bytes, keeping at least one
    sg = mav.signing
    if not sg.sign_outgoing:
        frame = HEADER_V2.pack(253, n, 0, 0, mav.seq, mav.srcSystem, mav.srcComponent, p.msgid & 0xFFFF,
                               p.msgid >> 16) + body[:n]
        return frame + _CRC.pack(crc16(frame[1:] + p.crc_extra))
    frame = HEADER_V2.pack(253, n, mavlink.MAVLINK_IFLAG_SIGNED, 0, mav.seq, mav.srcSystem, mav.srcComponent,
                           p.msgid & 0xFFFF, p.msgid >> 16) + body[:n]
    frame += _CRC.pack(crc16(frame[1:] + p.crc_extra))
    frame += _SIGN_HEAD.pack(sg.link_id, sg.timestamp)[:7]
    frame += _sha256(sg.secret_key + frame).digest()[:6]
    sg.timestamp += 1
    return frame
