"""A grid over scenario fields or hyperparameters on one scenario: every grid point trained for
several seeds (here or as Ray tasks, like `modn reproduce`), finished runs reused, and the same
results table (results.md / results.json, beside random play and the planner) and plot.

  modn sweep --scenario paper-fixed --grid lr=1e-3,3e-4 --grid psi=2,4 --steps 20000 --workers 2 --out sweeps/lr
"""
from __future__ import annotations

from mission.errors import InputError
from modn.scenario_args import add_scenario_args, scenario_from_args


def add_arguments(p) -> None:
    from modn.commands.study_args import add_study_arguments

    add_scenario_args(p)
    p.add_argument("--reward", choices=["individual", "shared"], default=None,
                   help="reward mode (default: the scenario's; sweep both with --grid reward_mode=individual,shared)")
    add_study_arguments(p, default_seeds="3")


def run(args) -> int:
    from trainer.sweep import parse_grid, sweep_study

    from modn.commands.study_args import check_numbers, run_and_report

    axes = parse_grid(args.grid)
    if not axes:
        raise InputError("give at least one --grid FIELD=v1,v2,...")
    scenario = scenario_from_args(args)
    if args.reward:
        scenario = scenario.replace(reward_mode=args.reward)
    seeds = args.seeds if args.seeds is not None else 3
    budget = args.budget if args.budget is not None else (None if args.steps is not None else 120.0)
    missions = args.missions if args.missions is not None else 500
    check_numbers(seeds, budget, args.steps, missions)
    return run_and_report(sweep_study(scenario, axes), args, seeds, budget, args.steps, missions)
