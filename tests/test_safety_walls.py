"""The fence of polygon domains in closed loop: x ← x + dt·u_safe with the coverage controller,
every robot ≥ fence_margin from every edge (outer ring and keep-out zones) at every sample."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from polygon_reference import edge_distance

from groundstation.coverage.density import GaussianMixture, Regions
from groundstation.coverage.domain import Polygon
from groundstation.coverage.engine import CoverageProblem, evaluate
from groundstation.coverage.polygons import ShapeError, polygon_domain
from groundstation.coverage.sensing import inverse_square
from groundstation.safety import SafetyConfig, SafetyFilter
from groundstation.safety.barriers import ClassK
from groundstation.safety.walls import wall_terms

TAN = float(np.tan(np.radians(35.0)))
DT = 0.05
CFG = SafetyConfig(fence_margin=0.05, d_safe=0.1, z_min=0.2, z_max=2.0, max_speed=1.0)


def fly(domain: Polygon, density, start: np.ndarray, seconds: float, mode: str = "decentralized"):
    """Closed loop; returns the positions at every sample (T, N, 3)."""
    cfg = SafetyConfig(**{**CFG.__dict__, "mode": mode})
    problem = CoverageProblem(domain, density, inverse_square(), TAN)
    flt = SafetyFilter(cfg, domain, period_s=DT)
    x = start.copy()
    track = [x.copy()]
    for _ in range(int(seconds / DT)):
        state = evaluate(problem, x)
        x = x + DT * flt.filter(x, state.u_nominal, problem.radius(x[:, 2])).u_safe
        track.append(x.copy())
    return np.array(track)


def assert_inside_fence(domain: Polygon, track: np.ndarray) -> float:
    xy = track[..., :2].reshape(-1, 2)
    assert np.all(domain.contains(xy))
    closest = float(edge_distance(domain, xy).min())
    assert closest >= CFG.fence_margin - 1e-9, closest
    return closest


def in_fence(domain: Polygon, xy: np.ndarray) -> np.ndarray:
    return domain.contains(xy) & (edge_distance(domain, xy) > CFG.fence_margin * 1.01)


def test_a_narrow_passage_keeps_both_walls_away() -> None:
    """Two rooms joined by a corridor 0.11 wide (the fence leaves 0.01 of it); the density is in
    the far room, the robots start in the near one, one of them off-centre at its mouth. Both
    robots the density reaches go through; the third sees nothing and stays."""
    rooms = polygon_domain([[0, 0], [1, 0], [1, 0.445], [1.6, 0.445], [1.6, 0], [2.6, 0], [2.6, 1],
                            [1.6, 1], [1.6, 0.555], [1, 0.555], [1, 1], [0, 1]])  # fmt: skip
    density = GaussianMixture(rooms, np.array([[2.1, 0.5]]), np.array([0.05 * np.eye(2)]),
                              np.array([1.0]))  # fmt: skip
    start = np.array([[0.93, 0.47, 0.3], [0.5, 0.6, 0.4], [0.3, 0.2, 0.3]])
    track = fly(rooms, density, start, 15.0)
    closest = assert_inside_fence(rooms, track)
    assert closest < 0.06  # the fence was reached: the rows acted
    assert np.all(track[-1, :2, 0] > 1.6)


def test_a_robot_beside_a_reflex_corner_slides_round_it() -> None:
    """An L-shaped field; robot 0 starts just off the reflex vertex (2, 1), pulled across it."""
    field = polygon_domain([[0, 0], [3, 0], [3, 1], [2, 1], [2, 2], [0, 2]])
    density = GaussianMixture(field, np.array([[2.6, 0.5], [1.0, 1.7]]),
                              np.array([0.05 * np.eye(2)] * 2), np.array([1.0, 1.0]))  # fmt: skip
    start = np.array([[2.0 - 0.06, 1.0 + 0.01, 0.3], [0.5, 0.5, 0.3]])
    track = fly(field, density, start, 15.0)
    assert_inside_fence(field, track)
    state = evaluate(CoverageProblem(field, density, inverse_square(), TAN), track[-1])
    assert state.H > evaluate(CoverageProblem(field, density, inverse_square(), TAN), start).H


@pytest.mark.parametrize("mode", ["decentralized", "centralized", "off"])
def test_the_controller_pushing_towards_a_holes_density_stays_out_of_it(mode: str) -> None:
    """The density peaks inside a keep-out zone; the robots press on it from every side, in
    every mode (the fence stays on with the collision rows off)."""
    lake = [[1.0, 0.8], [2.0, 0.8], [2.0, 1.2], [1.5, 1.5], [1.0, 1.2]]
    field = polygon_domain([[0, 0], [3, 0], [3, 2], [0, 2]], [lake])
    density = GaussianMixture(field, np.array([[1.5, 1.05]]), np.array([0.1 * np.eye(2)]),
                              np.array([1.0]))  # fmt: skip
    start = np.array([[0.5, 1.0, 0.4], [2.5, 1.0, 0.4], [1.5, 0.3, 0.4], [1.5, 1.8, 0.4]])
    track = fly(field, density, start, 12.0, mode)
    closest = assert_inside_fence(field, track)
    assert closest < 0.06


def star(rng: np.random.Generator, centre, radius: float, n: int, wobble: float) -> np.ndarray:
    # One vertex in each of n equal sectors: no gap over π, so the ring is simple.
    angles = (np.arange(n) + rng.uniform(0, 0.9, n)) * (2 * np.pi / n)
    radii = radius * (1 - wobble * rng.uniform(0, 1, n))
    return np.asarray(centre) + radii[:, None] * np.column_stack([np.cos(angles), np.sin(angles)])


@settings(max_examples=12, deadline=None,
          suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow])  # fmt: skip
@given(st.integers(0, 2**32 - 1))
def test_random_non_convex_fields_with_holes_never_lose_a_robot(seed: int) -> None:
    rng = np.random.default_rng(seed)
    outer = star(rng, (0.0, 0.0), 1.5, int(rng.integers(6, 14)), 0.6)
    holes = [star(rng, rng.uniform(-0.5, 0.5, 2), 0.2, 5, 0.4) for _ in range(rng.integers(0, 3))]
    try:
        field = polygon_domain(outer, holes)
    except ShapeError:
        assume(False)
    region = polygon_domain(star(rng, rng.uniform(-0.4, 0.4, 2), 0.8, 6, 0.4))
    density = Regions(field, (region,), np.array([3.0]), background=0.2)
    pts: list[np.ndarray] = []
    for _ in range(400):
        q = rng.uniform(-1.5, 1.5, 2)
        if in_fence(field, q[None])[0] and all(np.linalg.norm(q - p) > 0.12 for p in pts):
            pts.append(q)
        if len(pts) == 4:
            break
    assume(len(pts) >= 2)
    start = np.column_stack([pts, rng.uniform(0.3, 0.8, len(pts))])
    assert_inside_fence(field, fly(field, density, start, 6.0))


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_a_step_that_meets_every_wall_row_stays_outside_the_margin(seed: int) -> None:
    """The discrete-time claim of `walls`, on random inputs meeting the rows."""
    rng = np.random.default_rng(seed)
    a, b = rng.uniform(-1, 1, (3, 2)), rng.uniform(-1, 1, (3, 2))
    alpha = ClassK("linear", 5.0, DT)
    x = np.column_stack([rng.uniform(-1.5, 1.5, (20, 2)), np.ones(20)])
    terms = wall_terms(x, a, b, margin=0.1, alpha=alpha, reach=9.9, v=1.0)
    u = rng.uniform(-1, 1, (20, 3))
    ok = np.ones(20, dtype=bool)
    np.logical_and.at(ok, terms.ego, np.einsum("ij,ij->i", terms.normal, u[terms.ego])
                      >= terms.bound)  # fmt: skip
    np.logical_and.at(ok, terms.ego, terms.h >= 0)
    x2 = x + DT * u
    for i in np.flatnonzero(ok):
        for e in range(3):
            d = b[e] - a[e]
            t = np.clip((x2[i, :2] - a[e]) @ d / (d @ d), 0, 1)
            assert np.linalg.norm(x2[i, :2] - a[e] - t * d) >= 0.1 - 1e-12
