"""Missions: where the tasks are and how long they take, drawn from a scenario.

A mission is data, apart from any policy: the same seed gives the same missions to
the learned policy, to random play and to the planner, and a mission can be saved to
a file and flown by the simulated fleet.
"""
from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .scenario import Scenario
from .textfile import read_text_file


@dataclass(frozen=True)
class Missions:
    """M missions: task cells ``task_xy`` (M, n_tasks, 2) and lengths (M, n_tasks)."""

    task_xy: np.ndarray
    lengths: np.ndarray

    def __len__(self) -> int:
        return len(self.lengths)

    def __getitem__(self, idx) -> "Missions":
        idx = np.atleast_1d(np.arange(len(self))[idx])
        return Missions(self.task_xy[idx], self.lengths[idx])

    def check(self, s: Scenario) -> None:
        """Raise ValueError naming what does not fit the scenario."""
        if self.task_xy.ndim != 3 or self.task_xy.shape[1:] != (s.n_tasks, 2):
            raise InputError(f"missions: task cells must be shaped (M, {s.n_tasks}, 2), got {self.task_xy.shape}")
        if self.lengths.shape != self.task_xy.shape[:2]:
            raise InputError(f"missions: lengths must be shaped (M, {s.n_tasks}), got {self.lengths.shape}")
        if np.any((self.task_xy < 0) | (self.task_xy >= s.grid_size)):
            raise InputError(f"missions: a task cell lies outside the {s.grid_size}x{s.grid_size} grid")
        idx = self.task_xy[..., 0] * s.grid_size + self.task_xy[..., 1]
        if np.any(idx == s.base_index):
            raise InputError("missions: a task sits on the base station")
        if any(len(set(row)) != len(row) for row in idx.tolist()):
            raise InputError("missions: two tasks share a cell")
        if np.any(self.lengths < 1):
            raise InputError("missions: task lengths must be >= 1")

    # one mission <-> a small JSON document ("mission file")
    def to_json(self, s: Scenario, index: int = 0) -> str:
        tasks = [{"cell": [int(x), int(y)], "length": int(n)}
                 for (x, y), n in zip(self.task_xy[index], self.lengths[index])]
        return json.dumps({"scenario": s.to_dict(), "tasks": tasks}, indent=2, sort_keys=True)

    @staticmethod
    def from_json(text: str) -> tuple[Scenario, "Missions"]:
        try:
            doc = json.loads(text)
            tasks = doc["tasks"]
            scenario = Scenario.from_dict(doc["scenario"])
            xy = np.array([[t["cell"] for t in tasks]], dtype=np.int64)
            lengths = np.array([[t["length"] for t in tasks]], dtype=np.int64)
        except (json.JSONDecodeError, KeyError, TypeError) as exc:
            raise InputError(f"mission file is not valid: {exc!r}; expected {{'scenario': {{...}}, 'tasks': [{{'cell': [x, y], 'length': n}}, ...]}}") from None
        m = Missions(xy.reshape(1, -1, 2), lengths)
        m.check(scenario)
        return scenario, m


def read_mission_file(path) -> tuple[Scenario, Missions]:
    """A mission file (see :meth:`Missions.to_json`) -> its scenario and its one mission."""
    text = read_text_file(path, "mission file")
    try:
        return Missions.from_json(text)
    except InputError as exc:  # name the file once, then what is wrong in it
        raise InputError(f"mission file {path}: {str(exc).removeprefix('mission file ')}") from None


def sample_missions(s: Scenario, count: int, rng: np.random.Generator | int | None) -> Missions:
    """Draw ``count`` missions: fixed or random distinct non-base cells, fixed or random lengths."""
    rng = np.random.default_rng(rng)
    n = s.grid_size
    if s.task_cells is not None:
        idx = np.broadcast_to(np.asarray(s.task_cells, dtype=np.int64), (count, s.n_tasks)).copy()
    else:
        # a random permutation of the non-base cells per mission, first n_tasks kept
        candidates = np.delete(np.arange(s.n_cells), s.base_index)
        keys = rng.random((count, candidates.size))
        idx = candidates[np.argsort(keys, axis=1)[:, : s.n_tasks]]
    if s.random_lengths:
        lengths = rng.integers(s.min_task_length, s.task_length + 1, size=(count, s.n_tasks))
    else:
        lengths = np.full((count, s.n_tasks), s.task_length, dtype=np.int64)
    xy = np.stack([idx // n, idx % n], axis=-1)
    return Missions(xy.astype(np.int64), lengths.astype(np.int64))
