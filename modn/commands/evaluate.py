"""Greedy evaluation of a training run on fixed held-out missions, beside random play, the
planner and the proven optimum (small scenarios) or lower bound (any scenario) on the very same
missions (no exploration; failed missions count the step cap; docs/optimum.md)."""
from __future__ import annotations

import json

from mission.errors import InputError


def add_arguments(p) -> None:
    p.add_argument("run", metavar="RUN_DIR", help="training run directory (its latest checkpoint) or a checkpoint .pt file")
    p.add_argument("--missions", type=int, default=500, help="held-out missions to fly (default: 500)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    from modn.calibration_args import add_calibration_arg

    add_calibration_arg(p, "run")  # a nominal run is evaluated on the calibrated model


def run(args) -> int:
    from trainer.checkpoint import load_checkpoint
    from trainer.evaluate import evaluate

    if args.missions < 1:
        raise InputError(f"--missions must be >= 1, got {args.missions}")
    from mission.calibration import for_run

    from modn.calibration_args import calibration_file

    cf = calibration_file(args)
    ckpt = load_checkpoint(args.run)
    doc = evaluate(for_run(ckpt.scenario, cf, f"run {args.run}"), ckpt.qnet, args.missions)
    doc.update({k: ckpt.provenance.get(k) for k in ("env_steps", "episodes", "wall_time_s", "seed")})
    doc["reward_mode"] = ckpt.scenario.reward_mode
    if args.json:
        print(json.dumps(doc))
    else:
        from modn.commands.train import format_eval

        print(f"{ckpt.path}: {doc['env_steps']} env steps, {doc['wall_time_s']} s of training, seed {doc['seed']}, "
              f"{doc['reward_mode']} reward")
        print(format_eval(doc))
    return 0
