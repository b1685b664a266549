"""One onboard decision (encode + forward + argmax, batch 1): numpy runtime vs ONNX Runtime
vs torch, side by side in one run, plus the cold start of a fresh process per runtime.

    .venv/bin/python benchmarks/bench_inference.py [--scenarios paper-fixed grid-8] [--repeats 5000]

Bundles of freshly initialised networks (the trainer's default 64-64 architecture) are
exported for each scenario into a temporary folder; a dense forward pass costs the same
whatever the weights' values. Prints a Markdown table for docs/benchmarks.md (Export).
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from bench.machine import CpuWatch, describe, machine_facts
from bench.inference_bench import RUNTIMES, cold_start, measure_latency
from export.bundle_writer import export_untrained
from mission import presets
from mission.tables import markdown_header, markdown_row


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenarios", nargs="+", default=["paper-fixed", "grid-8"], help="scenario presets to measure")
    p.add_argument("--repeats", type=int, default=5000, help="timed decisions per runtime and kind")
    p.add_argument("--cold-runs", type=int, default=7, help="fresh processes per runtime for the cold start")
    args = p.parse_args()
    v = machine_facts()
    libs = v["libraries"]
    print(f"Python {v['python']}, numpy {libs['numpy']}, onnxruntime {libs['onnxruntime']}, torch {libs['torch']}\n")
    print(markdown_header(["scenario (K, obs)", "runtime", "one drone median µs", "p99 µs", "fleet median µs", "p99 µs",
                           "vs numpy (one / fleet)", "cold start ms in process / whole process", "peak RSS MB",
                           "torch/onnx imported"], align="ll" + "r" * 7 + "l"))
    with tempfile.TemporaryDirectory(prefix="bench-inference-") as tmp, CpuWatch() as watch:
        for name in args.scenarios:
            s = presets.get(name)
            b = Path(tmp) / name
            m = export_untrained(s, b, parity_states=2000)
            lat = measure_latency(b, repeats=args.repeats)
            base = lat["numpy"]
            for rt in RUNTIMES:
                c = cold_start(b, rt, runs=args.cold_runs)
                one, fl = lat[rt]["one"], lat[rt]["fleet"]
                print(markdown_row([
                    f"{name} ({s.n_drones}, {m['network']['obs_size']})", rt, f"{one['median_us']:.1f}",
                    f"{one['p99_us']:.1f}", f"{fl['median_us']:.1f}", f"{fl['p99_us']:.1f}",
                    f"{one['median_us'] / base['one']['median_us']:.2f}x / {fl['median_us'] / base['fleet']['median_us']:.2f}x",
                    f"{c['in_process_ms']:.0f} / {c['process_wall_ms']:.0f}", f"{c['peak_rss_mb']:.1f}",
                    ", ".join(c["heavy_imports"]) or "none"]), flush=True)
    print(f"\nMachine (measured): {describe(v, watch.result())}.")  # bench/machine.py
    return 0


if __name__ == "__main__":
    sys.exit(main())
