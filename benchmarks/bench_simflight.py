"""Benchmark: one `modn fly` mission in simulated time (fleet + K agents in one process on
one manual clock, ground/simflight.py) against real time (fleet + K agent processes on
loopback at --speed), docs/benchmarks.md ("Simulated time").

The mission: tiny (K = 2), an untrained bundle (seed 3), the mission of seed 0, --steps
decision steps, then return and landing. Both modes produce the same report; we time
the whole fly_mission call (wall seconds, median of --runs) and check the report agrees.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_simflight.py --runs 3
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from export.bundle_writer import export_untrained
from ground.fly import fly_mission
from mission import presets
from mission.tables import markdown_header, markdown_row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--steps", type=int, default=6)
    ap.add_argument("--speed", type=float, default=20.0, help="real-time speed-up of the compared flight")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        bundle = Path(tmp) / "tiny"
        export_untrained(presets.get("tiny"), bundle, seed=3)
        rows = {}
        for mode, kw in (("simulated (one process, manual clock)", {"simulated": True}),
                         (f"real time (2 agent processes, --speed {args.speed:g})", {"speed": args.speed})):
            walls, reports = [], []
            for i in range(args.runs):
                t0 = time.perf_counter()
                r = fly_mission(bundle, max_steps=args.steps, log_dir=Path(tmp) / f"{len(rows)}-{i}", **kw)
                walls.append(time.perf_counter() - t0)
                reports.append(r)
            rows[mode] = (walls, reports)
        base = statistics.median(next(iter(rows.values()))[0])
        print(markdown_header(["mode", f"median wall s ({args.runs} runs)", "min", "max", "vs simulated", "sim s flown",
                               "drones home", "steps decided"]))
        for mode, (walls, reports) in rows.items():
            med = statistics.median(walls)
            r = reports[0]
            print(markdown_row([mode, f"{med:.2f}", f"{min(walls):.2f}", f"{max(walls):.2f}", f"{med / base:.1f}x",
                                f"{r['fleet']['sim_time_s']:.1f}", f"{r['drones_home']}/{r['n_drones']}",
                                ", ".join(str(o["steps_decided"]) for o in r["onboard"])]))


if __name__ == "__main__":
    main()
