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

from dataclasses import dataclass

from mission.errors import InputError
from mission.settings import add_flags, from_args, setting, validate
from modn.scenario_args import add_scenario_args, scenario_from_args


@dataclass(frozen=True)
class BenchSettings:
    """The counts of one benchmark, declared once (mission/settings.py): flags, --help, checks."""

    drone: int = setting(0, "which drone's network to time alone", low=0, high=249,
                         why="MAVLink system ids end at 250 (and the bundle's K bounds it)")
    repeats: int = setting(2000, "timed decisions per runtime and kind", low=10, high=10_000_000,
                           why="a median of fewer is noise; more takes hours")
    cold_runs: int = setting(5, "fresh processes per runtime for the cold start", low=1, high=1000)
    mcu_states: int = setting(300, "parity states run on each emulated Cortex-M board", low=1, high=100_000,
                              why="each state is a decision emulated in QEMU")

    def __post_init__(self) -> None:
        validate(self)


def add_arguments(p) -> None:
    p.add_argument("--bundle", default=None, help="bundle directory to measure (default: export an untrained one for --scenario)")
    add_scenario_args(p)
    add_flags(p, BenchSettings, skip=("mcu_states",))  # --drone, --repeats, --cold-runs
    p.add_argument("--profile", action="append", default=[], metavar="NAME[=ACTIVE_W,IDLE_W,SPEED]",
                   help="companion-computer profile: a built-in name (raspberry-pi-4, raspberry-pi-5, "
                        "jetson-orin-nano-15w) or your own figures; repeatable (default: all built-ins)")
    # -- flight-controller targets (issue 13, docs/embedded.md) --
    add_flags(p, BenchSettings, only=("mcu_states",))
    p.add_argument("--no-embedded", action="store_true", help="skip the C runtime and the Cortex-M section")
    # -- end flight-controller targets --
    p.add_argument("--json", action="store_true", help="print the report as JSON instead of Markdown")
    p.add_argument("--out", default=None, metavar="DIR", help="also write DIR/bench.json, DIR/bench.md and the chart DIR/bench.png")


def _profiles(texts: list[str]):
    from bench.power_profiles import PROFILES, parse_profile, profile_by_name

    from modn.flag_errors import for_flag

    if not texts:
        return PROFILES
    with for_flag("--profile"):
        return tuple(parse_profile(t) if "=" in t else profile_by_name(t) for t in texts)


def _check_drone(drone: int, s) -> None:
    if not 0 <= drone < s.n_drones:
        raise InputError(f"--drone: must be in [0, {s.n_drones - 1}] for scenario {s.name!r} (got {drone})")


def _write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def run(args) -> int:
    from bench.bench_report import markdown, plot, run_bench

    from modn.output_paths import check_output_dir

    from_args(BenchSettings, args)  # every count's range, before any work
    check_output_dir(args.out, "--out")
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
            _check_drone(args.drone, rt.scenario)
            report = run_bench(bundle, **options)
        else:
            s = scenario_from_args(args)
            _check_drone(args.drone, s)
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
