"""The whole mission on one machine: a simulated MAVLink fleet and one onboard agent
process per drone on loopback, flying a bundle's policy through the safety shield.

Prints the mission report from the fleet's ground truth (completed, steps, tasks done,
energy left per drone, drones home, reserve violations) beside the onboard view and a
pure simulation of the same policy on the same mission. Exit status 0 when the mission
completed with every drone home and no reserve violation.
"""
from __future__ import annotations

from mission.errors import InputError


def add_arguments(p) -> None:
    p.add_argument("--bundle", required=True, help="policy bundle folder (from `modn export`)")
    p.add_argument("--scenario", default=None,
                   help="scenario preset or .json file; must be the bundle's (default: the bundle's own)")
    p.add_argument("--seed", type=int, default=0, help="seed the mission is drawn from (default: 0)")
    p.add_argument("--mission", metavar="FILE", default=None,
                   help="fly this mission file instead ({'scenario': ..., 'tasks': [{'cell': [x, y], 'length': n}]})")
    p.add_argument("--speed", type=float, default=10.0,
                   help="simulated time runs this many times faster than the wall clock (default: 10)")
    p.add_argument("--faults", default=None, metavar="SPEC",
                   help="fault injection on the radio links, e.g. 'drop=20' or '2:blackout=60-70' (see `modn sitl --help`)")
    p.add_argument("--sign", action="store_true", help="sign every MAVLink frame with a fresh random 32-byte key")
    p.add_argument("--max-steps", type=int, default=None, help="step cap (default: the scenario's max_steps)")
    p.add_argument("--margin", type=float, default=None,
                   help="shield margin above the return reserve, in energy units (default: one hover step)")
    p.add_argument("--logs", metavar="DIR", default=None,
                   help="folder for the decision logs drone{k}.jsonl and the tlogs drone{k}.tlog, fleet.tlog (default: a new temporary folder)")
    p.add_argument("--timeout", type=float, default=None, metavar="SECONDS",
                   help="wall-clock limit for the whole flight (default: from the step cap and the speed)")
    p.add_argument("--link", choices=("udp", "tcp", "serial", "radio"), default="udp",
                   help="how each companion reaches its vehicle: its own endpoint over udp, tcp or serial "
                        "(pseudo-terminals) plus the fleet network; or radio: all on the fleet's one network "
                        "(default: udp; docs/onboard.md, \"Links\")")
    p.add_argument("--gcs", metavar="URL", default=None,
                   help="forward every vehicle's and companion's traffic to a ground station, udpout:HOST:PORT")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")


def run(args) -> int:
    import json
    import os

    from mission import presets
    from mission.missions import read_mission_file
    from ground.fly import fly_mission, format_report

    scenario, missions = None, None
    if args.mission:
        scenario, missions = read_mission_file(args.mission)
        if args.scenario:
            other = presets.get(args.scenario)
            if other.to_dict() != scenario.to_dict():
                raise InputError(f"--mission {args.mission} is for scenario {scenario.name!r}, not --scenario {args.scenario!r}")
    elif args.scenario:
        scenario = presets.get(args.scenario)
    key = os.urandom(32) if args.sign else None
    gcs = None
    if args.gcs:
        from wire.address import Kind, parse_address

        gcs = parse_address(args.gcs, "--gcs", kinds=(Kind.UDPOUT,)).hostport
    report = fly_mission(args.bundle, scenario=scenario, missions=missions, seed=args.seed, speed=args.speed,
                         faults=args.faults, signing_key=key, max_steps=args.max_steps, margin=args.margin,
                         log_dir=args.logs, timeout_s=args.timeout, link=args.link, gcs=gcs)
    print(json.dumps(report) if args.json else format_report(report))
    return 0 if report["ok"] else 1
