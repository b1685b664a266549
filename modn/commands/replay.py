"""Rebuild every decision of one companion offline from its tlog alone (world state -> encoder
-> Q-values -> shield) and report how many agree with what was flown (docs/onboard.md, "Replay").
Exit status 0 when every decision agrees."""
from __future__ import annotations


def add_arguments(p) -> None:
    p.add_argument("tlog", metavar="TLOG", help="a companion's .tlog (`modn fly --logs DIR` writes DIR/drone{k}.tlog)")
    p.add_argument("--bundle", required=True, help="the policy bundle the companion flew")
    p.add_argument("--mission", metavar="FILE", default=None,
                   help="the mission file a companion on --autopilot flew (default: mission.json beside the tlog)")
    p.add_argument("--margin", type=float, default=None,
                   help="the shield margin the companion flew with, if not the default")
    p.add_argument("--json", action="store_true",
                   help='print {"decisions": N, "agree": M, "first_divergence": null or {...}}')


def run(args) -> int:
    import json

    from ground.replay import replay

    r = replay(args.tlog, args.bundle, mission=args.mission, margin=args.margin)
    if args.json:
        print(json.dumps(r))
    else:
        pct = 100.0 * r["agree"] / r["decisions"] if r["decisions"] else 0.0
        print(f"drone {r['drone']} ({r['link']}): {r['agree']} of {r['decisions']} decisions agree ({pct:.1f} %)")
        if r["tlog_note"]:
            print(f"note: the tlog was {r['tlog_note']}")
        d = r["first_divergence"]
        if d is not None:
            print(f"first divergence: decision {d['decision']} at t={d['t']} s: flown {d['flown']}, "
                  f"replayed {d['replayed']} ({d['problem'] or 'state fit'})")
    return 0 if r["decisions"] and r["agree"] == r["decisions"] else 1
