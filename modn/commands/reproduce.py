"""Run one of the paper's five studies (docs/trainer.md): train every variant for several seeds,
then write results.md / results.json (learned greedy success and steps, mean ± std over
seeds, beside random play, the planner and the paper's claim) and the training-curve plots.
Finished runs under DIR are reused, so an interrupted study continues where it stopped.
With --workers N (the 'cluster' extra) the trainings run as Ray tasks, N at once, or on a Ray
cluster with --address; --steps makes every run's result independent of where it ran
(docs/reproduction.md)."""
from __future__ import annotations

from mission.errors import InputError


def add_arguments(p) -> None:
    from trainer.studies import STUDIES

    from modn.commands.study_args import add_study_arguments

    p.add_argument("study", choices=sorted(STUDIES) + ["drain"], help="which study: " + "; ".join(
        f"{k}: {v.title}" for k, v in STUDIES.items()) + "; drain: drained packs x battery x preset, nominal vs "
        "adaptive shield (no training; --quick, --seeds, --out; modn/commands/reproduce_drain.py)")
    p.add_argument("--quick", action="store_true", help="a smoke-sized study: 1 seed, 10 s per run, 100 evaluation missions")
    p.add_argument("--only", action="append", default=None, metavar="VARIANT",
                   help="run only this variant (repeatable), e.g. --only 'psi=10'")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="change one scenario field of every variant (repeatable), e.g. --set reach_features=true")
    add_study_arguments(p, default_seeds="3; --quick: 1")


def run(args) -> int:
    import dataclasses

    from trainer.studies import STUDIES
    from trainer.sweep import expand, parse_grid

    from modn.commands.study_args import check_numbers, run_and_report

    if args.study == "drain":  # flights, not trainings (docs/energy.md, "The study")
        from modn.commands.reproduce_drain import run as run_drain

        return run_drain(args)
    study = STUDIES[args.study]
    seeds = args.seeds if args.seeds is not None else (1 if args.quick else 3)
    budget = args.budget if args.budget is not None else (None if args.steps is not None else (10.0 if args.quick else 120.0))
    missions = args.missions if args.missions is not None else (100 if args.quick else 500)
    check_numbers(seeds, budget, args.steps, missions)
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
    study = expand(study, parse_grid(args.grid))
    return run_and_report(study, args, seeds, budget, args.steps, missions, scenario_changes=args.set)
