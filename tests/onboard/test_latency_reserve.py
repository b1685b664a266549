"""The adaptive reserve reads each committed action's model energy and flight share from a
per-scenario table (onboard/reserve.py, ``step_profile``): the same numbers, to the last bit, as
computing them for the one drone with the mission's energy and grid rules."""
from __future__ import annotations

import math

import numpy as np
import pytest

from mission import presets
from mission.energy import airborne_step_energy
from mission.grid import DISPLACEMENT, IS_MOVE
from mission.safety import clip_to_grid
from onboard.reserve import step_profile


def _one(s, pos, executed):
    """The per-commit computation the table replaces, for one drone."""
    pos = np.asarray(pos, np.int64)
    a = clip_to_grid(s, pos, np.int64(executed))
    nxt = np.clip(pos + DISPLACEMENT[a], 0, s.grid_size - 1)
    energy = float(airborne_step_energy(s, pos, nxt, a))
    steps = int(np.abs(nxt - pos).sum())
    return energy, ({2: 1.0, 1: math.sqrt(0.5)}.get(steps, 0.0) if bool(IS_MOVE[a]) else 0.0)


@pytest.mark.parametrize("name", ["paper-fixed", "grid-8", "density-10", "tiny"])
def test_profile_table_is_the_one_drone_computation(name):
    s = presets.get(name)
    n = s.grid_size
    for x in range(n):
        for y in range(n):
            for a in range(10):
                got = step_profile(s, np.array([x, y]), a)
                assert got == _one(s, [x, y], a), (name, x, y, a)
                assert all(type(v) is float for v in got)


@pytest.mark.parametrize("name", ["paper-fixed", "grid-8"])
def test_bound_in_plain_floats_is_the_array_bound(name):
    """ReserveEstimator.bound computes ratio_bound and late_share on plain floats: the same numbers."""
    from onboard.reserve import PRIOR_LATE_N, PRIOR_LATE_STEPS, ReserveEstimator, late_share, ratio_bound

    s = presets.get(name)
    rng = np.random.default_rng(2)
    est = ReserveEstimator(s)
    t, used = 0.0, 0.0
    for i in range(300):
        t += s.step_seconds * float(rng.choice([1.0, 1.0, 1.3, 2.2]))
        used += float(rng.uniform(0, 2.5 * s.p_forward)) if i % 7 else 0.0
        age = float(rng.choice([0.0, 0.2, 1.1]))
        battery = s.battery - used + (float(rng.normal()) if i % 5 else 0.0)
        ratio, late, extra = est.bound(t, battery, age)
        if est.t0 is not None:
            q = est.predicted_by(t - age, t)
            assert ratio == float(ratio_bound(s, (s.battery - battery) - est.used0, q)), i
            rate = (est.overrun + PRIOR_LATE_STEPS) / (est.steps + PRIOR_LATE_N)
            assert late == float(late_share(s, rate)), i
        est.commit(t, rng.integers(0, s.grid_size, size=2), int(rng.integers(0, 10)), battery, age)


def _predicted_afresh(est, t_b, now):
    """Q as computed before the finished actions' energies were kept: every action's _drawn anew."""
    q = est.settled
    ends = [a[0] for a in est.recent[1:]] + [now]
    for (start, energy, fly), nxt in zip(est.recent, ends):
        q += est._drawn(start, energy, fly, nxt, t_b)
    return q


@pytest.mark.parametrize("name", ["paper-fixed", "grid-8"])
def test_predicted_energy_of_finished_actions_is_kept_exactly(name):
    """predicted_by reuses the energy of actions that ended before the reading: the same float as
    working every action out again, for fresh readings, old ones (older than several decisions)
    and late or early decisions, and the window's settled sum alike."""
    from onboard.reserve import WINDOW, ReserveEstimator

    s = presets.get(name)
    rng = np.random.default_rng(5)
    est = ReserveEstimator(s)
    t = 0.0
    for i in range(200):
        t += s.step_seconds * float(rng.choice([0.4, 1.0, 1.0, 1.7, 3.0]))
        for age in (0.0, 0.1, s.step_seconds * 0.99, s.step_seconds * 2.5, s.step_seconds * (WINDOW + 1)):
            assert est.predicted_by(t - age, t) == _predicted_afresh(est, t - age, t), (i, age)
        pos, a, battery = rng.integers(0, s.grid_size, size=2), int(rng.integers(0, 10)), s.battery - i * 0.1
        before, settled = list(est.recent), est.settled
        est.commit(t, pos, a, battery, 0.1)
        if len(before) == WINDOW:  # the oldest left the window: its energy, as the commit once computed it
            assert est.settled == settled + est._drawn(*before[0], before[1][0], math.inf), i
    assert est.settled > 0 and len(est.recent) == WINDOW
