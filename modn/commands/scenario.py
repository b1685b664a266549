"""Show the presets, the documented fields, or one scenario with its derived numbers."""
from __future__ import annotations

import json

from modn.scenario_args import add_scenario_args, scenario_from_args


def add_arguments(p) -> None:
    add_scenario_args(p)
    p.add_argument("--list", action="store_true", help="list the preset names")
    p.add_argument("--fields", action="store_true", help="list every scenario field with its documentation and valid range")


def run(args) -> int:
    from mission import presets
    from mission.scenario import Scenario

    if args.list:
        for name, s in presets.PRESETS.items():
            cells = "random cells" if s.task_cells is None else f"cells {list(s.task_cells)}"
            lengths = f"lengths {s.min_task_length}..{s.task_length}" if s.random_lengths else f"length {s.task_length}"
            print(f"{name:18s} {s.grid_size}x{s.grid_size}, {s.n_drones} drones, {s.n_tasks} tasks, {cells}, {lengths}")
        return 0
    if args.fields:
        ranges = Scenario.field_ranges()
        for name, doc in Scenario.field_docs().items():
            print(f"{name:26s} {doc}" + (f" Valid: {ranges[name]}." if name in ranges else ""))
            if name == "airframe":
                for sub, text in ranges.items():
                    if sub.startswith("airframe."):
                        print(f"  {sub:24s} Valid: {text}.")
        return 0
    s = scenario_from_args(args)
    doc = s.to_dict()
    doc["derived"] = {
        "step_seconds": s.step_seconds, "joules_per_unit": s.joules_per_unit, "battery_wh": s.battery_wh,
        "hover_watts": s.hover_watts, "forward_watts": s.forward_watts,
        "straight_move_units": s.straight_cost, "diagonal_move_units": s.diagonal_cost,
    }
    print(json.dumps(doc, indent=2))
    return 0
