"""What running the policy onboard costs, in time and energy, next to flying.

Measures one drone's decision (encode + forward + argmax, batch 1) and the whole fleet's
in one call for the numpy runtime, ONNX Runtime and torch side by side, their cold start
and peak RSS in a fresh process and their model bytes; prices the numpy runtime's decision
on companion-computer power profiles against the flight energy of one step; and shows the
board's standing draw as a share of hover power and of the battery over a mission.

Without --bundle, a bundle of freshly initialised networks (the trainer's default
architecture) is exported for --scenario into a temporary folder: the cost of a dense
forward pass does not depend on the weights' values.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

from mission.errors import InputError
from modn.scenario_args import add_scenario_args, scenario_from_args


def add_arguments(p) -> None:
    p.add_argument("--bundle", default=None, help="bundle directory to measure (default: export an untrained one for --scenario)")
    add_scenario_args(p)
    p.add_argument("--drone", type=int, default=0, help="which drone's network to time alone (default: 0)")
    p.add_argument("--repeats", type=int, default=2000, help="timed decisions per runtime and kind (default: 2000)")
    p.add_argument("--cold-runs", type=int, default=5, help="fresh processes per runtime for the cold start (default: 5)")
    p.add_argument("--profile", action="append", default=[], metavar="NAME[=ACTIVE_W,IDLE_W,SPEED]",
                   help="companion-computer profile: a built-in name (raspberry-pi-4, raspberry-pi-5, "
                        "jetson-orin-nano-15w) or your own figures; repeatable (default: all built-ins)")
    # -- flight-controller targets (issue 13, docs/embedded.md) --
    p.add_argument("--mcu-states", type=int, default=300, help="parity states run on each emulated Cortex-M board (default: 300)")
    p.add_argument("--no-embedded", action="store_true", help="skip the C runtime and the Cortex-M section")
    # -- end flight-controller targets --
    p.add_argument("--json", action="store_true", help="print the report as JSON instead of Markdown")
    p.add_argument("--out", default=None, metavar="DIR", help="also write DIR/bench.json, DIR/bench.md and the chart DIR/bench.png")


def _profiles(texts: list[str]):
    from bench.power_profiles import PROFILES, parse_profile, profile_by_name

    if not texts:
        return PROFILES
    return tuple(parse_profile(t) if "=" in t else profile_by_name(t) for t in texts)


def _write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def run(args) -> int:
    from bench.bench_report import markdown, plot, run_bench

    if args.repeats < 10:
        raise InputError(f"--repeats must be >= 10, got {args.repeats}")
    if args.cold_runs < 1:
        raise InputError(f"--cold-runs must be >= 1, got {args.cold_runs}")
    profiles = _profiles(args.profile)
    options = dict(drone=args.drone, repeats=args.repeats, cold_runs=args.cold_runs, profiles=profiles)
    # -- flight-controller targets (issue 13): the bundle outlives run_bench for the C and MCU sections --
    import tempfile

    from bench.embedded import add_embedded, markdown as embedded_markdown
    from bench.bench_report import default_bundle

    with tempfile.TemporaryDirectory(prefix="modn-bench-") as tmp:
        if args.bundle:
            from onboard.runtime import load_bundle

            from onboard.bundle import check_onnx_section

            bundle = Path(os.path.abspath(args.bundle))  # relative to where modn was started
            rt = load_bundle(bundle)  # verify everything before spending minutes on it
            check_onnx_section(rt.manifest, str(bundle / "manifest.json"))
            report = run_bench(bundle, **options)
        else:
            s = scenario_from_args(args)
            bundle = default_bundle(s, Path(tmp))
            report = run_bench(bundle, bundle_note=f"untrained {s.name} bundle exported for this run", **options)
        if not args.no_embedded:
            add_embedded(report, bundle, drone=args.drone, repeats=args.repeats, mcu_states=args.mcu_states)
    text = markdown(report) + (embedded_markdown(report) if "c_host" in report else "")
    # -- end flight-controller targets --
    print(json.dumps(report, indent=2) if args.json else text)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        _write(out / "bench.json", json.dumps(report, indent=2) + "\n")
        _write(out / "bench.md", text + "\n")
        plot(report, out / "bench.png")
    return 0
