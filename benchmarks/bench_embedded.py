"""The policy on the flight controller, side by side in one run (docs/embedded.md):
C vs numpy decision on this machine, int8 vs float32 weight flash, the Cortex-M4/M7
firmware's flash, RAM and instructions per decision in QEMU, and the Lua applet's VM
instructions, for paper-fixed (a given bundle, e.g. a trained one) and grid-8 (K = 26).

    .venv/bin/python benchmarks/bench_embedded.py --bundle bundles/pf [--grid8-bundle B] [--student-bundle S]
        [--quantised-bundle Q] [--out DIR]

Without --grid8-bundle an untrained grid-8 bundle is exported (costs do not depend on the
weights' values). Prints a Markdown report for docs/benchmarks.md and writes DIR/embedded.json.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from bench.c_host import measure
from bench.machine import CpuWatch, describe, machine_facts
from bench.mcu import mcu_section
from export.bundle_writer import export_untrained
from export.targets.build import export_target
from mission import presets
from mission.errors import InputError
from mission.tables import markdown_table


def one(bundle: Path, name: str, tmp: Path, repeats: int, mcu_states: int) -> dict:
    from onboard.runtime import load_bundle

    r: dict = {"scenario": name, "bundle": str(bundle),
               "macs": sum(int(w.size) for w, _ in load_bundle(bundle, drone=0).layers(0))}
    export_target(bundle, tmp / f"{name}-c", "c", parity_states=1000)
    r["host"] = measure(tmp / f"{name}-c", bundle, drone=0, repeats=repeats)
    try:
        m8 = export_target(bundle, tmp / f"{name}-c8", "c", quant="int8", parity_states=1000)
        bar = m8["targets"]["c"]["parity"]["min_agreement"]
        r["int8_gate"] = f"passed at the default bar ({bar:.1%}{'' if bar >= 0.999 else '; issue 28 asks 99.9 %'})"
    except InputError as exc:  # report the miss, then measure the build with the bar lowered, flagged
        r["int8_gate"] = f"FAILED at the default bar: {exc}"
        m8 = export_target(bundle, tmp / f"{name}-c8", "c", quant="int8", parity_states=1000, int8_min_agreement=0.95)
    c8 = m8["targets"]["c"]
    r["int8"] = {k: c8[k] for k in ("weight_bytes", "float32_weight_bytes", "weight_bytes_ratio")}
    r["int8"]["parity"] = {k: c8["parity"][k] for k in ("argmax_agreement", "flips_max_rel_gap",
                                                          "q_regret_mean", "q_regret_max", "below_reserve")}
    r["mcu_float32_drone0"] = mcu_section(bundle, "float32", drone=0, n_states=mcu_states)["targets"]
    # the int8 build's costs do not depend on whether it met the bar; measured at the bar the gate used above
    bar = None if r["int8_gate"].startswith("passed") else 0.95
    r["mcu_int8_drone0"] = mcu_section(bundle, "int8", drone=0, n_states=mcu_states, int8_min_agreement=bar)["targets"]
    lua = export_target(bundle, tmp / f"{name}-lua", "lua", drone=0, parity_states=200)["targets"]["lua"]
    r["lua"] = {"rows_per_tick": lua["rows_per_tick"], **lua["parity"]["vm_instructions"],
                "neurons": sum(int(b.size) for _, b in load_bundle(bundle, drone=0).layers(0)),
                "decide_mismatch": lua["parity"]["decide_mismatch"], "max_abs_dq": lua["parity"]["max_abs_dq"]}
    return r


def _host_table(rows: list[dict]) -> str:
    body = []
    for r in rows:
        h = r["host"]
        body.append([r["scenario"], f"{h['numpy_act']['median_us']:.1f}", f"{h['c_act']['median_us']:.2f}",
                     f"{h['numpy_act']['median_us'] / h['c_act']['median_us']:.1f}x", f"{h['numpy_decide']['median_us']:.1f}",
                     f"{h['c_decide']['median_us']:.2f}", f"{h['numpy_decide']['median_us'] / h['c_decide']['median_us']:.0f}x"])
    return markdown_table(["scenario", "numpy decision µs", "C modn_act µs", "C / numpy speed-up", "numpy + shield µs",
                           "C modn_decide µs", "speed-up"], body)


def _mcu_table(rows: list[dict]) -> str:
    body = []
    for r in rows:
        int8_label = "int8, drone 0" + ("" if r["int8_gate"].startswith("passed") else " (bar lowered, see below)")
        for label, sec in (("float32, drone 0", r["mcu_float32_drone0"]), (int8_label, r["mcu_int8_drone0"])):
            if "skipped" in sec:
                body.append([r["scenario"], label, "-", f"skipped: {sec['skipped']}", *[""] * 7])
                continue
            for t, b in sec.items():
                body.append([r["scenario"], label, f"{t} @ {b['mhz']:g} MHz", b["flash_bytes"], b["ram_bytes"],
                             f"{b['instructions_per_decision']:.0f}", f"{b['instructions_act']:.0f}", r["macs"],
                             f"{r['macs']}-{2 * r['macs']}", f"{b['est_us']:.0f} / {b['est_us_cpi2']:.0f}",
                             f"{b['decide_equal_host_c']} / {b['decide_equal_onboard']} of {b['pairs']}"])
    return markdown_table(["scenario", "build", "board", "flash B", "RAM B", "modn_decide instr.", "modn_act instr.",
                           "multiply-adds", "CMSIS-NN-class estimate (1-2 / MAC)", "est. µs CPI 1 / 2",
                           "decisions = host / onboard"], body, align="lll" + "r" * 8)


def _int8_table(rows: list[dict]) -> str:
    body = []
    for r in rows:
        q, p = r["int8"], r["int8"]["parity"]
        body.append([r["scenario"], f"{q['weight_bytes']} / {q['float32_weight_bytes']} = {q['weight_bytes_ratio']:.1%}",
                     f"{p['argmax_agreement']:.2%}", f"{p['flips_max_rel_gap']:.2%}",
                     f"{p['q_regret_mean']:.2g} / {p['q_regret_max']:.2g}", p["below_reserve"], r["int8_gate"][:60]])
    return markdown_table(["scenario", "int8 / float32 weight bytes (fleet)", "int8 greedy agreement",
                           "largest flipped top-two gap / Q spread", "Q regret mean / max", "below reserve", "int8 gate"],
                          body, align="lrrrrrl")


def _lua_table(rows: list[dict]) -> str:
    body = [[r["scenario"], f"{lu['decision_median']} / {lu['decision_max']}", lu["max_per_step_call"], lu["rows_per_tick"],
             -(-lu["neurons"] // lu["rows_per_tick"]), f"{lu['module_heap_kb']:.0f}", lu["decide_mismatch"]]
            for r in rows for lu in [r["lua"]]]
    return markdown_table(["scenario", "Lua VM instructions / decision (median / max)", "most in one step() call",
                           "neurons per call", "calls per decision", "module heap KB", "decisions differ"], body)


def markdown(rows: list[dict], argv: str, machine: str) -> str:
    return "\n\n".join([f"Command: `{argv}`. Machine (measured): {machine}.", _host_table(rows), _mcu_table(rows),
                         _int8_table(rows), _lua_table(rows)])


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--bundle", required=True, help="paper-fixed bundle (e.g. a trained one)")
    p.add_argument("--grid8-bundle", default=None, help="grid-8 bundle (default: export an untrained one)")
    p.add_argument("--student-bundle", default=None, help="a paper-fixed student bundle (modn distill), measured too")
    p.add_argument("--quantised-bundle", default=None,
                   help="a paper-fixed bundle fine-tuned on the int8 grid (modn quantise), measured too")
    p.add_argument("--grid8-reach", action="store_true",
                   help="also an untrained grid-8 bundle with the reach segment (416 inputs instead of 182: the "
                        "state grid-8 trains well on, docs/trainer.md)")
    p.add_argument("--repeats", type=int, default=2000, help="timed host decisions per kind")
    p.add_argument("--mcu-states", type=int, default=300, help="states run on each emulated board")
    p.add_argument("--out", default=None, help="write DIR/embedded.json and DIR/embedded.md")
    args = p.parse_args()
    with tempfile.TemporaryDirectory(prefix="modn-bench-embedded-") as tmp, CpuWatch() as watch:
        tmp = Path(tmp)
        g8 = Path(args.grid8_bundle) if args.grid8_bundle else tmp / "grid-8"
        if not args.grid8_bundle:
            export_untrained(presets.get("grid-8"), g8, parity_states=500)
        rows = [one(Path(args.bundle), "paper-fixed", tmp, args.repeats, args.mcu_states),
                one(g8, "grid-8 (K=26)", tmp, args.repeats, args.mcu_states)]
        if args.grid8_reach:
            export_untrained(presets.get("grid-8").replace(reach_features=True), tmp / "grid-8-reach", parity_states=500)
            rows.append(one(tmp / "grid-8-reach", "grid-8 (K=26) + reach", tmp, args.repeats, args.mcu_states))
        if args.student_bundle:
            rows.append(one(Path(args.student_bundle), "paper-fixed 16x16", tmp, args.repeats, args.mcu_states))
        if args.quantised_bundle:
            rows.append(one(Path(args.quantised_bundle), "paper-fixed, int8 fine-tuned", tmp, args.repeats,
                            args.mcu_states))
    text = markdown(rows, "python benchmarks/bench_embedded.py " + " ".join(sys.argv[1:]),
                    describe(machine_facts(), watch.result()))  # bench/machine.py
    print(text)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "embedded.json").write_text(json.dumps(rows, indent=2, default=str) + "\n")
        (out / "embedded.md").write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
