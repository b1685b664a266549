"""The one state encoder (SPEC §6), used by the simulator, the trainer and the onboard loop.

S_t = <task cells, drone cells, last actions, remaining task lengths, batteries>,
every value normalised (**decision**; raw values stop DQN from learning here):

| segment         | values                 | scale                                   |
|-----------------|------------------------|-----------------------------------------|
| task_cells      | 2 * n_tasks (x, y ...) | / (N - 1), in [0, 1]                    |
| drone_cells     | 2 * n_drones           | / (N - 1), in [0, 1]                    |
| last_actions    | n_drones (or 10 each)  | a / 9 ('scaled') or one-hot ('onehot')  |
| remaining       | n_tasks                | / task_length, in [0, 1]                |
| battery         | n_drones               | / B, clipped to [-1, 1]                 |
| reach (option)  | 9 * n_drones           | steps / (N - 1), in [0, 1]              |

``reach`` (``Scenario.reach_features``, an extension, off in the paper's presets): for each
drone and each of its actions 0..8 (eight moves, clipped at the edge as the grid world
clips them, then hover), the Chebyshev distance from the cell that action reaches to the
nearest unfinished task, i.e. the steps still to fly (N - 1 when nothing is open). A small
MLP on normalised coordinates has to learn "this cell equals a task cell" for itself; with
random task cells that is most of what it must learn. The values are a function of the
other segments, stay the same when task slots are permuted, and permute with the actions
when the grid is mirrored.

:func:`layout` describes this as data; it is written into every exported manifest and
checked again onboard.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from .grid import DISPLACEMENT, N_ACTIONS
from .scenario import Scenario

ENCODER_VERSION = 1
#: the reach segment covers actions 0..8 (execute stays where hover stays)
REACH_ACTIONS = 9


@lru_cache(maxsize=64)
def _reach_tables(s: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """(cells, 9) landing cell of actions 0..8 (clipped at the edge), and (cells + 1, cells)
    Chebyshev steps between cells as int16, whose extra last row (N - 1 everywhere) stands
    for a finished task."""
    n = s.grid_size
    xy = np.stack(np.divmod(np.arange(n * n), n), axis=-1)
    landed = np.clip(xy[:, None, :] + DISPLACEMENT[:REACH_ACTIONS], 0, n - 1)
    steps = np.abs(xy[:, None, :] - xy[None, :, :]).max(axis=-1)
    steps = np.vstack([steps, np.full((1, n * n), n - 1)]).astype(np.int16)
    return landed[..., 0] * n + landed[..., 1], steps


def reach(s: Scenario, task_xy: np.ndarray, drone_xy: np.ndarray, remaining: np.ndarray) -> np.ndarray:
    """(..., n_drones, 9): steps from each action's landing cell to the nearest open task, / (N - 1).

    Two table look-ups instead of a (drones x actions x tasks) distance array: the steps from
    every cell to the nearest open task (one min over tasks per mission), then that field read
    at each drone's nine landing cells.
    """
    n = s.grid_size
    landing, steps = _reach_tables(s)
    task_xy, drone_xy = np.asarray(task_xy), np.asarray(drone_xy)
    batch = drone_xy.shape[:-2]
    rows = np.where(np.asarray(remaining) > 0, task_xy[..., 0] * n + task_xy[..., 1], n * n)  # (..., Kt)
    field = np.take(steps, rows, axis=0).min(axis=-2)                                          # (..., cells)
    lands = np.take(landing, drone_xy[..., 0] * n + drone_xy[..., 1], axis=0)                  # (..., K, 9)
    flat = lands.reshape(-1, lands.shape[-2] * REACH_ACTIONS)
    out = np.take_along_axis(field.reshape(flat.shape[0], -1), flat, axis=1)
    return out.reshape(batch + lands.shape[-2:]) * (1.0 / (n - 1))


def _action_width(s: Scenario) -> int:
    return N_ACTIONS if s.action_encoding == "onehot" else 1


def layout(s: Scenario) -> list[dict]:
    """Segments of the observation vector, in order, with their offsets and scales."""
    span = float(s.grid_size - 1)
    segs = [
        ("task_cells", 2 * s.n_tasks, f"cell / {span:g}", 0.0, 1.0),
        ("drone_cells", 2 * s.n_drones, f"cell / {span:g}", 0.0, 1.0),
        ("last_actions", s.n_drones * _action_width(s),
         "one-hot of 10" if s.action_encoding == "onehot" else f"action / {N_ACTIONS - 1}", 0.0, 1.0),
        ("remaining", s.n_tasks, f"tau / {s.max_task_length}", 0.0, 1.0),
        ("battery", s.n_drones, f"B_k / {s.battery:g}, clipped", -1.0, 1.0),
    ]
    if s.reach_features:
        segs.append(("reach", REACH_ACTIONS * s.n_drones, f"steps to the nearest open task after actions 0..8 / {span:g}",
                     0.0, 1.0))
    out, offset = [], 0
    for name, size, scale, low, high in segs:
        out.append({"name": name, "offset": offset, "size": size, "scale": scale, "low": low, "high": high})
        offset += size
    return out


@lru_cache(maxsize=64)
def obs_size(s: Scenario) -> int:
    last = layout(s)[-1]
    return last["offset"] + last["size"]


def obs_bounds(s: Scenario) -> tuple[np.ndarray, np.ndarray]:
    low, high = np.empty(obs_size(s), np.float32), np.empty(obs_size(s), np.float32)
    for seg in layout(s):
        sl = slice(seg["offset"], seg["offset"] + seg["size"])
        low[sl], high[sl] = seg["low"], seg["high"]
    return low, high


def encode(s: Scenario, task_xy: np.ndarray, drone_xy: np.ndarray, last_action: np.ndarray,
           remaining: np.ndarray, battery: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Encode states with any leading batch shape (...):

    task_xy (..., n_tasks, 2), drone_xy (..., n_drones, 2), last_action (..., n_drones) int,
    remaining (..., n_tasks), battery (..., n_drones)  ->  float32 (..., obs_size).
    """
    batch = np.shape(remaining)[:-1]
    if not batch and out is None and s.action_encoding == "scaled":
        # one state (the onboard decision): one concatenate instead of five slice writes, ~2x faster
        inv_span = 1.0 / (s.grid_size - 1)
        parts = (np.ravel(task_xy) * inv_span, np.ravel(drone_xy) * inv_span,
                 np.asarray(last_action) * (1.0 / (N_ACTIONS - 1)), np.asarray(remaining) * (1.0 / s.max_task_length),
                 np.clip(np.asarray(battery) * (1.0 / s.battery), -1.0, 1.0))
        if s.reach_features:
            parts += (np.ravel(reach(s, task_xy, drone_xy, remaining)),)
        return np.concatenate(parts).astype(np.float32)
    if out is None:
        out = np.empty(batch + (obs_size(s),), dtype=np.float32)
    inv_span = 1.0 / (s.grid_size - 1)
    kt, k = s.n_tasks, s.n_drones
    o = 0
    out[..., o:o + 2 * kt] = np.reshape(task_xy, batch + (2 * kt,)) * inv_span
    o += 2 * kt
    out[..., o:o + 2 * k] = np.reshape(drone_xy, batch + (2 * k,)) * inv_span
    o += 2 * k
    if s.action_encoding == "onehot":
        hot = np.zeros(batch + (k, N_ACTIONS), dtype=np.float32)
        np.put_along_axis(hot, np.asarray(last_action)[..., None], 1.0, axis=-1)
        out[..., o:o + k * N_ACTIONS] = hot.reshape(batch + (k * N_ACTIONS,))
        o += k * N_ACTIONS
    else:
        out[..., o:o + k] = np.asarray(last_action) * (1.0 / (N_ACTIONS - 1))
        o += k
    out[..., o:o + kt] = np.asarray(remaining) * (1.0 / s.max_task_length)
    o += kt
    np.clip(np.asarray(battery) * (1.0 / s.battery), -1.0, 1.0, out=out[..., o:o + k])
    o += k
    if s.reach_features:
        out[..., o:o + REACH_ACTIONS * k] = reach(s, task_xy, drone_xy, remaining).reshape(batch + (REACH_ACTIONS * k,))
    return out
