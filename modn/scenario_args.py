"""The scenario flags shared by every subcommand: --scenario, --authors-code, --set."""
from __future__ import annotations

import argparse


def add_scenario_args(p: argparse.ArgumentParser, default: str | None = "paper-fixed") -> None:
    g = p.add_argument_group("scenario")
    g.add_argument("--scenario", default=default, required=default is None,
                   help="preset name (see `modn scenario --list`) or a scenario .json file"
                        + (f" (default: {default})" if default else ""))
    g.add_argument("--authors-code", action="store_true",
                   help="use the authors' code's numbers: battery 1200, hover 2, full-move edge energy, success = battery >= 0")
    g.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a scenario field, e.g. --set battery=1200 --set airframe.mass_kg=2.5 (repeatable)")
    from modn.calibration_args import add_calibration_arg

    add_calibration_arg(g, "scenario")  # the one declaration of --calibration (modn/calibration_args.py)


def scenario_from_args(args: argparse.Namespace):
    from mission import presets
    from modn.flag_errors import for_flag

    with for_flag("--scenario"):
        s = presets.get(args.scenario, authors_code=args.authors_code)
    with for_flag("--set"):
        s = presets.apply_overrides(s, args.overrides)
    if getattr(args, "calibration", None) is None:
        return s
    from mission import calibration

    return calibration.apply(s, calibration.read(args.calibration))


#: the note printed when a training command turns the reach segment on by itself
REACH_DEFAULT_NOTE = ("note: {name} has random task cells, so the networks get the encoder's reach segment (the steps "
                      "to the nearest open task after each action; docs/trainer.md, \"Reach by default\"); "
                      "--set reach_features=false trains on the paper's state alone")


def with_training_state(args: argparse.Namespace, s):
    """What a training command trains on: ``s``, with the encoder's reach segment turned on where its task
    cells are random and neither --set nor the scenario file says reach_features (on the paper's state alone
    the networks do not learn random cells beyond 5x5: docs/trainer.md, "Reach by default"). Returns
    (scenario, note or None)."""
    if s.task_cells is not None or s.reach_features or _names_reach(args):
        return s, None
    return s.replace(reach_features=True), REACH_DEFAULT_NOTE.format(name=s.name)


def _names_reach(args: argparse.Namespace) -> bool:
    """Whether the user chose reach_features: a --set of it, or a key of the scenario file."""
    if any(o.split("=", 1)[0].strip() == "reach_features" for o in args.overrides):
        return True
    from mission import presets

    name = args.scenario.removesuffix(presets.AUTHORS_SUFFIX)  # as presets.get reads it
    if name in presets.PRESETS:
        return False
    import json

    try:  # presets.get has read and checked the file already; its keys are all we need here
        return "reach_features" in json.loads(open(name, encoding="utf-8").read())
    except (OSError, ValueError):
        return False
