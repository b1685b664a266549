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
