"""Grids over scenario fields or hyperparameters, as studies: every grid point is a variant,
so a sweep runs on the same machinery as the paper's studies (serial or Ray workers, reuse of
finished runs, one results table). docs/reproduction.md, "Sweeps".

A grid axis is ``FIELD=v1,v2,...``: FIELD is a hyperparameter (trainer/hyper.py; `hidden`
takes widths joined by 'x', e.g. hidden=64x64,128x128) or a scenario field (values as in
--set, e.g. reach_features=true,false or battery=800,1200).
"""
from __future__ import annotations

import dataclasses
import itertools

from mission import Scenario
from mission.errors import InputError
from mission.presets import apply_overrides

from .hyper import PROFILES, Hyper
from .studies import Study, Variant

HYPER_FIELDS = {f.name: f for f in dataclasses.fields(Hyper)}
SCENARIO_FIELDS = {f.name for f in dataclasses.fields(Scenario)}
#: the study machinery sets these per run; a grid over them would be silently overwritten
NOT_SWEEPABLE = {"seed", "eval_missions", "final_eval_missions", "eval_every_steps"}


def _hyper_value(name: str, text: str):
    kind = str(HYPER_FIELDS[name].type)
    try:
        if kind == "tuple[int, ...]":
            return tuple(int(w) for w in text.split("x"))
        if kind == "bool":
            if text.lower() not in ("true", "false"):
                raise ValueError
            return text.lower() == "true"
        if kind in ("int", "int | None"):
            return int(text)
        if kind in ("float", "float | None"):
            return float(text)
        return text
    except ValueError:
        raise InputError(f"--grid {name}: {text!r} is not a valid {kind}") from None


def parse_grid(texts: list[str]) -> list[tuple[str, list[str]]]:
    """['lr=1e-3,3e-4', 'battery=800,1200'] -> [('lr', ['1e-3', '3e-4']), ...], each field checked."""
    axes: list[tuple[str, list[str]]] = []
    for text in texts:
        name, sep, values = text.partition("=")
        name = name.strip()
        if not sep or not values.strip():
            raise InputError(f"--grid {text!r} must look like FIELD=v1,v2,...")
        if name in NOT_SWEEPABLE:
            raise InputError(f"--grid {name}: set per run by the study (seeds: --seeds; missions: --missions)")
        if name not in HYPER_FIELDS and name not in SCENARIO_FIELDS:
            raise InputError(f"--grid {name}: not a hyperparameter or scenario field")
        if any(name == other for other, _ in axes):
            raise InputError(f"--grid {name} given twice")
        vals = [v.strip() for v in values.split(",")]
        if "" in vals or len(set(vals)) != len(vals):
            raise InputError(f"--grid {text!r}: values must be non-empty and distinct")
        axes.append((name, vals))
    return axes


def _apply(v: Variant, point: tuple[tuple[str, str], ...]) -> Variant:
    hyper = dict(v.hyper_changes)
    overrides = []
    for name, text in point:
        if name in HYPER_FIELDS:
            hyper[name] = _hyper_value(name, text)
        else:
            overrides.append(f"{name}={text}")
    label = " ".join(f"{n}={t}" for n, t in point)
    return Variant(f"{v.name} {label}".strip(), apply_overrides(v.scenario, overrides), hyper, v.claim)


def expand(study: Study, axes: list[tuple[str, list[str]]]) -> Study:
    """Every variant of ``study`` at every grid point; each plot group is repeated per grid point."""
    if not axes:
        return study
    points = [tuple(zip([n for n, _ in axes], combo)) for combo in itertools.product(*[vals for _, vals in axes])]
    variants = tuple(_apply(v, p) for v in study.variants for p in points)
    for v in variants:  # check every hyperparameter combination now, not in the middle of the sweep
        dataclasses.replace(PROFILES["fast" if v.scenario.task_cells is not None else "wide"], **v.hyper_changes)
    groups = []
    for p in points:
        label = " ".join(f"{n}={t}" for n, t in p)
        groups += [(f"{g} {label}".strip(), tuple(f"{n} {label}".strip() for n in names)) for g, names in study.groups]
    grid = ", ".join(f"{n} in {{{', '.join(vals)}}}" for n, vals in axes)
    return dataclasses.replace(study, title=f"{study.title}; grid {grid}", variants=variants, groups=tuple(groups))


def sweep_study(scenario: Scenario, axes: list[tuple[str, list[str]]]) -> Study:
    """A study of one scenario over a grid (`modn sweep`): one variant per grid point, one plot."""
    base = Study("sweep", f"Sweep on {scenario.name}", (Variant("", scenario, {}, ""),), (("all", ("",)),))
    study = expand(base, axes)
    return dataclasses.replace(study, groups=(("all", tuple(v.name for v in study.variants)),))
