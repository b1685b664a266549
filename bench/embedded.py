"""`modn bench`'s flight-controller sections: the C target on the host and on emulated
Cortex-M boards, and what moving the decision off the companion computer saves.

* ``runtimes.c``: the generated C (fleet build) timed beside numpy in one run
  (bench/c_host.py), in the same shape as the other runtimes;
* ``mcu.<target>`` for cortex-m4 and cortex-m7: drone k's float32 build run in QEMU
  (bench/mcu.py) with flash, RAM, instructions per decision and the estimated time;
  ``mcu.int8`` the same for the int8 fleet build when it passes its gate;
* ``mcu.energy``: one decision on a flight-controller MCU profile, and the companion
  computer's standing draw that a flight-controller target no longer pays.
"""
from __future__ import annotations

import sys
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

from mission import Scenario
from mission.errors import InputError
from mission.tables import markdown_table


@dataclass(frozen=True)
class McuProfile:
    target: str
    part: str
    active_w: float
    source: str
    estimate: str


MCU_PROFILES = (
    McuProfile("cortex-m4", "STM32F405 at 168 MHz", 0.29,
               "STM32F405xx datasheet (ST DS8626), run mode from flash with the ART accelerator at 168 MHz, "
               "all peripherals enabled: about 87 mA typical at 3.3 V = 0.29 W",
               "the current is the datasheet's typical figure as read for this estimate, not measured here"),
    McuProfile("cortex-m7", "STM32H743 at 480 MHz", 0.50,
               "STM32H743 datasheet (ST DS12110), run mode at 480 MHz (VOS0), peripherals enabled: of the "
               "order of 150 mA at 3.3 V = 0.5 W",
               "the current is an order-of-magnitude reading of the datasheet, not measured here"),
)


def c_runtime(bundle: Path, drone: int, repeats: int) -> tuple[dict, dict]:
    """(runtimes["c"] in the shape of the other runtimes, the extra C/numpy timings)."""
    from export.targets.build import export_target

    from .c_host import measure

    with tempfile.TemporaryDirectory(prefix="modn-bench-c-") as tmp:
        m = export_target(bundle, Path(tmp) / "t", "c", parity_states=200)
        r = measure(Path(tmp) / "t", Path(bundle), drone=drone, repeats=repeats)
    info = m["targets"]["c"]
    per_drone = info["weight_bytes"] // len(info["drones"])
    runtime = {"decision_one_drone": r["c_act"], "decision_fleet": r["c_fleet"],
               "decision_one_drone_shielded": r["c_decide"], "cold_start": r["cold_start"],
               "model_bytes": {"one": per_drone, "fleet": info["weight_bytes"],
                               "what": "const float32 weights in modn_policy.c"}}
    extra = {"numpy_decision_in_same_run": r["numpy_act"], "numpy_shielded_in_same_run": r["numpy_decide"],
             "c_over_numpy_speedup": r["numpy_act"]["median_us"] / r["c_act"]["median_us"],
             "c_over_numpy_speedup_shielded": r["numpy_decide"]["median_us"] / r["c_decide"]["median_us"],
             "protocol": r["protocol"]}
    return runtime, extra


def mcu(bundle: Path, drone: int, n_states: int) -> dict:
    from .mcu import mcu_section, missing_tools

    missing = missing_tools()
    if missing:
        reason = (f"skipped: {' and '.join(missing)} not found (Debian: apt-get install -y gcc-arm-none-eabi "
                  "libnewlib-arm-none-eabi qemu-system-arm)")
        print(f"modn bench: Cortex-M section {reason}", file=sys.stderr)
        return {"skipped": reason}
    out = mcu_section(bundle, "float32", drone=drone, n_states=n_states)
    section = {"config": f"float32, drone {drone}'s network (one flight controller flies one drone)",
               "states": n_states, **out["targets"]}
    try:
        q8 = mcu_section(bundle, "int8", drone=None, n_states=n_states)
        section["int8"] = {"config": "int8 weights, the whole fleet's networks", **q8["targets"],
                           "weight_bytes": q8["weight_bytes"], "float32_weight_bytes": q8["float32_weight_bytes"]}
    except InputError as exc:  # a bundle whose int8 build misses the agreement bar: say so, do not hide it
        section["int8"] = {"skipped": str(exc)}
    return section


def energy(report: dict, section: dict) -> dict:
    f = report["flight"]
    rows = []
    for p in MCU_PROFILES:
        if p.target not in section:
            continue
        us = section[p.target]["est_us_cpi2"]
        j = p.active_w * us * 1e-6
        rows.append({**asdict(p), "decision_us_cpi2": us, "energy_per_decision_uj": j * 1e6,
                     "inference_over_flight_ppm": 1e6 * j / f["flight_energy_per_step_j"],
                     "note": "charged at the MCU's full active power for the decision (CPI 2); the flight "
                             "controller runs anyway, so this is an upper bound on the extra energy"})
    saved = [{"companion": e["profile"], "idle_w": e["idle_w"],
              "standing_draw_share_of_hover_pct": e["standing_draw_share_of_hover_pct"],
              "standing_battery_pct_per_mission": e["standing_battery_pct_per_mission"],
              "standing_battery_pct_at_step_cap": e["standing_battery_pct_at_step_cap"]} for e in report["energy"]]
    return {"fc_mcu": rows, "companion_standing_draw_saved": saved}


def add_embedded(report: dict, bundle: Path, drone: int = 0, repeats: int = 2000, mcu_states: int = 300) -> dict:
    c, extra = c_runtime(Path(bundle), drone, repeats)
    report["runtimes"]["c"] = c
    report["c_host"] = extra
    numpy = report["runtimes"]["numpy"]
    for kind, key in (("one", "decision_one_drone"), ("fleet", "decision_fleet")):
        report["ratios_median"][f"c / numpy, {kind}"] = c[key]["median_us"] / numpy[key]["median_us"]
    report["mcu"] = mcu(Path(bundle), drone, mcu_states)
    if "skipped" not in report["mcu"]:
        report["mcu"]["energy"] = energy(report, report["mcu"])
    return report


def markdown(r: dict) -> str:
    c, x = r["runtimes"]["c"], r["c_host"]
    rows = ["", "", "Flight-controller targets (docs/embedded.md):", "",
            f"C on this machine, same run: modn_act {c['decision_one_drone']['median_us']:.2f} µs vs numpy "
            f"{x['numpy_decision_in_same_run']['median_us']:.1f} µs ({x['c_over_numpy_speedup']:.1f}x); with the shield "
            f"modn_decide {c['decision_one_drone_shielded']['median_us']:.2f} µs vs numpy + Shield "
            f"{x['numpy_shielded_in_same_run']['median_us']:.1f} µs ({x['c_over_numpy_speedup_shielded']:.1f}x). {x['protocol']}."]
    m = r["mcu"]
    if "skipped" in m:
        return "\n".join(rows + ["", f"Cortex-M section {m['skipped']}"])
    table = []
    for label, sec in ((m["config"], m), (m["int8"].get("config", "int8"), m["int8"])):
        if "skipped" in sec:
            table.append([label, "-", sec["skipped"], "", "", "", "", ""])
            continue
        for t in ("cortex-m4", "cortex-m7"):
            b = sec[t]
            table.append([label, f"{t} ({b['board']}, {b['mhz']:g} MHz)", b["flash_bytes"], b["ram_bytes"],
                          f"{b['instructions_per_decision']:.0f}", f"{b['instructions_network_only']:.0f}",
                          f"{b['est_us']:.0f} / {b['est_us_cpi2']:.0f}", f"{b['decide_equal_host_c']} / {b['pairs']}"])
    rows += ["", markdown_table(["build", "board", "flash B", "RAM B (data+bss+stack)", "instructions / decision",
                                 "network only", "est. µs (CPI 1 / 2)", "decisions = host"], table, align="llrrrrrr")]
    for e in m["energy"]["fc_mcu"]:
        rows.append(f"* {e['part']}: {e['energy_per_decision_uj']:.1f} µJ per decision "
                    f"({e['inference_over_flight_ppm']:.3f} ppm of a step's flight energy). {e['source']}; {e['estimate']}.")
    for s in m["energy"]["companion_standing_draw_saved"]:
        rows.append(f"* no {s['companion']} on board: {s['idle_w']:g} W standing draw saved = "
                    f"{s['standing_draw_share_of_hover_pct']:.2f} % of hover, {s['standing_battery_pct_per_mission']:.3f} % "
                    f"of the battery per mission")
    return "\n".join(rows)
