"""The ground-truth report: what really happened in the simulated world, from the
fleet's side (tasks, steps, energy per drone in physical and grid units, positions,
safety violations, link statistics). Written atomically as JSON."""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

from sitl_bridge.ardupilot import CopterMode
from sitl_bridge.vehicle import Vehicle
from sitl_bridge.world import World

REPORT_VERSION = 1


def drone_entry(v: Vehicle) -> dict:
    s, b = v.s, v.battery
    x, y = v.cell
    ret = float(s.return_energy_table[x * s.grid_size + y])
    return {
        "sysid": v.sysid, "drone": v.index, "cell": [x, y],
        "ned_m": [round(v.north, 3), round(v.east, 3), round(-v.alt, 3)],
        "mode": CopterMode(v.mode).name, "armed": v.armed, "landed": v.landed,
        "at_home": v.landed and (x, y) == s.base_xy,
        "energy_used_j": round(b.used_j, 6), "energy_used_wh": round(b.used_j / 3600, 5),
        "energy_left_wh": round(b.left_j / 3600, 5), "battery_percent": b.remaining_pct,
        "energy_used_units": round(b.used_j / s.joules_per_unit, 4),
        "battery_units": round(v.battery_units, 4), "return_energy_units": round(ret, 4),
        "can_return": v.battery_units >= ret,
        "energy_by_kind_j": {k: round(e, 3) for k, e in v.stats.energy_by_kind_j.items()},
        "charge_used_mah": round(b.charge_mah, 2), "flight_time_s": round(v.stats.flight_s, 3),
        "takeoff_at_s": None if v.takeoff_at is None else round(v.takeoff_at, 6),
        "distance_m": round(v.stats.distance_m, 3), "capture_s": round(v.stats.capture_s, 3),
        "units_done": v.stats.units_done, "battery_failsafe": v.battery_failsafe,
        "violations": list(v.violations),
    }


def build_report(world: World, vehicles: list[Vehicle], now: float, wall_s: float, speed: float,
                 first_takeoff: float | None, links: dict, signing: dict | None, seed: int | None) -> dict:
    s = world.scenario
    drones = [drone_entry(v) for v in vehicles]
    done_at = world.done_at()
    rule_ok = (lambda d: d["can_return"]) if s.success_rule == "return-energy" else (lambda d: d["battery_units"] >= 0)
    counts: dict[str, int] = {}
    for d in drones:
        for ev in d["violations"]:
            counts[ev["kind"]] = counts.get(ev["kind"], 0) + 1
    return {
        "report_version": REPORT_VERSION,
        "scenario": s.to_dict(), "seed": seed, "speed": speed,
        "sim_time_s": round(now, 3), "wall_time_s": round(wall_s, 3),
        "steps_elapsed": round(now / s.step_seconds, 3),
        "mission_steps": (None if done_at is None or first_takeoff is None
                          else round((done_at - first_takeoff) / s.step_seconds, 3)),
        "tasks": [{"task": t.index, "cell": list(t.cell), "index": t.cell[0] * s.grid_size + t.cell[1],
                   "length": t.length, "remaining": t.remaining,
                   "done_at_s": None if t.done_at_s is None else round(t.done_at_s, 3)} for t in world.tasks],
        "tasks_done": sum(t.remaining == 0 for t in world.tasks),
        "all_tasks_done": world.all_done,
        "success": world.all_done and all(rule_ok(d) for d in drones),
        "all_home": all(d["at_home"] for d in drones),
        "violation_counts": counts,
        "energy_model": {
            "step_seconds": s.step_seconds, "joules_per_unit": s.joules_per_unit, "unit_watts": s.unit_watts,
            "battery_wh": s.battery_wh,
            "calibrated_w": {"hover": s.p_hover * s.unit_watts, "forward": s.p_forward * s.unit_watts,
                             "payload": s.p_execute * s.unit_watts},
            "stolaroff_w": {"hover": s.hover_watts, "forward": s.forward_watts},
        },
        "drones": drones, "links": links, "signing": signing,
    }


def write_json_atomic(path: str | os.PathLike, doc: dict) -> None:
    """Write to a temporary file beside ``path`` and rename it: never a half-written report."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(doc, f, indent=2)
            f.write("\n")
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
