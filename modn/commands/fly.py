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
    from ground.fly_settings import FlySettings
    from mission.settings import add_flags

    p.add_argument("--bundle", required=True, help="policy bundle folder (from `modn export`)")
    p.add_argument("--scenario", default=None,
                   help="scenario preset or .json file; must be the bundle's (default: the bundle's own)")
    p.add_argument("--mission", metavar="FILE", default=None,
                   help="fly this mission file instead ({'scenario': ..., 'tasks': [{'cell': [x, y], 'length': n}]})")
    from modn.calibration_args import add_calibration_arg

    add_calibration_arg(p, "bundle")
    add_flags(p, FlySettings)  # --seed, --speed, --faults, --max-steps, --margin, --timeout, --link (ground/fly_settings.py)
    p.add_argument("--sign", action="store_true", help="sign every MAVLink frame with a fresh random 32-byte key")
    p.add_argument("--signing-key", metavar="FILE", default=None,
                   help="sign every MAVLink frame (autopilot links and fleet network) with this key file "
                        "(`modn keygen`; 32 raw bytes or 64 hex digits, readable by its owner only)")
    p.add_argument("--logs", metavar="DIR", default=None,
                   help="folder for the decision logs drone{k}.jsonl and the tlogs drone{k}.tlog, fleet.tlog (default: a new temporary folder)")
    p.add_argument("--gcs", metavar="URL", default=None,
                   help="forward every vehicle's and companion's traffic to a ground station, udpout:HOST:PORT")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")


def run(args) -> int:
    import json
    import os

    from ground.fly import fly_mission, format_report
    from ground.fly_settings import FlySettings
    from mission import presets
    from mission.missions import read_mission_file
    from mission.settings import from_args

    from modn.output_paths import check_output_dir

    settings = from_args(FlySettings, args)  # every flag's range, before any file is read
    check_output_dir(args.logs, "--logs")
    from modn.calibration_args import check_bundle

    check_bundle(args, args.bundle)  # the shield trusts the bundle's model; --calibration only asks which
    scenario, missions = None, None
    if args.mission:
        scenario, missions = read_mission_file(args.mission)
        if args.scenario:
            other = presets.get(args.scenario)
            if other.to_dict() != scenario.to_dict():
                raise InputError(f"--mission {args.mission} is for scenario {scenario.name!r}, not --scenario {args.scenario!r}")
    elif args.scenario:
        scenario = presets.get(args.scenario)
    if args.sign and args.signing_key:
        raise InputError("--sign (a fresh random key) and --signing-key FILE are two ways to sign: give one")
    from wire.signing import load_key

    key = load_key(args.signing_key, flag="--signing-key") if args.signing_key else os.urandom(32) if args.sign else None
    gcs = None
    if args.gcs:
        from wire.address import Kind, parse_address

        gcs = parse_address(args.gcs, "--gcs", kinds=(Kind.UDPOUT,)).hostport
    report = fly_mission(args.bundle, settings, scenario=scenario, missions=missions, signing_key=key,
                         log_dir=args.logs, gcs=gcs)
    print(json.dumps(report) if args.json else format_report(report))
    return 0 if report["ok"] else 1
