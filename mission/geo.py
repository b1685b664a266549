"""Where a grid cell is in the world: local NED metres and WGS-84 coordinates.

The local frame is the vehicles' own: its origin is home, the centre of the base cell
(N-1, N-1); grid +x points east and grid +y points south ("down" on the map, as in the
action table), so cell (x, y) sits at north = (N-1-y) * cell, east = (x-(N-1)) * cell.
The flight altitude is ``altitude_m`` above home (NED down = -altitude).
Geographic coordinates put cell (0, 0) at (origin_lat_deg, origin_lon_deg) with a local
flat-earth approximation, ample for grids of a few hundred metres.
"""
from __future__ import annotations

import math

import numpy as np

from .scenario import Scenario

EARTH_RADIUS_M = 6378137.0


def cell_to_ned(s: Scenario, x, y) -> tuple[np.ndarray, np.ndarray]:
    """Centre of cell (x, y) as (north, east) metres from home."""
    n = s.grid_size - 1
    return (n - np.asarray(y, dtype=float)) * s.cell_size_m, (np.asarray(x, dtype=float) - n) * s.cell_size_m


def ned_to_cell(s: Scenario, north, east) -> tuple[np.ndarray, np.ndarray]:
    """The cell whose centre is nearest to (north, east), clipped to the grid."""
    n = s.grid_size - 1
    x = np.clip(np.rint(np.asarray(east, dtype=float) / s.cell_size_m + n), 0, n).astype(np.int64)
    y = np.clip(np.rint(n - np.asarray(north, dtype=float) / s.cell_size_m), 0, n).astype(np.int64)
    return x, y


def cell_of(s: Scenario, north: float, east: float) -> tuple[int, int]:
    """``ned_to_cell`` for one position, in plain floats: the simulator and the peer checks ask
    this for every frame, where numpy's per-call overhead is most of the cost. Same rounding
    (half to even, as ``np.rint``), same clipping."""
    n = s.grid_size - 1
    x = round(east / s.cell_size_m + n)
    y = round(n - north / s.cell_size_m)
    return (0 if x < 0 else min(x, n)), (0 if y < 0 else min(y, n))


def in_grid(s: Scenario, north: float, east: float) -> bool:
    """``ned_in_grid`` for one position (default slack), in plain floats."""
    slack = s.cell_size_m / 2
    edge = (s.grid_size - 1) * s.cell_size_m
    return -edge - slack <= east <= slack and -slack <= north <= edge + slack


def ned_in_grid(s: Scenario, north, east, slack_m: float | None = None) -> np.ndarray:
    """True where (north, east) lies within the grid's fence (half a cell beyond the edge centres)."""
    slack = s.cell_size_m / 2 if slack_m is None else slack_m
    n = s.grid_size - 1
    e = np.asarray(east, dtype=float)
    no = np.asarray(north, dtype=float)
    return (e >= -n * s.cell_size_m - slack) & (e <= slack) & (no >= -slack) & (no <= n * s.cell_size_m + slack)


def home_latlon(s: Scenario) -> tuple[float, float]:
    """WGS-84 position of home (the base cell's centre)."""
    return ned_to_latlon(s, 0.0, 0.0)


def ned_to_latlon(s: Scenario, north, east):
    """Local (north, east) metres from home to (lat, lon) degrees."""
    n0, e0 = cell_to_ned(s, 0, 0)  # cell (0, 0) is the geographic origin
    lat0 = math.radians(s.origin_lat_deg)
    dn, de = np.asarray(north, float) - n0, np.asarray(east, float) - e0
    lat = s.origin_lat_deg + np.degrees(dn / EARTH_RADIUS_M)
    lon = s.origin_lon_deg + np.degrees(de / (EARTH_RADIUS_M * math.cos(lat0)))
    return lat, lon


def latlon_to_ned(s: Scenario, lat, lon):
    n0, e0 = cell_to_ned(s, 0, 0)
    lat0 = math.radians(s.origin_lat_deg)
    dn = np.radians(np.asarray(lat, float) - s.origin_lat_deg) * EARTH_RADIUS_M
    de = np.radians(np.asarray(lon, float) - s.origin_lon_deg) * EARTH_RADIUS_M * math.cos(lat0)
    return dn + n0, de + e0
