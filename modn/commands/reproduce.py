"""Run one of the paper's five studies (docs/trainer.md): train every variant for several seeds,
then write results.md / results.json (learned greedy success and steps, mean ± std over
seeds, beside random play, the planner and the paper's claim) and the training-curve plots.
Finished runs under DIR are reused, so an interrupted study continues where it stopped."""
from __future__ import annotations

from mission.errors import InputError


def add_arguments(p) -> None:
    from trainer.studies import STUDIES

    p.add_argument("study", choices=sorted(STUDIES), help="which study: " + "; ".join(
        f"{k}: {v.title}" for k, v in STUDIES.items()))
    p.add_argument("--quick", action="store_true", help="a smoke-sized study: 1 seed, 10 s per run, 100 evaluation missions")
    p.add_argument("--seeds", type=int, default=None, help="seeds per variant (default: 3; --quick: 1)")
    p.add_argument("--budget", type=float, default=None, metavar="SECONDS",
                   help="training wall-clock seconds per run (default: 120; --quick: 10)")
    p.add_argument("--missions", type=int, default=None, help="held-out evaluation missions (default: 500; --quick: 100)")
    p.add_argument("--only", action="append", default=None, metavar="VARIANT",
                   help="run only this variant (repeatable), e.g. --only 'psi=10'")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="change one scenario field of every variant (repeatable), e.g. --set reach_features=true")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--out", required=True, metavar="DIR", help="directory for the runs, the results table and the plots")


def run(args) -> int:
    import dataclasses

    from trainer.studies import STUDIES, run_study

    study = STUDIES[args.study]
    seeds = args.seeds if args.seeds is not None else (1 if args.quick else 3)
    budget = args.budget if args.budget is not None else (10.0 if args.quick else 120.0)
    missions = args.missions if args.missions is not None else (100 if args.quick else 500)
    if seeds < 1:
        raise InputError(f"--seeds must be >= 1, got {seeds}")
    if not budget > 0:
        raise InputError(f"--budget must be > 0 seconds, got {budget}")
    if missions < 1:
        raise InputError(f"--missions must be >= 1, got {missions}")
    if args.only:
        known = {v.name for v in study.variants}
        unknown = [o for o in args.only if o not in known]
        if unknown:
            raise InputError(f"unknown variant(s) {', '.join(unknown)} of study {study.name}; variants: {', '.join(sorted(known))}")
        study = dataclasses.replace(study, variants=tuple(v for v in study.variants if v.name in args.only))
    if args.set:
        from mission.presets import apply_overrides
        study = dataclasses.replace(study, variants=tuple(
            dataclasses.replace(v, scenario=apply_overrides(v.scenario, args.set)) for v in study.variants))
    doc = run_study(study, args.out, seeds, budget, missions, progress=not args.no_progress, scenario_changes=args.set)
    from trainer.studies import results_markdown

    print(results_markdown(doc))
    print(f"wrote {args.out}/results.md, results.json and plots")
    return 0
