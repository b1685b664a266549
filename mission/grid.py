"""Grid geometry and the 10-action table shared by every part of modn.

Cells are (x, y) with 0 <= x, y < N; the row-major index is ``x * N + y`` (the
paper's "fixed locations" 6, 8, 16, 18 on a 5x5 grid are (1,1), (1,3), (3,1), (3,3)).
``y`` grows "down", so "up" is (0, -1).
"""
from __future__ import annotations

from enum import IntEnum

import numpy as np


class Action(IntEnum):
    """The paper's ten actions; the integer value is the network's output index."""

    UP = 0
    DOWN = 1
    LEFT = 2
    RIGHT = 3
    UP_LEFT = 4
    UP_RIGHT = 5
    DOWN_LEFT = 6
    DOWN_RIGHT = 7
    HOVER = 8
    EXECUTE = 9


N_ACTIONS = len(Action)

#: displacement (dx, dy) of every action, indexed by action id.
DISPLACEMENT = np.array(
    [(0, -1), (0, 1), (-1, 0), (1, 0), (-1, -1), (1, -1), (-1, 1), (1, 1), (0, 0), (0, 0)],
    dtype=np.int64,
)
DISPLACEMENT.setflags(write=False)

#: the eight moves (the actions that change the cell), in id order; then the two that stay put.
MOVES = tuple(a for a in Action if DISPLACEMENT[a].any())
N_MOVES = len(MOVES)
DIAGONAL_MOVES = tuple(a for a in MOVES if DISPLACEMENT[a].all())
STRAIGHT_MOVES = tuple(a for a in MOVES if not DISPLACEMENT[a].all())
#: (10,) bool by action id: True for the moves. ``IS_MOVE[actions]`` works on arrays of ids.
IS_MOVE = np.array([a in MOVES for a in Action])
IS_MOVE.setflags(write=False)

#: action id for a displacement: MOVE_FOR[dx + 1, dy + 1]; (0, 0) maps to HOVER.
MOVE_FOR = np.full((3, 3), int(Action.HOVER), dtype=np.int64)
for _a in MOVES:
    MOVE_FOR[DISPLACEMENT[_a, 0] + 1, DISPLACEMENT[_a, 1] + 1] = _a
MOVE_FOR.setflags(write=False)

#: action id after mirroring the grid across its main diagonal, (dx, dy) -> (dy, dx); HOVER and
#: EXECUTE stay. The mirror is its own inverse. mission.encoder maps encoded states with it.
MIRRORED_ACTION = np.array([MOVE_FOR[DISPLACEMENT[a, 1] + 1, DISPLACEMENT[a, 0] + 1] if a in MOVES else int(a)
                            for a in Action], dtype=np.int64)
MIRRORED_ACTION.setflags(write=False)


def cell_index(x, y, n: int):
    """Row-major index of cell (x, y) on an n x n grid (works on arrays too)."""
    return x * n + y


def cell_xy(index, n: int):
    """Inverse of :func:`cell_index`: returns (x, y)."""
    return index // n, index % n


def step_towards(pos: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The move action that closes the Chebyshev distance from pos to target fastest.

    ``pos`` and ``target`` are integer arrays shaped (..., 2). Returns action ids
    shaped (...); HOVER where pos == target.
    """
    d = np.sign(target - pos)
    return MOVE_FOR[d[..., 0] + 1, d[..., 1] + 1]


def action_table() -> list[dict]:
    """The action table as plain data, for manifests and documentation."""
    return [
        {"id": int(a), "name": a.name.lower(), "dx": int(DISPLACEMENT[a, 0]), "dy": int(DISPLACEMENT[a, 1])}
        for a in Action
    ]
