"""Instructions per onboard decision, load-independent: the decision of bench_onboard.py's
autopilot+fleet scene (own datagram parsed, then ``agent.tick()``) run inside
``functools.reduce``, so callgrind counts only it (docs/benchmarks.md):

    valgrind --tool=callgrind --collect-atstart=no --toggle-collect=functools_reduce \\
        .venv/bin/python benchmarks/count_onboard.py BUNDLES/grid-8 --signed --decisions 20

(total Ir / decisions = instructions per decision; the peers' fleet frames are made and parsed
between decisions, outside the count; the first decision includes the lazily built tables).
``PYTHONPATH=TREE`` counts an earlier source tree with the same scene.

Telemetry in -> command out, counted apart: add ``--dump-before=builtin_ascii
--dump-after=functools_reduce``; the position target's send is followed by ``ascii(0)`` (a C
function nothing else in a decision calls), so each decision leaves two dumps, the span up to
the command and the rest of the tick (summed: the whole decision).
"""
from __future__ import annotations

import argparse
import functools
import hashlib
import socket
import time
from pathlib import Path

import bench_onboard as B  # the sibling script's scene and frames (its folder is on the path as a script's)
import numpy as np

from onboard.loop import Phase


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bundle", help="a bundle folder (bench_onboard.make_bundles makes one per scenario)")
    ap.add_argument("--signed", action="store_true", help="every frame signed and checked")
    ap.add_argument("--decisions", type=int, default=20)
    args = ap.parse_args()
    key = hashlib.sha256(b"bench key").digest() if args.signed else None
    s, link, fleet, vehicle, peers, agent, sink = B.autopilot_scene(Path(args.bundle), key)
    radio = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    radio.bind(("127.0.0.1", 0))
    to_fleet = fleet.sock.getsockname()
    base = np.tile(s.base_xy, (s.n_drones, 1))
    for f in B.fleet_frames(s, peers, 1.0, base, 0, True):
        radio.sendto(f, to_fleet)
    vehicle.sock.sendto(B.own_frames(s, vehicle, 1.0, base[0], 0), link.address)
    time.sleep(0.05)
    link.poll(0.1)
    fleet.poll(0.1)
    agent.epoch, agent.phase, agent.step = 0.0, Phase.MISSION, 0
    walk = np.random.default_rng(0).integers(-1, 2, size=(args.decisions, s.n_drones, 2))
    walk[0] = 0
    cells = np.clip(np.cumsum(walk, axis=0) + np.array(s.base_xy), 0, s.grid_size - 1)

    send = link.position_target

    def position_target(*args):  # the command is out: a dump here (see the module doc)
        sent = send(*args)
        ascii(0)
        return sent

    link.position_target = position_target

    def decision(_a, _b):
        link.poll(0.0)
        agent.tick()

    for i in range(args.decisions):
        t = (i + 1) * s.step_seconds + 0.01
        for f in B.fleet_frames(s, peers, t, cells[i], i // 20, totals=(i % 4 == 0)):
            radio.sendto(f, to_fleet)
        while not B.select_ready(fleet.sock):
            pass
        time.sleep(0.002)
        fleet.poll(0.0)
        vehicle.sock.sendto(B.own_frames(s, vehicle, t, cells[i, 0], i // 20), link.address)
        while not B.select_ready(link.sock):
            pass
        functools.reduce(decision, [0, 0])  # the one call callgrind's --toggle-collect counts
        if agent.phase is not Phase.MISSION:
            raise RuntimeError(f"agent left the mission: {agent.reason}")
        vehicle.drain()
    print(f"decisions {agent.counts['decisions']} of {args.decisions}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
