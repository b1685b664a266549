"""The fleet's raw ground truth: what really happened in the simulated world, as facts
(tasks and when they were done, every drone's state, energy in physical and grid units,
safety violations, link statistics). Judging it — success under the scenario's rule, the
mission's length in steps, the versioned report file — is ground/'s job (ground/report.py),
so the fleet stays below the harnesses (docs/architecture.md)."""
from __future__ import annotations

from wire.ids import CopterMode

from .vehicle import Vehicle
from .world import World


def drone_state(v: Vehicle) -> dict:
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


def ground_truth(world: World, vehicles: list[Vehicle], now: float, wall_s: float, speed: float,
                 first_takeoff: float | None, links: dict, signing: dict | None, seed: int | None) -> dict:
    s = world.scenario
    drones = [drone_state(v) for v in vehicles]
    counts: dict[str, int] = {}
    for d in drones:
        for ev in d["violations"]:
            counts[ev["kind"]] = counts.get(ev["kind"], 0) + 1
    return {
        "seed": seed, "speed": speed, "sim_time_s": round(now, 3), "wall_time_s": round(wall_s, 3),
        "first_takeoff_s": None if first_takeoff is None else round(first_takeoff, 6),
        "mission_done_at_s": world.done_at(),
        "tasks": [{"task": t.index, "cell": list(t.cell), "index": t.cell[0] * s.grid_size + t.cell[1],
                   "length": t.length, "remaining": t.remaining,
                   "done_at_s": None if t.done_at_s is None else round(t.done_at_s, 3)} for t in world.tasks],
        "tasks_done": sum(t.remaining == 0 for t in world.tasks),
        "all_tasks_done": world.all_done,
        "all_home": all(d["at_home"] for d in drones),
        "violation_counts": counts,
        "drones": drones, "links": links, "signing": signing,
    }
