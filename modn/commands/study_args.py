"""Flags shared by `modn reproduce` and `modn sweep`: budgets, seeds, evaluation, and where the
trainings run (this process, a local Ray, or a Ray cluster; docs/reproduction.md)."""
from __future__ import annotations

from mission.errors import InputError


def add_study_arguments(p, default_seeds: str = "3") -> None:
    p.add_argument("--seeds", type=int, default=None, help=f"seeds per variant (default: {default_seeds})")
    p.add_argument("--budget", type=float, default=None, metavar="SECONDS",
                   help="training wall-clock seconds per run (default: 120 unless --steps is given)")
    p.add_argument("--steps", type=int, default=None, metavar="N",
                   help="collected transitions per run: a budget that does not depend on the machine, so 1 worker "
                        "and N workers give the same eval.json (with --budget too, the first reached stops a run)")
    p.add_argument("--missions", type=int, default=None, help="held-out evaluation missions (default: 500)")
    p.add_argument("--grid", action="append", default=[], metavar="FIELD=V1,V2",
                   help="a grid axis over a hyperparameter or scenario field (repeatable; every variant runs at every "
                        "grid point), e.g. --grid lr=1e-3,3e-4 --grid reach_features=true,false")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="trainings at once, as Ray tasks (default: 1, in this process; above 1 needs the 'cluster' "
                        "extra); with --address, a cap on trainings in flight (default: the cluster's CPUs)")
    p.add_argument("--address", default=None, metavar="HOST:PORT",
                   help="run on an existing Ray cluster (started by `ray start --head`), or 'auto' for the one on "
                        "this machine")
    p.add_argument("--reuse", action="append", default=[], metavar="DIR",
                   help="another study directory whose finished runs are copied instead of trained again when "
                        "scenario, hyperparameters, seed and budget are the same (repeatable)")
    p.add_argument("--finished-only", action="store_true",
                   help="train nothing: gather the runs that finished into the tables and plots (a study cut short; "
                        "each row says how many of its seeds it holds)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--out", required=True, metavar="DIR", help="directory for the runs, the results table and the plots")


def check_numbers(seeds: int, budget: float | None, steps: int | None, missions: int) -> None:
    if seeds < 1:
        raise InputError(f"--seeds must be >= 1, got {seeds}")
    if budget is not None and not budget > 0:
        raise InputError(f"--budget must be > 0 seconds, got {budget}")
    if steps is not None and steps < 1:
        raise InputError(f"--steps must be >= 1, got {steps}")
    if missions < 1:
        raise InputError(f"--missions must be >= 1, got {missions}")


def run_and_report(study, args, seeds: int, budget: float | None, steps: int | None, missions: int,
                   scenario_changes=()) -> int:
    from trainer.distributed import make_runner
    from trainer.studies import results_markdown, run_study

    from trainer.run_reuse import check_reuse_dirs

    reuse = check_reuse_dirs(args.reuse)
    runner = make_runner(args.workers, args.address, progress=not args.no_progress)
    doc = run_study(study, args.out, seeds, budget, missions, progress=not args.no_progress,
                    scenario_changes=scenario_changes, steps=steps,
                    runner=runner, reuse=reuse, finished_only=args.finished_only)
    print(results_markdown(doc))
    print(f"wrote {args.out}/results.md, results.json and plots")
    return 0
