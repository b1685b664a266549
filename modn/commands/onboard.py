"""Fly one drone's policy over MAVLink, as its companion computer does.

Loads drone k's network from a bundle (numpy only), listens to the fleet on --connect,
takes off, decides once per simulated time step through the safety shield, returns and
lands when the tasks are done or a failsafe fires. One JSON line per decision goes to
--log; the summary is printed as JSON at exit. Exit status 0 once landed at home.
"""
from __future__ import annotations

import sys

from mission.errors import InputError


def add_arguments(p) -> None:
    p.add_argument("--bundle", required=True, help="policy bundle folder (from `modn export`)")
    p.add_argument("--drone", type=int, required=True, help="this drone's index k (0-based; its system id is k+1)")
    p.add_argument("--connect", default=None,
                   help="where to listen for the fleet, udpin:HOST:PORT (default: udpin:127.0.0.1:<14551+k>, "
                        "where `modn sitl` sends to drone k's companion)")
    p.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing key file (32 raw bytes or 64 hex digits); unsigned frames are then rejected")
    p.add_argument("--log", metavar="FILE", help="append one JSON line per decision (and a summary) to FILE")
    p.add_argument("--speed", type=float, default=None,
                   help="the fleet's time acceleration, if known (default: measured from its timestamps)")
    p.add_argument("--start-at", type=float, default=None, metavar="SECONDS",
                   help="simulated time at which the mission clock starts (default: the next step boundary once all fly)")
    p.add_argument("--max-steps", type=int, default=None, help="step cap (default: the scenario's max_steps)")
    p.add_argument("--margin", type=float, default=None,
                   help="shield margin above the return reserve, in energy units (default: one hover step, p_hover)")
    p.add_argument("--timeout", type=float, default=None, metavar="SECONDS",
                   help="give up after this many wall-clock seconds (default: bounded by simulated-time limits only)")


def run(args) -> int:
    import signal

    from mission.errors import InputError
    from onboard.link import Link
    from wire.address import companion_port
    from wire.signing import load_key
    from onboard.clock import SimClock
    from onboard.log import DecisionLog, print_json
    from onboard.loop import Agent, AgentConfig
    from onboard.runtime import load_bundle

    runtime = load_bundle(args.bundle, drone=args.drone)
    key = load_key(args.signing_key) if args.signing_key else None
    if args.max_steps is not None and args.max_steps < 1:
        raise InputError(f"--max-steps must be >= 1, got {args.max_steps}")
    connect = args.connect or f"udpin:127.0.0.1:{companion_port(args.drone)}"
    link = Link(args.drone, runtime.scenario.n_drones, connect, signing_key=key, clock=SimClock(args.speed))
    log = DecisionLog(args.log)
    cfg = AgentConfig(start_at=args.start_at, max_steps=args.max_steps, margin=args.margin)
    agent = Agent(runtime, args.drone, link, log, cfg)

    def stop(signum, _frame):  # SIGTERM/SIGINT: leave the loop, write the summary, exit non-zero
        agent.stop_requested = signal.Signals(signum).name

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    print_json({"event": "listening", "drone": args.drone, "address": "%s:%d" % link.address[:2],
                "signed": key is not None})
    try:
        summary = agent.run(wall_timeout_s=args.timeout)
    finally:
        log.close()
        link.close()
    print_json({"summary": summary})
    if summary["one_brain"]["conflict"]:  # the operator must act: say it where a person looks
        print(f"modn onboard: {summary['reason']}", file=sys.stderr)
    return 0 if summary["ok"] else 1
