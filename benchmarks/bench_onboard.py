"""Onboard decision latency: telemetry in -> command out, over a real loopback UDP socket.

Two link layouts side by side (docs/onboard.md, "Links"):
* radio: the companion hears every vehicle on one network (``--connect``): the datagram at a
  step boundary holds every vehicle's telemetry and the task board;
* autopilot+fleet: the companion hears its own vehicle (``--autopilot``: heartbeat,
  SYSTEM_TIME, LOCAL_POSITION_NED, BATTERY_STATUS) and its peers over the fleet network
  (``--fleet``). The peers' relayed positions, batteries and task totals arrive during the
  step; they are parsed when they arrive (timed apart, per step, in the "fleet parse" column),
  and the decision's span is the own vehicle's datagram -> command out.

For each scenario, a scripted radio puts one datagram with every vehicle's fresh
telemetry (LOCAL_POSITION_NED, BATTERY_STATUS, SYSTEM_TIME, heartbeat) and the task board
into the companion's socket; the clock is then at the next step boundary and the agent's
``poll() + tick()`` parses it, rebuilds the world state, encodes it, runs drone 0's network
(numpy runtime from a real bundle), applies the shield and sends the position target.
That span is "telemetry in -> command out". The same run also times each stage alone.

    .venv/bin/python benchmarks/bench_onboard.py [--decisions 2000] [--out FILE.md]

The onboard agent itself never imports torch; the bundles are made in a subprocess.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as M

from mission.encoder import encode
from mission.geo import cell_to_ned
from mission.tables import markdown_table
from onboard.clock import SimClock
from onboard.link import Link
from onboard.loop import Agent, AgentConfig, Phase
from onboard.runtime import load_bundle
from wire import taskboard

SCENARIOS = ("paper-fixed", "density-10", "grid-8")


def make_bundles(root: Path) -> dict[str, Path]:
    code = ("import sys; from export.bundle_writer import export_untrained; from mission import presets\n"
            "for n in sys.argv[2:]: export_untrained(presets.get(n), f'{sys.argv[1]}/{n}', seed=0)")
    subprocess.run([sys.executable, "-c", code, str(root), *SCENARIOS], check=True)
    return {n: root / n for n in SCENARIOS}


class Radio:
    """All K vehicles behind one socket, like the fleet."""

    def __init__(self, target, s):
        self.s, self.target = s, target
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.mavs = [M.MAVLink(None, srcSystem=k + 1, srcComponent=1) for k in range(s.n_drones)]

    def pack(self, k, msg):
        mav = self.mavs[k]
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        return buf

    def telemetry(self, t_s: float, cells: np.ndarray, hj: int, board: bool) -> bytes:
        s, ms = self.s, int(t_s * 1000)
        out = []
        for k in range(s.n_drones):
            north, east = cell_to_ned(s, cells[k, 0], cells[k, 1])
            out.append(self.pack(k, M.MAVLink_heartbeat_message(2, 3, 0x81 | 0x08, 4, 4, 3)))
            out.append(self.pack(k, M.MAVLink_system_time_message(0, ms)))
            out.append(self.pack(k, M.MAVLink_local_position_ned_message(ms, float(north), float(east), -s.altitude_m, 0, 0, 0)))
            out.append(self.pack(k, M.MAVLink_battery_status_message(0, 0, 0, 0, [65535] * 10, 0, 0, hj, 90)))
        if board:
            cells_t = list(s.task_cells or [c for c in range(s.n_cells) if c != s.base_index][: s.n_tasks])
            out.extend(self.pack(0, m) for m in taskboard.encode(ms, [(c, 3) for c in cells_t]))
        return b"".join(out)

    def drain(self) -> int:
        n = 0
        while True:
            try:
                self.sock.recvfrom(65535)
                n += 1
            except BlockingIOError:
                return n


def bench_scenario(bundle: Path, decisions: int, rng: np.random.Generator) -> dict:
    rt = load_bundle(bundle, drone=0)
    s = rt.scenario
    link = Link(0, s.n_drones, "udpin:127.0.0.1:0", clock=SimClock(1.0))
    radio = Radio(link.address, s)
    # one setpoint per step: the stream would fall due at the next step boundary, where the
    # decision comes first, so only the decisions are timed, not the setpoint stream
    agent = Agent(rt, 0, link, None, AgentConfig(max_steps=10**9, start_at=0.0, setpoints_per_step=1))
    dt = s.step_seconds
    # warm up: connect (board, every vehicle), then put the agent straight into its mission
    radio.sock.sendto(radio.telemetry(1.0, np.tile(s.base_xy, (s.n_drones, 1)), 0, True), link.address)
    time.sleep(0.01)
    link.poll(0.1)
    agent.epoch, agent.phase, agent.step = 0.0, Phase.MISSION, 0
    totals, cpu = [], []
    targets0 = link.stats["tx_set_position_target_local_ned"]
    cells_all = rng.integers(0, s.grid_size, size=(decisions, s.n_drones, 2))
    for i in range(decisions):
        t = (i + 1) * dt + 0.01  # just past the next step boundary
        data = radio.telemetry(t, cells_all[i], int(rng.integers(0, 50)), board=(i % 4 == 0))
        radio.sock.sendto(data, link.address)
        while not select_ready(link.sock):
            pass
        c0, t0 = time.thread_time(), time.perf_counter()
        link.poll(0.0)          # telemetry in: parse every frame of the datagram
        agent.tick()            # world state, encode, Q, shield, command out
        totals.append(time.perf_counter() - t0)
        cpu.append(time.thread_time() - c0)
        if agent.phase is not Phase.MISSION:
            raise RuntimeError(f"agent left the mission: {agent.reason}")
        radio.drain()
    # each stage alone, on the last state
    state = agent.world.observe(link, link.clock.now())
    obs = encode(s, state.task_xy, state.pos, state.last_action, state.remaining, state.battery)
    stages = {
        "parse datagram": lambda: link.feed(data, radio.sock.getsockname()),
        "world state": lambda: agent.world.observe(link, link.clock.now()),
        "encode": lambda: encode(s, state.task_xy, state.pos, state.last_action, state.remaining, state.battery),
        "Q-values (numpy)": lambda: rt.q(obs),
        "shield": lambda: agent.shield.filter(state.pos[0], state.battery[0], 3),
        "send target": lambda: link.position_target(1.0, 2.0, -10.0),
    }
    medians = {}
    for name, fn in stages.items():
        ts = []
        for _ in range(max(200, decisions // 4)):
            a = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - a)
        medians[name] = float(np.median(ts)) * 1e3
    sent = link.stats["tx_set_position_target_local_ned"] - targets0 - max(200, decisions // 4)  # minus the stage timing
    radio.drain()
    link.close()
    radio.sock.close()
    tot = np.array(totals) * 1e3
    return {"scenario": s.name, "drones": s.n_drones, "obs": rt.obs_size, "frames": data.count(b"\xfd"),
            "bytes": len(data), "p50": float(np.median(tot)), "p90": float(np.percentile(tot, 90)),
            "p99": float(np.percentile(tot, 99)), "max": float(tot.max()), "commands": sent, "stages": medians,
            "decisions": decisions, **_cpu(cpu)}


def _cpu(samples) -> dict:
    """CPU time of the decision's own thread: what it costs without the host's preemptions
    (on a shared machine the wall-clock p99 is mostly other jobs' time slices)."""
    c = np.array(samples) * 1e3
    return {"cpu_p50": float(np.median(c)), "cpu_p99": float(np.percentile(c, 99))}


def autopilot_scene(bundle: Path, key: bytes | None):
    """Drone 0's companion on an own-vehicle link and the fleet network, the vehicle and the peers
    that talk to it (all signed with ``key`` if given), and the sink its publications go to."""
    from mission import sample_missions
    from onboard.fleetlink import FleetLink

    rt = load_bundle(bundle, drone=0)
    s = rt.scenario
    missions = sample_missions(s, 1, 0)
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # where the companion publishes to the fleet
    sink.bind(("127.0.0.1", 0))
    sink.setblocking(False)
    link = Link(0, s.n_drones, "udpin:127.0.0.1:0", clock=SimClock(1.0), own_only=True, flag="--autopilot",
                signing_key=key)
    fleet = FleetLink(0, s, "udpout:127.0.0.1:%d" % sink.getsockname()[1], link, missions.task_xy[0],
                      missions.lengths[0])
    vehicle = Radio(link.address, s)
    peers = [M.MAVLink(None, srcSystem=k + 1, srcComponent=191) for k in range(s.n_drones)]
    if key is not None:
        from wire.signing import sign_outgoing

        for k, mav in enumerate(vehicle.mavs + peers):
            sign_outgoing(mav, key, link_id=k % 256)
    agent = Agent(rt, 0, link, None, AgentConfig(max_steps=10**9, start_at=0.0, setpoints_per_step=1), fleet=fleet)
    return s, link, fleet, vehicle, peers, agent, sink


def bench_autopilot(bundle: Path, decisions: int, rng: np.random.Generator, key: bytes | None = None) -> dict:
    """The same decisions with an own-vehicle link and the fleet network; ``key``: every frame
    signed (the vehicle's, the peers', ours) and checked, as with ``--signing-key``
    (docs/security.md), the peer checks of onboard/peer_check.py running either way."""
    s, link, fleet, vehicle, peers, agent, sink = autopilot_scene(bundle, key)
    dt = s.step_seconds

    radio_fleet = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    radio_fleet.bind(("127.0.0.1", 0))
    fleet_addr = fleet.sock.getsockname()
    # warm up: every peer heard, the own vehicle heard, then straight into the mission
    base = np.tile(s.base_xy, (s.n_drones, 1))
    for f in fleet_frames(s, peers, 1.0, base, 0, True):
        radio_fleet.sendto(f, fleet_addr)
    vehicle.sock.sendto(own_frames(s, vehicle, 1.0, base[0], 0), link.address)
    time.sleep(0.02)
    link.poll(0.1)
    fleet.poll(0.1)
    agent.epoch, agent.phase, agent.step = 0.0, Phase.MISSION, 0
    totals, fleet_parse, frames_fleet, cpu, commands = [], [], 0, [], []
    sent_at = _mark_commands(link)
    # the peers fly as drones do, at most one cell per step (a random walk): what the peer checks accept
    walk = rng.integers(-1, 2, size=(decisions, s.n_drones, 2))
    walk[0] = 0
    cells_all = np.clip(np.cumsum(walk, axis=0) + np.array(s.base_xy), 0, s.grid_size - 1)
    data = b""
    for i in range(decisions):
        t = (i + 1) * dt + 0.01
        hj = i // 20  # a battery drains (slowly here, so thousands of decisions fit in it); it never refills
        frames = fleet_frames(s, peers, t, cells_all[i], hj, totals=(i % 4 == 0))
        frames_fleet = len(frames)
        for f in frames:
            radio_fleet.sendto(f, fleet_addr)
        while not select_ready(fleet.sock):
            pass
        time.sleep(0.0005 if s.n_drones < 10 else 0.002)  # let the step's fleet datagrams all land
        a = time.perf_counter()
        fleet.poll(0.0)                                    # the peers, as they arrive during the step
        fleet_parse.append(time.perf_counter() - a)
        data = own_frames(s, vehicle, t, cells_all[i, 0], hj)
        vehicle.sock.sendto(data, link.address)
        while not select_ready(link.sock):
            pass
        sent_at[0] = math.nan
        c0, t0 = time.thread_time(), time.perf_counter()
        link.poll(0.0)          # telemetry in: the own vehicle's datagram
        agent.tick()            # world state, encode, Q, shield, command out (and the fleet publication)
        totals.append(time.perf_counter() - t0)
        cpu.append(time.thread_time() - c0)
        commands.append(sent_at[0] - t0)  # NaN: this tick sent no command (a short stall waits for telemetry)
        if agent.phase is not Phase.MISSION:
            raise RuntimeError(f"agent left the mission: {agent.reason}")
        vehicle.drain()
        while True:
            try:
                sink.recvfrom(65535)
            except BlockingIOError:
                break
    tot = np.array(totals) * 1e3
    fp = np.array(fleet_parse) * 1e3
    cmd = np.array(commands) * 1e3
    for x in (link, fleet):
        x.close()
    for x in (sink, radio_fleet, vehicle.sock):
        x.close()
    return {"scenario": s.name, "drones": s.n_drones, "frames": data.count(b"\xfd"), "fleet_frames": frames_fleet,
            "p50": float(np.median(tot)), "p90": float(np.percentile(tot, 90)), "p99": float(np.percentile(tot, 99)),
            "max": float(tot.max()), "fleet_p50": float(np.median(fp)), "fleet_p99": float(np.percentile(fp, 99)),
            "command_p50": float(np.nanmedian(cmd)), "command_p99": float(np.nanpercentile(cmd, 99)),
            "no_command": int(np.isnan(cmd).sum()), "decisions": decisions,
            "refused": {k: int(v) for k, v in fleet.stats.items() if k in REFUSAL_COUNTERS}, **_cpu(cpu),
            "samples": {"wall": tot.tolist(), "cpu": (np.array(cpu) * 1e3).tolist(), "command": cmd.tolist()}}


#: the fleet link's counters of refused frames and claims the benchmark reports
REFUSAL_COUNTERS = ("unsigned", "bad_signature", "replayed", "implausible_move", "implausible_total", "seq_jump",
                    "strikes", "two_sources", "duplicate", "battery_rose", "implausible_drain", "stale_values",
                    "quarantines")


def _mark_commands(link) -> list:
    """[the instant the last position target left]: the decision's "command out", inside the tick
    (after it the tick still reports ACTION and RESERVE and commits the state)."""
    at = [math.nan]
    send = link.position_target

    def position_target(*args):
        sent = send(*args)
        at[0] = time.perf_counter()
        return sent

    link.position_target = position_target
    return at


def own_frames(s, vehicle, t_s, cell, hj) -> bytes:
    """One datagram of the own vehicle's telemetry at ``t_s``: heartbeat, time, position, battery."""
    ms = int(t_s * 1000)
    north, east = cell_to_ned(s, cell[0], cell[1])
    msgs = [M.MAVLink_heartbeat_message(2, 3, 0x81 | 0x08, 4, 4, 3), M.MAVLink_system_time_message(0, ms),
            M.MAVLink_local_position_ned_message(ms, float(north), float(east), -s.altitude_m, 0, 0, 0),
            M.MAVLink_battery_status_message(0, 0, 0, 0, [65535] * 10, 0, 0, hj, 90)]
    return b"".join(vehicle.pack(0, m) for m in msgs)


def fleet_frames(s, peers, t_s, cells, hj, totals) -> list[bytes]:
    """One step of the fleet network as it arrives: per peer 4 relayed positions, 1 battery, its totals."""
    from wire.fleetnet import encode_done

    ms, out = int(t_s * 1000), []
    for k in range(1, s.n_drones):
        mav = peers[k]
        north, east = cell_to_ned(s, cells[k, 0], cells[k, 1])
        msgs = [M.MAVLink_local_position_ned_message(ms - 250 * i, float(north), float(east), -s.altitude_m, 0, 0, 0)
                for i in range(3, -1, -1)]
        msgs.append(M.MAVLink_battery_status_message(0, 0, 0, 0, [65535] * 10, -1, -1, hj, 90))
        if totals:
            msgs += encode_done(ms, [0] * s.n_tasks)
        for m in msgs:
            out.append(m.pack(mav))
            mav.seq = (mav.seq + 1) % 256
    return out


def select_ready(sock) -> bool:
    import select

    r, _, _ = select.select([sock], [], [], 0.05)
    return bool(r)


def table(rows: list[dict]) -> str:
    names = list(rows[0]["stages"])
    headers = ["scenario", "drones", "obs", "frames in", "p50 ms", "p90 ms", "p99 ms", "max ms", "p99 / 2 ms budget",
               *(f"{n} (p50 ms)" for n in names)]
    return markdown_table(headers, [
        [r["scenario"], r["drones"], r["obs"], r["frames"], f"{r['p50']:.3f}", f"{r['p90']:.3f}", f"{r['p99']:.3f}",
         f"{r['max']:.3f}", f"{r['p99'] / 2.0:.2f}", *(f"{r['stages'][n]:.4f}" for n in names)] for r in rows])


def side_by_side(pairs) -> str:
    headers = ["scenario", "drones", "radio: frames in", "wall p50 ms", "wall p99 ms", "CPU p50 ms", "CPU p99 ms",
               "autopilot+fleet: frames in", "wall p50 ms", "wall p99 ms", "CPU p50 ms", "CPU p99 ms",
               "CPU p99 ratio (new / radio)", "fleet frames per step", "fleet parse per step (p50 ms)"]
    return markdown_table(headers, [
        [r["scenario"], r["drones"], r["frames"], f"{r['p50']:.3f}", f"{r['p99']:.3f}", f"{r['cpu_p50']:.3f}",
         f"{r['cpu_p99']:.3f}", a["frames"], f"{a['p50']:.3f}", f"{a['p99']:.3f}", f"{a['cpu_p50']:.3f}",
         f"{a['cpu_p99']:.3f}", f"{a['cpu_p99'] / r['cpu_p99']:.2f}", a["fleet_frames"], f"{a['fleet_p50']:.3f}"]
        for r, a in pairs])


def signed_side_by_side(pairs) -> str:
    """Unsigned and signed autopilot+fleet runs of one scenario, interleaved in one process."""
    headers = ["scenario", "drones", "unsigned wall p50 ms", "wall p99 ms", "CPU p50 ms", "CPU p99 ms",
               "fleet parse p50 ms", "signed wall p50 ms", "wall p99 ms", "CPU p50 ms", "CPU p99 ms",
               "fleet parse p50 ms", "signing + checks: CPU p50 / p99 cost", "frames refused (signed run)"]
    rows = []
    for u, g in pairs:
        c50 = (g["cpu_p50"] - u["cpu_p50"]) / u["cpu_p50"] * 100
        c99 = (g["cpu_p99"] - u["cpu_p99"]) / u["cpu_p99"] * 100
        rows.append([u["scenario"], u["drones"], *(f"{x[k]:.3f}" for x in (u, g) for k in
                                                   ("p50", "p99", "cpu_p50", "cpu_p99", "fleet_p50")),
                     f"{c50:+.1f} % / {c99:+.1f} %", g["refused"] or "none"])
    return markdown_table(headers, rows, align="l" + "r" * 12 + "l")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--decisions", type=int, default=2000, help="decisions timed per scenario (default: 2000)")
    ap.add_argument("--out", default=None, help="write the Markdown table to this file")
    ap.add_argument("--signing", action="store_true",
                    help="only autopilot+fleet, unsigned and signed side by side (docs/security.md)")
    ap.add_argument("--scenarios", nargs="+", default=list(SCENARIOS), choices=SCENARIOS, help="(default: all three)")
    ap.add_argument("--bundles", default=None, help="--signing: a folder of bundles made before (one per scenario)")
    ap.add_argument("--json", default=None, help="--signing: also write the runs' numbers to this JSON file")
    ap.add_argument("--against", default=None, metavar="TREE",
                    help="--signing, before/after: this script run on the modn source tree TREE (e.g. an earlier "
                         "commit's `git archive`) and on this one, alternately, in one run")
    ap.add_argument("--rounds", type=int, default=2, help="--against: rounds of alternating runs (default: 2)")
    args = ap.parse_args()
    if args.against:
        from bench_latency_sides import against_main

        return against_main(args, Path(__file__).resolve())
    if args.signing:
        return _signing_main(args)
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        bundles = make_bundles(Path(tmp))
        rows, side = [], []
        for n in SCENARIOS:  # the two layouts interleaved per scenario, so they share the machine's load
            rows.append(bench_scenario(bundles[n], args.decisions, rng))
            side.append((rows[-1], bench_autopilot(bundles[n], args.decisions, rng)))
    load = os.getloadavg()
    text = "\n".join([
        table(rows), "",
        side_by_side(side), "",
        f"{args.decisions} decisions per scenario; position targets sent by the timed decisions: "
        f"{', '.join(str(r['commands']) for r in rows)} (one per decision).",
        f"Machine: {platform.machine()}, Python {platform.python_version()}, numpy {np.__version__}; "
        f"load average {load[0]:.1f} on {os.cpu_count()} cores just after measuring.",
    ])
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return 0


def _signing_main(args) -> int:
    import hashlib

    key = hashlib.sha256(b"bench key").digest()
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        bundles = ({n: Path(args.bundles) / n for n in args.scenarios} if args.bundles else make_bundles(Path(tmp)))
        pairs = []
        for n in args.scenarios:  # unsigned and signed interleaved per scenario, so they share the machine's load
            pairs.append((bench_autopilot(bundles[n], args.decisions, rng),
                          bench_autopilot(bundles[n], args.decisions, rng, key=key)))
    load = os.getloadavg()
    if args.json:
        Path(args.json).write_text(json.dumps([{"unsigned": u, "signed": g} for u, g in pairs]))
    text = "\n".join([signed_side_by_side(pairs), "",
                      f"{args.decisions} decisions per run; load average {load[0]:.1f} on {os.cpu_count()} cores "
                      f"just after measuring; Python {platform.python_version()}."])
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
