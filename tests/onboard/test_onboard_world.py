"""The world model: telemetry over a real UDP socket -> the grid state the policy sees."""
from __future__ import annotations


import numpy as np
import pytest

from mission import Action, presets
from mission.geo import cell_to_ned
from onboard.clock import SimClock
from onboard.link import Link
from onboard.world import BundleMismatch, WorldModel
from support.radio import FakeRadio, pump

S = presets.get("paper-fixed")




@pytest.fixture
def setup():
    link = Link(0, 4, "udpin:127.0.0.1:0", clock=SimClock(1.0))
    radio = FakeRadio(link.address, 4)
    yield link, radio, WorldModel(S, 0, stale_position_s=0.75, stale_battery_s=3.0)
    radio.close()
    link.close()


def place(radio, t, cells, hj=(0, 0, 0, 0), jitter=0.0):
    for k, (x, y) in enumerate(cells):
        n, e = cell_to_ned(S, x, y)
        radio.vehicle(k + 1, t, float(n) + jitter, float(e) - jitter, 10.0, hj=hj[k])


def test_cells_batteries_and_tasks_from_telemetry(setup):
    link, radio, world = setup
    place(radio, 5.0, [(4, 4), (1, 1), (0, 3), (3, 0)], hj=(0, 10, 100, 1000), jitter=4.0)  # 4 m off centre
    radio.tasks(1, 5.0, [6, 8, 16, 18], [5, 4, 0, 2])
    pump(link)
    st = world.observe(link, link.clock.now())
    assert st.ok, st.problem
    assert st.pos.tolist() == [[4, 4], [1, 1], [0, 3], [3, 0]]
    assert st.task_xy.tolist() == [[1, 1], [1, 3], [3, 1], [3, 3]] and st.remaining.tolist() == [5, 4, 0, 2]
    np.testing.assert_allclose(st.battery, S.battery - np.array([0, 10, 100, 1000]) * 100 / S.joules_per_unit)
    assert st.last_action.tolist() == [int(Action.HOVER)] * 4  # as at reset


def test_last_actions_are_inferred_from_moves_and_progress(setup):
    link, radio, world = setup
    radio.tasks(1, 1.0, [6, 8, 16, 18], [5, 5, 5, 5])
    place(radio, 1.0, [(4, 4), (1, 1), (2, 2), (3, 3)])
    pump(link)
    first = world.observe(link, link.clock.now())
    world.commit(first, int(Action.UP_LEFT))
    radio.tasks(1, 3.0, [6, 8, 16, 18], [4, 5, 5, 5])  # drone 1 executed task 0 at (1, 1)
    place(radio, 3.0, [(3, 3), (1, 1), (2, 2), (3, 2)])
    pump(link)
    st = world.observe(link, link.clock.now())
    assert st.last_action.tolist() == [int(Action.UP_LEFT), int(Action.EXECUTE), int(Action.HOVER), int(Action.UP)]


def test_stale_or_missing_telemetry_is_a_problem(setup):
    link, radio, world = setup
    radio.tasks(1, 1.0, [6, 8, 16, 18], [5, 5, 5, 5])
    place(radio, 1.0, [(4, 4)] * 3 + [(3, 3)])
    pump(link)
    now = link.clock.now()
    assert world.observe(link, now).ok
    assert "position" in world.observe(link, now + 1.0).problem
    radio.send(1, radio.mavs[1].local_position_ned_encode(2000, 500.0, 0.0, -10.0, 0, 0, 0))  # far outside the grid
    pump(link)
    assert "outside the grid" in world.observe(link, link.clock.now()).problem


def test_a_mission_that_does_not_fit_is_a_bundle_mismatch(setup):
    link, radio, world = setup
    radio.tasks(1, 1.0, [6, 8, 16], [5, 5, 5])
    pump(link)
    with pytest.raises(BundleMismatch, match="3 tasks"):
        world.tasks(link)
    radio.tasks(1, 2.0, [6, 8, 16, 24], [5, 5, 5, 5])  # 24 is the base cell of a 5x5 grid
    pump(link)
    with pytest.raises(BundleMismatch, match="do not fit"):
        world.tasks(link)
