"""`modn bench` as data: measure a bundle, price it on companion computers, report.

run_bench() -> one JSON-able dict; markdown() renders it for the terminal and the docs;
plot() draws the PNG chart. The onboard (numpy) runtime's median decision latency is the
one that is priced in energy, since that is what flies.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from mission import Scenario
from mission.baselines import baseline
from mission.errors import InputError
from mission.tables import markdown_table
from onboard.bundle import check_onnx_section, read_manifest

from .machine import CpuWatch, describe, machine_facts
from .inference_bench import RUNTIMES, cold_start, measure_latency, model_bytes
from .power_profiles import PROFILES, decision_energy

def machine_section(during: dict | None = None) -> dict:
    """The host's measured facts (bench/machine.py) and, if given, what it did while measuring."""
    facts = machine_facts()
    return {**facts, "during": during, "summary": describe(facts, during)}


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
    with CpuWatch() as watch:  # the load beside the timings is measured, not assumed (docs/report.md)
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
        "machine": machine_section(watch.result()),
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
            f"{r['n_drones']} drones, network {r['network']}",
            "", f"Machine (measured): {r['machine']['summary']}; " + versions_text(r["machine"]) + ".",
            "", f"Protocol: {r['protocol']}.", "",
            markdown_table(
                ["runtime", "one drone median µs", "p99 µs", f"fleet (K={r['n_drones']}) median µs", "p99 µs",
                 "cold start ms (in process / whole process)", "peak RSS MB", "model bytes (one / fleet)"],
                [_runtime_row(name, x) for name, x in r["runtimes"].items()]),
            ""]
    rows.append("Ratios of medians: " + ", ".join(f"{k} {v:.2f}x" for k, v in r["ratios_median"].items()))
    f = r["flight"]
    rows += ["", f"Flight: hover {f['hover_w']:.1f} W x step {f['step_s']:.2f} s ({f['cell_size_m']:g} m cells) = "
                 f"{f['flight_energy_per_step_j']:.0f} J per step; battery {f['battery_wh']:.1f} Wh; mission "
                 f"{f['mission_steps']:.1f} steps ({f['mission_steps_from']}), cap {f['step_cap']}.", "",
             markdown_table(
                 ["companion computer", "active / idle W", "speed factor", "decision on board ms", "share of step",
                  "energy / decision mJ", "inference / flight ppm", "standing draw / hover",
                  "battery % per mission: standing / inference", "battery % at step cap (standing)"],
                 [_energy_row(e) for e in r["energy"]])]
    rows += ["", "Energy per decision = the board's active power x (median numpy decision here x speed factor). "
                 "Standing draw = the board's idle power, on for the whole flight: it, not inference, is the cost."]
    for e in r["energy"]:
        rows.append(f"* {e['profile']}: {e['source']} Estimates: {e['estimate'] or 'none'}.")
    return "\n".join(rows)


def _runtime_row(name: str, x: dict) -> list[str]:
    one, fl, cs, mb = x["decision_one_drone"], x["decision_fleet"], x["cold_start"], x["model_bytes"]
    return [name, f"{one['median_us']:.1f}", f"{one['p99_us']:.1f}", f"{fl['median_us']:.1f}", f"{fl['p99_us']:.1f}",
            f"{cs['in_process_ms']:.0f} / {cs['process_wall_ms']:.0f}", f"{cs['peak_rss_mb']:.1f}",
            f"{mb['one']} / {mb['fleet']}"]


def _energy_row(e: dict) -> list[str]:
    return [e["profile"], f"{e['active_w']:g} / {e['idle_w']:g}", f"{e['speed_factor']:g}",
            f"{e['decision_ms_on_board']:.3f}", f"{e['decision_share_of_step_pct']:.4f} %",
            f"{e['energy_per_decision_mj']:.3f}", f"{e['inference_over_flight_ppm']:.2f}",
            f"{e['standing_draw_share_of_hover_pct']:.2f} %",
            f"{e['standing_battery_pct_per_mission']:.3f} % / {e['inference_battery_pct_per_mission']:.6f} %",
            f"{e['standing_battery_pct_at_step_cap']:.2f} %"]


def versions_text(machine: dict) -> str:
    libs = ", ".join(f"{k} {v}" for k, v in machine.get("libraries", {}).items() if v)
    return f"{machine.get('os')}, Python {machine.get('python')}, {libs}"


def _kinds(r: dict) -> list[str]:
    """The decision kinds (``decision_*`` with a median) any runtime reports, in first-seen
    order: a runtime another part adds may bring its own, e.g. a shielded decision."""
    seen: list[str] = []
    for x in r["runtimes"].values():
        for k, v in x.items():
            if k.startswith("decision_") and isinstance(v, dict) and "median_us" in v and k not in seen:
                seen.append(k)
    return seen


def _kind_label(kind: str, n_drones: int) -> str:
    rest = kind[len("decision_"):].replace("_", " ")
    return rest.replace("fleet", f"fleet, K={n_drones}")


def _us(x: float) -> str:
    """A latency label that stays short across four orders of magnitude."""
    if x >= 1000:
        return f"{x / 1000:.2g} ms" if x < 10_000 else f"{x / 1000:.0f} ms"
    return f"{x:.3g} µs"


def latency_panel(ax, r: dict) -> None:
    """Median bars and p99 markers per runtime and decision kind, on a log axis, so a 15 µs
    median and a 4 ms p99 are both legible; every runtime in the results gets its group."""
    names = list(r["runtimes"])
    kinds = _kinds(r)
    x = np.arange(len(names))
    width = 0.8 / max(1, len(kinds))
    lows, highs = [], []
    for i, kind in enumerate(kinds):
        xs, med, p99 = [], [], []
        for j, n in enumerate(names):
            v = r["runtimes"][n].get(kind)
            if isinstance(v, dict) and v.get("median_us"):
                xs.append(x[j] + (i - (len(kinds) - 1) / 2) * width)
                med.append(v["median_us"])
                p99.append(v.get("p99_us", v["median_us"]))
        if not xs:
            continue
        lows.append(min(med))
        highs.append(max(p99))
        ax.bar(xs, med, width * 0.9, color=f"C{i}", label=_kind_label(kind, r["n_drones"]))
        ax.vlines(xs, med, p99, color="black", lw=1)
        ax.scatter(xs, p99, marker="_", s=160, color="black", zorder=3)
        for xi, m, p in zip(xs, med, p99):  # upright labels fit however narrow the bars get
            ax.annotate(_us(m), (xi, m), xytext=(0, -4), textcoords="offset points", ha="center", va="top",
                        fontsize=7, color="white", fontweight="bold", rotation=90)
            ax.annotate(_us(p), (xi, p), xytext=(0, 4), textcoords="offset points", ha="center", va="bottom",
                        fontsize=7, rotation=90)
    ax.set_yscale("log")
    if lows:
        ax.set_ylim(min(lows) / 10, max(highs) * 12)  # room for the labels below medians and above p99s
    ax.set_xticks(x, names)
    ax.set_ylabel("µs per decision (log scale)")
    ax.set_title("Decision latency at batch 1 (encode + forward + argmax)\nbar: median, tick: p99", fontsize=10)
    ax.grid(axis="y", which="both", alpha=0.25)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=min(4, max(1, len(kinds))))


def plot(r: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bars = sum(1 for x in r["runtimes"].values() for k in _kinds(r) if isinstance(x.get(k), dict))
    width = max(6.5, 0.55 * bars + 2.5)  # the latency panel grows with the runtimes other parts add
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(width + 6.5, 5.5), gridspec_kw={"width_ratios": [width, 6.5]})
    latency_panel(ax1, r)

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
    m = r["machine"]
    import textwrap

    fig.suptitle(f"modn bench: {r['scenario']}, network {r['network']}\n"
                 + textwrap.fill(f"measured on: {m['summary']}", 170), fontsize=8)
    fig.tight_layout()
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)
    return path

