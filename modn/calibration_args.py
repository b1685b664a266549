"""`--calibration CAL.json`, the one declaration for every command that takes a calibration
(train, evaluate, fly, onboard, export, and the scenario flags), and what each kind of command
does with it (docs/energy.md, "A calibration through the commands"):

* a scenario (train, baseline, sitl, bench, ...): the calibrated model replaces the preset's;
* a training run (evaluate, export): a run on the preset's model takes it; a calibrated run
  keeps its own and refuses another;
* a bundle (fly, onboard, export --target): the bundle's shield already trusts the model in its
  manifest, so the flag only asks that it be this calibration, and refuses if it is not.

Every refusal is one line naming the file, before anything is written or opened.
"""
from __future__ import annotations

HELP = {
    "scenario": "the energy model fitted by `modn calibrate` (power terms and usable battery; applied after --set; "
                "a run and its bundles carry it, docs/energy.md)",
    "run": "the energy model fitted by `modn calibrate`: a run trained on the preset's model takes it (its bundle's "
           "shield then trusts it); a run trained with a calibration refuses any other (docs/energy.md)",
    "bundle": "the calibration the bundle's shield must trust: refused unless the bundle was exported with it "
              "(default: the bundle's own model, docs/energy.md)",
}


def add_calibration_arg(p, role: str) -> None:
    """Declare --calibration on a parser or argument group; ``role`` is 'scenario', 'run' or 'bundle'."""
    p.add_argument("--calibration", default=None, metavar="CAL.json", help=HELP[role])


def calibration_file(args):
    """The --calibration file read and checked (mission.calibration.CalibrationFile), or None."""
    path = getattr(args, "calibration", None)
    if path is None:
        return None
    from mission.calibration import load

    return load(path)


def check_bundle(args, bundle) -> None:
    """--calibration beside --bundle: the bundle's manifest must carry exactly this calibration."""
    cf = calibration_file(args)
    if cf is None:
        return
    from mission import Scenario
    from mission.calibration import require_carried
    from onboard.bundle import read_manifest

    manifest = read_manifest(bundle)
    try:
        s = Scenario.from_dict(manifest["scenario"])
    except (TypeError, ValueError) as exc:
        from mission.errors import InputError

        raise InputError(f"bundle {bundle}: its scenario is not valid: {exc}") from None
    require_carried(manifest.get("calibration"), s, cf, f"bundle {bundle}")


def keep_in_run(run_dir, args) -> None:
    """A run trained with --calibration keeps the file (mission.calibration.RUN_FILE), so `modn export`
    records the whole fit and the file's hash in the bundle's manifest."""
    cf = calibration_file(args)
    if cf is None:
        return
    from pathlib import Path

    from mission.calibration import RUN_FILE

    target = Path(run_dir) / RUN_FILE
    tmp = target.with_name(RUN_FILE + ".tmp")
    tmp.write_bytes(cf.path.read_bytes())
    tmp.replace(target)


def check_resume(args) -> None:
    """`modn train --resume --calibration CAL`: the run must have been trained with this calibration."""
    cf = calibration_file(args)
    if cf is None:
        return
    import json
    from pathlib import Path

    from mission.calibration import tag_of
    from mission.errors import InputError
    from mission.textfile import read_text_file

    try:
        name = json.loads(read_text_file(Path(args.out) / "config.json", "run config"))["scenario"]["name"]
    except (InputError, ValueError, KeyError, TypeError):
        return  # not a run that can be resumed: the trainer's own check says so
    tag = tag_of(str(name))
    if tag != cf.tag:
        own = f"cal-{tag}" if tag else "the preset's own model"
        raise InputError(f"--calibration {cf.path} (cal-{cf.tag}) is not the model run {args.out} was trained with "
                         f"({own}); a resumed run keeps its model")


def check_target_source(args, cf) -> None:
    """`modn export SRC --target ... --calibration CAL`: SRC must be a bundle that carries CAL (a run is
    exported with its calibration first, so the generated shield and the bundle trust one model)."""
    if cf is None:
        return
    from pathlib import Path

    from mission.errors import InputError
    from onboard.bundle import MANIFEST

    if not (Path(args.run_dir) / MANIFEST).is_file():
        raise InputError(f"--calibration {cf.path} with --target: export the run with it first "
                         f"(`modn export {args.run_dir} --calibration {cf.path} --out BUNDLE`), then the target from BUNDLE")
    check_bundle(args, args.run_dir)
