"""Energy: the Stolaroff watts, the calibration, and the energy of every action."""
import math

import pytest

from mission import Action, presets
from mission.energy import Airframe, forward_power_w, hover_power_w, induced_velocity, joules_per_unit, step_seconds
from support.missions import env_with, step1

S = presets.get("paper-fixed")
STRAIGHT = 2.5 * math.sqrt(2) / 2 + 4 * (1 - math.sqrt(2) / 2)  # 2.9393...


def test_hover_power_matches_hand_computation():
    mg = 2.07 * 9.81
    expected = mg**1.5 / (0.7 * math.sqrt(math.pi / 2 * 4 * 0.254**2 * 1.2193))
    assert hover_power_w(Airframe()) == pytest.approx(expected, rel=1e-12)
    assert hover_power_w(Airframe()) == pytest.approx(185.94, abs=0.01)


def test_forward_power_solves_the_induced_velocity_equation():
    a = Airframe()
    v_s = induced_velocity(a, 10.0)
    thrust = 2.07 * 9.81 * (1 + math.tan(0.0139))
    rhs = 2 * thrust / (math.pi * 4 * 0.254**2 * 1.2193 * math.sqrt((10 * math.cos(0.0139)) ** 2 + (10 * math.sin(0.0139) + v_s) ** 2))
    assert v_s == pytest.approx(rhs, rel=1e-10)
    p_f = forward_power_w(a, 10.0)
    assert p_f == pytest.approx(117.83, abs=0.05)
    assert p_f / hover_power_w(a) == pytest.approx(0.63, abs=0.01)  # the paper scaled it to 2.5 / 4


def test_calibration_units_to_joules():
    assert step_seconds(20, 10) == pytest.approx(2 * math.sqrt(2))
    j = joules_per_unit(Airframe(), 4.0, 20, 10)
    assert j == pytest.approx(185.94 * 2 * math.sqrt(2) / 4, rel=1e-4)
    assert S.battery_wh == pytest.approx(1800 * j / 3600)
    assert 60 < S.battery_wh < 70  # a real 4S ~4500 mAh pack
    assert S.unit_watts * 4 == pytest.approx(hover_power_w(Airframe()))


@pytest.mark.parametrize(
    "pos, action, expected",
    [
        ((2, 2), Action.UP, STRAIGHT),
        ((2, 2), Action.RIGHT, STRAIGHT),
        ((2, 2), Action.UP_LEFT, 2.5),
        ((2, 2), Action.DOWN_RIGHT, 2.5),
        ((2, 2), Action.HOVER, 4.0),
        ((4, 4), Action.HOVER, 0.0),          # parked at the base
        ((2, 2), Action.EXECUTE, 7.0),         # on no task: costs all the same
        ((0, 2), Action.UP_LEFT, STRAIGHT),    # clipped in x: flies one axis
        ((0, 0), Action.UP_LEFT, 4.0),         # fully clipped: a hover
        ((4, 4), Action.DOWN_RIGHT, 0.0),      # fully clipped at the base: parked
        ((0, 0), Action.LEFT, 4.0),
    ],
)
def test_energy_of_every_action(pos, action, expected):
    s = S.replace(n_drones=1, n_tasks=1, task_cells=None)
    env = env_with(s, [(1, 1)], [5], positions=[pos])
    step1(env, [int(action)])
    assert env.battery[0, 0] == pytest.approx(1800 - expected)


def test_execute_on_a_task_costs_execute_plus_hover_and_makes_progress():
    s = S.replace(n_drones=1, n_tasks=1, task_cells=None)
    env = env_with(s, [(1, 1)], [5], positions=[(1, 1)])
    step1(env, [int(Action.EXECUTE)])
    assert env.battery[0, 0] == pytest.approx(1800 - 7.0)
    assert env.remaining[0, 0] == 4


def test_authors_full_move_energy_at_the_edge():
    s = S.replace(n_drones=1, n_tasks=1, task_cells=None, clip_energy="full")
    env = env_with(s, [(1, 1)], [5], positions=[(0, 0)])
    step1(env, [int(Action.UP_LEFT)])
    assert env.battery[0, 0] == pytest.approx(1800 - 2.5)
    assert tuple(env.pos[0, 0]) == (0, 0)


def test_execute_needs_energy_above_execute_plus_hover():
    s = S.replace(n_drones=1, n_tasks=1, task_cells=None)
    env = env_with(s, [(1, 1)], [5], positions=[(1, 1)], battery=[7.0])
    step1(env, [int(Action.EXECUTE)])
    assert env.remaining[0, 0] == 5  # 7 is not above P_E + P_H
    env = env_with(s, [(1, 1)], [5], positions=[(1, 1)], battery=[7.5])
    step1(env, [int(Action.EXECUTE)])
    assert env.remaining[0, 0] == 4
