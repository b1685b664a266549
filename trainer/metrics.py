"""metrics.csv: one row per window of training episodes.

The file is appended row by row (flushed, so a crash loses at most the current window).
On resume it is cut back to the rows the checkpoint knew about; the resumed run writes
the following rows again, identically, because training continues bit for bit.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from mission.errors import InputError

from .durable import atomic_write

COLUMNS = ("episodes", "env_steps", "updates", "success_rate", "mean_steps", "mean_energy_left", "loss",
           "exploration", "wall_time_s", "greedy_success_rate", "greedy_mean_steps")


class EpisodeWindow:
    """Accumulates ended training missions until a window is full."""

    def __init__(self) -> None:
        self.success: list[bool] = []
        self.steps: list[int] = []
        self.energy_left: list[float] = []
        self.losses: list[float] = []

    def add(self, info: dict, max_steps: int, battery: float) -> None:
        ended = info["ended"]
        if ended.any():
            ok = info["success"][ended]
            self.success.extend(ok.tolist())
            # the paper's metric: a failed mission counts the step cap
            self.steps.extend(np.where(ok, info["steps"][ended], max_steps).tolist())
            self.energy_left.extend((battery - info["energy_used"][ended].mean(axis=1)).tolist())

    def add_loss(self, loss: float) -> None:
        if math.isfinite(loss):
            self.losses.append(loss)

    def __len__(self) -> int:
        return len(self.success)

    def row(self, episodes: int, env_steps: int, updates: int, exploration: float, wall: float,
            greedy: dict | None) -> dict:
        return {
            "episodes": episodes, "env_steps": env_steps, "updates": updates,
            "success_rate": float(np.mean(self.success)) if self.success else "",
            "mean_steps": float(np.mean(self.steps)) if self.steps else "",
            "mean_energy_left": float(np.mean(self.energy_left)) if self.energy_left else "",
            "loss": float(np.mean(self.losses)) if self.losses else "",
            "exploration": exploration, "wall_time_s": round(wall, 3),
            "greedy_success_rate": greedy["success_rate"] if greedy else "",
            "greedy_mean_steps": greedy["mean_steps"] if greedy else "",
        }

    def state(self) -> dict:
        return {"success": list(self.success), "steps": list(self.steps), "energy_left": list(self.energy_left),
                "losses": list(self.losses)}

    def load_state(self, st: dict) -> None:
        self.success, self.steps = list(st["success"]), list(st["steps"])
        self.energy_left, self.losses = list(st["energy_left"]), list(st["losses"])


class MetricsFile:
    def __init__(self, path: Path, keep_rows: int | None = None):
        self.path = path
        self.rows = 0
        if keep_rows is not None and path.exists():
            kept = read_metrics(path)[:keep_rows]
            def write(tmp: Path) -> None:
                with open(tmp, "w", newline="") as f:
                    w = csv.DictWriter(f, COLUMNS)
                    w.writeheader()
                    w.writerows(kept)
            atomic_write(path, write)  # a resumed run cuts the rows after its checkpoint, durably
            self.rows = len(kept)
        else:
            with open(path, "w", newline="") as f:
                csv.DictWriter(f, COLUMNS).writeheader()

    def append(self, row: dict) -> None:
        with open(self.path, "a", newline="") as f:
            csv.DictWriter(f, COLUMNS).writerow(row)
            f.flush()
        self.rows += 1


def read_metrics(path: Path) -> list[dict]:
    """Rows of a metrics.csv as dicts of strings (empty string where a value is absent)."""
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        if reader.fieldnames is None or "success_rate" not in reader.fieldnames:
            raise InputError(f"{path} is not a modn metrics.csv")
        return list(reader)
