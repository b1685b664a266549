"""Is what a peer claims on the fleet network physically possible? (docs/security.md)

Signing (wire/signing.py) proves who sent a frame, not that it is true: a key can leak and a
peer can be faulty. So every claim a peer makes is checked against what its drone can do,
signed or not, before it reaches the world model or the task board:

* **positions** stay inside the fence (the grid plus half a cell) and move no faster than the
  scenario's flight speed: at most ``speed * (elapsed + slack)`` metres since the last trusted
  one, i.e. one cell per step (a diagonal takes exactly one step) plus half a step of slack
  for the two clocks (docs/mavlink.md, "Task units from the payload");
* **batteries** never rise in flight (``energy_consumed`` never falls) and drain no faster
  than a few times the scenario's highest power (a faulty pack drains faster; ``drain``);
* **task totals** rise only by units *earned*: one per step the drone was seen at that task's
  cell (dwell time from its trusted positions), plus the slack. A total of the full lengths at
  once, or from far away, is refused.
* **one sender per system id**: a MAVLink sender numbers its frames (``seq`` +1 per frame). A
  frame that continues the stream exactly (+1) is *strict* evidence: if its claim is impossible
  it is a strike. A frame with the stream's last number but other bytes proves two senders (a
  strike). A frame far off the stream (a second sender with its own numbering) is dropped and
  counted, never applied; after ``handover_s`` of silence a new numbering is taken (a restarted
  companion, a long loss).

``strikes`` strikes within ``strike_window_s`` (a rate: chance collisions of a stranger's
numbering stay far below it) quarantine the system id: its claims no longer
reach the world model, which sees it as *out of the mission* -- parked at the base with no
energy, so the policy plans with the drones it still trusts and the shield (own battery and
cell only, onboard/shield.py) is untouched. Its task totals stay at the last trusted values
(units it really earned). The checks still run on its stream meanwhile, so when it has been
quiet of strikes for ``quarantine_s`` it is released with its checked state. Every refusal is
counted by kind in ``stats``.

Times are the companion's simulated seconds (onboard/clock.py), never a peer's stamps: a liar
controls those.
"""
from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass

from mission import Scenario
from mission.geo import cell_of

#: every counter this module writes (the reports and docs/security.md list them)
CHECK_COUNTERS = ("implausible_position", "implausible_move", "battery_rose", "implausible_drain",
                  "implausible_total", "seq_jump", "duplicate", "two_sources", "seq_restart",
                  "strikes", "quarantines", "releases", "quarantined_frames")


#: what a claim check returns besides False (refused): the claim is new, or it repeats the known
#: state (a good frame that tells nothing, so it must not move its stream: see ``commit``)
NEWS, SAME = 2, 1


@dataclass(frozen=True)
class PeerLimits:
    """What a peer's drone can physically do, from the scenario (simulated seconds, metres)."""

    step_s: float
    speed_mps: float         # horizontal flight speed: a diagonal cell in one step
    climb_mps: float         # vertical speed bound (take-off 2.5 m/s, landing slower)
    slack_s: float           # the clocks' slack: half a step
    tolerance_m: float       # position noise
    fence: tuple[float, float, float, float]  # north min, north max, east min, east max
    max_alt_m: float
    drain_hj_per_s: float    # the fastest plausible drain of energy_consumed (hJ per second)
    seq_window: int = 16     # frames a fleet radio may lose in a row and still be one stream
    handover_s: float = 1.5  # a stream silent this long may be taken over by a new numbering
    # a sender that shares our peer's numbering on purpose (each lie the next number) strikes at
    # the stream's rate, several per second; a stranger with its own numbering hits the stream
    # by chance, 2 frames in 256, at most once per datagram: a rate over a short window tells
    # the two apart
    strikes: int = 5
    strike_window_s: float = 2.0
    quarantine_s: float = 10.0

    @classmethod
    def from_scenario(cls, s: Scenario) -> "PeerLimits":
        c, n = s.cell_size_m, s.grid_size - 1
        half = c / 2
        top_power = max(s.p_forward, s.p_hover + s.p_execute, s.p_hover) * s.unit_watts
        return cls(step_s=s.step_seconds, speed_mps=s.speed_mps, climb_mps=max(5.0, s.speed_mps),
                   slack_s=0.5 * s.step_seconds, tolerance_m=2.0,
                   fence=(-half, n * c + half, -n * c - half, half), max_alt_m=max(100.0, 2 * s.altitude_m),
                   drain_hj_per_s=4.0 * top_power / 100.0)


class Track:
    """One system id's state as far as it is trusted, plus its frame numbering and strikes."""

    __slots__ = ("pos", "pos_at", "pos_ms", "cell", "energy", "energy_at", "remaining_pct", "totals", "dwell",
                 "seq", "seq_at", "last_raw", "hint", "strikes", "quarantined", "quiet_since")

    def __init__(self, n_tasks: int) -> None:
        self.pos: tuple[float, float, float] | None = None
        self.pos_at = -math.inf
        self.pos_ms = -1
        self.cell: tuple[int, int] | None = None
        self.energy: int | None = None
        self.energy_at = -math.inf
        self.remaining_pct = -1
        self.totals = [0] * n_tasks        # units of each task this drone has earned and claimed
        self.dwell = [0.0] * n_tasks       # simulated seconds seen at each task's cell
        self.seq: int | None = None
        self.seq_at = -math.inf
        self.last_raw: bytes | bytearray | None = None
        self.hint: int | None = None  # the number of the stream's latest good frame that told nothing new
        self.strikes: deque = deque()
        self.quarantined = False
        self.quiet_since = -math.inf


class PeerCheck:
    """The checks of every peer of one companion (``tracks[sysid]``); results in ``stats``."""

    def __init__(self, s: Scenario, task_xy, lengths, stats: Counter | None = None,
                 limits: PeerLimits | None = None) -> None:
        self.s, self.limits = s, limits or PeerLimits.from_scenario(s)
        self.task_at = {(int(x), int(y)): j for j, (x, y) in enumerate(task_xy)}
        self.lengths = [int(v) for v in lengths]
        self.stats: Counter = Counter() if stats is None else stats
        self.tracks: dict[int, Track] = {}
        self._strict = False  # whether the frame being checked continues its stream exactly
        self._pending = None  # (track, seq, raw, now) of the frame being checked

    def track(self, sysid: int) -> Track:
        t = self.tracks.get(sysid)
        if t is None:
            t = self.tracks[sysid] = Track(len(self.lengths))
        return t

    # ------------------------------------------------------------------ one sender per id
    def frame(self, sysid: int, seq: int, raw, now: float) -> bool:
        """Whether a frame of ``sysid`` numbered ``seq`` may belong to its stream (its claims are
        then checked, and :meth:`commit` makes it the stream's last); a frame of another sender is
        counted and dropped. A frame whose claim is refused never moves the stream, so a liar's
        frames cannot take the numbering over."""
        t = self.track(sysid)
        self._strict = False
        self._pending = (t, seq, raw, now)
        if t.seq is None or now - t.seq_at > self.limits.handover_s:
            return True
        delta = (seq - t.seq) & 0xFF
        if delta == 0:
            if raw == t.last_raw:
                self.stats["duplicate"] += 1  # a radio that delivers twice
            else:
                self.stats["two_sources"] += 1  # one number, two contents: two senders on one id
                self._strike(t, now)
            return False
        if delta > self.limits.seq_window and not (t.hint is not None and
                                                   0 < (seq - t.hint) & 0xFF <= self.limits.seq_window):
            self.stats["seq_jump"] += 1  # another sender's numbering (or worse loss than a stream has)
            return False
        self._strict = delta == 1
        return True

    def repeat(self) -> None:
        """The frame last passed to :meth:`frame` was good but told nothing new (a heartbeat, a
        total already known): it does not move the stream, but the stream's window reaches on
        from it, so a peer repeating many totals between two positions stays one stream."""
        t, seq, _, _ = self._pending
        t.hint = seq

    def commit(self) -> None:
        """The frame last passed to :meth:`frame` told something new and it was true: it is its
        stream's newest. (A repeat or a heartbeat proves nothing: a liar's in-window repeat
        must not take the numbering over.)"""
        t, seq, raw, now = self._pending
        if t.seq is not None and now - t.seq_at > self.limits.handover_s:
            self.stats["seq_restart"] += 1  # a restarted sender, or a stream back after a long loss
        t.seq, t.seq_at, t.last_raw, t.hint = seq, now, raw, None  # the reader's own copy of the frame

    # ------------------------------------------------------------------ claims
    def position(self, sysid: int, north: float, east: float, down: float, ms: int, now: float) -> bool:
        L, t = self.limits, self.track(sysid)
        if not (L.fence[0] <= north <= L.fence[1] and L.fence[2] <= east <= L.fence[3]
                and -L.max_alt_m <= down <= 10.0):  # NaN fails every comparison
            return self._refuse(t, "implausible_position", now)
        if ms < t.pos_ms:
            self.stats["stale_values"] += 1  # older than the last one applied: late, not a lie
            return False
        if t.pos is not None:
            span = max(0.0, now - t.pos_at) + L.slack_s
            dn, de, dd = north - t.pos[0], east - t.pos[1], down - t.pos[2]
            if dn * dn + de * de > (L.speed_mps * span + L.tolerance_m) ** 2 or abs(dd) > L.climb_mps * span + L.tolerance_m:
                return self._refuse(t, "implausible_move", now)
        cell = cell_of(self.s, north, east)  # inside the fence (checked above): never NaN
        j = self.task_at.get(cell)
        if j is not None and cell == t.cell:
            t.dwell[j] += max(0.0, now - t.pos_at)  # seen at this task's cell at both ends
        t.pos, t.pos_at, t.pos_ms, t.cell = (north, east, down), now, int(ms), cell
        return True

    def battery(self, sysid: int, energy_hj: int, remaining_pct: int, now: float):
        L, t = self.limits, self.track(sysid)
        if energy_hj == t.energy:
            return SAME
        if t.energy is not None:
            budget = L.drain_hj_per_s * (max(0.0, now - t.energy_at) + L.slack_s) + 1.0
            if energy_hj < t.energy:
                # a reordered report may fall a little; more than half a step's drain is a battery that rose
                return self._refuse(t, "battery_rose", now, gross=t.energy - energy_hj > L.drain_hj_per_s * L.slack_s + 1)
            if energy_hj - t.energy > budget:
                return self._refuse(t, "implausible_drain", now)
        t.energy, t.energy_at, t.remaining_pct = int(energy_hj), now, int(remaining_pct)
        return NEWS

    def total(self, sysid: int, task: int, value: int, now: float):
        """A running total of units of ``task``: NEWS if it rose by units earned, SAME if it rose not."""
        t = self.track(sysid)
        if value <= t.totals[task]:
            return SAME  # a repeat (or a restarted peer counting again): nothing new, nothing wrong
        earned = int(t.dwell[task] / self.limits.step_s + 0.5)
        if value > earned:
            return self._refuse(t, "implausible_total", now, gross=value > earned + 1)
        t.totals[task] = int(value)
        return NEWS

    # ------------------------------------------------------------------ quarantine
    def trusted(self, sysid: int, now: float) -> bool:
        """Whether ``sysid``'s claims may reach the world model now (releasing a quiet one)."""
        t = self.tracks.get(sysid)
        if t is None or not t.quarantined:
            return True
        if now - t.quiet_since >= self.limits.quarantine_s:
            t.quarantined = False
            t.strikes.clear()
            self.stats["releases"] += 1
            return True
        self.stats["quarantined_frames"] += 1
        return False

    def quarantined(self) -> list[int]:
        return sorted(k for k, t in self.tracks.items() if t.quarantined)

    def _refuse(self, t: Track, kind: str, now: float, gross: bool = True) -> bool:
        self.stats[kind] += 1
        if self._strict and gross:
            self._strike(t, now)
        return False

    def _strike(self, t: Track, now: float) -> None:
        L = self.limits
        if t.strikes and t.strikes[-1] == now:
            return  # one datagram of a stranger's numbers sweeping past ours: one piece of evidence
        self.stats["strikes"] += 1
        t.strikes.append(now)
        while t.strikes and now - t.strikes[0] > L.strike_window_s:
            t.strikes.popleft()
        if t.quarantined:
            t.quiet_since = now
        elif len(t.strikes) >= L.strikes:
            t.quarantined, t.quiet_since = True, now
            self.stats["quarantines"] += 1
