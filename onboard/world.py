"""The world model: the global grid state the policy needs, rebuilt from telemetry.

Every companion hears every vehicle (docs/mavlink.md), so each one can rebuild the full
state the simulator gives (docs/mission.md, "The encoder and its symmetries"): each
drone's position -> its grid cell (``mission.geo.ned_to_cell``), each battery -> policy units (B - energy used in joules /
``scenario.joules_per_unit``), the shared task progress from the task board, and the
last actions. No message carries another drone's last action, so it is inferred from what
the telemetry shows between two decisions: the cell change gives the move; staying on a
task cell whose remaining length fell gives execute; otherwise hover. The own drone's last
action is known exactly (the one it executed).

Freshness per vehicle: position and battery must each be newer than their own limit
(``stale_position_s``, ``stale_battery_s``: a few periods of each stream, in simulated
seconds); the loop holds rather than decide from old data.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mission import Action, Scenario
from mission.geo import cell_of, in_grid, ned_to_cell
from mission.grid import MOVE_FOR

from .link import Link
from .reserve import ReserveEstimator

#: ages are compared with this much slack, so a replay from a tlog (its microsecond stamps,
#: ground/replay.py) judges an age that sits exactly on a limit as the flight did
AGE_TOLERANCE_S = 1e-5


_MOVE_FOR = MOVE_FOR.tolist()


def _cell(s: Scenario, north: float, east: float) -> tuple[int, int]:
    """``ned_to_cell`` of one position: in plain floats, or (a value no check lets through: NaN,
    infinity) the array function itself, whatever it makes of it."""
    try:
        return cell_of(s, north, east)
    except (ValueError, OverflowError):
        x, y = ned_to_cell(s, north, east)
        return int(x), int(y)


class BundleMismatch(Exception):
    """The fleet's mission does not fit the scenario the bundle was trained for."""


@dataclass
class WorldState:
    t: float
    task_xy: np.ndarray      # (n_tasks, 2) int64
    remaining: np.ndarray    # (n_tasks,) int64
    pos: np.ndarray          # (K, 2) int64
    battery: np.ndarray      # (K,) float64, policy units
    last_action: np.ndarray  # (K,) int64
    ages: np.ndarray         # (K,) simulated seconds since the oldest of position / battery
    problem: str | None      # None when the state is fit to decide on
    # the own drone's adaptive reserve (onboard/reserve.py): drain ratio bound, waiting share of
    # the flight home, and the extra hover steps one late decision may cost
    drain_ratio: float = 1.0
    late: float = 0.0
    extra_steps: float = 0.0
    # the same values as Python lists, for the onboard decision (onboard/decision.py reads them
    # without a numpy call per value): (task cells flat, remaining, cells [(x, y)], last actions,
    # batteries); None for a state built otherwise
    plain: tuple | None = None

    @property
    def ok(self) -> bool:
        return self.problem is None

    @property
    def all_done(self) -> bool:
        return bool(self.remaining.sum() == 0)

    def to_log(self) -> dict:
        return {"pos": self.pos.tolist(), "battery": np.round(self.battery, 3).tolist(),
                "remaining": self.remaining.tolist(), "last_action": self.last_action.tolist(),
                "age_s": [None if not math.isfinite(a) else round(float(a), 3) for a in self.ages],
                "drain_ratio": round(self.drain_ratio, 4), "late": round(self.late, 4),
                "extra_steps": round(self.extra_steps, 3)}


class WorldModel:
    def __init__(self, scenario: Scenario, drone: int, stale_position_s: float, stale_battery_s: float,
                 peers_may_age: bool = False):
        """``peers_may_age``: the peers come over the fleet network, and when it falls silent the
        last knowledge of them stands (the shield still decides): only the own vehicle's data
        must be fresh (docs/onboard.md, "Links")."""
        self.s, self.drone, self.peers_may_age = scenario, drone, peers_may_age
        self.stale_position_s, self.stale_battery_s = float(stale_position_s), float(stale_battery_s)
        K = scenario.n_drones
        self._prev_cells: list | None = None  # the cells of the last decision taken on a fit state
        self._prev_remaining: np.ndarray | None = None
        self._prev_list: list | None = None  # the same, as a list
        self._own_last = int(Action.HOVER)
        self.last_action = np.full(K, int(Action.HOVER), np.int64)
        self.reserve = ReserveEstimator(scenario)
        self._own_battery_age = math.inf
        self._jpu = scenario.joules_per_unit  # a computed property of the scenario: read once
        self._tasks_key: tuple | None = None
        self._tasks: tuple[np.ndarray, np.ndarray] | None = None
        self._task_lists: tuple[list, list] | None = None  # the same, flat, as Python lists
        self._vehicles: tuple[object, list] | None = None  # (the link's table, its K rows in drone order)
        # observe's constants: the age limits as _problem compares them and an unheard row's cell
        self._p_limit = self.stale_position_s + AGE_TOLERANCE_S
        self._b_limit = self.stale_battery_s + AGE_TOLERANCE_S
        self._unheard_cell = _cell(scenario, 0.0, 0.0)
        span = range(-(scenario.grid_size - 1), scenario.grid_size)
        self._move_of = [[_MOVE_FOR[max(-1, min(1, dx)) + 1][max(-1, min(1, dy)) + 1] for dy in span] for dx in span]

    def tasks(self, link: Link) -> tuple[np.ndarray, np.ndarray]:
        """Task cells (n_tasks, 2) and remaining lengths from the board; BundleMismatch if they cannot fit."""
        s, board = self.s, link.tasks
        if not board.complete():
            raise LookupError("task board incomplete")
        if board.count != s.n_tasks:
            raise BundleMismatch(f"the fleet flies {board.count} tasks, the bundle's scenario has {s.n_tasks}")
        # the board changes a few times per mission and is read every decision: the arrays are
        # rebuilt (and checked) only when a cell or a remaining length differs from the last read
        # (each read once: the fleet's board computes ``remaining`` in a property, a call per read)
        cells, remaining = board.cells, board.remaining
        key = (tuple([cells[j] for j in range(s.n_tasks)]), tuple([remaining[j] for j in range(s.n_tasks)]))
        if key != self._tasks_key:
            self._tasks = self._task_arrays(board)
            self._tasks_key = key
            self._task_lists = (self._tasks[0].ravel().tolist(), self._tasks[1].tolist())
        return self._tasks

    def _task_arrays(self, board) -> tuple[np.ndarray, np.ndarray]:
        """The board as (task cells, remaining), read-only: every decision on it shares them."""
        s = self.s
        cells = np.array([board.cells[j] for j in range(s.n_tasks)], np.int64)
        if np.any((cells < 0) | (cells >= s.n_cells)) or np.any(cells == s.base_index):
            raise BundleMismatch(f"task cells {cells.tolist()} do not fit the {s.grid_size}x{s.grid_size} grid of the bundle")
        remaining = np.array([board.remaining[j] for j in range(s.n_tasks)], np.int64)
        task_xy = np.stack([cells // s.grid_size, cells % s.grid_size], axis=-1)
        for a in (task_xy, remaining):
            a.setflags(write=False)
        return task_xy, remaining

    def battery_units(self, energy_consumed_hj: int) -> float:
        return self.s.battery - energy_consumed_hj * 100.0 / self.s.joules_per_unit

    def observe(self, link: Link, now: float) -> WorldState:
        """The state at simulated time ``now``; ``problem`` names why it is unfit, if it is.

        In plain floats, one pass over the fleet with mission.geo.cell_of and in_grid (at K = 26
        a few dozen numpy calls on 26-element arrays cost more than the arithmetic; docs/security.md,
        "Latency"): every value is the one the array version computed, and the first problem in
        drone order is the one ``_problem`` names (tests/onboard/test_latency_world.py)."""
        s, K = self.s, self.s.n_drones
        problem = None
        try:
            task_xy, remaining = self.tasks(link)
        except LookupError as exc:
            task_xy, remaining, problem = np.zeros((s.n_tasks, 2), np.int64), np.ones(s.n_tasks, np.int64), str(exc)
        if self._vehicles is None or self._vehicles[0] is not link.vehicles:
            self._vehicles = (link.vehicles, [link.vehicles[k + 1] for k in range(K)])
        inf, full, jpu = math.inf, s.battery, self._jpu
        own, all_fresh, p_limit, b_limit = self.drone, not self.peers_may_age, self._p_limit, self._b_limit
        cells, battery, ages = [], [], []
        bad = None if problem is None else ()  # the first problem's row (() when none is looked for)
        for k, v in enumerate(self._vehicles[1]):
            p_age = inf if v.position_at is None else now - v.position_at
            b_age = inf if v.battery_at is None else now - v.battery_at
            if p_age - p_age == 0.0 and b_age - b_age == 0.0:  # both finite (x - x is 0.0 exactly then)
                north, east = v.north, v.east
                try:
                    cell = cell_of(s, north, east)
                except (ValueError, OverflowError):  # NaN, infinity: as _cell does
                    cell = _cell(s, north, east)
                if bad is None and (not in_grid(s, north, east) or (
                        (all_fresh or k == own) and (p_age > p_limit or b_age > b_limit))):
                    bad = (k, True, p_age, b_age, north, east)
            else:
                cell = self._unheard_cell  # placed at (0, 0) north, east, as the array version does
                if bad is None:
                    bad = (k, False, p_age, b_age, 0.0, 0.0)
            cells.append(cell)
            battery.append(full - v.energy_consumed_hj * 100.0 / jpu)
            ages.append(b_age if b_age > p_age else p_age)  # noqa: FURB136 - max(p_age, b_age) without the call
            if k == own:
                own_b_age = b_age
        if bad:
            problem = self._problem(*bad)
        pos = np.array(cells, np.int64).reshape(K, 2)
        last = self._infer_last(cells, task_xy, remaining) if problem is None else self.last_action.tolist()
        k = self.drone
        self._own_battery_age = own_b_age
        ratio, late, extra = self.reserve.bound(now, battery[k], own_b_age)
        plain = None if bad == () else (*self._task_lists, cells, last, battery)
        return WorldState(now, task_xy, remaining, pos, np.array(battery, float), np.array(last, np.int64),
                          np.array(ages, float), problem, ratio, late, extra, plain)

    def _problem(self, k: int, heard: bool, p_age: float, b_age: float, north: float, east: float) -> str:
        """Why drone ``k``'s row (the first with a problem, in drone order) is unfit to decide on."""
        if not heard:
            return f"drone {k}: no telemetry yet"
        if not in_grid(self.s, north, east):
            return f"drone {k}: position outside the grid"
        if p_age > self._p_limit:
            return f"drone {k}: position {p_age:.2f} s old"
        return f"drone {k}: battery {b_age:.2f} s old"

    def _infer_last(self, cells: list, task_xy: np.ndarray, remaining: np.ndarray) -> list:
        if self._prev_cells is None:
            return self.last_action.tolist()  # the first decision: everyone's last action is HOVER, as at reset
        # MOVE_FOR of the clipped cell change, from a table of every change a grid allows: cells
        # (observe's and commit's) are always within [0, N - 1], so x - px + N - 1 is in [0, 2N - 2]
        move, n = self._move_of, self.s.grid_size - 1
        last = [move[x - px + n][y - py + n] for (x, y), (px, py) in zip(cells, self._prev_cells)]
        # most steps no task progressed: nothing to look for (the same test on plain lists first)
        if self._prev_list is not None and self._task_lists is not None and self._tasks[1] is remaining \
                and not any(a < b for a, b in zip(self._task_lists[1], self._prev_list)):
            last[self.drone] = self._own_last
            return last
        fell = remaining < self._prev_remaining
        if fell.any():
            # a drone that stayed on a task cell whose remaining units fell has executed there
            fallen = {tuple(c) for c in task_xy[fell].tolist()}
            last = [int(Action.EXECUTE) if a == Action.HOVER and tuple(c) in fallen else a for a, c in zip(last, cells)]
        last[self.drone] = self._own_last
        return last

    def commit(self, state: WorldState, executed: int) -> None:
        """Remember the state a decision was taken on and what the own drone executed."""
        if state.ok:
            self._prev_cells, self._prev_remaining = [tuple(c) for c in state.pos.tolist()], state.remaining.copy()
            self._prev_list = self._prev_remaining.tolist()
            self.last_action = state.last_action.copy()
        self._own_last = int(executed)
        self.last_action[self.drone] = int(executed)
        k = self.drone
        self.reserve.commit(state.t, state.pos[k], int(executed), float(state.battery[k]), self._own_battery_age)
