"""The shield as two tables for code without doubles (docs/embedded.md, "The shield in float32").

Onboard, the shield (onboard/shield.py) clips the action at the grid edge and allows it when,
in float64, ``battery - cost(cell, action) >= return_energy(next cell) + margin``; otherwise
the drone takes the home move. For a fixed cell and action that test is monotone in the
battery (rounding is monotone), so the allowed batteries are exactly ``b >= b*`` for one
float64 ``b*``. Here ``b*`` is found by bisection with the onboard function itself as the
oracle (``mission.safety.action_mask``), never a re-derivation of its formula.

The generated code gets the battery as a float32 (the caller rounds the world model's
float64) and allows the action when ``battery_f32 >= T`` with ``T`` the float32 just above
``c`` = the least float32 >= ``b*``. Why that is never less conservative than float64: if
the float64 battery ``b <= c`` then any faithful rounding gives ``f32(b) <= c < T`` (``c``
is itself a float32), so ``f32(b) >= T`` implies ``b > c >= b*``: float64 allows it too.
It costs at most two float32 steps of battery (~2.4e-4 units at B = 1800) of extra caution.
"""
from __future__ import annotations

import numpy as np

from mission import N_ACTIONS, Scenario
from mission.safety import action_mask, clip_to_grid

#: the threshold of an action the shield always allows (the home move): every finite float32 passes
ALWAYS = np.float32(-np.finfo(np.float32).max)
#: far beyond any battery: the bisection's bounds, in units
_FAR = 1e30


def _allowed(s: Scenario, pos: np.ndarray, actions: np.ndarray, battery: np.ndarray, margin: float) -> np.ndarray:
    mask = action_mask(s, pos, battery, reserve=True, margin=margin)
    return np.take_along_axis(mask, actions[:, None], -1)[:, 0]


def float64_thresholds(s: Scenario, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """(cells * 10,) clipped action and the least float64 battery the onboard shield allows it
    at (-inf: always, +inf: never), indexed cell * 10 + raw action with cell = x * N + y."""
    n = s.grid_size
    cells = np.arange(n * n)
    pos = np.repeat(np.stack(np.divmod(cells, n), -1), N_ACTIONS, axis=0)
    raw = np.tile(np.arange(N_ACTIONS), n * n)
    act = clip_to_grid(s, pos, raw)
    lo, hi = np.full(len(raw), -_FAR), np.full(len(raw), _FAR)
    always = _allowed(s, pos, act, lo, margin)
    never = ~_allowed(s, pos, act, hi, margin)
    # invariant: not allowed at lo, allowed at hi; stop when they are adjacent doubles
    for _ in range(4000):
        open_ = (np.nextafter(lo, np.inf) < hi) & ~always & ~never
        if not open_.any():
            break
        mid = np.where(open_, lo + (hi - lo) / 2, lo)
        mid = np.where(open_ & ((mid <= lo) | (mid >= hi)), np.nextafter(lo, np.inf), mid)
        ok = _allowed(s, pos, act, mid, margin)
        hi = np.where(open_ & ok, mid, hi)
        lo = np.where(open_ & ~ok, mid, lo)
    else:  # pragma: no cover - bisection over doubles ends in far fewer steps
        raise RuntimeError("shield threshold bisection did not converge")
    b_star = np.where(always, -np.inf, np.where(never, np.inf, hi))
    return act.astype(np.uint8), b_star


def float32_thresholds(b_star: np.ndarray) -> np.ndarray:
    """T = the float32 just above the least float32 >= b* (see the module's proof)."""
    c = b_star.astype(np.float32)
    c = np.where(c.astype(np.float64) < b_star, np.nextafter(c, np.float32(np.inf)), c)
    t = np.nextafter(c, np.float32(np.inf))
    t = np.where(np.isneginf(b_star), ALWAYS, t)
    return np.where(np.isposinf(b_star), np.float32(np.inf), t).astype(np.float32)


def shield_tables(s: Scenario, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """(clipped action uint8, least float32 battery float32), both (cells * 10,)."""
    act, b_star = float64_thresholds(s, margin)
    return act, float32_thresholds(b_star)


def shield_f32(s: Scenario, act: np.ndarray, t: np.ndarray, pos: np.ndarray, battery_f32: np.ndarray,
               actions: np.ndarray) -> np.ndarray:
    """What the generated C does, in numpy (for searches over many batteries at once)."""
    n = s.grid_size
    cell = pos[..., 0] * n + pos[..., 1]
    i = cell * N_ACTIONS + actions
    return np.where(np.asarray(battery_f32, np.float32) >= t[i], act[i], s.home_actions[cell])
