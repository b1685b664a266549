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

import numpy as np

from mission import Scenario
from mission.errors import InputError
from mission.safety import action_mask, clip_to_grid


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


class Shield:
    """The per-drone view used by the onboard loop. ``adaptive=False`` keeps the nominal reserve
    (ratio 1, no waiting share): the shield as it was before onboard/reserve.py, for comparison."""

    def __init__(self, scenario: Scenario, margin: float | None = None, adaptive: bool = True):
        self.s = scenario
        self.margin = default_margin(scenario) if margin is None else float(margin)
        if not np.isfinite(self.margin) or self.margin < 0:
            raise InputError(f"shield margin must be a number >= 0, got {margin!r}")
        self.adaptive = bool(adaptive)

    def terms(self, ratio: float, late: float, extra_steps: float) -> tuple[float, float, float]:
        """(ratio, late share, margin) the reserve is kept with: one late decision's hover
        (``extra_steps`` of P_H) joins the margin."""
        if not self.adaptive:
            return 1.0, 0.0, self.margin
        return float(ratio), float(late), self.margin + self.s.p_hover * float(extra_steps)

    def filter(self, pos: np.ndarray, battery: float, action: int, ratio: float = 1.0, late: float = 0.0,
               extra_steps: float = 0.0) -> tuple[int, Verdict]:
        pos = np.asarray(pos, np.int64)
        r, lt, m = self.terms(ratio, late, extra_steps)
        executed, vetoed = shield_actions(self.s, pos, np.float64(battery), np.int64(action), m, r, lt)
        if vetoed:
            return int(executed), Verdict.RESERVE
        return int(executed), Verdict.POLICY if int(executed) == int(action) else Verdict.CLIPPED

    def must_park(self, battery: float, ratio: float = 1.0, extra_steps: float = 0.0) -> bool:
        """At the base: would one more hover step (P_H, drained at ``ratio``) leave less than the
        landing reserve? The grid parks for free; a real drone hovers, so it lands instead."""
        r, _, m = self.terms(ratio, 0.0, extra_steps)
        return battery - r * self.s.p_hover < r * m
