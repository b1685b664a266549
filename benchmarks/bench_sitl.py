"""Benchmark of the simulated fleet (docs/benchmarks.md (The simulated fleet)).

1. CPU: 26 vehicles (grid-8) at default telemetry rates in real time, for --seconds wall
   seconds, --runs times; the share of one core used by the fleet's scheduler thread
   (thread CPU time / wall time), with a receiver in another process draining the
   --out endpoint. Side by side: plain, signed, with link faults, and K = 4.
2. Speed-up: the planner's K = 4 mission (paper-fixed, seed 0) flown step by step over
   MAVLink by the scripted pilot (ground.pilot) at increasing --speeds, --trials
   times each; a run is correct when every task is done in the grid world's number of
   steps (+-0.5), every drone's energy is within 1 % of the grid model and nothing
   violated the safety rules.

    .venv/bin/python benchmarks/bench_sitl.py            # prints the markdown tables
"""
from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

from mission import presets, sample_missions
from mission.tables import markdown_header, markdown_row
from sitl_bridge import Fleet
from ground.pilot import ScriptedPilot
from ground.planner_flight import fly_and_judge, fly_with_sitl_process, make_plan
from wire.address import free_udp_port

RECEIVER = """
import socket, sys, time
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("127.0.0.1", int(sys.argv[1]))); s.settimeout(0.2)
n = b = 0; end = time.monotonic() + float(sys.argv[2])
print("ready", flush=True)
while time.monotonic() < end:
    try:
        d = s.recv(65535); n += 1; b += len(d)
    except socket.timeout:
        pass
print(n, b, flush=True)
"""


def cpu_run(scenario, seconds: float, **kw) -> dict:
    port = free_udp_port()
    rx = subprocess.Popen([sys.executable, "-c", RECEIVER, str(port), str(seconds + 2)], stdout=subprocess.PIPE, text=True)
    try:
        rx.stdout.readline()
        fleet = Fleet(scenario, speed=1.0, outs=[("127.0.0.1", port)], **kw).start()
        time.sleep(seconds)
        wall = fleet.clock.wall_elapsed()
        fleet.stop()
        datagrams, nbytes = map(int, rx.stdout.readline().split())
    finally:
        rx.wait(10)
    sent = sum(l["down"]["passed"] + l["down"]["duplicated"] for l in fleet.report()["links"].values())
    return {"cpu_share": fleet.cpu_s / wall, "packets_per_s": sent / wall, "datagrams_per_s": datagrams / wall,
            "kbytes_per_s": nbytes / wall / 1000}


def bench_cpu(seconds: float, runs: int) -> list[str]:
    key = bytes(range(32))
    configs = [
        ("26 vehicles (grid-8), default rates", presets.get("grid-8"), {}),
        ("26 vehicles, signed", presets.get("grid-8"), {"signing_key": key}),
        ("26 vehicles, faults drop=5,delay=0.2,dup=2,reorder=5", presets.get("grid-8"),
         {"faults": "drop=5,delay=0.2,dup=2,reorder=5"}),
        ("4 vehicles (paper-fixed), default rates", presets.get("paper-fixed"), {}),
    ]
    rows = [markdown_header(["fleet, real time (speed 1)", "CPU, share of one core (median)", "ratio", "runs",
                             "MAVLink packets/s", "UDP datagrams/s", "kB/s"])]
    base = None
    for name, s, kw in configs:
        res = [cpu_run(s, seconds, **kw) for _ in range(runs)]
        cpu = statistics.median(r["cpu_share"] for r in res)
        base = base or cpu
        rows.append(markdown_row([name, f"{100 * cpu:.1f} %", f"{cpu / base:.2f}", runs]
                                 + [f"{statistics.median(r[k] for r in res):.0f}"
                                    for k in ("packets_per_s", "datagrams_per_s", "kbytes_per_s")]))
        print(rows[-1], file=sys.stderr, flush=True)
    return rows


def flight_in_process(s, m, plan, speed):
    port = free_udp_port()
    pilot = ScriptedPilot(port, s.n_drones, speed=speed)
    try:
        with Fleet(s, m, speed=speed, outs=[("127.0.0.1", port)]) as fleet:
            return fly_and_judge(fleet, pilot, plan, timeout_s=120)
    finally:
        pilot.close()


def bench_speed(speeds: list[float], trials: int) -> list[str]:
    s = presets.get("paper-fixed")
    m = sample_missions(s, 1, 0)
    plan = make_plan(s, m)
    rows = [markdown_header(["fleet", "speed-up", "correct runs", "max energy error", "worst command lateness (sim s)",
                             f"tasks done in (steps; grid: {plan.task_steps})", "wall s per run"])]
    summary = []
    for label, fly in (("own process (`modn sitl`)", fly_with_sitl_process), ("thread beside the pilot", flight_in_process)):
        all_ok_up_to = None
        broken = False
        for speed in speeds:
            results, walls = [], []
            for _ in range(trials):
                t0 = time.monotonic()
                try:
                    results.append(fly(s, m, plan, speed))
                except (TimeoutError, RuntimeError) as exc:
                    print(f"speed {speed}: {exc}", file=sys.stderr)
                walls.append(time.monotonic() - t0)
            ok = sum(r.correct for r in results)
            steps = [r.task_steps_fleet for r in results if r.task_steps_fleet is not None]
            rows.append(markdown_row([
                label, f"{speed:g}x", f"{ok}/{trials}",
                f"{100 * max((r.energy_error for r in results), default=float('nan')):.2f} %",
                f"{max((r.max_late_s for r in results), default=float('nan')):.2f}",
                ", ".join(f"{x:.2f}" for x in steps) or "-", f"{statistics.median(walls):.1f}"]))
            print(rows[-1], file=sys.stderr, flush=True)
            if ok == trials and not broken:
                all_ok_up_to = speed
            else:
                broken = True
        summary.append(f"* fleet in {label}: every trial correct at every speed-up up to **{all_ok_up_to:g}x**"
                       if all_ok_up_to else f"* fleet in {label}: no speed-up ran correctly in every trial")
    return rows + [""] + summary


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=10.0, help="wall seconds per CPU run (default: 10)")
    p.add_argument("--runs", type=int, default=3, help="CPU runs per configuration (default: 3)")
    p.add_argument("--speeds", default="5,10,20,30,50,80", help="speed-ups to try, in increasing order (default: 5,10,20,30,50,80)")
    p.add_argument("--trials", type=int, default=3, help="missions per speed-up (default: 3)")
    p.add_argument("--skip-cpu", action="store_true", help="only the speed-up part")
    p.add_argument("--skip-speed", action="store_true", help="only the CPU part")
    a = p.parse_args()
    import os
    import platform

    out = [f"Run {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} on {os.cpu_count()} cores "
           f"({platform.python_version()}), load average at start {os.getloadavg()[0]:.1f}.", ""]
    if not a.skip_cpu:
        out += bench_cpu(a.seconds, a.runs) + [""]
    if not a.skip_speed:
        out += bench_speed([float(x) for x in a.speeds.split(",")], a.trials)
    out.append("")
    out.append(f"Load average at the end: {os.getloadavg()[0]:.1f} (the machine was shared with other jobs).")
    print("\n".join(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
