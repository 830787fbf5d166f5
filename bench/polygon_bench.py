"""Polygon domains: one evaluation of the engine, and one safety-filter tick with the fence's wall
rows, on a non-convex 50-vertex area with 3 keep-out zones.

    python -m bench.polygon_bench            # N = 100 (the target: ≤ 15 ms per evaluation)
    python -m bench.polygon_bench --counts 25 100 400 --repeat 50

The area is a star of 50 vertices alternating between radius 10 and 7 (25 reflex corners), the
keep-out zones three hexagons of radius 0.8; robots are spread uniformly inside the area, out of
the zones, at altitudes 1–2 (radius 0.7–1.4 with θ = 35°), on the paper's two-mode density
stretched over the area and on a region (POA) density of three polygons. The rectangle of the
same bounding box is timed alongside, as the reference for what the polygon costs. Median of
`--repeat` evaluations after one warm-up, on one core.
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace

import numpy as np

from groundstation.coverage.density import GaussianMixture, Regions
from groundstation.coverage.domain import Rect
from groundstation.coverage.engine import CoverageProblem, evaluate
from groundstation.coverage.polygons import polygon_domain
from groundstation.coverage.sensing import inverse_square
from groundstation.safety import SafetyConfig, SafetyFilter

os.environ.setdefault("OMP_NUM_THREADS", "1")
TAN = float(np.tan(np.radians(35.0)))


def area():
    angles = np.linspace(0.0, 2.0 * np.pi, 50, endpoint=False)
    radii = 10.0 * (1.0 - 0.3 * (np.arange(50) % 2))
    outer = np.column_stack([radii * np.cos(angles), radii * np.sin(angles)])
    six = np.linspace(0.0, 2.0 * np.pi, 6, endpoint=False)
    hexagon = 0.8 * np.column_stack([np.cos(six), np.sin(six)])
    holes = [hexagon + c for c in ((-3.0, 0.0), (3.0, 1.0), (0.0, -4.0))]
    return polygon_domain(outer, holes)


def densities(domain):
    gauss = GaussianMixture(domain, np.array([[3.0, 0.0], [-3.0, 0.0]]),
                            np.array([4.0 * np.eye(2)] * 2), np.array([0.5, 0.5]))  # fmt: skip
    regions = Regions(domain, (
        polygon_domain([[-6, -3], [0, -5], [2, 0], [-4, 2]]),
        polygon_domain([[1, 1], [6, -1], [7, 4], [2, 5]]),
        polygon_domain([[-5, 3], [0, 4], [-1, 7], [-6, 6]]),
    ), np.array([0.5, 0.3, 0.2]), background=0.05)  # fmt: skip
    return {"gaussian": gauss, "regions": regions}


def robots(domain, n: int, rng: np.random.Generator) -> np.ndarray:
    pts: list[np.ndarray] = []
    while len(pts) < n:
        q = rng.uniform(-9.5, 9.5, 2)
        if domain.contains(q[None])[0]:
            pts.append(q)
    return np.column_stack([pts, rng.uniform(1.0, 2.0, n)])


def median_ms(fn, repeat: int) -> float:
    fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def row(domain, rect: Rect, density, x: np.ndarray, repeat: int) -> str:
    """The four timings of one line of the table."""
    poly = CoverageProblem(domain, density, inverse_square(), TAN)
    flat = CoverageProblem(rect, replace(density, domain=rect), inverse_square(), TAN)
    cfg = SafetyConfig(d_safe=0.3, fence_margin=0.2, z_max=3.0)
    u = evaluate(poly, x).u_nominal
    r = poly.radius(x[:, 2])
    walls = SafetyFilter(cfg, domain, period_s=0.1)
    box_only = SafetyFilter(cfg, rect, period_s=0.1)
    times = (
        median_ms(lambda: evaluate(poly, x), repeat),
        median_ms(lambda: evaluate(flat, x), repeat),
        median_ms(lambda: walls.filter(x, u, r), repeat),
        median_ms(lambda: box_only.filter(x, u, r), repeat),
    )
    return "".join(f"{t:{w}.2f}" for t, w in zip(times, (11, 14, 19, 23), strict=True))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--counts", type=int, nargs="+", default=[100])
    parser.add_argument("--repeat", type=int, default=30)
    args = parser.parse_args(argv)
    domain = area()
    box = domain.bbox
    rect = Rect(box.x_min, box.x_max, box.y_min, box.y_max)
    rng = np.random.default_rng(1)
    print(f"area: {len(domain.outer)} vertices, {len(domain.holes)} keep-out zones, "
          f"{len(domain.segments()[0])} edges")  # fmt: skip
    print("density   N    polygon ms  rectangle ms  filter ms (walls)  filter ms (rectangle)")
    for n in args.counts:
        x = robots(domain, n, rng)
        for name, density in densities(domain).items():
            print(f"{name:9s} {n:4d} " + row(domain, rect, density, x, args.repeat))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
