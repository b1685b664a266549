"""Attacks on the fleet network, flown on the manual clock (docs/security.md, "Attacks tried").

A competent policy that reads its peers (:class:`GreedyRuntime`: who is nearest to a task does
it, a drone without energy does nothing), the fleet and its companions on their own vehicle
links plus the fleet network (ground/simflight.py, ``links="vehicle"``), and an attacker that is
one more station on the fleet radio: it hears everything the hub forwards and sends what it
likes (:class:`Attacker`, driven once per simulated step by ``flight.hooks``).
"""
from __future__ import annotations

import random
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from ground.harness import mission_epoch
from ground.simflight import HUB_ADDRESS, SimFlight
from mission import Action, Scenario, sample_missions
from mission.encoder import segments
from mission.grid import step_towards
from onboard.loop import AgentConfig

ATTACKER_ADDRESS = ("10.66.0.1", 6666)


class GreedyRuntime:
    """A runtime (``q(obs)``) that flies a plain rule from the decoded observation: each open
    task belongs to the drone nearest to it that has energy (Chebyshev steps, lower index on a
    tie); a drone executes on an open task's cell, flies to its nearest own task, else to the
    nearest open one. So what it hears of its peers' cells, batteries and tasks decides."""

    def __init__(self, s: Scenario, drone: int) -> None:
        self.scenario, self.drone = s, drone
        self.cols = {spec.name: cols for spec, cols in segments(s)}

    def q(self, obs) -> np.ndarray:
        s, n = self.scenario, self.scenario.grid_size - 1
        obs = np.asarray(obs, float).reshape(-1)
        tasks = np.rint(obs[self.cols["task_cells"]] * n).astype(np.int64).reshape(-1, 2)
        drones = np.rint(obs[self.cols["drone_cells"]] * n).astype(np.int64).reshape(-1, 2)
        remaining = np.rint(obs[self.cols["remaining"]] * s.max_task_length).astype(np.int64)
        battery = obs[self.cols["battery"]] * s.battery
        q = np.zeros(10)
        q[self._action(tasks, drones, remaining, battery)] = 1.0
        return q

    def _action(self, tasks, drones, remaining, battery) -> int:
        me = drones[self.drone]
        open_ = np.nonzero(remaining > 0)[0]
        if len(open_) == 0:
            return int(Action.HOVER)  # the loop flies home once the board shows every task done
        if any(np.all(tasks[j] == me) for j in open_):
            return int(Action.EXECUTE)
        target = self._assigned(tasks[open_], drones, battery)
        if target is None:
            return int(Action.HOVER)
        return int(step_towards(me[None], target[None])[0])

    def _assigned(self, tasks, drones, battery):
        """Greedy matching, nearest pairs first: each drone with energy takes at most one open
        task, each task at most one drone (ties by task, then drone index)."""
        dist = np.abs(tasks[:, None, :] - drones[None, :, :]).max(axis=-1)  # (open, K)
        free_task, free_drone = np.ones(len(tasks), bool), battery > 0
        for flat in np.argsort(dist, axis=None, kind="stable"):
            j, k = divmod(int(flat), dist.shape[1])
            if free_task[j] and free_drone[k]:
                if k == self.drone:
                    return tasks[j]
                free_task[j], free_drone[k] = False, False
        return None


class Attacker:
    """A station on the fleet radio. ``plan(attacker, flight, now)`` returns the frames to send
    now (bytes, whole MAVLink frames); what the hub forwards to it is kept in ``heard``."""

    def __init__(self, flight: SimFlight, plan, every_s: float = 0.5, start_s: float | None = None) -> None:
        self.flight, self.plan, self.every_s = flight, plan, every_s
        self.sock = flight.net.endpoint(ATTACKER_ADDRESS)
        self.start_s = flight.fleet_start if start_s is None else start_s
        self.heard: list[tuple[float, bytes]] = []
        self.sent_frames = 0
        self._next = self.start_s
        self.sock.sendto(b"\x00", HUB_ADDRESS)  # one datagram makes the hub forward everything to us too
        flight.hooks.append(self)

    def __call__(self, flight: SimFlight) -> None:
        now = flight.now()
        while True:
            try:
                data, _ = self.sock.recvfrom(65535)
            except BlockingIOError:
                break
            self.heard.append((now, data))
        if now < self._next:
            return
        self._next = now + self.every_s
        for datagram in self.plan(self, flight, now):
            self.sock.sendto(datagram, HUB_ADDRESS)
            self.sent_frames += 1


def fly(s: Scenario, *, seed: int = 0, key: bytes | None = None, attack=None, log_dir: Path | None = None,
        max_steps: int = 40, sim_s: float = 260.0, every_s: float = 0.5, **kw):
    """One mission of :class:`GreedyRuntime` companions; ``attack(flight) -> Attacker`` joins the
    fleet radio. Returns (summaries, truth, records, flight, attacker)."""
    missions = sample_missions(s, 1, seed)
    if log_dir is not None:
        Path(log_dir).mkdir(parents=True, exist_ok=True)
    config = AgentConfig(start_at=mission_epoch(s), max_steps=max_steps)
    flight = SimFlight([GreedyRuntime(s, k) for k in range(s.n_drones)], log_dir=log_dir, config=config,
                       missions=missions, seed=seed, signing_key=key, links="vehicle", **kw)
    flight.fleet_start = mission_epoch(s)
    attacker = attack(flight) if attack is not None else None
    summaries, truth, records = flight.run(sim_s=sim_s, settle_s=10.0)
    return summaries, truth, records, flight, attacker


def decisions(records) -> list[list[tuple[int, int]]]:
    """(step, executed action) of every decision of every drone: what an attack must not change."""
    return [[(r["step"], r["executed"]) for r in recs if "step" in r] for recs in records]


def refused(flight: SimFlight) -> dict:
    """Every companion's fleet-link counters summed (frames refused by kind, quarantines...)."""
    total: dict = {}
    for fl in flight.fleet_links:
        for k, v in fl.stats.items():
            total[k] = total.get(k, 0) + v
    return total


# ---------------------------------------------------------------------- the attacks
def forger(sysid: int, key: bytes | None = None, seq0: int = 0, link_id: int = 0):
    """A MAVLink sender posing as drone ``sysid - 1``'s companion (component 191), as a 20-line
    pymavlink script does; signs with ``key`` when it has one (a leaked key)."""
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=191)
    mav.seq = seq0
    if key is not None:
        from wire.signing import sign_outgoing

        sign_outgoing(mav, key, link_id)
    return mav


def packed(mav, msgs) -> list[bytes]:
    out = []
    for m in msgs:
        out.append(m.pack(mav))
        mav.seq = (mav.seq + 1) % 256
    return out


def forged_totals(sysid: int = 2, key: bytes | None = None):
    """The issue's script: NAMED_VALUE_INT D0..D{n-1} = every task's full length, as drone 1."""
    mav = forger(sysid, key)

    def plan(att, flight, now):
        lengths = flight.missions.lengths[0]
        return packed(mav, [mav.named_value_int_encode(int(now * 1000), f"D{j}".encode(), int(u))
                            for j, u in enumerate(lengths)])
    return plan


def forged_positions(sysid: int = 2, key: bytes | None = None):
    """Drone 1 claimed at every task's cell in turn (and once far outside the grid)."""
    from mission.geo import cell_to_ned

    mav = forger(sysid, key, seq0=77)

    def plan(att, flight, now):
        s, task_xy = flight.fleet.scenario, flight.missions.task_xy[0]
        x, y = task_xy[int(now) % len(task_xy)]
        north, east = cell_to_ned(s, x, y)
        return packed(mav, [mav.local_position_ned_encode(int(now * 1000), float(north), float(east),
                                                          -s.altitude_m, 0, 0, 0),
                            mav.local_position_ned_encode(int(now * 1000), 5000.0, 5000.0, -s.altitude_m, 0, 0, 0)])
    return plan


def forged_batteries(sysid: int = 2, key: bytes | None = None):
    """Drone 1's battery claimed full again (energy used 0) and then empty."""
    mav = forger(sysid, key, seq0=140)

    def plan(att, flight, now):
        s = flight.fleet.scenario
        empty = int(s.battery * s.joules_per_unit / 100)
        return packed(mav, [mav.battery_status_encode(0, 0, 1, 32767, [65535] * 10, -1, -1, 0, 100),
                            mav.battery_status_encode(0, 0, 1, 32767, [65535] * 10, -1, -1, empty, 0)])
    return plan


def replay_of(capture: list[tuple[float, bytes]], t0: float):
    """Every datagram of an earlier flight's fleet network, sent again at its old offset."""
    queue = sorted(capture, key=lambda c: c[0])

    def plan(att, flight, now):
        out = []
        while queue and queue[0][0] - t0 <= now:
            out.append(queue.pop(0)[1])
        return out
    return plan


def flood(per_second: int = 10_000, sysid: int = 2, seed: int = 0):
    """Junk at ``per_second`` frames: random bytes, and frames well formed as drone 1's with
    random numbers, random values, packed 30 to a datagram."""
    rng = random.Random(seed)
    mav = forger(sysid)

    def plan(att, flight, now):
        frames = []
        for i in range(int(per_second * att.every_s)):
            if i % 2:
                frames.append(rng.randbytes(rng.randint(8, 60)))
                continue
            mav.seq = rng.randrange(256)
            kind = rng.randrange(3)
            if kind == 0:
                m = mav.named_value_int_encode(rng.randrange(1 << 32), f"D{rng.randrange(30)}".encode(), rng.randrange(-5, 50))
            elif kind == 1:
                m = mav.local_position_ned_encode(rng.randrange(1 << 32), rng.uniform(-300, 300), rng.uniform(-300, 300),
                                                  rng.uniform(-50, 5), 0, 0, 0)
            else:
                m = mav.battery_status_encode(0, 0, 1, 32767, [65535] * 10, -1, -1, rng.randrange(-1, 1 << 20), 50)
            frames.append(m.pack(mav))
        return [b"".join(frames[i:i + 30]) for i in range(0, len(frames), 30)]
    return plan


def relabelled(as_sysid: int = 2, of_sysid: int = 3):
    """A companion that speaks for a drone id not its own: every frame drone ``of_sysid - 1``'s
    companion sends, heard on the radio and sent again as ``as_sysid`` with its own numbering."""
    from wire.framing import split_frames

    mav = forger(as_sysid, seq0=200)
    decoder = mavlink.MAVLink(None)

    def plan(att, flight, now):
        out = []
        for _, data in att.heard[plan.seen:]:
            for raw in split_frames(data):
                if raw[5] != of_sysid or raw[6] != 191:
                    continue
                try:
                    msg = decoder.decode(bytearray(raw))
                except Exception:
                    continue
                out.extend(packed(mav, [msg]))
        plan.seen = len(att.heard)
        return out
    plan.seen = 0
    return plan


# ---------------------------------------------------------------------- the table of docs/security.md
SHOWN = ("unsigned", "bad_signature", "replayed", "stale", "seq_jump", "duplicate", "two_sources", "implausible_total",
         "implausible_move", "implausible_position", "battery_rose", "implausible_drain", "invalid_values",
         "garbage_bytes", "strikes", "quarantines")


def table(s: Scenario, key: bytes, max_steps: int = 40, flood_s: float = 20.0) -> list[str]:
    """Every attack with and without a key: the mission's outcome, whether any decision changed,
    and the frames refused by kind (summed over the companions)."""
    import tempfile

    rows = ["| attack | key | tasks done | all home | decisions changed | frames sent | refused (summed over companions) |",
            "|---|---|---|---|---|---|---|"]
    for signed in (False, True):
        k = key if signed else None
        tmp = Path(tempfile.mkdtemp(prefix="attacks-"))
        listen = lambda f: Attacker(f, lambda att, flight, now: [], start_s=0.0)  # noqa: E731
        _, truth, records, _, rec = fly(s, key=k, log_dir=tmp / "clean", max_steps=max_steps, attack=listen)
        base, capture = decisions(records), rec.heard
        plans = {"forged totals (D0..Dn = full lengths)": lambda f: Attacker(f, forged_totals()),
                 "forged totals, leaked key": lambda f: Attacker(f, forged_totals(key=k)),
                 "forged positions": lambda f: Attacker(f, forged_positions()),
                 "forged batteries": lambda f: Attacker(f, forged_batteries()),
                 "another drone's id (3 as 2)": lambda f: Attacker(f, relabelled()),
                 "replay of a real flight": lambda f: Attacker(f, replay_of(capture, 0.0), every_s=0.05, start_s=0.0),
                 f"flood 10 000 frames/s for {flood_s:g} s": lambda f: Attacker(
                     f, _until(flood(), f.fleet_start + flood_s))}
        for name, attack in plans.items():
            if name.endswith("leaked key") and not signed:
                continue
            _, truth, records, flight, att = fly(s, key=k, log_dir=tmp / str(len(rows)), max_steps=max_steps,
                                                 attack=attack)
            counts = refused(flight)
            shown = ", ".join(f"{c} {counts[c]}" for c in SHOWN if counts.get(c))
            rows.append(f"| {name} | {'yes' if signed else 'no'} | {truth['tasks_done']}/{len(truth['tasks'])} | "
                        f"{truth['all_home']} | {decisions(records) != base} | {att.sent_frames} datagrams | {shown} |")
    return rows


def _until(plan, until_s: float):
    def bounded(att, flight, now):
        return plan(att, flight, now) if now < until_s else []
    return bounded


if __name__ == "__main__":  # PYTHONPATH=. .venv/bin/python tests/support/attacks.py paper-fixed [max_steps]
    import hashlib
    import sys

    from mission import presets

    scenario = presets.get(sys.argv[1] if len(sys.argv) > 1 else "paper-fixed")
    print("\n".join(table(scenario, hashlib.sha256(b"the fleet's key").digest(),
                          max_steps=int(sys.argv[2]) if len(sys.argv) > 2 else 40)))
