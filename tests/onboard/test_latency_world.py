"""The world model reads the fleet in plain floats (onboard/world.py): on random fleets --
unheard and stale vehicles, positions on half-cell ties, outside the fence, not finite, tasks
progressing -- every state must equal, field by field and bit by bit, the one the array code it
replaced computes (kept here as the reference)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from mission import Action, presets, sample_missions
from mission.geo import cell_to_ned, ned_in_grid, ned_to_cell
from mission.grid import MOVE_FOR
from onboard.fleetlink import MissionBoard
from onboard.link import VehicleTelemetry
from onboard.world import AGE_TOLERANCE_S, WorldModel, WorldState


class ArrayWorld(WorldModel):
    """The array version of observe (as it was before the plain-float one), for comparison."""

    def observe(self, link, now):
        s, K = self.s, self.s.n_drones
        problem = None
        try:
            task_xy, remaining = self.tasks(link)
        except LookupError as exc:
            task_xy, remaining, problem = np.zeros((s.n_tasks, 2), np.int64), np.ones(s.n_tasks, np.int64), str(exc)
        vs = [link.vehicles[k + 1] for k in range(K)]
        inf = math.inf
        p_age = np.array([inf if v.position_at is None else now - v.position_at for v in vs])
        b_age = np.array([inf if v.battery_at is None else now - v.battery_at for v in vs])
        north, east = np.array([v.north for v in vs]), np.array([v.east for v in vs])
        heard = np.isfinite(p_age) & np.isfinite(b_age)
        north, east = np.where(heard, north, 0.0), np.where(heard, east, 0.0)
        ages = np.maximum(p_age, b_age)
        with np.errstate(invalid="ignore"):
            x, y = ned_to_cell(s, north, east)
        pos = np.stack([x, y], axis=-1).astype(np.int64)
        battery = s.battery - np.array([v.energy_consumed_hj for v in vs], float) * 100.0 / s.joules_per_unit
        if problem is None:
            problem = self._array_problem(heard, p_age, b_age, ned_in_grid(s, north, east))
        last = self._array_last(pos, task_xy, remaining) if problem is None else self.last_action.copy()
        self._own_battery_age = float(b_age[self.drone])
        ratio, late, extra = self.reserve.bound(now, float(battery[self.drone]), float(b_age[self.drone]))
        return WorldState(now, task_xy, remaining, pos, battery, last, ages, problem, ratio, late, extra)

    def _array_problem(self, heard, p_age, b_age, inside):
        for k in range(self.s.n_drones):
            if not heard[k]:
                return f"drone {k}: no telemetry yet"
            if not inside[k]:
                return f"drone {k}: position outside the grid"
            if self.peers_may_age and k != self.drone:
                continue
            if p_age[k] > self.stale_position_s + AGE_TOLERANCE_S:
                return f"drone {k}: position {p_age[k]:.2f} s old"
            if b_age[k] > self.stale_battery_s + AGE_TOLERANCE_S:
                return f"drone {k}: battery {b_age[k]:.2f} s old"
        return None

    def _array_last(self, pos, task_xy, remaining):
        if self._prev_cells is None:
            return self.last_action.copy()
        d = np.clip(pos - np.array(self._prev_cells), -1, 1)
        last = MOVE_FOR[d[:, 0] + 1, d[:, 1] + 1].copy()
        fell = remaining < self._prev_remaining
        if fell.any():
            on_fallen = ((pos[:, None, :] == task_xy[None, :, :]).all(axis=-1) & fell).any(axis=1)
            last[(last == Action.HOVER) & on_fallen] = int(Action.EXECUTE)
        last[self.drone] = self._own_last
        return last


class FakeLink:
    def __init__(self, s, board):
        self.vehicles = {k + 1: VehicleTelemetry(k + 1) for k in range(s.n_drones)}
        self.tasks = board


def _move(s, link, rng, now):
    c, n = s.cell_size_m, s.grid_size - 1
    odd = 0.4 / s.n_drones  # per vehicle: so that about a third of the states have a problem
    for v in link.vehicles.values():
        if rng.random() < odd / 4:
            continue  # not heard this step (stays stale, or never heard)
        x, y = rng.integers(0, s.grid_size, size=2)
        north, east = (float(a) for a in cell_to_ned(s, x, y))
        r = rng.random()
        if r < 0.3:  # a tie: exactly half a cell off the centre (rounded half to even)
            north += c / 2 * rng.choice([-1, 1])
        elif r < 0.3 + odd / 4:  # beyond the fence
            east += (n + 2) * c * rng.choice([-1, 1])
        elif r < 0.3 + odd / 2:
            north = float(rng.choice([math.nan, math.inf]))
        else:
            north += rng.normal() * c / 4
        v.north, v.east, v.down = north, east, -10.0
        v.position_at = now - (30.0 if rng.random() < odd / 4 else float(rng.choice([0.0, 0.1, 2.0])))
        v.energy_consumed_hj = int(rng.integers(0, 2000))
        v.battery_at = now - (60.0 if rng.random() < odd / 4 else float(rng.choice([0.0, 0.3, 4.0])))


@pytest.mark.parametrize("name", ["paper-fixed", "density-10", "grid-8"])
@pytest.mark.parametrize("peers_may_age", [False, True])
def test_plain_float_world_is_the_array_world(name, peers_may_age):
    s = presets.get(name)
    rng = np.random.default_rng(11)
    m = sample_missions(s, 1, 3)
    board = MissionBoard(s, m.task_xy[0], m.lengths[0])
    link = FakeLink(s, board)
    new, ref = (cls(s, 0, 2.0, 4.0, peers_may_age=peers_may_age) for cls in (WorldModel, ArrayWorld))
    problems = 0
    for step in range(150):
        now = 10.0 + step * s.step_seconds
        _move(s, link, rng, now)
        if rng.random() < 0.3:  # a task progresses
            board.credit(int(rng.integers(0, s.n_drones)), int(rng.integers(0, s.n_tasks)), int(rng.integers(1, 4)))
        with np.errstate(invalid="ignore"):
            a, b = new.observe(link, now), ref.observe(link, now)
        for f in ("t", "problem", "drain_ratio", "late", "extra_steps"):
            assert getattr(a, f) == getattr(b, f), (step, f)
        for f in ("task_xy", "remaining", "pos", "battery", "last_action", "ages"):
            x, y = getattr(a, f), getattr(b, f)
            assert x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y, equal_nan=True), (step, f)
        problems += a.problem is not None
        executed = int(rng.integers(0, 10))
        outcome = []
        for world, state in ((new, a), (ref, b)):
            try:  # a position no check lets through (NaN) fails the reserve's step model alike
                world.commit(state, executed)
                outcome.append(None)
            except IndexError:
                outcome.append("IndexError")
        assert outcome[0] == outcome[1]
    assert 0 < problems < 150  # both kinds of state were compared
