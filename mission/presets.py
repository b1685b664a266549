"""Named scenarios: the paper's studies (docs/mission.md, "Presets") and the authors'-code variant.

``get("paper-fixed")`` gives the paper's numbers; ``get("paper-fixed", authors_code=True)``
or the name ``paper-fixed@authors-code`` switches to the numbers of the authors'
public code (battery 1200, hover 2, full-move energy at the edge, success = battery
>= 0). Any field can then be overridden with :func:`apply_overrides`.
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from .errors import InputError
from .scenario import Scenario
from .textfile import read_text_file

AUTHORS_CODE = {"battery": 1200.0, "p_hover": 2.0, "clip_energy": "full", "success_rule": "non-negative"}
AUTHORS_SUFFIX = "@authors-code"


def _presets() -> dict[str, Scenario]:
    fixed = dict(grid_size=5, n_drones=4, n_tasks=4, task_length=5)
    out = {
        "paper-fixed": Scenario(name="paper-fixed", task_cells=(6, 8, 16, 18), **fixed),
        "paper-random-loc": Scenario(name="paper-random-loc", **fixed),
        "paper-random-len": Scenario(name="paper-random-len", task_cells=(6, 8, 16, 18), random_lengths=True, **fixed),
        "paper-random": Scenario(name="paper-random", random_lengths=True, **fixed),
    }
    for k in (2, 4, 6, 8, 10):
        out[f"density-{k}"] = Scenario(name=f"density-{k}", grid_size=5, n_drones=k, n_tasks=k, random_lengths=True)
    for n, k in ((5, 10), (6, 15), (7, 20), (8, 26)):
        out[f"grid-{n}"] = Scenario(name=f"grid-{n}", grid_size=n, n_drones=k, n_tasks=k, random_lengths=True)
    # the hard cases of the energy model one flag away (docs/energy.md): batteries as tight as the planner's
    # mission (paper-fixed; grid-8 seed 0) still allows with the exact model and the shield's landing reserve
    out["paper-fixed-tight"] = out["paper-fixed"].replace(name="paper-fixed-tight", battery=102.0)
    out["grid-8-tight"] = out["grid-8"].replace(name="grid-8-tight", battery=124.0)
    # a tiny world for smoke tests and the one-minute demo
    out["tiny"] = Scenario(name="tiny", grid_size=3, n_drones=2, n_tasks=2, task_cells=(0, 6), task_length=2)
    return out


PRESETS: dict[str, Scenario] = _presets()


def names() -> list[str]:
    return list(PRESETS)


def get(name: str, authors_code: bool = False) -> Scenario:
    """A preset by name (``NAME@authors-code`` also accepted), or a scenario JSON file path."""
    if name.endswith(AUTHORS_SUFFIX):
        name, authors_code = name[: -len(AUTHORS_SUFFIX)], True
    if name in PRESETS:
        s = PRESETS[name]
    elif name.endswith(".json") or Path(name).is_file():
        text = read_text_file(name, "scenario file")
        try:
            s = Scenario.from_json(text)
        except InputError as exc:  # name the file once, then what is wrong in it
            raise InputError(f"scenario file {name}: {exc}") from None
    else:
        raise InputError(f"unknown scenario {name!r}; presets: {', '.join(PRESETS)} (or a scenario .json file)")
    if authors_code:
        s = s.replace(name=s.name + AUTHORS_SUFFIX, **AUTHORS_CODE)
    return s


def parse_override(text: str) -> tuple[str, Any]:
    """'field=value' with a JSON value ('battery=1200', 'task_cells=[6,8]', 'reward_mode=shared')."""
    if "=" not in text:
        raise InputError(f"override {text!r} must look like field=value")
    key, raw = text.split("=", 1)
    key = key.strip()
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw  # bare strings: reward_mode=shared
    if key.startswith("airframe."):
        return key, value
    fields = {f.name: f for f in dataclasses.fields(Scenario)}
    if key not in fields:
        raise InputError(f"unknown scenario field {key!r}; fields: {', '.join(fields)}")
    if fields[key].type in ("float",) and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    return key, value


def apply_overrides(s: Scenario, overrides: list[str]) -> Scenario:
    changes: dict[str, Any] = {}
    airframe: dict[str, Any] = {}
    for text in overrides:
        key, value = parse_override(text)
        if key.startswith("airframe."):
            airframe[key.split(".", 1)[1]] = value
        else:
            changes[key] = tuple(value) if isinstance(value, list) else value
    if airframe:
        known = {f.name for f in dataclasses.fields(type(s.airframe))}
        bad = set(airframe) - known
        if bad:
            raise InputError(f"unknown airframe field(s): {', '.join(sorted(bad))}")
        changes["airframe"] = dataclasses.replace(s.airframe, **airframe)
    return s.replace(**changes) if changes else s
