"""The one-position geometry (mission.geo.cell_of / in_grid) the simulator and the peer checks
use per frame must say exactly what the array versions say, at the cell edges above all."""
from __future__ import annotations

import numpy as np
import pytest

from mission import presets
from mission.geo import cell_of, in_grid, ned_in_grid, ned_to_cell


@pytest.mark.parametrize("preset", ["tiny", "paper-fixed", "grid-8"])
def test_one_position_cell_and_fence_equal_the_array_versions(preset):
    s = presets.get(preset)
    rng = np.random.default_rng(0)
    span = 2 * s.grid_size * s.cell_size_m
    # random points, and points exactly on half-cell boundaries (where rounding ties happen)
    # and on the fence, inside the grid and far beyond it
    points = list(rng.uniform(-span, span, size=(3000, 2)))
    half = np.arange(-4 * s.grid_size, 4 * s.grid_size + 1) * s.cell_size_m / 2
    points += [(n, e) for n in half for e in half[::3]]
    for north, east in points:
        north, east = float(north), float(east)
        x, y = ned_to_cell(s, north, east)
        assert cell_of(s, north, east) == (int(x), int(y)), (north, east)
        assert in_grid(s, north, east) == bool(ned_in_grid(s, north, east)), (north, east)
