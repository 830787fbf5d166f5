"""Home positions of a swarm: a grid or a line of ``spacing`` metres, centred on the origin."""

from __future__ import annotations

import math

import numpy as np
import pymap3d


def home_offsets_enu(count: int, spacing_m: float, layout: str) -> np.ndarray:
    """(count, 2) east/north offsets (m) of the homes from the swarm origin.

    >>> home_offsets_enu(3, 5.0, "line").tolist()
    [[-5.0, 0.0], [0.0, 0.0], [5.0, 0.0]]
    >>> home_offsets_enu(4, 2.0, "grid").tolist()
    [[-1.0, -1.0], [1.0, -1.0], [-1.0, 1.0], [1.0, 1.0]]
    """
    k = np.arange(count)
    if layout == "line":
        cols, rows = max(count, 1), 1
    else:
        cols = math.ceil(math.sqrt(count))
        rows = math.ceil(count / cols)
    col, row = k % cols, k // cols
    east = (col - (cols - 1) / 2) * spacing_m
    north = (row - (rows - 1) / 2) * spacing_m
    return np.column_stack([east, north]).astype(float)


def home_positions(
    origin: tuple[float, float, float], count: int, spacing_m: float, layout: str
) -> np.ndarray:
    """(count, 3) geodetic homes (lat deg, lon deg, alt m) on the ground plane of the origin."""
    offsets = home_offsets_enu(count, spacing_m, layout)
    lat, lon, alt = pymap3d.enu2geodetic(offsets[:, 0], offsets[:, 1], 0.0, *origin)
    return np.column_stack([lat, lon, alt])
