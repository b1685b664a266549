"""The one state encoder (docs/mission.md, "The encoder and its symmetries"), used by the
simulator, the trainer and the onboard loop.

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

Symmetries: the world has two exact ones, mirroring the grid across its main diagonal
((x, y) -> (y, x): the base (N-1, N-1) stays, every action keeps its energy) and permuting
the unordered task slots. Every segment declares how it maps under each
(:class:`MirrorRule`, :class:`TaskRule`; :func:`layout` refuses a segment that declares
none), and :func:`mirror_states`, :func:`mirror_actions` and :func:`permute_tasks` are
built from those declarations, so the trainer's augmentations never read offsets.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from functools import lru_cache
from typing import Callable

import numpy as np

from .grid import DISPLACEMENT, MIRRORED_ACTION, MOVES, N_ACTIONS, Action
from .scenario import Scenario

ENCODER_VERSION = 1
#: the actions the reach segment covers: the moves, then hover (execute stays where hover stays)
REACHED_BY = MOVES + (Action.HOVER,)
REACH_ACTIONS = len(REACHED_BY)
assert REACHED_BY == tuple(Action)[:REACH_ACTIONS]  # so a reach block's column i is action i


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


class MirrorRule(Enum):
    """How a segment changes when the grid is mirrored across its main diagonal."""

    SWAP_XY = "every (x, y) pair becomes (y, x)"
    ACTION_CODE = "every value a / 9 becomes MIRRORED_ACTION[a] / 9"
    ACTION_COLUMNS = "every drone's block of one column per action is reordered by MIRRORED_ACTION"
    INVARIANT = "unchanged"


class TaskRule(Enum):
    """How a segment changes when the task slots are permuted."""

    TASK_PAIRS = "one (x, y) pair per task, moved with its task"
    TASK_VALUES = "one value per task, moved with its task"
    INVARIANT = "unchanged"


@dataclass(frozen=True)
class SegmentSpec:
    """One segment of the observation: its size and scale for a scenario, and its symmetries."""

    name: str
    size: Callable[[Scenario], int]
    scale: Callable[[Scenario], str]
    low: float
    high: float
    mirror: MirrorRule
    tasks: TaskRule
    present: Callable[[Scenario], bool] = lambda s: True


def _span(s: Scenario) -> str:
    return f"cell / {float(s.grid_size - 1):g}"


#: the segments in observation order (a scenario uses those whose ``present`` holds)
SEGMENTS: tuple[SegmentSpec, ...] = (
    SegmentSpec("task_cells", lambda s: 2 * s.n_tasks, _span, 0.0, 1.0, MirrorRule.SWAP_XY, TaskRule.TASK_PAIRS),
    SegmentSpec("drone_cells", lambda s: 2 * s.n_drones, _span, 0.0, 1.0, MirrorRule.SWAP_XY, TaskRule.INVARIANT),
    SegmentSpec("last_actions", lambda s: s.n_drones, lambda s: f"action / {N_ACTIONS - 1}", 0.0, 1.0,
                MirrorRule.ACTION_CODE, TaskRule.INVARIANT, present=lambda s: s.action_encoding == "scaled"),
    SegmentSpec("last_actions", lambda s: s.n_drones * N_ACTIONS, lambda s: f"one-hot of {N_ACTIONS}", 0.0, 1.0,
                MirrorRule.ACTION_COLUMNS, TaskRule.INVARIANT, present=lambda s: s.action_encoding == "onehot"),
    SegmentSpec("remaining", lambda s: s.n_tasks, lambda s: f"tau / {s.max_task_length}", 0.0, 1.0,
                MirrorRule.INVARIANT, TaskRule.TASK_VALUES),
    SegmentSpec("battery", lambda s: s.n_drones, lambda s: f"B_k / {s.battery:g}, clipped", -1.0, 1.0,
                MirrorRule.INVARIANT, TaskRule.INVARIANT),
    # reach is a function of cells and remaining lengths: a minimum over tasks (order-free), and
    # per action, so it reorders with the actions under the mirror
    SegmentSpec("reach", lambda s: REACH_ACTIONS * s.n_drones,
                lambda s: f"steps to the nearest open task after actions 0..8 / {float(s.grid_size - 1):g}", 0.0, 1.0,
                MirrorRule.ACTION_COLUMNS, TaskRule.INVARIANT, present=lambda s: s.reach_features),
)


def _check(spec: SegmentSpec, size: int, s: Scenario) -> None:
    """Refuse a segment whose symmetries are undeclared or cannot fit its size: a segment nobody
    maps would make the trainer's augmented transitions silently wrong."""
    if not isinstance(spec.mirror, MirrorRule):
        raise TypeError(f"encoder segment {spec.name!r} declares no mirror symmetry (a mission.encoder.MirrorRule)")
    if not isinstance(spec.tasks, TaskRule):
        raise TypeError(f"encoder segment {spec.name!r} declares no task-permutation symmetry (a mission.encoder.TaskRule)")
    fits = {MirrorRule.SWAP_XY: size % 2 == 0, MirrorRule.ACTION_CODE: size == s.n_drones,
            MirrorRule.ACTION_COLUMNS: size % s.n_drones == 0 and size // s.n_drones in (N_ACTIONS, REACH_ACTIONS),
            MirrorRule.INVARIANT: True}[spec.mirror]
    fits &= {TaskRule.TASK_PAIRS: size == 2 * s.n_tasks, TaskRule.TASK_VALUES: size == s.n_tasks,
             TaskRule.INVARIANT: True}[spec.tasks]
    if not fits:
        raise ValueError(f"encoder segment {spec.name!r} of size {size} does not fit {spec.mirror} / {spec.tasks}")


def segments(s: Scenario) -> list[tuple[SegmentSpec, slice]]:
    """The scenario's segments with their columns, each checked for declared symmetries."""
    out, offset = [], 0
    for spec in SEGMENTS:
        if spec.present(s):
            size = spec.size(s)
            _check(spec, size, s)
            out.append((spec, slice(offset, offset + size)))
            offset += size
    return out


def layout(s: Scenario) -> list[dict]:
    """Segments of the observation vector, in order, with their offsets and scales."""
    return [{"name": spec.name, "offset": cols.start, "size": cols.stop - cols.start, "scale": spec.scale(s),
             "low": spec.low, "high": spec.high} for spec, cols in segments(s)]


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


@lru_cache(maxsize=64)
def column_scales(s: Scenario) -> tuple[np.ndarray, int]:
    """The 'scaled' encoding of one state without reach as one multiply: each column's scale (the
    very float64 factors the segment-by-segment code multiplies with) and where the batteries start."""
    inv_span, k, kt = 1.0 / (s.grid_size - 1), s.n_drones, s.n_tasks
    parts = [(2 * kt, inv_span), (2 * k, inv_span), (k, 1.0 / (N_ACTIONS - 1)), (kt, 1.0 / s.max_task_length),
             (k, 1.0 / s.battery)]
    scale = np.concatenate([np.full(n, f) for n, f in parts])
    scale.setflags(write=False)
    return scale, len(scale) - k


def _plain(task_xy, drone_xy, last_action, remaining, battery) -> bool:
    """Whether one state's arrays are integer cells, actions and lengths and float64 batteries: then
    the one-multiply encoding gives the segment-by-segment one's float32 values exactly."""
    ints = all(isinstance(a, np.ndarray) and a.dtype.kind in "iu" for a in (task_xy, drone_xy, last_action, remaining))
    return ints and isinstance(battery, np.ndarray) and battery.dtype == np.float64


def encode(s: Scenario, task_xy: np.ndarray, drone_xy: np.ndarray, last_action: np.ndarray,
           remaining: np.ndarray, battery: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Encode states with any leading batch shape (...):

    task_xy (..., n_tasks, 2), drone_xy (..., n_drones, 2), last_action (..., n_drones) int,
    remaining (..., n_tasks), battery (..., n_drones)  ->  float32 (..., obs_size).
    """
    batch = np.shape(remaining)[:-1]
    if not batch and out is None and s.action_encoding == "scaled" and not s.reach_features and _plain(
            task_xy, drone_xy, last_action, remaining, battery):
        # one state of integer cells and float64 batteries (the onboard decision): every value times
        # its segment's scale in one multiply, the batteries clipped in place: 5 numpy calls, not 13
        scale, lo = column_scales(s)
        x = np.concatenate((np.ravel(task_xy), np.ravel(drone_xy), last_action, remaining, battery)) * scale
        np.minimum(np.maximum(x[lo:], -1.0, out=x[lo:]), 1.0, out=x[lo:])  # np.clip(..., -1, 1)
        return x.astype(np.float32)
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


# ------------------------------------------------------------------ symmetries
def mirror_actions(actions: np.ndarray) -> np.ndarray:
    """Action ids after mirroring the grid across its main diagonal (any shape)."""
    return MIRRORED_ACTION[actions]


@lru_cache(maxsize=64)
def _mirror_maps(s: Scenario) -> tuple[np.ndarray, tuple[slice, ...]]:
    """(obs_size,) source column of every mirrored column, and the ACTION_CODE segments' columns
    (their values change, so the gather leaves them in place for :func:`mirror_states`)."""
    cols, codes = np.arange(obs_size(s)), []
    # a block's new column j shows old column inverse(j): the mirrored state's action
    # MIRRORED_ACTION[a] carries what action a carried
    inverse = np.argsort(MIRRORED_ACTION)
    for spec, sl in segments(s):
        at, size = sl.start, sl.stop - sl.start
        if spec.mirror is MirrorRule.SWAP_XY:
            cols[sl] = at + (np.arange(size) ^ 1)
        elif spec.mirror is MirrorRule.ACTION_COLUMNS:
            width = size // s.n_drones
            cols[sl] = (at + width * np.arange(s.n_drones)[:, None] + inverse[None, :width]).ravel()
        elif spec.mirror is MirrorRule.ACTION_CODE:
            codes.append(sl)
        elif spec.mirror is not MirrorRule.INVARIANT:  # pragma: no cover - _check already refused it
            raise TypeError(f"encoder segment {spec.name!r}: no mirror map for {spec.mirror!r}")
    cols.setflags(write=False)
    return cols, tuple(codes)


def mirror_states(s: Scenario, obs: np.ndarray, where: np.ndarray | None = None) -> np.ndarray:
    """Encoded states (..., obs_size) of the grid mirrored across its main diagonal: exactly
    ``encode`` of the mirrored world (cells (x, y) -> (y, x), actions -> MIRRORED_ACTION).

    ``where`` (bool, shaped ``obs.shape[:-1]``) mirrors only those states; returns a new array.
    """
    cols, codes = _mirror_maps(s)
    obs = np.asarray(obs)
    out = obs.copy()
    sel = obs[where] if where is not None else obs.reshape(-1, obs.shape[-1])
    new = sel[:, cols]
    for sl in codes:
        new[:, sl] = MIRRORED_ACTION[np.rint(sel[:, sl] * (N_ACTIONS - 1)).astype(np.int64)] / (N_ACTIONS - 1)
    if where is not None:
        out[where] = new
    else:
        out[...] = new.reshape(obs.shape)
    return out


def task_permutation_columns(s: Scenario, perm: np.ndarray) -> np.ndarray:
    """Column indices (..., obs_size) that list the tasks of every state in the order ``perm``
    (..., n_tasks): slot j of the result holds task perm[j]. Gather with np.take_along_axis."""
    perm = np.asarray(perm)
    size = obs_size(s)
    cols = np.broadcast_to(np.arange(size), perm.shape[:-1] + (size,)).copy()
    for spec, sl in segments(s):
        at = sl.start
        if spec.tasks is TaskRule.TASK_PAIRS:
            cols[..., at:sl.stop:2] = at + 2 * perm
            cols[..., at + 1:sl.stop:2] = at + 2 * perm + 1
        elif spec.tasks is TaskRule.TASK_VALUES:
            cols[..., at:sl.stop] = at + perm
        elif spec.tasks is not TaskRule.INVARIANT:  # pragma: no cover - _check already refused it
            raise TypeError(f"encoder segment {spec.name!r}: no task map for {spec.tasks!r}")
    return cols


def permute_tasks(s: Scenario, obs: np.ndarray, perm: np.ndarray) -> np.ndarray:
    """Encoded states (..., obs_size) with their task slots reordered by ``perm`` (..., n_tasks):
    exactly ``encode`` of the same world with task j listed in slot i where perm[i] = j."""
    return np.take_along_axis(np.asarray(obs), task_permutation_columns(s, perm), axis=-1)
