"""Run a simulated MAVLink 2 fleet on loopback: K ArduCopter-like vehicles (system ids 1..K)
behind one UDP socket, sending to every --out endpoint like ArduPilot SITL.

On start it prints one JSON line (the fleet's address, every vehicle's system id, the
endpoints); on SIGINT/SIGTERM (or --duration, or --until-done) it stops and writes the
ground-truth report. See docs/sitl.md and docs/mavlink.md.
"""
from __future__ import annotations

import json
import signal
import sys
import threading

from mission.errors import InputError
from modn.scenario_args import add_scenario_args, scenario_from_args
from mission.settings import add_flags, from_args
from sitl_bridge.settings import SitlRun, VehicleConfig
from wire.address import COMPANION_BASE_PORT, GCS_PORT, LOOPBACK, companion_port, fleet_net_address

DEFAULT_REPORT = "sitl_report.json"


def add_arguments(p) -> None:
    add_scenario_args(p)
    p.add_argument("--mission", metavar="FILE",
                   help="fly this mission file (JSON from mission.Missions.to_json; its scenario is used)")
    add_flags(p, SitlRun)  # --seed, --speed, --duration, --until-done (sitl_bridge/settings.py, docs/sitl.md "Flags")
    p.add_argument("--out", action="append", default=[], metavar="URL",
                   help="UDP endpoint where a ground station or companion listens: udp:HOST:PORT, HOST:PORT or PORT "
                        f"(repeatable; default: {GCS_PORT} for a ground station and {COMPANION_BASE_PORT}+k for "
                        f"drone k's companion, all on {LOOPBACK})")
    p.add_argument("--bind", default="127.0.0.1:0", metavar="HOST:PORT",
                   help="the fleet's own UDP address (default: 127.0.0.1 on a free port, printed at start)")
    each = p.add_mutually_exclusive_group()
    each.add_argument("--serial", action="store_true",
                      help="each vehicle on a pseudo-terminal pair of its own, like a flight controller's TELEM2 "
                           "(the device paths are printed; the companion gives --autopilot DEVICE:BAUD), stock "
                           "messages only, plus the fleet network (--fleet-net)")
    each.add_argument("--tcp", action="store_true",
                      help="each vehicle on a TCP server of its own, like one ArduPilot SITL per vehicle (ports printed)")
    each.add_argument("--udp-each", action="store_true",
                      help=f"each vehicle sending only its own traffic to {LOOPBACK}:{COMPANION_BASE_PORT}+k "
                           "(the companion listens there with --autopilot udpin:...)")
    p.add_argument("--fleet-net", default=fleet_net_address(), metavar="HOST:PORT",
                   help="with --serial/--tcp/--udp-each: the fleet network's UDP endpoint, which the companions "
                        f"join with --fleet udpout:HOST:PORT (default: {fleet_net_address()})")
    p.add_argument("--tlog", metavar="FILE", default=None,
                   help="with --serial/--tcp/--udp-each: write every frame to and from the vehicles and on the fleet "
                        "network to this .tlog")
    p.add_argument("--signing-key", metavar="FILE",
                   help="32-byte MAVLink 2 signing key: sign everything sent, ignore unsigned, wrongly signed or replayed packets")
    p.add_argument("--faults", metavar="SPEC", default="",
                   help="fault injection per link, e.g. 'drop=5;2:blackout=30-40;3:mute=60,drain=1.5' (see docs/sitl.md)")
    p.add_argument("--report", default=DEFAULT_REPORT, metavar="FILE",
                   help=f"where the ground-truth report (JSON) is written at the end (default: ./{DEFAULT_REPORT})")
    p.add_argument("--rate", action="append", default=[], metavar="MESSAGE=HZ",
                   help="telemetry rate of one message in simulated Hz, e.g. --rate GLOBAL_POSITION_INT=10 "
                        "(0 disables it; repeatable; ground stations can also use MAV_CMD_SET_MESSAGE_INTERVAL)")
    add_flags(p, VehicleConfig)  # --link-timeout, --battery-margin-wh


def parse_endpoint(text: str) -> tuple[str, int]:
    """--out: udp:HOST:PORT, udpout:HOST:PORT, HOST:PORT or PORT -> (host, port)."""
    from wire.address import Kind, parse_address

    return parse_address(text, "--out", kinds=(Kind.UDPOUT,), bare=Kind.UDPOUT).hostport


def parse_rates(items: list[str]) -> dict[int, float]:
    """['GLOBAL_POSITION_INT=10', ...] -> {message id: Hz} for the streamed messages."""
    from pymavlink.dialects.v20 import common as mavlink

    from sitl_bridge.telemetry import DEFAULT_RATES_HZ

    rates = {}
    names = {getattr(mavlink, n): n[len("MAVLINK_MSG_ID_"):] for n in dir(mavlink) if n.startswith("MAVLINK_MSG_ID_")}
    streamed = sorted(names[i] for i in DEFAULT_RATES_HZ)
    for item in items:
        name, eq, hz = item.partition("=")
        mid = getattr(mavlink, f"MAVLINK_MSG_ID_{name.strip().upper()}", None)
        if not eq or mid not in DEFAULT_RATES_HZ:
            raise InputError(f"--rate {item!r}: expected MESSAGE=HZ with MESSAGE one of {', '.join(streamed)}")
        try:
            value = float(hz)
        except ValueError:
            raise InputError(f"--rate {item!r}: {hz!r} is not a number") from None
        if not 0 <= value <= 1000:
            raise InputError(f"--rate {item!r}: the rate must be in [0, 1000] Hz")
        rates[mid] = value
    return rates


def _bind(text: str, flag: str = "--bind") -> tuple[str, int]:
    """--bind, --fleet-net: a socket the fleet binds, HOST:PORT (port 0 = any free port)."""
    from wire.address import Kind, parse_address

    return parse_address(text, flag, kinds=(Kind.UDPIN,), bare=Kind.UDPIN, port_zero=True).hostport


def run(args) -> int:
    setup = _configure(args)
    fleet, endpoints = _open(setup)
    return _report(args, setup, fleet, _serve(args, setup, fleet, endpoints))


def _configure(args) -> dict:
    """Every flag, file and spec checked, before anything is opened (a bad one is exit 2)."""
    from mission.missions import read_mission_file
    from modn.flag_errors import for_flag
    from modn.output_paths import check_output_file
    from sitl_bridge.faults import parse_faults
    from wire.signing import load_key

    run_cfg = from_args(SitlRun, args)
    vehicle = from_args(VehicleConfig, args)
    if args.mission:
        scenario, missions = read_mission_file(args.mission)
    else:
        scenario, missions = scenario_from_args(args), None
    each = "serial" if args.serial else "tcp" if args.tcp else "udp" if args.udp_each else None
    outs = [parse_endpoint(o) for o in args.out]
    if each is None and not outs:
        outs = [(LOOPBACK, GCS_PORT)] + [(LOOPBACK, companion_port(k)) for k in range(scenario.n_drones)]
    # (with --serial/--tcp/--udp-each the fleet speaks only to the per-vehicle endpoints; --out ones get all, as a GCS)
    fleet_net = _bind(args.fleet_net, "--fleet-net")
    with for_flag("--faults"):
        faults = parse_faults(args.faults, scenario.n_drones)  # a bad spec fails before anything starts
    check_output_file(args.report, "--report")
    check_output_file(args.tlog, "--tlog")
    key = load_key(args.signing_key, flag="--signing-key") if args.signing_key else None
    return dict(run=run_cfg, vehicle=vehicle, scenario=scenario, missions=missions, each=each, outs=outs,
                fleet_net=fleet_net, faults=faults, key=key, bind=_bind(args.bind), rates=parse_rates(args.rate),
                tlog=args.tlog, fleet_net_text=args.fleet_net)


def _open(setup: dict):
    """The fleet (not yet started) and, with --serial/--tcp/--udp-each, the per-vehicle endpoints."""
    from sitl_bridge.fleet import Fleet

    scenario, run_cfg = setup["scenario"], setup["run"]
    fleet = Fleet(scenario, setup["missions"], seed=run_cfg.seed, speed=run_cfg.speed, outs=setup["outs"],
                  bind=setup["bind"], faults=setup["faults"], signing_key=setup["key"],
                  vehicle_config=setup["vehicle"], rates_hz=setup["rates"])
    if setup["each"] is None:
        return fleet, None
    from sitl_bridge.endpoints import SitlEndpoints

    try:
        endpoints = SitlEndpoints(setup["each"], scenario.n_drones, [companion_port(k) for k in range(scenario.n_drones)],
                                  fleet_net=setup["fleet_net"], tlog_path=setup["tlog"], key=setup["key"],
                                  warn=lambda text: print(f"modn sitl: warning: {text}", file=sys.stderr, flush=True))
    except OSError as exc:
        raise InputError(f"cannot open the per-vehicle endpoints or --fleet-net {setup['fleet_net_text']}: "
                         f"{exc.strerror}") from None
    fleet.outs.append(endpoints.address)
    return fleet, endpoints


def _serve(args, setup: dict, fleet, endpoints):
    """Run until SIGINT/SIGTERM, --duration or --until-done; returns the fleet's ground truth."""
    run_cfg = setup["run"]
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        if endpoints is not None:
            endpoints.start()
        fleet.start()
        start = fleet.describe()
        start["report"] = args.report
        if endpoints is not None:
            endpoints.attach(fleet.address)
            start["autopilot"] = endpoints.vehicle_urls()  # drone k's companion: --autopilot autopilot[k]
            start["fleet_network"] = endpoints.fleet_url()
        print(json.dumps(start), flush=True)
        while not stop.is_set():
            stop.wait(0.1)
            if fleet.error is not None:
                break
            if run_cfg.duration is not None and fleet.now() >= run_cfg.duration:
                break
            if run_cfg.until_done and fleet.world.all_done and all(v.landed for v in fleet.vehicles):
                break
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        truth = fleet.stop() if fleet._thread is not None else None
        if endpoints is not None:
            endpoints.stop()
    return truth


def _report(args, setup: dict, fleet, truth) -> int:
    """Write the ground-truth report (on stdout if the file cannot be written: never lose it)."""
    from ground.report import truth_report, write_json_atomic

    report = None if truth is None else truth_report(setup["scenario"], truth)
    if report is not None:
        try:
            write_json_atomic(args.report, report)
        except OSError as exc:  # the report is the point of the run: never lose it
            print(json.dumps(report), flush=True)
            print(f"modn sitl: cannot write {args.report} ({exc.strerror}); the report is on stdout", file=sys.stderr)
            return 1
        print(json.dumps({"event": "stopped", "report": args.report, "sim_time_s": report["sim_time_s"],
                          "tasks_done": report["tasks_done"], "violations": report["violation_counts"]}), flush=True)
    if fleet.error is not None:
        print(f"modn sitl: the fleet failed: {fleet.error!r}", file=sys.stderr)
        return 1
    return 0
