"""Closed forms derived by hand, checked against the engine.

Derivations (uniform φ = c, inverse-square model P = 1/(z² + 1), r = z tan θ):
- One disk inside D: m = c π r², m_b = c 2π r P, c_b = p, so eq. 9 gives
  u_z = K (P' + tan θ · m_b / m) = K (−2z/(z²+1)² + 2P/z) = 2K / (z (z² + 1)²).
  The paper (Sec. III, after Remark 2) prints 1/(z(z²+1)²): it drops the factor 2 that comes from
  m_b/m = 2P/r. Our test follows the derivation.
- A disk centred on an edge: half disk, m = c π r²/2, m_b = c π r P, and the arc's centroid lies
  2r/π inside the edge. At a corner: quarter disk, m = c π r²/4, m_b = c π r P/2, centroid offset
  (2r/π)(1, 1) into the domain (arc of angle α has its centroid at r sin(α/2)/(α/2)).
- Nested concentric disks a ⊂ b: H = c(P_b π r_b² + P_a (1 − P_b) π r_a²), m_a = c(1 − P_b) π r_a²,
  m_b,a = c 2π r_a P_a (1 − P_b), m_b = c(π r_b² − P_a π r_a²).
- Two equal disks at distance d < 2r: lens area A_L = 2r² acos(d/2r) − (d/2)√(4r² − d²),
  H = c(P_1 + P_2) π r² − c P_1 P_2 A_L, m_1 = c(π r² − P_2 A_L); the arc of circle 1 inside disk 2
  spans 2α with cos α = d/2r, so m_b,1 = c P_1 r (2π − 2α P_2).
- One isotropic Gaussian N(p, σ² I) centred under the disk, domain far larger than σ:
  m = 1 − exp(−r²/2σ²), m_b = P (r/σ²) exp(−r²/2σ²).
"""

from __future__ import annotations

import numpy as np
import pytest
from coverage_cases import PAPER_DOMAIN, problem
from scipy import integrate
from scipy.special import ndtr

from groundstation.coverage.density import GaussianMixture
from groundstation.coverage.domain import Rect
from groundstation.coverage.engine import CoverageProblem, evaluate
from groundstation.coverage.sensing import inverse_square

C = 1.3  # the uniform density value used by coverage_cases
TAN = 1.0  # θ = 45°
RTOL = 1e-11


def _uniform():
    return problem("uniform", 45.0)


def P(z):
    return 1.0 / (z * z + 1.0)


def dP(z):
    return -2.0 * z / (z * z + 1.0) ** 2


@pytest.mark.parametrize("z", [0.2, 0.5, 0.9])
def test_single_disk_inside_the_domain(z):
    prob = _uniform()
    x, y, r = 0.1, -0.05, z * TAN
    s = evaluate(prob, np.array([[x, y, z]]))
    assert s.mass[0] == pytest.approx(C * np.pi * r * r, rel=RTOL)
    assert s.boundary_mass[0] == pytest.approx(C * 2 * np.pi * r * P(z), rel=RTOL)
    assert s.H == pytest.approx(C * P(z) * np.pi * r * r, rel=RTOL)
    np.testing.assert_allclose(s.boundary_centroid[0], [x, y], atol=1e-12)
    np.testing.assert_allclose(s.u_nominal[0, :2], 0.0, atol=1e-12)
    # Our derivation, not the paper's printed 1/(z(z²+1)²): see the module docstring.
    assert s.u_nominal[0, 2] == pytest.approx(2.0 / (z * (z * z + 1) ** 2), rel=1e-10)


def test_gain_scales_the_input_only():
    z = 0.6
    pos = np.array([[0.0, 0.0, z]])
    base = evaluate(_uniform(), pos)
    scaled = evaluate(problem("uniform", 45.0, gain=2.5), pos)
    np.testing.assert_allclose(scaled.u_nominal, 2.5 * base.u_nominal, rtol=1e-14)
    np.testing.assert_allclose(scaled.gradient, base.gradient, rtol=1e-14)


def test_disk_centred_on_an_edge_is_a_half_disk():
    z = 0.5
    r = z * TAN
    s = evaluate(_uniform(), np.array([[PAPER_DOMAIN.x_max, 0.1, z]]))
    assert s.mass[0] == pytest.approx(C * np.pi * r * r / 2, rel=RTOL)
    assert s.boundary_mass[0] == pytest.approx(C * np.pi * r * P(z), rel=RTOL)
    np.testing.assert_allclose(
        s.boundary_centroid[0], [PAPER_DOMAIN.x_max - 2 * r / np.pi, 0.1], atol=1e-12
    )
    # ∂H/∂x = (1/r) m_b (c_b − p)_x = −2 c r P
    assert s.gradient[0, 0] == pytest.approx(-2 * C * r * P(z), rel=1e-10)
    assert s.gradient[0, 2] == pytest.approx(dP(z) * s.mass[0] + TAN * s.boundary_mass[0])


def test_disk_centred_on_a_corner_is_a_quarter_disk():
    z = 0.4
    r = z * TAN
    corner = np.array([PAPER_DOMAIN.x_max, PAPER_DOMAIN.y_max])
    s = evaluate(_uniform(), np.array([[*corner, z]]))
    assert s.mass[0] == pytest.approx(C * np.pi * r * r / 4, rel=RTOL)
    assert s.boundary_mass[0] == pytest.approx(C * np.pi * r * P(z) / 2, rel=RTOL)
    np.testing.assert_allclose(s.boundary_centroid[0], corner - 2 * r / np.pi, atol=1e-12)


def test_nested_concentric_disks():
    za, zb = 0.3, 0.8
    ra, rb = za * TAN, zb * TAN
    s = evaluate(_uniform(), np.array([[0.2, 0.1, za], [0.2, 0.1, zb]]))
    Pa, Pb = P(za), P(zb)
    assert s.H == pytest.approx(C * (Pb * np.pi * rb**2 + Pa * (1 - Pb) * np.pi * ra**2), rel=RTOL)
    assert s.mass[0] == pytest.approx(C * (1 - Pb) * np.pi * ra**2, rel=RTOL)
    assert s.mass[1] == pytest.approx(C * (np.pi * rb**2 - Pa * np.pi * ra**2), rel=RTOL)
    assert s.boundary_mass[0] == pytest.approx(C * 2 * np.pi * ra * Pa * (1 - Pb), rel=RTOL)
    assert s.boundary_mass[1] == pytest.approx(C * 2 * np.pi * rb * Pb, rel=RTOL)


@pytest.mark.parametrize("d", [0.05, 0.3, 0.7])
def test_two_equal_disks_overlapping_in_a_lens(d):
    z1, z2 = 0.4, 0.4
    r = 0.4 * TAN
    s = evaluate(_uniform(), np.array([[-d / 2, 0.0, z1], [d / 2, 0.0, z2]]))
    lens = 2 * r * r * np.arccos(d / (2 * r)) - 0.5 * d * np.sqrt(4 * r * r - d * d)
    P1, P2 = P(z1), P(z2)
    assert s.H == pytest.approx(C * ((P1 + P2) * np.pi * r * r - P1 * P2 * lens), rel=RTOL)
    assert s.mass[0] == pytest.approx(C * (np.pi * r * r - P2 * lens), rel=RTOL)
    alpha = np.arccos(d / (2 * r))
    assert s.boundary_mass[0] == pytest.approx(C * P1 * r * (2 * np.pi - 2 * alpha * P2), rel=RTOL)


@pytest.mark.parametrize("z", [0.3, 0.7])
def test_gaussian_under_the_disk(z):
    sigma = 0.4
    domain = Rect(-12 * sigma, 12 * sigma, -10 * sigma, 10 * sigma)
    density = GaussianMixture(
        domain, np.array([[0.1, -0.2]]), np.array([sigma**2 * np.eye(2)]), np.array([1.0])
    )
    prob = CoverageProblem(domain, density, inverse_square(), 1.2)
    r = 1.2 * z
    s = evaluate(prob, np.array([[0.1, -0.2, z]]))
    e = np.exp(-(r * r) / (2 * sigma**2))
    assert s.mass[0] == pytest.approx(1 - e, rel=1e-11)
    assert s.boundary_mass[0] == pytest.approx(P(z) * r / sigma**2 * e, rel=1e-11)


def test_domain_mass_of_a_diagonal_gaussian_is_a_product_of_normal_cdfs():
    density = GaussianMixture(
        PAPER_DOMAIN, np.array([[0.3, -0.2]]), np.array([np.diag([0.2, 0.5])]), np.array([1.0])
    )
    prob = CoverageProblem(PAPER_DOMAIN, density, inverse_square(), 1.0)
    sx, sy = np.sqrt([0.2, 0.5])
    d = PAPER_DOMAIN
    expected = (ndtr((d.x_max - 0.3) / sx) - ndtr((d.x_min - 0.3) / sx)) * (
        ndtr((d.y_max + 0.2) / sy) - ndtr((d.y_min + 0.2) / sy)
    )
    assert evaluate(prob, np.array([[0.0, 0.0, 0.3]])).H_max == pytest.approx(expected, rel=1e-13)


def test_domain_mass_of_a_correlated_mixture_matches_adaptive_quadrature():
    prob = problem("skewed")
    d = PAPER_DOMAIN
    ref, err = integrate.dblquad(
        lambda y, x: float(prob.density.value(np.array(x), np.array(y))),
        d.x_min,
        d.x_max,
        d.y_min,
        d.y_max,
        epsabs=1e-13,
        epsrel=1e-12,
    )
    assert err < 1e-10
    assert evaluate(prob, np.array([[0.0, 0.0, 0.3]])).H_max == pytest.approx(ref, rel=1e-10)
