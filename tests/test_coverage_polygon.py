"""The engine on polygon domains with holes, and region densities: against the independent
slice-quadrature reference (`polygon_reference`), finite differences of H, and the rectangle."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from polygon_reference import (
    reference_boundary,
    reference_H,
    reference_H_max,
    reference_mass,
)
from scipy.integrate import quad

from groundstation.coverage.density import GaussianMixture, Regions, Uniform
from groundstation.coverage.domain import Rect
from groundstation.coverage.engine import CoverageProblem, evaluate
from groundstation.coverage.polygons import ShapeError, polygon_domain
from groundstation.coverage.sensing import inverse_square

TAN = float(np.tan(np.radians(35.0)))
# An L-shaped field with a notch (reflex corners at (2, 1.5) and (3, 1)) and two keep-out zones.
FIELD = [[0, 0], [4, 0], [4, 1], [3, 1], [2, 1.5], [2, 3], [0, 3]]
LAKE = [[0.5, 0.4], [1.2, 0.4], [1.2, 1.0], [0.5, 1.0]]
HUT = [[2.6, 0.3], [3.0, 0.3], [2.8, 0.6]]
DOMAIN = polygon_domain(FIELD, [LAKE, HUT])


def gaussian(domain) -> GaussianMixture:
    return GaussianMixture(domain, np.array([[1.0, 1.2], [3.0, 0.5]]),
                           np.array([[[0.3, 0.1], [0.1, 0.2]], 0.4 * np.eye(2)]),
                           np.array([0.7, 0.3]))  # fmt: skip


def regions(domain) -> Regions:
    """Two overlapping search segments (one with a hole) over a background."""
    a = polygon_domain([[0.1, 0.1], [3.5, 0.2], [1.5, 2.5]], [[[1.0, 0.5], [1.6, 0.5], [1.3, 0.9]]])
    b = polygon_domain([[1.8, 0.05], [3.9, 0.1], [3.9, 0.9], [1.8, 2.8]])
    return Regions(domain, (a, b), np.array([0.4, 1.5]), background=0.1)


def problem(density) -> CoverageProblem:
    return CoverageProblem(DOMAIN, density, inverse_square(), TAN)


CASES = {
    # Disks cut by several edges: one over the notch, one in the corner by the hut.
    "several_edges": np.array([[2.4, 1.2, 1.4], [3.6, 0.7, 0.8], [0.6, 2.5, 0.9]]),
    # A circle through the reflex corner (2, 1.5), tangent to no region edge (H has a kink there).
    "reflex_corner": np.array([[2.4, 1.8, 0.5 / TAN], [1.0, 1.9, 0.8]]),
    # A disk that wholly contains the lake, another overlapping it.
    "contains_hole": np.array([[0.85, 0.7, 0.9 / TAN], [1.6, 1.0, 0.7]]),
    # The hut's corners cut this circle's arc into several pieces, and the lake's.
    "hole_splits_arc": np.array([[2.8, 0.45, 0.2 / TAN], [0.85, 0.95, 0.5 / TAN], [1.5, 2.4, 1.0]]),
}


@pytest.mark.parametrize("density", [gaussian, regions], ids=["gaussian", "regions"])
@pytest.mark.parametrize("case", CASES)
def test_every_quantity_matches_the_slice_quadrature_reference(case: str, density) -> None:
    prob = problem(density(DOMAIN))
    x = CASES[case]
    state = evaluate(prob, x)
    assert state.H == pytest.approx(reference_H(prob, x), abs=1e-6)
    assert state.H_max == pytest.approx(reference_H_max(prob, x), abs=1e-6)
    for i in range(len(x)):
        assert state.mass[i] == pytest.approx(reference_mass(prob, x, i), abs=1e-6)
        mb, moment = reference_boundary(prob, x, i)
        assert state.boundary_mass[i] == pytest.approx(mb, abs=1e-6)
        r = prob.radius(x[i, 2])
        np.testing.assert_allclose(state.gradient[i, :2], moment / r, atol=1e-6)
        if mb > 1e-9:
            np.testing.assert_allclose(state.boundary_centroid[i], x[i, :2] + moment / mb,
                                       atol=1e-6)  # fmt: skip
    assert np.all(state.boundary_mass > 0)  # every case's circles cross the domain
    np.testing.assert_allclose(state.gradient, _fd_gradient(prob, x), atol=2e-5)


def test_the_hole_splits_the_arc_into_pieces_and_the_lake_lies_inside_a_disk() -> None:
    """The named cases are what they say (a guard on the fixtures, not the engine)."""
    x = CASES["hole_splits_arc"]
    r = TAN * x[0, 2]
    theta = np.linspace(0, 2 * np.pi, 4001)
    inside = DOMAIN.contains(x[0, :2] + r * np.column_stack([np.cos(theta), np.sin(theta)]))
    assert np.count_nonzero(inside[1:] != inside[:-1]) >= 4
    c = CASES["contains_hole"][0]
    assert np.all(np.hypot(*(np.array(LAKE) - c[:2]).T) < TAN * c[2])


def _fd_gradient(prob: CoverageProblem, x: np.ndarray, h: float = 1e-6) -> np.ndarray:
    g = np.zeros_like(x)
    for i in range(len(x)):
        for k in range(3):
            e = np.zeros_like(x)
            e[i, k] = h
            g[i, k] = (evaluate(prob, x + e).H - evaluate(prob, x - e).H) / (2 * h)
    return g


def star(rng: np.random.Generator, centre, radius: float, n: int, wobble: float) -> np.ndarray:
    """A star-shaped ring (simple, usually not convex) around `centre`."""
    # One vertex in each of n equal sectors: no gap over π, so the ring is simple.
    angles = (np.arange(n) + rng.uniform(0, 0.9, n)) * (2 * np.pi / n)
    radii = radius * (1 - wobble * rng.uniform(0, 1, n))
    return np.asarray(centre) + radii[:, None] * np.column_stack([np.cos(angles), np.sin(angles)])


@st.composite
def polygon_problems(draw):
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    outer = star(rng, (0.0, 0.0), 2.0, draw(st.integers(5, 14)), 0.6)
    holes = []
    for _ in range(draw(st.integers(0, 3))):
        holes.append(star(rng, rng.uniform(-0.8, 0.8, 2), 0.25, draw(st.integers(3, 7)), 0.5))
    try:
        domain = polygon_domain(outer, holes)
    except ShapeError:
        assume(False)
    n = draw(st.integers(1, 6))
    xy = rng.uniform(-1.2, 1.2, (n, 2))
    z = rng.uniform(0.3, 1.6, n)
    kind = draw(st.sampled_from(["gaussian", "regions", "uniform"]))
    if kind == "gaussian":
        dens = GaussianMixture(domain, rng.uniform(-1, 1, (2, 2)), np.array([0.3 * np.eye(2)] * 2),
                               np.array([0.6, 0.4]))  # fmt: skip
    elif kind == "regions":
        region = polygon_domain(star(rng, rng.uniform(-0.5, 0.5, 2), 1.2, 7, 0.5))
        dens = Regions(domain, (region,), np.array([2.0]), background=0.2)
    else:
        dens = Uniform(domain)
    return CoverageProblem(domain, dens, inverse_square(), TAN), np.column_stack([xy, z])


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(polygon_problems())
def test_the_gradient_is_the_derivative_of_H_on_random_polygons_with_holes(case) -> None:
    prob, x = case
    state = evaluate(prob, x)
    fd = _fd_gradient(prob, x)
    # Central differences of a function with kinks (a circle tangent to an edge) are off
    # there; the random configurations avoid them with probability 1.
    np.testing.assert_allclose(state.gradient, fd, atol=2e-5 * max(1.0, state.H_max))


def test_a_rectangle_as_a_polygon_gives_the_rectangles_results() -> None:
    rect = Rect(-1.6, 1.6, -1.0, 1.0)
    poly = polygon_domain([[-1.6, -1.0], [1.6, -1.0], [1.6, 1.0], [-1.6, 1.0]])
    rng = np.random.default_rng(4)
    x = np.column_stack([rng.uniform(-1.5, 1.5, 8), rng.uniform(-0.9, 0.9, 8),
                         rng.uniform(0.3, 1.2, 8)])  # fmt: skip
    a = evaluate(CoverageProblem(rect, gaussian(rect), inverse_square(), TAN), x)
    b = evaluate(CoverageProblem(poly, gaussian(poly), inverse_square(), TAN), x)
    for name in ("H", "H_max", "mass", "boundary_mass", "gradient", "u_nominal"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-10, atol=1e-13)


def test_a_robot_s_input_depends_on_its_neighbours_only() -> None:
    """Remark 1: moving a robot whose disk does not overlap robot 0's leaves u_0 unchanged."""
    prob = problem(regions(DOMAIN))
    x = np.array([[0.6, 2.4, 0.8], [1.2, 2.2, 0.7], [3.5, 0.6, 0.6]])
    before = evaluate(prob, x).u_nominal[0]
    x[2, :2] = [3.3, 0.5]
    np.testing.assert_array_equal(evaluate(prob, x).u_nominal[0], before)


def test_region_density_is_the_indicator_sum_and_its_x_antiderivative() -> None:
    dens = regions(DOMAIN)
    a, b = dens.regions
    rng = np.random.default_rng(1)
    pts = rng.uniform([0, 0], [4, 3], (2000, 2))
    expected = 0.1 + 0.4 * a.contains(pts) + 1.5 * b.contains(pts)
    np.testing.assert_array_equal(dens.value(pts[:, 0], pts[:, 1]), expected)
    for x, y in pts[:20]:
        breaks = np.linspace(0.0, x, 200)

        def phi(s: float, y: float = y) -> float:
            return float(dens.value(np.array([s]), np.array([y]))[0])

        want = sum(quad(phi, lo, hi)[0] for lo, hi in itertools.pairwise(breaks))
        assert dens.cum_x(np.array([x]), np.array([y]))[0] == pytest.approx(want, abs=1e-6)


@pytest.mark.parametrize(
    ("outer", "holes", "message"),
    [
        ([[0, 0], [1, 0]], [], "polygon: has 2 distinct vertices; a polygon needs at least 3"),
        ([[0, 0], [1, 1], [1, 0], [0, 1]], [],
         "polygon: self-intersecting: edge 0–1 crosses edge 2–3 at (0.5, 0.5)"),
        ([[0, 0], [2, 0], [2, 2], [0, 2]], [[[3, 3], [4, 3], [4, 4]]],
         "holes[0]: vertex 0 (3, 3) is not inside the polygon"),
        ([[0, 0], [2, 0], [2, 2], [0, 2]], [[[0.5, 0.5], [1.5, 0.5], [1, 3]]],
         "holes[0]: vertex 2 (1, 3) is not inside the polygon"),
        ([[0, 0], [4, 0], [4, 4], [0, 4]],
         [[[1, 1], [3, 1], [2, 3]], [[1.5, 1.2], [2.5, 1.2], [2, 2]]],
         "holes[1] and holes[0] overlap (one lies inside the other)"),
        ([[0, 0], [4, 0], [4, 4], [0, 4]], [[[1, 1], [3, 1], [2, 3]], [[2, 0.5], [3, 2], [1, 2]]],
         "holes[1]: edge 0–1 meets holes[0] at"),
        ([[0, 0], [1, 0], [2, 0]], [], "polygon: has zero area (its vertices are on one line)"),
        ([[0, 0], [1, float("nan")], [0, 1]], [], "polygon: vertex 1 is not finite"),
    ],
)  # fmt: skip
def test_an_invalid_shape_is_refused_naming_the_ring_and_the_vertex(outer, holes, message) -> None:
    with pytest.raises(ShapeError) as err:
        polygon_domain(outer, holes)
    assert str(err.value).startswith(message), str(err.value)


def test_rings_are_cleaned_and_oriented() -> None:
    closed_cw = [[0, 0], [0, 2], [2, 2], [2, 0], [0, 0]]
    dom = polygon_domain(closed_cw, [[[0.5, 0.5], [1.5, 0.5], [1, 1.5], [0.5, 0.5]]])
    assert len(dom.outer) == 4
    assert len(dom.holes[0]) == 3
    assert dom.area == pytest.approx(4.0 - 0.5)
    assert dom.contains(np.array([[0.2, 0.2], [1.0, 0.8], [3.0, 1.0]])).tolist() == [
        True, False, False]  # fmt: skip


def mixed(domain) -> CoverageProblem:
    """Three drones of different makes: the [sensing] camera, a wide one, a sharp one."""
    from groundstation.coverage.engine import Camera
    from groundstation.coverage.sensing import exponential

    wide, sharp = (
        Camera(float(np.tan(np.radians(50.0))), inverse_square(1.0)),
        Camera(float(np.tan(np.radians(20.0))), exponential(1.5)),
    )
    cams = (Camera(TAN, inverse_square()), wide, sharp)
    return CoverageProblem(domain, gaussian(domain), inverse_square(), TAN, cameras=cams)


def test_mixed_cameras_match_the_reference_and_the_derivative_of_H() -> None:
    prob = mixed(DOMAIN)
    x = np.array([[2.4, 1.2, 1.0], [1.0, 1.9, 0.7], [3.3, 0.6, 1.6]])
    state = evaluate(prob, x)
    assert state.H == pytest.approx(reference_H(prob, x), abs=1e-6)
    for i in range(3):
        assert state.mass[i] == pytest.approx(reference_mass(prob, x, i), abs=1e-6)
        mb, moment = reference_boundary(prob, x, i)
        assert state.boundary_mass[i] == pytest.approx(mb, abs=1e-6)
        np.testing.assert_allclose(state.gradient[i, :2], moment / prob.radius(x[:, 2])[i],
                                   atol=1e-6)  # fmt: skip
    np.testing.assert_allclose(state.gradient, _fd_gradient(prob, x), atol=2e-6)
    # Robot ids pick the cameras: the same drones listed in another order give the same H.
    order = np.array([2, 0, 1])
    assert evaluate(prob, x[order], robots=order).H == pytest.approx(state.H, abs=1e-13)
    assert evaluate(prob, x[order]).H != pytest.approx(state.H, abs=1e-6)
