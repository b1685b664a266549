"""Train one DQN per drone (a stacked ensemble) on a scenario, in either reward mode.

RUN_DIR receives config.json, metrics.csv (one row per window of training episodes),
checkpoints/latest.pt and eval.json (the final greedy evaluation on held-out missions
beside random play and the planner). Budgets are totals for the whole run: --resume
continues an interrupted run (Ctrl-C or SIGTERM save a checkpoint first) to the same
totals, exactly as if it had never stopped.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

from mission.errors import InputError
from modn.scenario_args import add_scenario_args, scenario_from_args, with_training_state


def add_arguments(p) -> None:
    from trainer.hyper import add_hyper_args

    add_scenario_args(p)
    p.set_defaults(scenario=None)  # so a resumed run can tell a given --scenario from the default
    p.add_argument("--reward", choices=["individual", "shared"], default=None,
                   help="reward mode: the paper's individual reward or the shared team reward (default: the scenario's)")
    p.add_argument("--out", required=True, metavar="RUN_DIR", help="run directory to create (or to continue with --resume)")
    p.add_argument("--resume", action="store_true", help="continue the run in RUN_DIR from its latest checkpoint")
    b = p.add_argument_group("budget (totals over the whole run; the first one reached stops it)")
    b.add_argument("--time-budget", type=float, default=None, metavar="SECONDS",
                   help="wall-clock seconds of training (default: 60 if no other budget is given)")
    b.add_argument("--episodes", type=int, default=None, metavar="N", help="training missions (episodes)")
    b.add_argument("--steps", type=int, default=None, metavar="N", help="collected transitions (env steps over all parallel missions)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--tensorboard", action="store_true",
                   help="also log the metrics and validations to RUN_DIR/tensorboard (needs the tensorboard package)")
    p.add_argument("--export", default=None, metavar="BUNDLE_DIR",
                   help="then export the run to BUNDLE_DIR, only if training finished and the parity check passes")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    add_hyper_args(p)


def scenario_for(args):
    """The scenario of the flags, or None when a resumed run should take its own."""
    if args.scenario is None and not args.overrides and not args.authors_code and args.reward is None:
        if args.resume:
            from modn.calibration_args import check_resume

            check_resume(args)  # a resumed run keeps its model: --calibration may only name the same one
        return None
    if args.scenario is None:
        args.scenario = "paper-fixed"
    s = scenario_from_args(args)
    return s.replace(reward_mode=args.reward) if args.reward else s


def _check_run_dir(out: Path) -> None:
    """--out names a folder (created if missing): a file there, or on the way, is refused
    before any work (docs/reliability.md)."""
    for p in (out, *out.parents):
        if p.exists():
            if not p.is_dir():
                what = f"--out {out} is a file" if p == out else f"--out {out}: {p} is a file"
                raise InputError(f"{what}, not a folder: a run directory holds a whole training run")
            return


def run(args) -> int:
    from trainer.hyper import given_hyper, hyper_from_args
    from trainer.run import Budget, describe_expert, train

    budget = Budget(time_s=args.time_budget, episodes=args.episodes, env_steps=args.steps) \
        if (args.time_budget, args.episodes, args.steps) != (None, None, None) else Budget(time_s=60.0)
    _check_run_dir(Path(args.out))
    scenario = scenario_for(args)
    if args.export is not None:
        _check_export_target(args.export)  # before training, not after it
    if args.tensorboard:
        _check_tensorboard()  # fail now, not after the first metrics row
    if args.resume:
        if args.profile is not None:
            raise InputError("--profile cannot change on --resume (the run keeps its hyperparameters)")
        if scenario is not None:  # the same flags as the new run: the same state, reach segment included
            scenario = with_training_state(args, scenario)[0]
        summary = train(args.out, scenario, None, budget, resume=True, given_hyper=given_hyper(args),
                        progress=not args.no_progress, tensorboard=args.tensorboard)
    else:
        if scenario is None:
            args.scenario = "paper-fixed"
            scenario = scenario_from_args(args)
        scenario, note = with_training_state(args, scenario)
        if note:
            print(note, file=sys.stderr)
        hyper = hyper_from_args(args, scenario)
        chosen = describe_expert(scenario, hyper)
        if chosen:
            print(chosen, file=sys.stderr)
        summary = train(args.out, scenario, hyper, budget, progress=not args.no_progress, tensorboard=args.tensorboard)
    from modn.calibration_args import keep_in_run

    keep_in_run(args.out, args)  # the run keeps its calibration file for its exports' manifests
    if args.json:
        print(json.dumps({k: v for k, v in summary.items() if k != "validations"}))
    else:
        print(format_summary(summary))
    if summary["stop"] in ("SIGINT", "SIGTERM"):
        if args.export is not None:
            print(f"not exported: training was interrupted; --resume it, then export {args.out}", file=sys.stderr)
        return 130
    if args.export is not None:
        from export.bundle_writer import export_run

        from modn.commands.export import summary as export_summary

        manifest = export_run(args.out, args.export)  # writes nothing unless parity passes
        print(export_summary(args.export, manifest))
    return 0


def _check_export_target(path: str) -> None:
    from pathlib import Path

    target = Path(path)
    if target.exists() and (not target.is_dir() or any(target.iterdir())):
        raise InputError(f"--export {path}: already exists and is not an empty directory; choose another BUNDLE_DIR")


def _check_tensorboard() -> None:
    try:
        import tensorboard  # noqa: F401  (torch.utils.tensorboard needs it)
    except ImportError:
        raise InputError("--tensorboard needs the tensorboard package: pip install -e '.[tensorboard]'") from None


def format_summary(summary: dict) -> str:
    lines = [f"run {summary['run_dir']}: stopped by {summary['stop']} after {summary['wall_time_s']:.1f} s, "
             f"{summary['episodes']} episodes, {summary['env_steps']} env steps, {summary['updates']} updates"]
    ev = summary.get("eval")
    if ev is None:
        lines.append("checkpoint saved; continue with --resume")
        return "\n".join(lines)
    lines.append(format_eval(ev))
    return "\n".join(lines)


def format_eval(ev: dict) -> str:
    from mission.tables import markdown_table

    b = ev["baselines"]
    named = [("learned (greedy)" if ev.get("handovers") is None else "learned (greedy, loop guard: as flown)", ev)]
    if "networks_alone" in ev:  # runs before the loop guard have none
        named.append(("learned, the networks alone", ev["networks_alone"]))
    named += [("random", b["random"]), ("planner", b["planner"])]
    if "rollout" in b:  # runs before this yardstick was added have none
        named.append(("rollout over the planner", b["rollout"]))
    named += [(label, b[key]) for key, label in (("optimal", "optimum (proven)"), ("bound", "lower bound (no policy beats it)"))
              if key in b]
    rows = [f"greedy evaluation on {ev['missions']} held-out missions ({ev['scenario']}):",
            markdown_table(["policy", "success", "mean steps", "median steps", "energy used / drone"],
                           [[name, f"{100 * r['success_rate']:.1f} %", f"{r['mean_steps']:.2f}", f"{r['median_steps']:.0f}",
                             f"{r['mean_energy_used']:.1f}"] for name, r in named])]
    top = b.get("optimal", b.get("bound"))
    if top is not None and b["planner"]["mean_steps"] > 0 and top["mean_steps"] > 0:
        what = "the optimum" if "optimal" in b else "the lower bound"
        rows.append(f"learned mean steps: {ev['mean_steps'] / b['planner']['mean_steps']:.3f}x the planner, "
                    f"{ev['mean_steps'] / top['mean_steps']:.3f}x {what}; the planner is "
                    f"{b['planner']['mean_steps'] / top['mean_steps']:.3f}x {what}")
    if ev.get("handovers") is not None:  # runs before the loop guard have none
        rows.append(f"loop guard: {ev['handovers']} of {ev['missions']} missions stalled and were finished by the planner")
    return "\n".join(rows)
