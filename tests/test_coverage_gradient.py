"""Theorem 1's gradient against central finite differences of H (eq. 1)."""

from __future__ import annotations

import numpy as np
import pytest
from coverage_cases import PAPER_DOMAIN, central_difference, problem
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from groundstation.coverage.engine import coverage_value, evaluate

STEP = 1e-6


def _clear_of_tangencies(pos: np.ndarray, tan_theta: float, margin: float = 2e-3) -> bool:
    """Away from the measure-zero sets where H is not twice differentiable.

    Central differences need H to be smooth over ±STEP: disks tangent to each other (inside or
    outside) or to an edge line, or circles through a corner, make the second derivative blow up.
    """
    p, r = pos[:, :2], pos[:, 2] * tan_theta
    d = np.hypot(*(p[:, None, :] - p[None, :, :]).transpose(2, 0, 1))
    iu = np.triu_indices(len(p), 1)
    if np.any(np.abs(d[iu] - (r[:, None] + r[None, :])[iu]) < margin):
        return False
    if np.any(np.abs(d[iu] - np.abs(r[:, None] - r[None, :])[iu]) < margin):
        return False
    D = PAPER_DOMAIN
    for value, axis in ((D.x_min, 0), (D.x_max, 0), (D.y_min, 1), (D.y_max, 1)):
        if np.any(np.abs(np.abs(p[:, axis] - value) - r) < margin):
            return False
    corners = np.array(
        [[D.x_min, D.y_min], [D.x_min, D.y_max], [D.x_max, D.y_min], [D.x_max, D.y_max]]
    )
    dc = np.hypot(*(p[:, None, :] - corners[None]).transpose(2, 0, 1))
    return not np.any(np.abs(dc - r[:, None]) < margin)


def _check_gradient(prob, pos: np.ndarray) -> None:
    state = evaluate(prob, pos)
    fd = central_difference(lambda x: coverage_value(prob, x), pos, STEP)
    scale = max(1e-3, float(np.abs(fd).max()))
    np.testing.assert_allclose(state.gradient, fd, rtol=0, atol=2e-6 * scale)


robot = st.tuples(
    st.floats(-1.9, 1.9), st.floats(-1.3, 1.3), st.floats(0.15, 1.6)
)  # some start outside the domain: their disks are cut by edges and corners


@settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow],
)
@given(
    robots=st.lists(robot, min_size=1, max_size=6),
    density=st.sampled_from(["paper", "skewed", "uniform"]),
    half_angle=st.floats(20.0, 60.0),
    model=st.sampled_from(["inverse_square", "exponential"]),
)
def test_gradient_matches_finite_differences(robots, density, half_angle, model):
    prob = problem(density, half_angle, model)
    pos = np.array(robots)
    assume(_clear_of_tangencies(pos, prob.tan_theta))
    _check_gradient(prob, pos)


@pytest.mark.parametrize(
    ("name", "pos"),
    [
        # one low disk nested wholly inside a high one, off-centre
        ("nested", [[0.3, 0.1, 1.2], [0.55, 0.0, 0.3]]),
        # three-way overlap around the right mode
        ("triple", [[0.8, 0.1, 0.6], [1.1, -0.1, 0.42], [0.95, 0.25, 0.45]]),
        # cut by the right edge, and by the top-left corner
        ("edge", [[1.45, 0.2, 0.6], [-1.5, 0.9, 0.7]]),
        # a disk containing the whole domain together with a small one inside it
        ("covers-domain", [[0.0, 0.0, 2.5], [0.4, 0.2, 0.3]]),
        # overlapping disks both cut by the bottom edge
        ("edge-overlap", [[-0.4, -0.8, 0.5], [-0.1, -0.9, 0.45]]),
    ],
)
@pytest.mark.parametrize("density", ["paper", "skewed", "uniform"])
def test_gradient_on_named_configurations(name, pos, density):
    prob = problem(density, 45.0)
    pos = np.array(pos, float)
    assert _clear_of_tangencies(pos, prob.tan_theta), name
    _check_gradient(prob, pos)


def test_gradient_with_a_raster_density():
    """Bilinear rasters are only C0, so quadrature converges slowly: a looser tolerance."""
    from coverage_cases import raster_density

    from groundstation.coverage.engine import CoverageProblem, Quadrature

    prob = CoverageProblem(
        PAPER_DOMAIN, raster_density(), problem().sensing, 1.0, quadrature=Quadrature(24, 0.25)
    )
    pos = np.array([[0.2, 0.1, 0.5], [0.5, -0.2, 0.4], [-1.3, 0.6, 0.6]])
    state = evaluate(prob, pos)
    fd = central_difference(lambda x: coverage_value(prob, x), pos, 1e-4)
    np.testing.assert_allclose(state.gradient, fd, rtol=0, atol=1e-3 * np.abs(fd).max())
