"""The energy model, in one module: what every action costs, what the flight home costs,
and the physical model (Stolaroff et al. 2018, as used by the paper) behind the units.

Three views of one model (docs/mission.md, "Energy model"):
* paper units per time step: P_E, P_H, P_F on the :class:`~mission.scenario.Scenario`
  (3, 4, 2.5 in the paper); :func:`step_energy` charges them per action, and
  :func:`cheapest_return_energy` is the return energy B_R they imply;
* watts: :func:`hover_power_w` and :func:`forward_power_w` from the airframe;
* :func:`joules_per_unit` ties them together for a given cell size and speed, so the
  simulated vehicles drain a battery in Wh exactly as the grid world drains units.

This module imports only mission.grid: the Scenario, the environment and the safety
rules all import it, so it must not import them (mission/ has no import cycle).
"""
from __future__ import annotations

import heapq
import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from .errors import InputError
from .grid import DIAGONAL_MOVES, DISPLACEMENT, IS_MOVE, MOVES, STRAIGHT_MOVES, Action

G = 9.81  # m/s^2


class EnergyRates(Protocol):
    """The fields of a Scenario the energy model reads (a Protocol, so this module needs no
    import of mission.scenario, which imports it)."""

    grid_size: int
    p_execute: float
    p_hover: float
    p_forward: float
    clip_energy: str


# --------------------------------------------------------------- units per step
def straight_move_energy(s: EnergyRates) -> float:
    """A straight move flies 1 of sqrt(2) cell lengths and hovers the rest of the step."""
    share = math.sqrt(2) / 2
    return s.p_forward * share + s.p_hover * (1 - share)


def diagonal_move_energy(s: EnergyRates) -> float:
    """A diagonal move flies the whole step: P_F."""
    return s.p_forward


def execute_energy(s: EnergyRates) -> float:
    """Executing hovers and powers the payload: P_E + P_H, wherever the drone is."""
    return s.p_execute + s.p_hover


def move_energy(s: EnergyRates, action: int) -> float:
    """Energy of one unclipped move (diagonal or straight)."""
    return diagonal_move_energy(s) if Action(action) in DIAGONAL_MOVES else straight_move_energy(s)


def step_energy(s: EnergyRates, pos: np.ndarray, new_pos: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """Energy (units) of one step for drones going from ``pos`` to ``new_pos`` with ``actions``.

    Moves cost P_F (diagonal) or P_F s + P_H (1 - s) (straight); a move clipped at the
    edge costs what was actually flown (clip_energy='flown'; a fully clipped move is a
    hover) or the full move ('full'). Hover costs P_H, or 0 parked at the base;
    execute costs P_E + P_H anywhere.
    """
    is_move = IS_MOVE[actions]
    if s.clip_energy == "flown":
        axes = np.abs(new_pos - pos).sum(axis=-1)
    else:
        axes = np.abs(DISPLACEMENT[actions]).sum(axis=-1)
    at_base = (pos[..., 0] == s.grid_size - 1) & (pos[..., 1] == s.grid_size - 1)
    hover = np.where(at_base, 0.0, s.p_hover)
    move = np.where(axes == 2, diagonal_move_energy(s), np.where(axes == 1, straight_move_energy(s), hover))
    return np.where(is_move, move, np.where(actions == Action.EXECUTE, execute_energy(s), hover))


def airborne_step_energy(s: EnergyRates, pos: np.ndarray, new_pos: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """What a real drone in the air draws for one step, in units: :func:`step_energy`, except
    that a hover at the base costs P_H too. The grid parks a drone hovering at the base for free;
    a vehicle hovers there at altitude until it lands. The in-flight reserve (onboard/reserve.py)
    compares the battery it measures with this, not with the grid's free parking."""
    e = step_energy(s, pos, new_pos, actions)
    at_base = (pos[..., 0] == s.grid_size - 1) & (pos[..., 1] == s.grid_size - 1)
    stays = np.all(np.asarray(new_pos) == np.asarray(pos), axis=-1)
    return np.where(at_base & stays & (np.asarray(actions) != Action.EXECUTE), s.p_hover, e)


def max_rate(s: EnergyRates) -> float:
    """The most any one step can cost (units per step): the bound on energy drawn in an interval
    whose actions are not known yet."""
    return max(s.p_hover, s.p_forward, straight_move_energy(s), execute_energy(s))


def min_move_energy(s: EnergyRates) -> float:
    """The cheapest single move: a flight home of return energy B_R takes at most B_R / this steps."""
    return min(straight_move_energy(s), diagonal_move_energy(s))


# --------------------------------------------------------------- the flight home
#: order in which equally cheap homeward moves are preferred: diagonals first.
HOME_PREFERENCE = DIAGONAL_MOVES + STRAIGHT_MOVES


def cheapest_return_energy(s: EnergyRates) -> np.ndarray:
    """B_R for every cell, row-major (N*N,), by Dijkstra from the base (docs/mission.md,
    "Decisions", return energy): the exact cheapest flight home under :func:`step_energy`.

    Because a diagonal move (P_F) is cheaper than a straight one, the cheapest route
    zig-zags diagonally where the parity allows: (2, 0) costs 2 P_F, not two straight
    moves. It is never below the paper's d * P_F / v bound.
    """
    n = s.grid_size
    base = (n - 1) * n + (n - 1)
    dist = np.full(n * n, np.inf)
    dist[base] = 0.0
    heap = [(0.0, base)]
    while heap:
        d, c = heapq.heappop(heap)
        if d > dist[c]:
            continue
        x, y = divmod(c, n)
        for a in MOVES:
            nx, ny = x + DISPLACEMENT[a, 0], y + DISPLACEMENT[a, 1]
            if 0 <= nx < n and 0 <= ny < n:
                nd = d + move_energy(s, a)  # moves are symmetric: cost c->nb equals nb->c
                if nd < dist[nx * n + ny] - 1e-12:
                    dist[nx * n + ny] = nd
                    heapq.heappush(heap, (nd, nx * n + ny))
    return dist


def home_action_table(s: EnergyRates, return_energy: np.ndarray) -> np.ndarray:
    """For every cell, the first move of a cheapest flight home (HOVER at the base), given
    ``return_energy`` = :func:`cheapest_return_energy` of the same rates."""
    n = s.grid_size
    base = (n - 1) * n + (n - 1)
    table = np.full(n * n, int(Action.HOVER), dtype=np.int64)
    for c in range(n * n):
        if c == base:
            continue
        x, y = divmod(c, n)
        best, best_key = None, (np.inf, np.inf)
        for a in HOME_PREFERENCE:
            nx, ny = x + DISPLACEMENT[a, 0], y + DISPLACEMENT[a, 1]
            if 0 <= nx < n and 0 <= ny < n:
                cost = move_energy(s, a) + return_energy[nx * n + ny]
                # equal costs (free moves when a rate is 0) go to the move that gets closer,
                # so following the table can never circle
                key = (round(cost, 9), max(n - 1 - nx, n - 1 - ny))
                if key < best_key:
                    best, best_key = int(a), key
        table[c] = best
    table.setflags(write=False)
    return table


# --------------------------------------------------------------- watts


@dataclass(frozen=True)
class Airframe:
    """Physical drone parameters of the paper's Table (Stolaroff et al. 2018)."""

    mass_kg: float = 2.07
    """Total mass with battery and payload."""
    rotor_diameter_m: float = 0.254
    """Diameter D of one rotor."""
    n_rotors: int = 4
    """Number of rotors c."""
    pitch_rad: float = 0.0139
    """Pitch angle alpha in steady forward flight."""
    efficiency: float = 0.7
    """Overall power efficiency eta."""
    air_density: float = 1.2193
    """Air density rho in kg/m^3."""

    def validate(self) -> None:
        for name in ("mass_kg", "rotor_diameter_m", "efficiency", "air_density"):
            if not getattr(self, name) > 0:
                raise InputError(f"airframe.{name} must be > 0, got {getattr(self, name)!r}")
        if self.efficiency > 1:
            raise InputError(f"airframe.efficiency must be <= 1, got {self.efficiency!r}")
        if int(self.n_rotors) != self.n_rotors or self.n_rotors < 1:
            raise InputError(f"airframe.n_rotors must be an integer >= 1, got {self.n_rotors!r}")
        if not 0 <= self.pitch_rad < math.pi / 2:
            raise InputError(f"airframe.pitch_rad must be in [0, pi/2), got {self.pitch_rad!r}")


def _disk_term(a: Airframe) -> float:
    return a.n_rotors * a.rotor_diameter_m**2 * a.air_density


def hover_power_w(a: Airframe) -> float:
    """P_H = (m g)^(3/2) / (eta * sqrt(pi/2 * c * D^2 * rho)), in watts."""
    return (a.mass_kg * G) ** 1.5 / (a.efficiency * math.sqrt(math.pi / 2 * _disk_term(a)))


def induced_velocity(a: Airframe, speed_mps: float, iterations: int = 200, tol: float = 1e-12) -> float:
    """v_s of steady forward flight at ``speed_mps``, by fixed-point iteration.

    The map is a contraction for realistic airframes (it converges in ~10 steps).
    """
    thrust = a.mass_kg * G * (1 + math.tan(a.pitch_rad))  # m g + F_drag, F_drag = m g tan(alpha)
    vx, vz = speed_mps * math.cos(a.pitch_rad), speed_mps * math.sin(a.pitch_rad)
    k = 2 * thrust / (math.pi * _disk_term(a))
    v_s = math.sqrt(thrust / (math.pi / 2 * _disk_term(a)))  # hover induced velocity as the start
    for _ in range(iterations):
        nxt = k / math.sqrt(vx**2 + (vz + v_s) ** 2)
        if abs(nxt - v_s) < tol:
            return nxt
        v_s = nxt
    # slow flight: the map's slope tends to -1 and the iteration oscillates. v * sqrt(vx^2 +
    # (vz + v)^2) rises strictly with v > 0, so its one root with k is found by bisection
    lo, hi = 0.0, max(v_s, k / max(vx, 1e-300), 1.0)
    while hi * math.sqrt(vx**2 + (vz + hi) ** 2) < k:
        hi *= 2
    for _ in range(400):
        mid = 0.5 * (lo + hi)
        if mid * math.sqrt(vx**2 + (vz + mid) ** 2) < k:
            lo = mid
        else:
            hi = mid
        if hi - lo <= tol * max(hi, 1.0):
            break
    return 0.5 * (lo + hi)


def forward_power_w(a: Airframe, speed_mps: float) -> float:
    """P_F = (m g + F_drag)(v sin alpha + v_s) / eta, in watts."""
    thrust = a.mass_kg * G * (1 + math.tan(a.pitch_rad))
    return thrust * (speed_mps * math.sin(a.pitch_rad) + induced_velocity(a, speed_mps)) / a.efficiency


def step_seconds(cell_size_m: float, speed_mps: float) -> float:
    """One time step = one diagonal cell move at full speed: sqrt(2) * cell / v."""
    return math.sqrt(2) * cell_size_m / speed_mps


def joules_per_unit(a: Airframe, p_hover_units: float, cell_size_m: float, speed_mps: float) -> float:
    """Energy of one paper unit: hovering one step costs ``p_hover_units`` units and
    ``hover_power_w * step_seconds`` joules, so one unit is their ratio."""
    return hover_power_w(a) * step_seconds(cell_size_m, speed_mps) / p_hover_units


def units_to_wh(units: float, a: Airframe, p_hover_units: float, cell_size_m: float, speed_mps: float) -> float:
    return units * joules_per_unit(a, p_hover_units, cell_size_m, speed_mps) / 3600.0


def wh_to_units(wh: float, a: Airframe, p_hover_units: float, cell_size_m: float, speed_mps: float) -> float:
    return wh * 3600.0 / joules_per_unit(a, p_hover_units, cell_size_m, speed_mps)
