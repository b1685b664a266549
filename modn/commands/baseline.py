"""Random play, the simple planner, multiagent rollout over the planner, the proven optimum or the
proven lower bound on a scenario:
the yardsticks for every learned result (docs/optimum.md).

Prints success rate, mean and median steps (failed missions count the step cap) and the
mean energy used per drone, over missions drawn from --seed. For ``bound`` the success rate
is an upper bound and steps and energy are lower bounds that no policy beats.
"""
from __future__ import annotations

import json

from modn.scenario_args import add_scenario_args, scenario_from_args


def add_arguments(p) -> None:
    add_scenario_args(p)
    from mission.baselines import POLICIES

    p.add_argument("--policy", choices=POLICIES, default="planner",
                   help="which baseline: random play, the planner, rollout (multiagent rollout over the planner: each "
                        "drone in turn takes the action whose planner-finished mission ends soonest), the exact optimum "
                        "(small scenarios only, e.g. 5x5 with K = 4) or a proven lower bound (any scenario) (default: planner)")
    p.add_argument("--missions", type=int, default=1000, help="number of missions (default: 1000)")
    p.add_argument("--seed", type=int, default=0, help="seed of the missions and of random play (default: 0)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")


def run(args) -> int:
    from mission.baselines import baseline

    s = scenario_from_args(args)
    report = baseline(s, args.policy, missions=args.missions, seed=args.seed)
    if args.json:
        print(json.dumps(report.to_dict()))
    else:
        print(format_reports([report]))
    return 0


def format_reports(reports) -> str:
    from mission.tables import markdown_table

    rows = [markdown_table(
        ["scenario", "policy", "missions", "success", "mean steps", "median steps", "energy used / drone"],
        [[r.scenario, r.policy, r.missions, f"{100 * r.success_rate:.1f} %", f"{r.mean_steps:.1f}",
          f"{r.median_steps:.0f}", f"{r.mean_energy_used:.1f}"] for r in reports], align="llrrrrr")]
    if any(r.policy == "bound" for r in reports):
        rows.append("(bound: success is an upper bound, steps and energy are lower bounds no policy beats)")
    return "\n".join(rows)
