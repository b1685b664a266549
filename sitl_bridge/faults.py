"""Fault injection on each vehicle's radio link, from a one-line spec.

Grammar (times in simulated seconds, percentages 0..100)::

    SPEC   := CLAUSE (';' CLAUSE)*
    CLAUSE := [WHO ':'] KEY=VALUE (',' KEY=VALUE)*
    WHO    := all | ID | ID-ID | WHO+WHO          (system ids; default all)

    drop=PCT        lose PCT % of packets
    delay=S         deliver every packet S seconds late
    dup=PCT         deliver PCT % of packets twice
    reorder=PCT     hold PCT % of packets back by reorder_s (later ones overtake them)
    reorder_s=S     how long a reordered packet is held (default 0.3)
    blackout=A-B    nothing passes between A and B (several: A-B/C-D)
    dir=up|down|both  which direction the link faults above apply to (default both)
    mute=T          from T on the vehicle stops answering: it sends nothing and ignores
                    everything, while it keeps flying (its link failsafe will notice)
    drain=F         the battery drains F times faster than the model says

Example: ``--faults "drop=5;2:blackout=30-40;3:mute=60,drain=1.5"``.
Later clauses override earlier ones key by key for the vehicles they name.
"""
from __future__ import annotations

import random
from dataclasses import dataclass, field, replace

from mission.errors import InputError
from wire.ids import LinkDirection

KEYS = {"drop", "delay", "dup", "reorder", "reorder_s", "blackout", "dir", "mute", "drain"}


@dataclass(frozen=True)
class LinkFaultSpec:
    drop: float = 0.0
    delay: float = 0.0
    dup: float = 0.0
    reorder: float = 0.0
    reorder_s: float = 0.3
    blackout: tuple[tuple[float, float], ...] = ()
    dir: str = "both"
    mute: float | None = None
    drain: float = 1.0

    @property
    def touches_packets(self) -> bool:
        return bool(self.drop or self.delay or self.dup or self.reorder or self.blackout)


def _number(key: str, text: str, low: float, high: float | None = None) -> float:
    try:
        v = float(text)
    except ValueError:
        raise InputError(f"fault {key}={text!r}: not a number") from None
    if not (v >= low and (high is None or v <= high)):
        raise InputError(f"fault {key}={text!r}: must be in [{low}, {high if high is not None else 'inf'}]")
    return v


def _windows(text: str) -> tuple[tuple[float, float], ...]:
    out = []
    for part in text.split("/"):
        a, sep, b = part.partition("-")
        if not sep:
            raise InputError(f"fault blackout={text!r}: each window must look like START-END")
        lo, hi = _number("blackout", a, 0), _number("blackout", b, 0)
        if hi <= lo:
            raise InputError(f"fault blackout={text!r}: a window must end after it starts")
        out.append((lo, hi))
    return tuple(out)


def _who(text: str, n_vehicles: int) -> set[int]:
    if text.strip() in ("", "all", "*"):
        return set(range(1, n_vehicles + 1))
    ids: set[int] = set()
    for part in text.split("+"):
        a, sep, b = part.partition("-")
        try:
            lo, hi = int(a), int(b) if sep else int(a)
        except ValueError:
            raise InputError(f"faults: {text!r} is not a system id, a range A-B or 'all'") from None
        if not 1 <= lo <= hi <= n_vehicles:
            raise InputError(f"faults: system ids {text!r} outside 1..{n_vehicles}")
        ids.update(range(lo, hi + 1))
    return ids


def parse_faults(spec: str | None, n_vehicles: int) -> dict[int, LinkFaultSpec]:
    """System id -> its link's faults (every vehicle gets an entry)."""
    out = {i: LinkFaultSpec() for i in range(1, n_vehicles + 1)}
    if not spec or not spec.strip():
        return out
    for clause in filter(None, (c.strip() for c in spec.split(";"))):
        who, sep, body = clause.rpartition(":")
        ids = _who(who if sep else "all", n_vehicles)
        changes: dict = {}
        for kv in filter(None, (x.strip() for x in body.split(","))):
            key, eq, val = kv.partition("=")
            key = key.strip()
            if not eq or key not in KEYS:
                raise InputError(f"faults: {kv!r} is not KEY=VALUE with KEY one of {', '.join(sorted(KEYS))}")
            if key in ("drop", "dup", "reorder"):
                changes[key] = _number(key, val, 0, 100)
            elif key in ("delay", "reorder_s", "mute"):
                changes[key] = _number(key, val, 0)
            elif key == "drain":
                changes[key] = _number(key, val, 0)
                if changes[key] <= 0:
                    raise InputError(f"fault drain={val!r}: must be > 0")
            elif key == "blackout":
                changes[key] = _windows(val)
            elif key == "dir":
                if val not in (LinkDirection.UP, LinkDirection.DOWN, "both"):
                    raise InputError(f"fault dir={val!r}: must be up, down or both")
                changes[key] = val
        for i in ids:
            out[i] = replace(out[i], **changes)
    return out


@dataclass
class LinkStats:
    passed: int = 0
    dropped: int = 0
    blacked_out: int = 0
    duplicated: int = 0
    reordered: int = 0
    muted: int = 0

    def to_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass
class Link:
    """One vehicle's radio link: decides when (if ever) each packet arrives."""

    spec: LinkFaultSpec
    rng: random.Random
    up: LinkStats = field(default_factory=LinkStats)
    down: LinkStats = field(default_factory=LinkStats)

    def muted(self, now: float) -> bool:
        return self.spec.mute is not None and now >= self.spec.mute

    def schedule(self, now: float, direction: LinkDirection | str) -> list[float]:
        """Delivery times of one packet sent at ``now`` (UP = to the vehicle); [] = lost."""
        direction = LinkDirection(direction)
        stats = self.up if direction is LinkDirection.UP else self.down
        if self.muted(now):
            stats.muted += 1
            return []
        sp = self.spec
        if sp.dir not in (direction, "both") or not sp.touches_packets:
            stats.passed += 1
            return [now]
        if any(a <= now < b for a, b in sp.blackout):
            stats.blacked_out += 1
            return []
        if sp.drop and self.rng.random() * 100 < sp.drop:
            stats.dropped += 1
            return []
        t = now + sp.delay
        if sp.reorder and self.rng.random() * 100 < sp.reorder:
            stats.reordered += 1
            t += sp.reorder_s
        stats.passed += 1
        if sp.dup and self.rng.random() * 100 < sp.dup:
            stats.duplicated += 1
            return [t, t]
        return [t]
