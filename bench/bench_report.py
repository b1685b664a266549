"""`modn bench` as data: measure a bundle, price it on companion computers, report.

run_bench() -> one JSON-able dict; markdown() renders it for the terminal and the docs;
plot() draws the PNG chart. The onboard (numpy) runtime's median decision latency is the
one that is priced in energy, since that is what flies.
"""
from __future__ import annotations

import os
import platform
import tempfile
from pathlib import Path

import numpy as np

from mission import Scenario
from mission.baselines import baseline
from mission.errors import InputError
from onboard.bundle import check_onnx_section, read_manifest

from .inference_bench import RUNTIMES, cold_start, measure_latency, model_bytes
from .power_profiles import PROFILES, decision_energy

MACHINE_NOTE = "shared machine: 2 cores, other engineers' jobs running at the same time"


def machine_versions() -> dict:
    import onnxruntime
    import torch

    cpu = ""
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return {"python": platform.python_version(), "numpy": np.__version__, "onnxruntime": onnxruntime.__version__,
            "torch": torch.__version__, "cpu": cpu or platform.processor(), "cores": os.cpu_count(),
            "note": MACHINE_NOTE}


def default_bundle(scenario: Scenario, workdir: Path) -> Path:
    """No bundle given: export freshly initialised networks of the trainer's default
    architecture for ``scenario`` (latency does not depend on the weights' values)."""
    from export.bundle_writer import export_untrained

    out = Path(workdir) / f"untrained-{scenario.name}"
    export_untrained(scenario, out, seed=0)
    return out


def run_bench(bundle: Path, drone: int = 0, repeats: int = 2000, cold_runs: int = 5, profiles=PROFILES,
              mission_missions: int = 200, bundle_note: str = "given") -> dict:
    bundle = Path(os.path.abspath(bundle))  # the caller's cwd, whatever folder a child runs in
    manifest = read_manifest(bundle)
    check_onnx_section(manifest, str(bundle / "manifest.json"))  # before minutes of timing
    s = Scenario.from_dict(manifest["scenario"])
    if not 0 <= drone < s.n_drones:
        raise InputError(f"--drone must be in [0, {s.n_drones - 1}], got {drone}")
    latency = measure_latency(bundle, drone=drone, repeats=repeats)
    cold = {rt: cold_start(bundle, rt, drone=drone, runs=cold_runs) for rt in RUNTIMES}
    sizes = model_bytes(bundle, drone)
    runtimes = {rt: {"decision_one_drone": latency[rt]["one"], "decision_fleet": latency[rt]["fleet"],
                     "cold_start": cold[rt], "model_bytes": sizes[rt]} for rt in RUNTIMES}
    np_one = latency["numpy"]["one"]["median_us"]
    ratios = {f"{rt} / numpy, {kind}": latency[rt][kind]["median_us"] / latency["numpy"][kind]["median_us"]
              for rt in RUNTIMES if rt != "numpy" for kind in ("one", "fleet")}
    planner = baseline(s, "planner", missions=mission_missions, seed=0)
    mission_steps = planner.mean_steps
    energy = [decision_energy(p, s, np_one * 1e-6, mission_steps) for p in profiles]
    net = manifest["network"]
    return {
        "bundle": str(bundle), "bundle_source": bundle_note,
        "scenario": s.name, "n_drones": s.n_drones, "drone": drone,
        "network": f"{net['obs_size']}-{'-'.join(map(str, net['hidden']))}-{net['n_actions']} {net['dtype']}",
        "machine": machine_versions(),
        "protocol": (f"{repeats} timed decisions per runtime and kind, in 10 interleaved rounds, each call timed alone; "
                     f"decision = mission.encoder.encode + forward + argmax at batch 1, single thread; "
                     f"cold start = fresh process, median of {cold_runs}"),
        "runtimes": runtimes,
        "ratios_median": ratios,
        "flight": {"hover_w": s.hover_watts, "step_s": s.step_seconds, "cell_size_m": s.cell_size_m,
                   "flight_energy_per_step_j": s.hover_watts * s.step_seconds, "battery_wh": s.battery_wh,
                   "mission_steps": mission_steps, "mission_steps_from": f"planner mean over {mission_missions} missions",
                   "step_cap": s.max_steps},
        "energy": energy,
    }


def markdown(r: dict) -> str:
    rows = [f"modn bench: bundle {r['bundle']} ({r['bundle_source']}), scenario {r['scenario']}, "
            f"{r['n_drones']} drones, network {r['network']}; {r['machine']['cpu']}, {r['machine']['note']}",
            "", f"Protocol: {r['protocol']}.", "",
            "| runtime | one drone median µs | p99 µs | fleet (K=%d) median µs | p99 µs | cold start ms (in process / whole process) | peak RSS MB | model bytes (one / fleet) |" % r["n_drones"],
            "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for name, x in r["runtimes"].items():
        one, fl, cs, mb = x["decision_one_drone"], x["decision_fleet"], x["cold_start"], x["model_bytes"]
        rows.append(f"| {name} | {one['median_us']:.1f} | {one['p99_us']:.1f} | {fl['median_us']:.1f} | {fl['p99_us']:.1f} | "
                    f"{cs['in_process_ms']:.0f} / {cs['process_wall_ms']:.0f} | {cs['peak_rss_mb']:.1f} | {mb['one']} / {mb['fleet']} |")
    rows.append("")
    rows.append("Ratios of medians: " + ", ".join(f"{k} {v:.2f}x" for k, v in r["ratios_median"].items()))
    f = r["flight"]
    rows += ["", f"Flight: hover {f['hover_w']:.1f} W x step {f['step_s']:.2f} s ({f['cell_size_m']:g} m cells) = "
                 f"{f['flight_energy_per_step_j']:.0f} J per step; battery {f['battery_wh']:.1f} Wh; mission "
                 f"{f['mission_steps']:.1f} steps ({f['mission_steps_from']}), cap {f['step_cap']}.", "",
             "| companion computer | active / idle W | speed factor | decision on board ms | share of step | energy / decision mJ | inference / flight ppm | standing draw / hover | battery % per mission: standing / inference | battery % at step cap (standing) |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for e in r["energy"]:
        rows.append(f"| {e['profile']} | {e['active_w']:g} / {e['idle_w']:g} | {e['speed_factor']:g} | "
                    f"{e['decision_ms_on_board']:.3f} | {e['decision_share_of_step_pct']:.4f} % | "
                    f"{e['energy_per_decision_mj']:.3f} | {e['inference_over_flight_ppm']:.2f} | "
                    f"{e['standing_draw_share_of_hover_pct']:.2f} % | {e['standing_battery_pct_per_mission']:.3f} % / "
                    f"{e['inference_battery_pct_per_mission']:.6f} % | {e['standing_battery_pct_at_step_cap']:.2f} % |")
    rows += ["", "Energy per decision = the board's active power x (median numpy decision here x speed factor). "
                 "Standing draw = the board's idle power, on for the whole flight: it, not inference, is the cost."]
    for e in r["energy"]:
        rows.append(f"* {e['profile']}: {e['source']} Estimates: {e['estimate'] or 'none'}.")
    return "\n".join(rows)


def plot(r: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.5))
    names = list(r["runtimes"])
    x = np.arange(len(names))
    for i, (kind, label) in enumerate((("decision_one_drone", "one drone"), ("decision_fleet", f"fleet, K={r['n_drones']}"))):
        med = [r["runtimes"][n][kind]["median_us"] for n in names]
        p99 = [r["runtimes"][n][kind]["p99_us"] for n in names]
        bars = ax1.bar(x + (i - 0.5) * 0.38, med, 0.38, label=f"{label} (median; whisker p99)")
        ax1.errorbar(x + (i - 0.5) * 0.38, med, yerr=[np.zeros(len(med)), np.subtract(p99, med)], fmt="none",
                     ecolor="black", capsize=3)
        ax1.bar_label(bars, fmt="%.0f", fontsize=8)
    ax1.set_xticks(x, names)
    ax1.set_ylabel("µs per decision (encode + forward + argmax)")
    ax1.set_title("Decision latency at batch 1 (this machine)")
    ax1.legend(fontsize=8)

    prof = [e["profile"] for e in r["energy"]]
    y = np.arange(len(prof))
    flight = r["flight"]["flight_energy_per_step_j"]
    infer = [e["energy_per_decision_mj"] / 1e3 for e in r["energy"]]
    standing = [e["idle_w"] * r["flight"]["step_s"] for e in r["energy"]]
    ax2.barh(y - 0.27, [flight] * len(prof), 0.27, label="flight (hover x step)", color="tab:gray")
    ax2.barh(y, standing, 0.27, label="companion idle draw over the step", color="tab:orange")
    ax2.barh(y + 0.27, infer, 0.27, label="one decision on board", color="tab:blue")
    ax2.set_xscale("log")
    ax2.set_yticks(y, prof)
    ax2.set_xlabel("joules per step (log)")
    ax2.set_title("Energy of one step")
    ax2.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=3)
    fig.suptitle(f"modn bench: {r['scenario']}, network {r['network']} ({MACHINE_NOTE})", fontsize=9)
    fig.tight_layout()
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)
    return path


def bench_default(scenario: Scenario, **kwargs) -> dict:
    """run_bench on a freshly exported untrained bundle in a temporary folder."""
    with tempfile.TemporaryDirectory(prefix="modn-bench-") as tmp:
        b = default_bundle(scenario, Path(tmp))
        return run_bench(b, bundle_note=f"untrained {scenario.name} bundle exported for this run", **kwargs)
