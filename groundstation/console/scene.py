"""What the page draws once: the domain, its density as a heat map, and the mission's limits."""

from __future__ import annotations

import numpy as np

from groundstation.config.scenario import Scenario
from groundstation.coverage.domain import Polygon
from groundstation.coverage.engine import evaluate
from groundstation.safety import SafetyConfig

GRID_COLUMNS = 160  # heat map resolution along x (rows follow the aspect ratio)


def colour_map(name: str = "viridis", steps: int = 256) -> list[str]:
    """The colour map of `coverage.png` as CSS colours, low to high."""
    from matplotlib import colormaps

    rgb = (255 * colormaps[name](np.linspace(0.0, 1.0, steps))[:, :3]).round().astype(int)
    return [f"#{r:02x}{g:02x}{b:02x}" for r, g, b in rgb]


def scene(
    scenario: Scenario, scale_m: float, safety: SafetyConfig, kind: str, density_version: int = 0
) -> dict:
    """The scene message: domain and fence (domain units; a polygon's rings, the outer one
    first), metres per unit, the density on a grid scaled to [0, 1] (rows from y_min up; −1
    outside D), d_safe, H_max, the density's version (+1 at each `density FILE`) and the kind
    of source."""
    problem = scenario.problem
    d = problem.domain
    cols = GRID_COLUMNS
    rows = max(2, round(cols * d.height / d.width))
    x = np.linspace(d.x_min, d.x_max, cols)
    y = np.linspace(d.y_min, d.y_max, rows)
    gx, gy = np.meshgrid(x, y)
    values = problem.density.value(gx, gy)
    peak = float(values.max())
    grid = values / peak if peak > 0 else values
    rings = None
    if isinstance(d, Polygon):
        rings = [np.round(r, 6).tolist() for r in d.rings]
        inside = d.contains(np.column_stack([gx.ravel(), gy.ravel()])).reshape(gx.shape)
        grid = np.where(inside, grid, -1.0)
    fence = safety.fence(d)
    h_max = evaluate(problem, scenario.positions[:1]).H_max
    return {
        "type": "scene",
        "kind": kind,
        "domain": [d.x_min, d.x_max, d.y_min, d.y_max],
        "rings": rings,
        "fence": [fence.x_min, fence.x_max, fence.y_min, fence.y_max],
        "density_version": density_version,
        "scale_m": scale_m,
        "d_safe": safety.d_safe,
        "H_max": h_max,
        "grid": {"rows": rows, "cols": cols, "values": np.round(grid, 3).ravel().tolist()},
        "colours": colour_map(),
    }
