"""Onboard decision latency: telemetry in -> command out, over a real loopback UDP socket.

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

    def _pack(self, k, msg):
        mav = self.mavs[k]
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        return buf

    def telemetry(self, t_s: float, cells: np.ndarray, hj: int, board: bool) -> bytes:
        s, ms = self.s, int(t_s * 1000)
        out = []
        for k in range(s.n_drones):
            north, east = cell_to_ned(s, cells[k, 0], cells[k, 1])
            out.append(self._pack(k, M.MAVLink_heartbeat_message(2, 3, 0x81 | 0x08, 4, 4, 3)))
            out.append(self._pack(k, M.MAVLink_system_time_message(0, ms)))
            out.append(self._pack(k, M.MAVLink_local_position_ned_message(ms, float(north), float(east), -s.altitude_m, 0, 0, 0)))
            out.append(self._pack(k, M.MAVLink_battery_status_message(0, 0, 0, 0, [65535] * 10, 0, 0, hj, 90)))
        if board:
            cells_t = list(s.task_cells or [c for c in range(s.n_cells) if c != s.base_index][: s.n_tasks])
            out.extend(self._pack(0, m) for m in taskboard.encode(ms, [(c, 3) for c in cells_t]))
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
    totals = []
    targets0 = link.stats["tx_set_position_target_local_ned"]
    cells_all = rng.integers(0, s.grid_size, size=(decisions, s.n_drones, 2))
    for i in range(decisions):
        t = (i + 1) * dt + 0.01  # just past the next step boundary
        data = radio.telemetry(t, cells_all[i], int(rng.integers(0, 50)), board=(i % 4 == 0))
        radio.sock.sendto(data, link.address)
        while not select_ready(link.sock):
            pass
        t0 = time.perf_counter()
        link.poll(0.0)          # telemetry in: parse every frame of the datagram
        agent.tick()            # world state, encode, Q, shield, command out
        totals.append(time.perf_counter() - t0)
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
            "decisions": decisions}


def select_ready(sock) -> bool:
    import select

    r, _, _ = select.select([sock], [], [], 0.05)
    return bool(r)


def table(rows: list[dict]) -> str:
    names = list(rows[0]["stages"])
    out = ["| scenario | drones | obs | frames in | p50 ms | p90 ms | p99 ms | max ms | p99 / 2 ms budget | "
           + " | ".join(f"{n} (p50 ms)" for n in names) + " |",
           "|---|---:|---:|---:|---:|---:|---:|---:|---:|" + "---:|" * len(names)]
    for r in rows:
        out.append(f"| {r['scenario']} | {r['drones']} | {r['obs']} | {r['frames']} | {r['p50']:.3f} | {r['p90']:.3f} | "
                   f"{r['p99']:.3f} | {r['max']:.3f} | {r['p99'] / 2.0:.2f} | "
                   + " | ".join(f"{r['stages'][n]:.4f}" for n in names) + " |")
    return "\n".join(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--decisions", type=int, default=2000, help="decisions timed per scenario (default: 2000)")
    ap.add_argument("--out", default=None, help="write the Markdown table to this file")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        bundles = make_bundles(Path(tmp))
        rows = [bench_scenario(bundles[n], args.decisions, rng) for n in SCENARIOS]
    load = os.getloadavg()
    text = "\n".join([
        table(rows), "",
        f"{args.decisions} decisions per scenario; position targets sent by the timed decisions: "
        f"{', '.join(str(r['commands']) for r in rows)} (one per decision).",
        f"Machine: {platform.machine()}, Python {platform.python_version()}, numpy {np.__version__}; "
        f"load average {load[0]:.1f} on {os.cpu_count()} cores just after measuring.",
    ])
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
