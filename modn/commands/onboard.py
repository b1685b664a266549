"""Fly one drone's policy over MAVLink, as its companion computer does.

Loads drone k's network from a bundle (numpy only). Two ways to link it (docs/onboard.md,
"Links"): its own flight controller on --autopilot (serial DEVICE:BAUD, tcp:, udpin:, udpout:)
plus the fleet network on --fleet, with the task list from --mission; or the fleet's one radio
network on --connect (udpin:), which hears every vehicle and their task board. It takes off,
decides once per simulated time step through the safety shield, returns and
lands when the tasks are done or a failsafe fires. One JSON line per decision goes to
--log; the summary is printed as JSON at exit. Exit status 0 once landed at home.
"""
from __future__ import annotations

import sys

from mission.errors import InputError


def add_arguments(p) -> None:
    from mission.settings import add_flags
    from onboard.settings import AgentConfig, CompanionRun

    p.add_argument("--bundle", required=True, help="policy bundle folder (from `modn export`)")
    add_flags(p, CompanionRun, only=("drone",))
    p.add_argument("--autopilot", metavar="URL", default=None,
                   help="this drone's own flight controller, stock ArduCopter messages only: DEVICE:BAUD (serial, "
                        "e.g. /dev/ttyAMA0:921600 on TELEM2), tcp:HOST:PORT, udpin:HOST:PORT or udpout:HOST:PORT")
    p.add_argument("--fleet", metavar="URL", default=None,
                   help="with --autopilot: the fleet network shared with the other companions, e.g. "
                        "udpout:10.0.0.255:14600 on a mesh radio, or the fleet endpoint `modn sitl` prints")
    p.add_argument("--mission", metavar="FILE", default=None,
                   help="with --autopilot: the mission file (the format `modn fly --mission` reads), the task list")
    p.add_argument("--connect", default=None,
                   help="instead of --autopilot: the fleet's one radio network, udpin:HOST:PORT (default: "
                        "udpin:127.0.0.1:<14551+k>, where `modn sitl` sends to drone k's companion)")
    p.add_argument("--tlog", metavar="FILE", default=None,
                   help="append every MAVLink frame sent and received (both links) to this .tlog")
    p.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing key file (32 raw bytes or 64 hex digits); unsigned frames are then rejected")
    p.add_argument("--log", metavar="FILE", help="append one JSON line per decision (and a summary) to FILE")
    from modn.calibration_args import add_calibration_arg

    add_calibration_arg(p, "bundle")
    # --speed, --timeout; --start-at, --max-steps, --margin (onboard/settings.py, docs/onboard.md "Flags")
    add_flags(p, CompanionRun, skip=("drone",))
    add_flags(p, AgentConfig)


def _missions(args, s):
    """The mission file's one mission, refused unless it is for the bundle's scenario."""
    from mission.missions import read_mission_file

    mission_scenario, missions = read_mission_file(args.mission)
    if mission_scenario.to_dict() != s.to_dict():
        raise InputError(f"--mission {args.mission} is for scenario {mission_scenario.name!r}, "
                         f"not the bundle's {s.name!r}")
    missions.check(s)
    if len(missions) != 1:
        raise InputError(f"--mission {args.mission}: one mission expected, got {len(missions)}")
    return missions


def _check_links(args) -> bool:
    """The two ways to link (docs/onboard.md, "Links"), given one way only; True = --autopilot."""
    own_only = args.autopilot is not None
    if own_only and args.connect:
        raise InputError("--connect (the fleet's one radio network) and --autopilot (the own flight controller) "
                         "are two ways to link: give one")
    if not own_only and (args.fleet or args.mission):
        raise InputError("--fleet and --mission go with --autopilot")
    if own_only and not (args.fleet and args.mission):
        raise InputError("--autopilot needs --fleet URL (the peers) and --mission FILE (the task list)")
    return own_only


def _open_links(args, s, key, clock, tlog, missions):
    """(link, fleet): the own flight controller plus the fleet network, or the one radio network
    (fleet None). Whatever was opened is closed again if the next one cannot be."""
    from onboard.fleetlink import FleetLink
    from onboard.link import Link
    from wire.address import LOOPBACK, companion_port

    if args.autopilot is None:
        connect = args.connect if args.connect is not None else f"udpin:{LOOPBACK}:{companion_port(args.drone)}"
        return Link(args.drone, s.n_drones, connect, signing_key=key, clock=clock, tlog=tlog), None
    link = Link(args.drone, s.n_drones, args.autopilot, signing_key=key, clock=clock, own_only=True,
                flag="--autopilot", tlog=tlog)
    try:
        fleet = FleetLink(args.drone, s, args.fleet, link, missions.task_xy[0], missions.lengths[0], tlog=tlog,
                          warn=lambda text: print(f"modn onboard: warning: {text}", file=sys.stderr, flush=True))
    except BaseException:
        link.close()
        raise
    return link, fleet


def run(args) -> int:
    import signal
    import time

    from onboard.clock import SimClock
    from onboard.log import DecisionLog, print_json
    from mission.settings import from_args
    from onboard.loop import Agent, AgentConfig
    from onboard.runtime import load_bundle
    from onboard.settings import CompanionRun
    from wire.signing import load_key
    from wire.tlog import TlogWriter

    from modn.flag_errors import for_flag
    from modn.output_paths import check_output_file

    companion = from_args(CompanionRun, args)  # every flag's range, before anything is opened
    cfg = from_args(AgentConfig, args)
    check_output_file(args.log, "--log")
    check_output_file(args.tlog, "--tlog")
    with for_flag("--drone", when="drone "):  # the bundle's K bounds the index
        runtime = load_bundle(args.bundle, drone=args.drone)
    s = runtime.scenario
    from modn.calibration_args import check_bundle

    check_bundle(args, args.bundle)  # the shield trusts the bundle's model; --calibration only asks which
    key = load_key(args.signing_key, flag="--signing-key") if args.signing_key else None
    own_only = _check_links(args)
    missions = _missions(args, s) if own_only else None
    tlog = TlogWriter(args.tlog, offset_s=time.time()) if args.tlog else None
    link, fleet = _open_links(args, s, key, SimClock(companion.speed), tlog, missions)
    log = DecisionLog(args.log)
    agent = Agent(runtime, args.drone, link, log, cfg, fleet=fleet)

    def stop(signum, _frame):  # SIGTERM/SIGINT: leave the loop, write the summary, exit non-zero
        agent.stop_requested = signal.Signals(signum).name

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    if key is None:  # said at start-up, never a silent unsigned flight (docs/security.md)
        print("modn onboard: warning: no --signing-key: frames are not signed or checked; anyone on the "
              "links can speak for a peer (the plausibility checks still apply)", file=sys.stderr, flush=True)
    address = args.autopilot if own_only else "%s:%d" % link.address[:2]
    print_json({"event": "listening", "drone": args.drone, "address": address, "signed": key is not None,
                **({"fleet": args.fleet} if own_only else {})})
    try:
        summary = agent.run(wall_timeout_s=companion.timeout)
    finally:
        log.close()
        link.close()
        if fleet is not None:
            fleet.close()
        if tlog is not None:
            tlog.close()
    if fleet is not None:
        summary["fleet_link"] = dict(fleet.stats)
    print_json({"summary": summary})
    if summary["one_brain"]["conflict"]:  # the operator must act: say it where a person looks
        print(f"modn onboard: {summary['reason']}", file=sys.stderr)
    return 0 if summary["ok"] else 1
