"""The main job, end to end on one machine: train one DQN per drone, export the bundle,
and fly it on a simulated MAVLink fleet — every number beside random play and the planner.

1. train (DAgger against the optimum, the default of modn train) until the greedy policy flies the optimum's
   steps on the validation missions (the planner's where the optimum is out of reach) or the time budget ends;
2. export RUN/bundle (manifest + weights + ONNX, parity checked across runtimes);
3. fly: the fleet and one onboard process per drone on loopback, at --speed times real time.
"""
from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

from mission.errors import InputError
from modn.scenario_args import add_scenario_args, scenario_from_args, with_training_state


def add_arguments(p) -> None:
    add_scenario_args(p)
    p.add_argument("--time-budget", type=float, default=120.0, metavar="SECONDS",
                   help="most seconds of training; it stops earlier once it matches the planner (default: 120)")
    p.add_argument("--out", default=None, metavar="DIR", help="where the run and its bundle go (default: runs/demo-<time>)")
    p.add_argument("--seed", type=int, default=0, help="training seed and the seed of the flown mission (default: 0)")
    p.add_argument("--speed", type=float, default=10.0,
                   help="simulated-time speed-up of the fleet (default: 10; higher speeds on a busy machine cost steps)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _stop_steps(s, planner) -> float:
    """The quality that ends training early: the optimum's mean steps on the validation missions
    where it can be computed (paper-fixed: 8), else the planner's."""
    from mission import optimum
    from mission.errors import InputError as Refused
    from trainer.evaluate import eval_missions
    from trainer.hyper import PROFILES

    try:
        return round(float(optimum.optimal_rollout(s, eval_missions(s, PROFILES["imitate"].eval_missions,
                                                                    "valid"))["steps"].mean()), 2)
    except Refused:
        return round(planner.mean_steps, 2)


def run(args) -> int:
    from mission.baselines import baseline
    from trainer.hyper import profile_for
    from trainer.run import Budget, check_method, train
    from export.bundle_writer import export_run
    from ground.fly import fly_mission, format_report
    from modn.commands.train import format_eval

    s, note = with_training_state(args, scenario_from_args(args))
    if not args.time_budget > 0:
        raise InputError(f"--time-budget must be > 0, got {args.time_budget}")
    out = Path(args.out or f"runs/demo-{time.strftime('%Y%m%d-%H%M%S')}")
    if out.exists():
        raise InputError(f"{out} already exists; choose another --out")
    if note:
        print(note, file=sys.stderr)
    planner = baseline(s, "planner", missions=200, seed=10_000)
    print(f"scenario {s.name}: {s.grid_size}x{s.grid_size} grid, {s.n_drones} drones, {s.n_tasks} tasks, "
          f"battery {s.battery:g} units = {s.battery_wh:.1f} Wh, one step = {s.step_seconds:.2f} s; "
          f"the planner needs {planner.mean_steps:.2f} steps")

    hyper = dataclasses.replace(profile_for("imitate", s), seed=args.seed, stop_success=1.0, stop_steps=_stop_steps(s, planner))
    hyper = check_method(s, hyper)  # an expert that cannot teach the scenario: exit 2 naming the alternative, before training
    teacher = {"optimum": "the optimum", "rollout": "rollout over the planner", "planner": "the planner"}[hyper.expert]
    print(f"\n[1/3] training -> {out / 'run'} (DAgger against {teacher}, at most {args.time_budget:g} s; "
          f"it stops once the validation missions fly in {hyper.stop_steps:g} steps)")
    summary = train(out / "run", s, hyper, Budget(time_s=args.time_budget), progress=not args.no_progress)
    if summary.get("eval") is None:
        print("training interrupted; checkpoint saved")
        return 130
    print(f"stopped by {summary['stop']} after {summary['wall_time_s']:.0f} s, {summary['episodes']} episodes")
    print(format_eval(summary["eval"]))

    print(f"\n[2/3] export -> {out / 'bundle'}")
    manifest = export_run(out / "run", out / "bundle")
    parity = manifest["parity"]
    worst = max(r["max_abs_dq"] for r in parity["runtimes"].values())
    print(f"parity on {parity['states']} states, {len(parity['runtimes'])} readings (ONNX Runtime, onnx reference, "
          f"numpy) against torch: max |dQ| = {worst:.2g}, passed = {parity['passed']}")

    print(f"\n[3/3] flying mission seed {args.seed} on a simulated MAVLink fleet at {args.speed:g}x")
    report = fly_mission(out / "bundle", seed=args.seed, speed=args.speed, log_dir=out / "flight")
    print(format_report(report))
    from ground.plot_flight import plot_flight

    print(f"flight picture: {plot_flight(out / 'flight', out / 'flight' / 'flight.png')}")
    # one page of all of the above (docs/report.md); its path alone is the last line printed
    from bench.machine import machine_facts
    from report import write_report

    (out / "flight" / "report.json").write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    (out / "machine.json").write_text(json.dumps(machine_facts(), indent=2) + "\n", encoding="utf-8")
    print("\none page of all of the above (modn report):")
    print(write_report(out))
    return 0 if report["ok"] else 1
