"""Every report built from the fleet's ground truth (sitl_bridge.truth), in one place:

* :func:`truth_report` — the versioned ground-truth document ``modn sitl --report`` writes
  (docs/sitl.md, "The ground-truth report"): the raw truth plus the scenario, success under
  its rule, the mission's length in steps and the energy model;
* :func:`mission_report` / :func:`format_report` — what ``modn fly`` prints: the truth
  beside the onboard agents' view and a pure simulation (docs/onboard.md);
* the measures both use (:func:`mission_steps`, :func:`reserve_violations`), and the
  planner flight's judge (ground/planner_flight.py) too.
Files are written atomically as JSON."""
from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path

from mission import Scenario
from mission.tables import markdown_table
from wire.framing import DROP_REASONS

REPORT_VERSION = 1
#: |fleet steps - simulation steps| that still counts as "the same mission" (link and timing noise)
STEP_TOLERANCE = 3


def mission_steps(truth: dict, t0: float, step_seconds: float) -> float | None:
    """Steps (fractional) from ``t0`` until the last task was done; None if not all were."""
    done = [t["done_at_s"] for t in truth["tasks"]]
    if not truth["all_tasks_done"] or any(d is None for d in done):
        return None
    return (max(done) - t0) / step_seconds


def reserve_violations(truth: dict) -> int:
    """Times a drone was below its return reserve or empty."""
    c = truth["violation_counts"]
    return int(c.get("below_return_reserve", 0) + c.get("battery_empty", 0))


def truth_report(s: Scenario, truth: dict) -> dict:
    """The ground-truth document: the fleet's facts, judged under the scenario's rules."""
    drones = truth["drones"]
    rule_ok = (lambda d: d["can_return"]) if s.success_rule == "return-energy" else (lambda d: d["battery_units"] >= 0)
    first = truth["first_takeoff_s"]
    steps = None if first is None else mission_steps(truth, first, s.step_seconds)
    report = {"report_version": REPORT_VERSION, "scenario": s.to_dict(), "seed": truth["seed"],
              "speed": truth["speed"], "sim_time_s": truth["sim_time_s"], "wall_time_s": truth["wall_time_s"],
              "steps_elapsed": round(truth["sim_time_s"] / s.step_seconds, 3),
              "mission_steps": None if steps is None else round(steps, 3)}
    report.update({k: v for k, v in truth.items() if k not in report and k not in ("drones", "links", "signing")})
    report.update({
        "success": truth["all_tasks_done"] and all(rule_ok(d) for d in drones),
        "energy_model": {
            "step_seconds": s.step_seconds, "joules_per_unit": s.joules_per_unit, "unit_watts": s.unit_watts,
            "battery_wh": s.battery_wh,
            "calibrated_w": {"hover": s.p_hover * s.unit_watts, "forward": s.p_forward * s.unit_watts,
                             "payload": s.p_execute * s.unit_watts},
            "stolaroff_w": {"hover": s.hover_watts, "forward": s.forward_watts},
        },
        "drones": drones, "links": truth["links"], "signing": truth["signing"],
    })
    return report


def mission_report(s: Scenario, truth: dict, summaries: list, sim: dict, start_at: float, speed: float,
                   faults: str | None, wall_s: float, logs: Path, margin: float, exit_codes: list) -> dict:
    """``modn fly``'s report: the fleet's truth from the mission clock's epoch ``start_at``,
    each agent's summary, and the pure simulation ``sim`` of the same policy and mission."""
    frac = mission_steps(truth, start_at, s.step_seconds)
    steps = None if frac is None else math.ceil(frac - 0.05)
    drones = truth["drones"]
    reserve = reserve_violations(truth)
    onboard = []
    for k, sm in enumerate(summaries):
        sm = sm or {}
        c = sm.get("counts", {})
        onboard.append({
            "drone": k, "exit_code": exit_codes[k], "phase": sm.get("phase"), "reason": sm.get("reason"),
            "steps_decided": sm.get("steps_decided"), "done_step": sm.get("done_step"),
            "battery_units": sm.get("battery_units"), "vetoes": c.get("vetoes", 0), "holds": c.get("holds", 0),
            "failsafes": c.get("failsafes", 0), "exceptions": c.get("exceptions", 0),
            "loop_guard_step": c.get("loop_guard_step"),  # the step the planner took over (mission.loopguard)
            "bad_frames": sum(sm.get("link", {}).get(x, 0) for x in DROP_REASONS)  # every reason the link drops a frame for,
        })
    completed = bool(truth["all_tasks_done"])
    home = sum(bool(d["at_home"]) for d in drones)
    return {
        "scenario": s.name, "speed": speed, "faults": faults or "", "wall_s": round(wall_s, 2),
        "completed": completed,
        "steps": steps,
        "tasks_done": int(truth["tasks_done"]), "n_tasks": s.n_tasks,
        "energy_left": [d["battery_units"] for d in drones],
        "drones_home": home, "n_drones": s.n_drones,
        "reserve_violations": reserve,
        "ok": completed and home == s.n_drones and reserve == 0,
        "shield_margin": margin,
        "simulation": sim,
        "steps_match": (steps is not None and sim["completed"] and abs(steps - sim["steps"]) <= STEP_TOLERANCE),
        "step_tolerance": STEP_TOLERANCE,
        "onboard": onboard,
        "fleet": {"sim_time_s": truth["sim_time_s"], "violations": truth["violation_counts"],
                  "links": truth["links"], "signing": truth.get("signing")},
        "logs": str(logs),
    }


def _first_handover(onboard: list) -> str:
    """The first step a companion's loop guard handed its drone to the planner ("-": none did)."""
    steps = [o["loop_guard_step"] for o in onboard if o.get("loop_guard_step") is not None]
    return str(min(steps)) if steps else "-"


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


def format_report(r: dict) -> str:
    sim = r["simulation"]
    lines = [
        f"mission on {r['scenario']} at {r['speed']:g}x{' with faults ' + r['faults'] if r['faults'] else ''}: "
        f"{'COMPLETED' if r['completed'] else 'NOT completed'}, {r['drones_home']}/{r['n_drones']} drones home, "
        f"{r['reserve_violations']} reserve violations ({r['wall_s']:.1f} s wall)",
        "",
        markdown_table(["", "fleet (ground truth)", "pure simulation"], [
            ["completed", r["completed"], sim["completed"]],
            ["steps", r["steps"] if r["steps"] is not None else "-", sim["steps"]],
            ["tasks done", f"{r['tasks_done']}/{r['n_tasks']}", f"{sim['tasks_done']}/{r['n_tasks']}"],
            ["energy left (units)", ", ".join(f"{e:.0f}" for e in r["energy_left"]),
             ", ".join(f"{e:.0f}" for e in sim["energy_left"])],
            ["reserve violations", r["reserve_violations"], sim["reserve_violations"]],
            ["loop guard: planner from step", _first_handover(r["onboard"]),
             "-" if sim.get("loop_guard_step") is None else sim["loop_guard_step"]]]),
        "",
        markdown_table(["drone", "onboard phase", "reason", "steps", "vetoes", "holds", "failsafes", "bad frames",
                        "battery (onboard view)", "planner from step"],
                       [[o["drone"], o["phase"], o["reason"], o["steps_decided"], o["vetoes"], o["holds"], o["failsafes"],
                         o["bad_frames"], o["battery_units"],
                         "-" if o.get("loop_guard_step") is None else o["loop_guard_step"]] for o in r["onboard"]],
                       align="rllrrrrrrr"),
        "",
    ]
    lines.append(f"steps within ±{r['step_tolerance']} of the simulation: {r['steps_match']}; "
                 f"energy left: fleet after landing, simulation at the last step. Logs: {r['logs']}")
    return "\n".join(lines)
