"""Trainings that are the same training: found, trained once, copied (docs/reproduction.md).

The paper's studies overlap: the density study's K = 10 is the grid study's N = 5, and the reward
study holds both halves of the density and grid studies. Two runs are the same training when their
scenario (whatever its preset's name), hyperparameters (the seed among them) and budget are equal;
with a `--steps` budget such runs are bit-identical (docs/reproduction.md, "Determinism"), so a
study trains one and copies it. `modn reproduce --reuse DIR` also looks for finished runs in other
study directories.
"""
from __future__ import annotations

import dataclasses
import json
import shutil
import time
from pathlib import Path

from mission.errors import InputError

from .durable import durable_replace


def training_scenario(scenario: dict) -> dict:
    """The scenario fields that decide a training: all but the preset's name."""
    return {k: v for k, v in scenario.items() if k != "name"}


def training_key(scenario: dict, hyper: dict, budget: dict) -> str:
    """What decides a run's result, as one comparable string."""
    return json.dumps({"scenario": training_scenario(scenario), "hyper": hyper, "budget": budget}, sort_keys=True)


def spec_key(spec) -> str:
    return training_key(spec.scenario.to_dict(), spec.hyper.to_dict(), dataclasses.asdict(spec.budget))


def finished_runs(study_dirs: list[Path]) -> dict[str, Path]:
    """Every finished run (eval.json) under DIR/runs/VARIANT/SEED of these study directories, by key.
    Runs written before config.json recorded the budget have no key and are not reused."""
    found: dict[str, Path] = {}
    for study_dir in study_dirs:
        for eval_file in sorted(Path(study_dir).glob("runs/*/*/eval.json")):
            run_dir = eval_file.parent
            try:
                config = json.loads((run_dir / "config.json").read_text())
                key = training_key(config["scenario"], config["hyper"], config["budget"])
            except (OSError, ValueError, KeyError, TypeError):
                continue
            found.setdefault(key, run_dir)
    return found


def check_reuse_dirs(dirs: list[str]) -> list[Path]:
    paths = [Path(d) for d in dirs]
    for p in paths:
        if not (p / "runs").is_dir():
            raise InputError(f"--reuse {p}: not a study directory (no {p / 'runs'})")
    return paths


def copy_run(source: Path, run_dir: Path) -> None:
    """Copy a finished run into place whole or not at all (a half-copied run would look interrupted)."""
    run_dir = Path(run_dir)
    tmp = run_dir.parent / f".{run_dir.name}.copying"
    if tmp.exists():
        shutil.rmtree(tmp)
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    shutil.copytree(source, tmp)
    with open(tmp / "attempts.jsonl", "a") as f:  # the provenance of the copy
        f.write(json.dumps({"event": "copied", "from": str(Path(source).resolve()), "time": time.time()}) + "\n")
    durable_replace(tmp, run_dir)
