"""The safety shield (docs/onboard.md, "Decisions (and why)"): a move across the grid edge is clipped to what the grid
world flies (``mission.safety.clip_to_grid``: the vehicle never leaves the grid, and does
what the policy learned that action does); any action that would leave less energy than
the return reserve plus a margin is vetoed, and a vetoed drone takes the first move of its
cheapest flight home instead.

It is ``mission.safety.action_mask(..., reserve=True, margin=...)`` and
``Scenario.home_actions`` and nothing else, so the onboard loop and the pure simulation of
``modn fly`` (which calls :func:`shield_actions` on ``MissionEnv`` arrays) veto alike.
Why it brings every drone home: an allowed action leaves battery >= r ((1 + late) B_R(new
cell) + margin), where r bounds how much faster than modelled the pack drains and ``late`` the
share of the way home decisions may lose hovering (both learned in flight, onboard/reserve.py;
r = 1, late = 0 is the nominal shield). The homeward move costs at most r times the drop in
B_R it buys, so while r holds, a drone that satisfies the reserve keeps satisfying it all the
way home (docs/onboard.md, "The adaptive reserve").
"""
from __future__ import annotations

from enum import Enum
from functools import lru_cache
from typing import NamedTuple

import numpy as np

from mission import Scenario
from mission.energy import step_energy
from mission.errors import InputError
from mission.grid import DISPLACEMENT, N_ACTIONS
from mission.safety import action_mask, clip_to_grid, in_grid_mask


class Verdict(str, Enum):
    POLICY = "policy"
    CLIPPED = "clipped at the grid edge"
    RESERVE = "shield: return reserve"


#: ArduCopter's default LAND_SPEED (0.5 m/s): the slowest standard descent, so the reserve is conservative
LAND_SPEED_MPS = 0.5


def landing_units(s: Scenario, land_speed_mps: float = LAND_SPEED_MPS) -> float:
    """Energy to descend from flight altitude and land (hovering power), in units. The grid's
    return energy B_R ends at the base cell in the air; a real drone still has to come down."""
    return s.altitude_m / land_speed_mps / s.step_seconds * s.p_hover


def default_margin(s: Scenario) -> float:
    """Energy kept above the return reserve: the landing at the base, plus one hover step
    for the battery carrier's 100 J resolution and a step of timing jitter."""
    return landing_units(s) + s.p_hover


def shield_actions(s: Scenario, pos: np.ndarray, battery: np.ndarray, actions: np.ndarray,
                   margin: float, ratio=1.0, late=0.0) -> tuple[np.ndarray, np.ndarray]:
    """Shielded actions for any batch: pos (..., 2), battery (...), actions (...) ->
    (executed (...), vetoed (...) bool). ``ratio`` and ``late`` (broadcast to battery's shape)
    are the adaptive reserve's (onboard/reserve.py); the defaults are the nominal shield."""
    pos = np.asarray(pos, np.int64)
    actions = clip_to_grid(s, pos, actions)
    allowed = action_mask(s, pos, np.asarray(battery, float), reserve=True, margin=margin, ratio=ratio, late=late)
    ok = np.take_along_axis(allowed, actions[..., None], axis=-1)[..., 0]
    home = s.home_actions[pos[..., 0] * s.grid_size + pos[..., 1]]
    return np.where(ok, actions, home), ~ok


class CellTables(NamedTuple):
    """What :func:`shield_actions` computes for one drone, per (cell, action), once per mission:
    nested lists indexed ``[cell][action]`` (plain floats and ints: one decision reads one entry
    of each, and list indexing is ~50x cheaper than a numpy call)."""

    clipped: list   # the action the grid flies (clip_to_grid)
    cost: list      # step_energy of that action from the cell (as action_mask computes it)
    br_next: list   # B_R of the cell the action lands in
    in_grid: list   # in_grid_mask
    home: list      # [cell] -> the first move home (Scenario.home_actions)


@lru_cache(maxsize=64)
def cell_tables(s: Scenario) -> CellTables:
    """The shield's per-cell tables, built with the very functions :func:`shield_actions` calls
    (mission/safety.py, mission/energy.py) on every (cell, action) at once, so each entry holds
    the value the batch call computes for it, bit for bit."""
    n = s.grid_size
    pos = np.stack(np.divmod(np.arange(n * n), n), axis=-1)                  # (cells, 2)
    actions = np.broadcast_to(np.arange(N_ACTIONS), (n * n, N_ACTIONS))
    p = np.broadcast_to(pos[:, None, :], (n * n, N_ACTIONS, 2))
    nxt = np.clip(p + DISPLACEMENT[actions], 0, n - 1)
    return CellTables(clip_to_grid(s, p, actions).tolist(), step_energy(s, p, nxt, actions).tolist(),
                      s.return_energy_table[nxt[..., 0] * n + nxt[..., 1]].tolist(), in_grid_mask(s, pos).tolist(),
                      s.home_actions.tolist())


class Shield:
    """The per-drone view used by the onboard loop. ``adaptive=False`` keeps the nominal reserve
    (ratio 1, no waiting share): the shield as it was before onboard/reserve.py, for comparison."""

    def __init__(self, scenario: Scenario, margin: float | None = None, adaptive: bool = True):
        self.s = scenario
        self.margin = default_margin(scenario) if margin is None else float(margin)
        if not np.isfinite(self.margin) or self.margin < 0:
            raise InputError(f"shield margin must be a number >= 0, got {margin!r}")
        self.adaptive = bool(adaptive)
        self.tables = cell_tables(scenario)

    def terms(self, ratio: float, late: float, extra_steps: float) -> tuple[float, float, float]:
        """(ratio, late share, margin) the reserve is kept with: one late decision's hover
        (``extra_steps`` of P_H) joins the margin."""
        if not self.adaptive:
            return 1.0, 0.0, self.margin
        return float(ratio), float(late), self.margin + self.s.p_hover * float(extra_steps)

    def filter(self, pos: np.ndarray, battery: float, action: int, ratio: float = 1.0, late: float = 0.0,
               extra_steps: float = 0.0) -> tuple[int, Verdict]:
        """:func:`shield_actions` for one drone, read from the per-cell tables: the same float
        operations in the same order on the same values, so the same verdict to the last bit
        (tests/onboard/test_latency_shield.py compares the two on every cell and action)."""
        r, lt, m = self.terms(ratio, late, extra_steps)
        n, a = self.s.grid_size, int(action)
        x, y = int(pos[0]), int(pos[1])
        if not (0 <= x < n and 0 <= y < n and 0 <= a < N_ACTIONS):  # never on the loop's path: the batch rule
            executed, vetoed = shield_actions(self.s, np.asarray(pos, np.int64), np.float64(battery), np.int64(a),
                                              m, r, lt)
            executed, vetoed = int(executed), bool(vetoed)
        else:
            tb, cell = self.tables, x * n + y
            c, home = tb.clipped[cell][a], tb.home[cell]
            # action_mask: left = B - cost * r >= r * ((1 + late) * B_R(next) + margin); home always allowed
            ok = c == home or (tb.in_grid[cell][c]
                               and float(battery) - tb.cost[cell][c] * r >= r * ((1.0 + lt) * tb.br_next[cell][c] + m))
            executed, vetoed = (c, False) if ok else (home, True)
        if vetoed:
            return executed, Verdict.RESERVE
        return executed, Verdict.POLICY if executed == a else Verdict.CLIPPED

    def must_park(self, battery: float, ratio: float = 1.0, extra_steps: float = 0.0) -> bool:
        """At the base: would one more hover step (P_H, drained at ``ratio``) leave less than the
        landing reserve? The grid parks for free; a real drone hovers, so it lands instead."""
        r, _, m = self.terms(ratio, 0.0, extra_steps)
        return battery - r * self.s.p_hover < r * m
