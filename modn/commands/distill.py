"""Distil a bundle's networks into small students, gated on mission quality (docs/embedded.md, "Students").

`modn distill BUNDLE --hidden 16,16 --out STUDENT` trains one student network per drone
from the teacher on visited states (trainer/distill.py: the teacher's greedy action on the
student's own states, DAgger; or --loss q, its Q-values), flies teacher and
student greedily on the same held-out missions beside the planner, and writes STUDENT as a
normal bundle (its manifest names the teacher's weights hash) only if the student's success
rate is within 1 point and its mean steps within 1 % of the teacher's. A student that misses
is refused with the numbers and nothing is written.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

from export.quality_gate import MAX_STEPS_RATIO, MAX_SUCCESS_DROP, gate  # noqa: F401  (one gate: students and fine-tunes)
from mission.errors import InputError


def _hidden(text: str) -> tuple[int, ...]:
    try:
        sizes = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise InputError(f"--hidden: a comma-separated list of layer widths, e.g. 16,16; got {text!r}") from None
    if not sizes or any(h < 1 or h > 4096 for h in sizes):
        raise InputError(f"--hidden: every width must be in [1, 4096], got {text!r}")
    return sizes


def add_arguments(p) -> None:
    p.add_argument("bundle", metavar="BUNDLE", help="the teacher: a policy bundle (modn export)")
    p.add_argument("--hidden", default="16,16", help="the student's hidden layer widths (default: 16,16)")
    p.add_argument("--out", required=True, metavar="STUDENT", help="bundle directory to create")
    p.add_argument("--force", action="store_true", help="replace STUDENT if it already holds a bundle")
    p.add_argument("--missions", type=int, default=500, help="held-out missions of the quality gate (default: 500)")
    p.add_argument("--rounds", type=int, default=4, help="DAgger rounds on the student's own states (default: 4)")
    p.add_argument("--steps", type=int, default=1500, help="Adam steps per round (default: 1500)")
    p.add_argument("--loss", choices=("imitate", "q"), default="imitate",
                   help="what the student learns: the teacher's greedy action (cross-entropy, DAgger) or its "
                        "Q-values (squared error + soft greedy action; default: imitate)")
    p.add_argument("--seed", type=int, default=0, help="seed of the student's data and initial weights (default: 0)")
    p.add_argument("--json", action="store_true", help="print the distillation record as JSON")


def _check(args) -> None:
    if args.missions < 1:
        raise InputError(f"--missions must be >= 1, got {args.missions}")
    if args.rounds < 0 or args.steps < 1:
        raise InputError(f"--rounds must be >= 0 and --steps >= 1, got {args.rounds} and {args.steps}")
    if args.seed < 0:
        raise InputError(f"--seed must be >= 0, got {args.seed}")
    out = Path(args.out)
    if out.exists() and not args.force:
        raise InputError(f"--out {out} already exists; pass --force to replace it")
    if Path(args.bundle).resolve() == out.resolve():
        raise InputError("--out must not be the teacher bundle itself")


def run(args) -> int:
    from export.bundle_writer import export_bundle
    from export.torch_network import torch_network
    from mission import Scenario
    from onboard.bundle import BundleError, read_manifest
    from trainer.distill import DistillSettings, distill
    from trainer.evaluate import baseline_reports, evaluate_greedy

    hidden = _hidden(args.hidden)
    _check(args)
    try:
        manifest = read_manifest(Path(args.bundle))
        teacher = torch_network(Path(args.bundle))
    except (BundleError, ValueError, OSError) as exc:
        raise InputError(f"BUNDLE {args.bundle}: {exc}") from None
    s = Scenario.from_dict(manifest["scenario"])
    cfg = DistillSettings(hidden=hidden, rounds=args.rounds, steps_per_round=args.steps, loss=args.loss,
                          seed=args.seed)
    student, record = distill(s, teacher, cfg, log=lambda m: print(m, file=sys.stderr))
    # the networks alone: a student is for the flight controller, whose C and Lua decisions have no
    # loop guard (docs/embedded.md), so the planner's rescue must not hide a student's loops
    quality = {"teacher": evaluate_greedy(s, teacher, args.missions, guard=False),
               "student": evaluate_greedy(s, student, args.missions, guard=False),
               "planner": baseline_reports(s, args.missions)["planner"], "missions": args.missions,
               "split": "test (trainer.evaluate.EVAL_SEED)"}
    quality["gate"] = gate(quality["teacher"], quality["student"])
    record["quality"] = quality
    t, st = quality["teacher"], quality["student"]
    line = (f"teacher success {t['success_rate']:.1%} in {t['mean_steps']:.2f} steps, student {hidden} "
            f"{st['success_rate']:.1%} in {st['mean_steps']:.2f} steps, planner {quality['planner']['success_rate']:.1%} "
            f"in {quality['planner']['mean_steps']:.2f}, on {args.missions} held-out missions")
    if not quality["gate"]["passed"]:
        raise InputError(f"the student fails its quality gate ({line}; needs success >= teacher - 1 point and mean "
                         "steps <= teacher x 1.01); nothing written")
    provenance = {"distilled_from": {"bundle": str(Path(args.bundle).resolve()),
                                     "weights_sha256": manifest["files"]["weights.npz"]["sha256"],
                                     "teacher_hidden": manifest["network"].get("hidden")},
                  "distillation": record}
    export_bundle(s, student, args.out, provenance, force=args.force, seed=args.seed)
    print(json.dumps(record, indent=2) if args.json else f"student bundle {args.out}: {line}")
    return 0
