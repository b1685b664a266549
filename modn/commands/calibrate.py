"""Fit the energy model's power terms to what a fleet really drew, from its logs (docs/energy.md,
"Calibration"): telemetry logs (.tlog: `modn onboard --tlog`, `modn fly --logs DIR`, MAVProxy,
QGroundControl) and ArduPilot DataFlash logs (.bin), read with pymavlink.

Output keys (the JSON file --out writes, and the --json line):
  hover_w         power hovering, watts
  forward_w       power in forward flight at the scenario's speed, watts
  payload_w       extra power while the payload captures, watts
  usable_wh       usable energy of a full pack, watt-hours
  residual_p99_w  99th percentile of the fit's |residual| over its windows, watts
  samples         fit windows (>= 4 s of airborne flight between two battery readings)
  hover_w_sd, forward_w_sd, payload_w_sd, usable_wh_sd
                  standard error of each term (least squares; usable_wh: of the median)
The scenario's model is shown beside the fit. A scenario takes the result with
--calibration CAL.json (train, evaluate, fly, onboard, export): its bundle's manifest and hash
then carry the calibrated model."""
from __future__ import annotations

from modn.scenario_args import add_scenario_args, scenario_from_args


def add_arguments(p) -> None:
    p.add_argument("logs", nargs="+", metavar="LOG", help=".tlog or DataFlash .bin logs of one fleet's flights")
    add_scenario_args(p)
    p.add_argument("--out", metavar="CAL.json", default=None, help="write the calibration here (JSON)")
    p.add_argument("--json", action="store_true", help="print the calibration as one JSON line")


def run(args) -> int:
    import json
    from pathlib import Path

    from ground.calibrate import calibrate
    from mission.calibration import apply
    from mission.errors import InputError
    from mission.tables import markdown_table

    s = scenario_from_args(args)
    cal = calibrate([Path(p) for p in args.logs])
    apply(s, cal)  # refuse one the scenario cannot take, before anything is written
    if args.out is not None:
        out = Path(args.out)
        if out.is_dir():
            raise InputError(f"--out {out} is a directory, give a file name")
        tmp = out.with_name(out.name + ".tmp")
        tmp.write_text(cal.to_json())
        tmp.replace(out)
    if args.json:
        print(json.dumps(cal.to_dict(), sort_keys=True))
        return 0
    model = {"hover_w": s.p_hover * s.unit_watts, "forward_w": s.p_forward * s.unit_watts,
             "payload_w": s.p_execute * s.unit_watts, "usable_wh": s.battery_wh}
    print(f"calibration from {len(args.logs)} log(s), {cal.samples} windows; scenario {s.name}")
    rows = [[k, f"{getattr(cal, k):.2f}", f"{getattr(cal, k + '_sd'):.2f}", f"{v:.2f}", f"{getattr(cal, k) / v:.3f}"]
            for k, v in model.items()]
    print(markdown_table(["term", "fit", "+- (1 sd)", "scenario's model", "fit / model"], rows))
    print(f"residual p99: {cal.residual_p99_w:.2f} W" + (f"; written to {args.out}" if args.out else ""))
    return 0
