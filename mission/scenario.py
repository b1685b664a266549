"""`Scenario`: every number of a mission world, in one frozen, validated dataclass.

Each field carries its documentation in ``metadata["doc"]`` (shown by
``modn scenario --fields``); fields marked **decision** are choices where the paper
is silent or the authors' code differs (docs/mission.md, "Decisions"). Validation raises
:class:`~mission.errors.InputError` (a ValueError) naming the field.
"""
from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from . import energy
from .energy import Airframe, hover_power_w, forward_power_w, joules_per_unit, step_seconds
from .errors import InputError

SCHEMA_VERSION = 1
#: a scenario is under 2 kB of JSON; refuse to parse anything absurd
MAX_JSON_CHARS = 1_000_000
REWARD_MODES = ("individual", "shared")
SUCCESS_RULES = ("return-energy", "non-negative")
CLIP_ENERGY_RULES = ("flown", "full")
ACTION_ENCODINGS = ("scaled", "onehot")


MAX_NAME_CHARS = 200


def _short(v: Any) -> str:
    """repr of a bad value, cut short: an error line must stay one readable line."""
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


@dataclass(frozen=True)
class Range:
    """The valid values of one numeric field: its type, then [low, high] (or open ends).

    ``why`` says where the upper bound comes from (docs/mission.md, "Valid ranges")."""

    kind: type  # int or float
    low: float
    high: float
    low_open: bool = False
    high_open: bool = False
    why: str = ""

    def text(self) -> str:
        lo, hi = ("(" if self.low_open else "["), (")" if self.high_open else "]")
        kind = "integer" if self.kind is int else "finite number"
        return f"{kind} in {lo}{self.low:g}, {self.high:g}{hi}"

    def check(self, name: str, v: Any) -> None:
        def fail(why: str) -> None:
            raise InputError(f"scenario field '{name}': {why} (got {_short(v)})")

        if self.kind is int:
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                fail(f"must be an {self.text()}")
        elif isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(v):
            fail(f"must be a {self.text()}")
        below = v <= self.low if self.low_open else v < self.low
        above = v >= self.high if self.high_open else v > self.high
        if below or above:
            fail(f"must be in {self.text().split(' in ', 1)[1]}" + (f"; {self.why}" if above and self.why else ""))


#: the valid range of every numeric field (docs/mission.md, "Valid ranges"); the upper
#: bounds follow from MAVLink (system ids, the task board), memory (per-cell tables) and
#: physics (a multirotor's speeds, masses and sizes), so nothing impossible is accepted
#: only to fail later.
FIELD_RANGES: dict[str, Range] = {
    "grid_size": Range(int, 2, 128, why="memory and time: the per-cell return-energy tables grow with N^2 and take seconds to build at 128"),
    "n_drones": Range(int, 1, 250, why="MAVLink: drone k is system id k+1 and ids end at 250, docs/mavlink.md"),
    "n_tasks": Range(int, 1, 256, why="the MAVLink task board carries at most 256 tasks, docs/mavlink.md"),
    "task_length": Range(int, 1, 1_000_000, why="the task board's remaining-steps limit, docs/mavlink.md"),
    "min_task_length": Range(int, 1, 1_000_000, why="the task board's remaining-steps limit"),
    "max_steps": Range(int, 1, 1_000_000, why="memory: per-step logs and episode buffers"),
    "battery": Range(float, 0, 1e9, low_open=True, why="energy units stay exact in float32 logs"),
    "p_execute": Range(float, 0, 1e6),
    "p_hover": Range(float, 0, 1e6, low_open=True, why="it calibrates units to joules"),
    "p_forward": Range(float, 0, 1e6),
    "alpha": Range(float, 0, 1e6),
    "beta": Range(float, 0, 1e6),
    "negative_battery_penalty": Range(float, 0, 1e6),
    "step_penalty": Range(float, 0, 1e6),
    "shared_bonus": Range(float, 0, 1e6),
    "cell_size_m": Range(float, 0.5, 10_000, why="physics: a cell a vehicle can hold position in, inside radio range"),
    "speed_mps": Range(float, 0.1, 50, why="physics: a multirotor's cruise speed, ArduCopter's WPNAV_SPEED tops at 20 m/s"),
    "altitude_m": Range(float, 0.5, 10_000, why="physics: above ground, below a multirotor's ceiling"),
    "origin_lat_deg": Range(float, -90, 90),
    "origin_lon_deg": Range(float, -180, 180),
    "airframe.mass_kg": Range(float, 0.01, 1000, why="physics: a multirotor the power model describes"),
    "airframe.rotor_diameter_m": Range(float, 0.01, 10, why="physics: a multirotor's rotor"),
    "airframe.n_rotors": Range(int, 1, 32),
    "airframe.pitch_rad": Range(float, 0, math.pi / 2, high_open=True),
    "airframe.efficiency": Range(float, 0.01, 1, why="physics: an overall motor and propeller efficiency"),
    "airframe.air_density": Range(float, 0.01, 5, why="physics: air from high altitude to dense cold air"),
}


def _f(default: Any, doc: str):
    return field(default=default, metadata={"doc": doc})


@dataclass(frozen=True)
class Scenario:
    """A mission world: grid, fleet, tasks, battery, energy rates, rewards and calibration."""

    name: str = _f("custom", "Name of the scenario (a preset's name, or free text).")
    grid_size: int = _f(5, "N: the grid has N x N cells; the base station is the corner cell (N-1, N-1).")
    n_drones: int = _f(4, "K: number of drones (the paper uses as many drones as tasks).")
    n_tasks: int = _f(4, "Number of tasks, each on its own non-base cell.")
    task_cells: tuple[int, ...] | None = _f(
        None, "Fixed task cells as row-major indices x*N+y, one per task; null = random distinct non-base cells per mission.")
    task_length: int = _f(5, "Task length in time steps (the fixed length, or the top of the random range).")
    random_lengths: bool = _f(False, "Draw each task's length uniformly from [min_task_length, task_length].")
    min_task_length: int = _f(1, "Bottom of the random length range.")
    battery: float = _f(1800.0, "B: battery of every drone at launch, in energy units (paper 1800, authors' code 1200).")
    p_execute: float = _f(3.0, "P_E: payload power while executing, units per step (paper 3).")
    p_hover: float = _f(4.0, "P_H: hover power, units per step (paper 4, authors' code 2).")
    p_forward: float = _f(2.5, "P_F: forward-flight power, units per step (paper 2.5).")
    max_steps: int = _f(600, "T: step cap; a mission still running after it is truncated (failed).")
    reward_mode: str = _f("individual", "Reward: 'individual' (the paper's proposal) or 'shared' (the team baseline).")
    alpha: float = _f(3.0, "Individual completion bonus weight on mu_k = B_k / B (decision: authors' code 3).")
    beta: float = _f(1.0, "Individual completion penalty for a drone that cannot return (decision: 1).")
    negative_battery_penalty: float = _f(
        1.0, "Individual mode: extra -penalty per step for a drone with a negative battery (decision: authors' code 1; 0 = off).")
    step_penalty: float = _f(
        0.0, "Extension, not in the paper (0 = off): reward -penalty per drone per step while the mission runs, so idling costs.")
    shared_bonus: float = _f(100.0, "Shared mode completion bonus weight on the mean battery fraction.")
    success_rule: str = _f(
        "return-energy", "'return-energy': all tasks done and B_k >= return energy for every drone (paper); 'non-negative': B_k >= 0 (authors' code).")
    clip_energy: str = _f(
        "flown", "Energy of a move clipped at the grid edge: 'flown' = what was actually flown (decision), 'full' = the full move (authors' code).")
    execute_needs_energy: bool = _f(True, "Execute only makes progress while the battery is above P_E + P_H (authors' code).")
    action_encoding: str = _f("scaled", "Encoder: last actions as one value a/9 ('scaled', 7K inputs) or one-hot ('onehot').")
    reach_features: bool = _f(
        False, "Encoder extension, not in the paper: per drone, the step distance to the nearest open task after each of its 9 non-execute actions.")
    cell_size_m: float = _f(20.0, "Edge of one grid cell in metres (physical calibration).")
    speed_mps: float = _f(10.0, "Cruise ground speed v in m/s; one step = one diagonal cell move.")
    altitude_m: float = _f(10.0, "Flight altitude above home in metres (simulated and real vehicles).")
    origin_lat_deg: float = _f(-35.363261, "Latitude of the grid's cell (0, 0) centre (default: ArduPilot SITL's home).")
    origin_lon_deg: float = _f(149.165230, "Longitude of the grid's cell (0, 0) centre.")
    airframe: Airframe = _f(Airframe(), "Physical airframe for the Stolaroff power model.")

    # ------------------------------------------------------------------ validation
    def __post_init__(self) -> None:
        # types first (a wrong type must not reach a comparison or a len()), then ranges
        if isinstance(self.airframe, dict):
            af_known = {f.name for f in dataclasses.fields(Airframe)}
            bad = set(self.airframe) - af_known
            if bad:
                raise InputError(f"unknown airframe field(s): {', '.join(sorted(map(str, bad)))}")
            object.__setattr__(self, "airframe", Airframe(**self.airframe))
        if isinstance(self.task_cells, list):
            object.__setattr__(self, "task_cells", tuple(self.task_cells))
        self._validate()

    def _validate(self) -> None:
        def fail(name: str, why: str) -> None:
            raise InputError(f"scenario field '{name}': {why} (got {_short(getattr(self, name))})")

        if not isinstance(self.name, str) or not self.name:
            fail("name", "must be a non-empty string")
        if len(self.name) > MAX_NAME_CHARS:
            fail("name", f"must be at most {MAX_NAME_CHARS} characters")
        for name, rng in FIELD_RANGES.items():
            if not name.startswith("airframe."):
                rng.check(name, getattr(self, name))
        if self.n_tasks > self.grid_size**2 - 1:
            fail("n_tasks", f"more tasks than the {self.grid_size**2 - 1} non-base cells of a {self.grid_size}x{self.grid_size} grid")
        if self.random_lengths and self.min_task_length > self.task_length:
            fail("min_task_length", f"must be <= task_length ({self.task_length})")
        for name, allowed in (("reward_mode", REWARD_MODES), ("success_rule", SUCCESS_RULES),
                              ("clip_energy", CLIP_ENERGY_RULES), ("action_encoding", ACTION_ENCODINGS)):
            if not isinstance(getattr(self, name), str) or getattr(self, name) not in allowed:
                fail(name, f"must be one of {', '.join(allowed)}")
        for name in ("random_lengths", "execute_needs_energy", "reach_features"):
            if not isinstance(getattr(self, name), bool):
                fail(name, "must be true or false")
        if not isinstance(self.airframe, Airframe):
            fail("airframe", "must be an Airframe or a mapping of its fields")
        for name, rng in FIELD_RANGES.items():
            if name.startswith("airframe."):
                rng.check(name, getattr(self.airframe, name.split(".", 1)[1]))
        self.airframe.validate()
        # the power model must give finite, positive numbers for this airframe at this speed
        # (its forward-flight fixed point does not converge for every corner of the ranges)
        try:
            derived = (hover_power_w(self.airframe), forward_power_w(self.airframe, self.speed_mps),
                       joules_per_unit(self.airframe, self.p_hover, self.cell_size_m, self.speed_mps))
        except (ArithmeticError, ValueError):
            derived = (math.nan,)
        if not all(math.isfinite(v) and v > 0 for v in derived):
            fail("airframe", f"the power model (docs/mission.md) has no steady forward flight for this airframe "
                             f"at speed_mps={self.speed_mps:g}")
        if self.task_cells is not None:
            cells = self.task_cells
            if not isinstance(cells, tuple):
                fail("task_cells", "must be a list of cell indices or null")
            if len(cells) != self.n_tasks:
                fail("task_cells", f"must list exactly n_tasks = {self.n_tasks} cells")
            if any(isinstance(c, bool) or not isinstance(c, (int, np.integer)) for c in cells):
                fail("task_cells", "must be integer cell indices")
            if any(not 0 <= c < self.grid_size**2 for c in cells):
                fail("task_cells", f"indices must be in [0, {self.grid_size**2 - 1}]")
            if self.base_index in cells:
                fail("task_cells", f"cell {self.base_index} is the base station")
            if len(set(cells)) != len(cells):
                fail("task_cells", "cells must be distinct")

    # ------------------------------------------------------------------ derived values
    @property
    def base_xy(self) -> tuple[int, int]:
        return (self.grid_size - 1, self.grid_size - 1)

    @property
    def base_index(self) -> int:
        return (self.grid_size - 1) * self.grid_size + (self.grid_size - 1)

    @property
    def n_cells(self) -> int:
        return self.grid_size * self.grid_size

    @property
    def max_task_length(self) -> int:
        return self.task_length

    # the energy model lives in mission.energy; these are its values for this scenario
    @property
    def straight_cost(self) -> float:
        """Units of one straight move (mission.energy.straight_move_energy)."""
        return energy.straight_move_energy(self)

    @property
    def diagonal_cost(self) -> float:
        """Units of one diagonal move (mission.energy.diagonal_move_energy)."""
        return energy.diagonal_move_energy(self)

    @property
    def execute_cost(self) -> float:
        """Units of one execute step (mission.energy.execute_energy)."""
        return energy.execute_energy(self)

    @property
    def step_seconds(self) -> float:
        return step_seconds(self.cell_size_m, self.speed_mps)

    @property
    def joules_per_unit(self) -> float:
        return joules_per_unit(self.airframe, self.p_hover, self.cell_size_m, self.speed_mps)

    @property
    def hover_watts(self) -> float:
        return hover_power_w(self.airframe)

    @property
    def forward_watts(self) -> float:
        return forward_power_w(self.airframe, self.speed_mps)

    @property
    def unit_watts(self) -> float:
        """Power of one energy unit per step: a rate of r units/step is r * unit_watts watts.

        The simulated vehicles drain their batteries at p_hover, p_forward and p_execute
        times this (calibrated watts), so a grid step costs in joules exactly what it
        costs in units; hover equals the Stolaroff value, forward is within ~1.5 % of it.
        """
        return self.joules_per_unit / self.step_seconds

    @property
    def battery_wh(self) -> float:
        return self.battery * self.joules_per_unit / 3600.0

    @cached_property
    def return_energy_table(self) -> np.ndarray:
        """Return energy B_R of every cell (row-major), float64 (N*N,). See mission.energy."""
        table = energy.cheapest_return_energy(self)
        table.setflags(write=False)
        return table

    @cached_property
    def home_actions(self) -> np.ndarray:
        """For every cell, the first move of a cheapest flight home (HOVER at the base)."""
        return energy.home_action_table(self, self.return_energy_table)

    # ------------------------------------------------------------------ persistence
    def replace(self, **changes: Any) -> "Scenario":
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise InputError(f"unknown scenario field(s): {', '.join(sorted(unknown))}")
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["task_cells"] = list(self.task_cells) if self.task_cells is not None else None
        d["schema_version"] = SCHEMA_VERSION
        return d

    def to_json(self, indent: int | None = 2) -> str:
        return json.dumps(self.to_dict(), indent=indent, sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "Scenario":
        if not isinstance(data, dict):
            raise InputError("a scenario must be a JSON object")
        data = dict(data)
        version = data.pop("schema_version", SCHEMA_VERSION)
        if version != SCHEMA_VERSION:
            raise InputError(f"scenario schema_version {version!r} is not supported (this modn reads {SCHEMA_VERSION})")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise InputError(f"unknown scenario field(s): {', '.join(sorted(unknown))}")
        airframe = data.get("airframe")
        if "airframe" in data and not isinstance(airframe, (dict, Airframe)):
            raise InputError(f"scenario field 'airframe': must be an object of airframe fields (got {_short(airframe)})")
        return cls(**data)

    @classmethod
    def from_json(cls, text: str) -> "Scenario":
        if len(text) > MAX_JSON_CHARS:
            raise InputError(f"scenario JSON is larger than {MAX_JSON_CHARS} characters, not a scenario")
        try:
            data = json.loads(text)
        except ValueError as exc:  # JSONDecodeError, or an integer of thousands of digits
            raise InputError(f"scenario JSON is not valid: {exc}") from None
        except RecursionError:  # a hostile, deeply nested document
            raise InputError("scenario JSON is nested too deeply") from None
        return cls.from_dict(data)

    @staticmethod
    def field_docs() -> dict[str, str]:
        return {f.name: f.metadata.get("doc", "") for f in dataclasses.fields(Scenario)}

    @staticmethod
    def field_ranges() -> dict[str, str]:
        """Field name (``airframe.x`` for the airframe's) -> its valid range, as text."""
        return {name: rng.text() for name, rng in FIELD_RANGES.items()}
