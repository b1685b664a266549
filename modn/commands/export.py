"""Export a training run to a self-describing policy bundle.

Writes BUNDLE_DIR/manifest.json, weights.npz (plain float32 arrays, one set per drone),
policy.onnx (all drones) and drone_K.onnx (one per drone), after checking that torch,
ONNX Runtime, onnx's ReferenceEvaluator and the numpy runtime agree on states drawn from
the environment (recorded in the manifest). Nothing is written if any check fails.

With --target c|lua (docs/embedded.md) the source may also be a bundle: OUT is that bundle
plus the generated C99 source and header (float32 or --quant int8) or Lua 5.3 applet, for the
whole fleet or --drone k, recorded with their sha256 and their own parity gate in the manifest.
"""
from __future__ import annotations

import json

from mission.errors import InputError
from mission.tables import markdown_table


def add_arguments(p) -> None:
    p.add_argument("run_dir", metavar="RUN_DIR", help="training run directory (written by `modn train`), "
                   "or with --target a bundle directory")
    p.add_argument("--checkpoint", default=None,
                   help="checkpoint file, or its name inside RUN_DIR/checkpoints (default: the run's latest)")
    p.add_argument("--out", required=True, metavar="BUNDLE_DIR", help="bundle directory to create")
    p.add_argument("--force", action="store_true", help="replace BUNDLE_DIR if it already holds a bundle")
    p.add_argument("--parity-states", type=int, default=10_000,
                   help="environment states for the parity check (default: 10000)")
    p.add_argument("--seed", type=int, default=0, help="seed of the parity states (default: 0)")
    p.add_argument("--json", action="store_true", help="print the manifest as JSON instead of a summary")
    # generated targets (docs/embedded.md)
    p.add_argument("--target", choices=("c", "lua"), default=None,
                   help="also generate the flight-controller target: C99 (modn_policy.c/.h) or a Lua 5.3 ArduPilot applet")
    p.add_argument("--quant", choices=("float32", "int8"), default="float32",
                   help="C target weights: float32, or int8 with per-channel scales (default: float32)")
    p.add_argument("--drone", type=int, default=None, metavar="K",
                   help="generate drone K's network only (default: the whole fleet)")
    p.add_argument("--int8-min-agreement", type=float, default=None, metavar="X",
                   help="int8 gate: least share of (state, drone) pairs whose greedy action equals float32's "
                        "(default: 0.995, or 0.999 for a bundle written by `modn quantise`; recorded in the manifest)")
    p.add_argument("--int8-weights", choices=("wide", "packed"), default="wide",
                   help="int8 weight layout: int16 pairs for one SMLAD per two multiply-adds, or packed bytes "
                        "(half the flash, SXTB16 first; default: wide)")
    from modn.calibration_args import add_calibration_arg

    add_calibration_arg(p, "run")  # from a bundle (with --target): must be the bundle's own
    p.add_argument("--target-states", type=int, default=1000,
                   help="world states for the target's parity gate (default: 1000)")


def run(args) -> int:
    from export.bundle_writer import export_run

    from modn.calibration_args import calibration_file, check_target_source

    cf = calibration_file(args)  # a bad file: one line, before anything is staged
    if args.target:
        check_target_source(args, cf)
        from export.targets.build import export_target, summary as target_summary

        manifest = export_target(args.run_dir, args.out, args.target, quant=args.quant, drone=args.drone,
                                 force=args.force, parity_states=args.target_states, seed=args.seed,
                                 checkpoint=args.checkpoint, parity_states_bundle=args.parity_states,
                                 int8_min_agreement=args.int8_min_agreement, int8_weights=args.int8_weights)
        print(json.dumps(manifest, indent=2) if args.json else target_summary(args.out, args.target, manifest))
        return 0
    if args.drone is not None or args.quant != "float32":
        raise InputError("--drone and --quant apply to a generated target: add --target c (or lua)")
    manifest = export_run(args.run_dir, args.out, checkpoint=args.checkpoint, force=args.force,
                          parity_states=args.parity_states, seed=args.seed, calibration=cf)
    if args.json:
        print(json.dumps(manifest, indent=2))
    else:
        print(summary(args.out, manifest))
    return 0


def summary(out, manifest) -> str:
    s, net, par = manifest["scenario"], manifest["network"], manifest["parity"]
    lines = [f"bundle {out}: scenario {s['name']}, {net['n_drones']} drones, "
             f"network {net['obs_size']}-{'-'.join(map(str, net['hidden']))}-{net['n_actions']} {net['dtype']}"]
    for name, f in manifest["files"].items():
        lines.append(f"  {name:<16} {f['bytes']:>9} bytes  sha256 {f['sha256'][:16]}")
    tol = par["tolerance"]
    lines.append(f"parity on {par['states']} environment states (max |dQ| <= {tol['max_abs_dq']:g} x max(1, |Q|),"
                 f" here x {tol.get('q_scale', 1.0):.3g}):")
    lines.append(markdown_table(["runtime", "max abs dQ", "argmax checked", "argmax mismatches"],
                                [[name, f"{r['max_abs_dq']:.2e}", r["argmax_checked"], r["argmax_mismatch"]]
                                 for name, r in par["runtimes"].items()]))
    return "\n".join(lines)
