"""mission.encoder.encode's one-multiply path for one onboard state (integer cells, float64
batteries) must give the segment-by-segment float32 values exactly, batteries clipped alike
(beyond +-B, NaN), on every preset that uses it."""
from __future__ import annotations

import numpy as np
import pytest

from mission import presets
from mission.encoder import encode
from mission.grid import N_ACTIONS


def _segments(s, task_xy, drone_xy, last_action, remaining, battery):
    inv_span = 1.0 / (s.grid_size - 1)
    parts = (np.ravel(task_xy) * inv_span, np.ravel(drone_xy) * inv_span,
             np.asarray(last_action) * (1.0 / (N_ACTIONS - 1)), np.asarray(remaining) * (1.0 / s.max_task_length),
             np.clip(np.asarray(battery) * (1.0 / s.battery), -1.0, 1.0))
    return np.concatenate(parts).astype(np.float32)


@pytest.mark.parametrize("name", ["paper-fixed", "density-10", "grid-8", "tiny", "paper-random"])
def test_one_multiply_encoding_is_the_segment_encoding(name):
    s = presets.get(name)
    if s.reach_features or s.action_encoding != "scaled":
        pytest.skip("the one-multiply path is for scaled actions without reach")
    rng = np.random.default_rng(4)
    for _ in range(500):
        task_xy = rng.integers(0, s.grid_size, size=(s.n_tasks, 2))
        drone_xy = rng.integers(0, s.grid_size, size=(s.n_drones, 2))
        last = rng.integers(0, 10, size=s.n_drones)
        remaining = rng.integers(0, s.max_task_length + 1, size=s.n_tasks)
        battery = rng.uniform(-1.5, 1.5, size=s.n_drones) * s.battery
        battery[rng.random(s.n_drones) < 0.05] = np.nan
        got, want = encode(s, task_xy, drone_xy, last, remaining, battery), _segments(s, task_xy, drone_xy, last,
                                                                                    remaining, battery)
        assert got.dtype == np.float32 and np.array_equal(got.view(np.int32), want.view(np.int32))
