"""Safety rules shared by the simulator, the trainer and the onboard shield.

* What the grid world really does with an action at the edge (:func:`clip_to_grid`).
* The action mask: moves that would leave the grid, and optionally any action after
  which the battery would be short of the return energy from where it leaves the drone.
  The energies and the return energy B_R come from mission.energy (docs/mission.md,
  "Energy model"), the one place they are defined.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .energy import step_energy
from .grid import DISPLACEMENT, IS_MOVE, MOVE_FOR, N_ACTIONS

if TYPE_CHECKING:  # pragma: no cover
    from .scenario import Scenario


def clip_to_grid(s: "Scenario", pos: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """The action the grid world really carries out: a move that would cross the edge is
    clipped to its in-grid part (a diagonal becomes a straight move, a fully clipped move a
    hover), exactly as ``MissionEnv.step`` moves the drone. The policy learned on these
    semantics, so a vehicle flying them does what the policy expects."""
    pos, actions = np.asarray(pos, np.int64), np.asarray(actions, np.int64)
    flown = np.clip(pos + DISPLACEMENT[actions], 0, s.grid_size - 1) - pos
    return np.where(IS_MOVE[actions], MOVE_FOR[flown[..., 0] + 1, flown[..., 1] + 1], actions)


def in_grid_mask(s: "Scenario", pos: np.ndarray) -> np.ndarray:
    """(…, 10) bool: True where the action keeps the drone inside the grid without clipping."""
    nxt = pos[..., None, :] + DISPLACEMENT  # (..., 10, 2)
    return np.all((nxt >= 0) & (nxt < s.grid_size), axis=-1)


def reserve_need(s: "Scenario", cells: np.ndarray, margin: float, ratio=1.0, late=0.0) -> np.ndarray:
    """Energy a drone must still hold at ``cells`` (flat indices) to get home and land:
    ``ratio * ((1 + late) * B_R(cell) + margin)``.

    ``ratio`` >= 1 is an upper bound on how much faster than modelled the pack drains
    (onboard/reserve.py; 1 = the model is exact); ``late`` is the share of the flight home that
    may be spent hovering while decisions wait (one hover step per move home at most costs
    ``p_hover / min_move_energy`` of B_R). Both broadcast against ``cells``.
    """
    ratio, late = np.asarray(ratio, float), np.asarray(late, float)
    return ratio * ((1.0 + late) * s.return_energy_table[cells] + margin)


def action_mask(s: "Scenario", pos: np.ndarray, battery: np.ndarray, reserve: bool = False,
                margin: float = 0.0, ratio=1.0, late=0.0) -> np.ndarray:
    """Allowed actions, shaped (…, 10), for drones at ``pos`` (…, 2) with ``battery`` (…).

    With ``reserve``, an action is allowed only if afterwards the battery still covers
    :func:`reserve_need` at the drone's new cell: the return energy plus ``margin``, scaled
    by the drain ``ratio`` (…) and the waiting share ``late`` (…). The action's own cost is
    scaled by ``ratio`` too (it drains the same pack). The cheapest homeward move (or HOVER at
    the base) is always allowed, so a mask is never empty. Why that brings a drone home while
    ``ratio`` bounds the real drain: docs/onboard.md, "The adaptive reserve".
    """
    mask = in_grid_mask(s, pos)
    n = s.grid_size
    if reserve:
        actions = np.broadcast_to(np.arange(N_ACTIONS), mask.shape)
        p = np.broadcast_to(pos[..., None, :], mask.shape + (2,))
        nxt = np.clip(p + DISPLACEMENT[actions], 0, n - 1)
        r = np.asarray(ratio, float)[..., None]
        cost = step_energy(s, p, nxt, actions) * r
        left = battery[..., None] - cost
        need = reserve_need(s, nxt[..., 0] * n + nxt[..., 1], margin, r, np.asarray(late, float)[..., None])
        mask &= left >= need
        home = s.home_actions[pos[..., 0] * n + pos[..., 1]]
        np.put_along_axis(mask, home[..., None], True, axis=-1)
    return mask
