"""Densities (φ and its x-antiderivative Φ) and sensing models (g, P and their derivatives)."""

from __future__ import annotations

import numpy as np
import pytest
from coverage_cases import DENSITIES, PAPER_DOMAIN, raster_density
from scipy import integrate

from groundstation.coverage.sensing import SENSING_MODELS

ALL_DENSITIES = {**DENSITIES, "raster": raster_density}
rng = np.random.default_rng(11)
XS = rng.uniform(PAPER_DOMAIN.x_min, PAPER_DOMAIN.x_max, 40)
YS = rng.uniform(PAPER_DOMAIN.y_min, PAPER_DOMAIN.y_max, 40)


@pytest.mark.parametrize("name", sorted(ALL_DENSITIES))
def test_cum_x_is_the_integral_of_the_density_from_the_left_edge(name):
    density = ALL_DENSITIES[name]()
    # a raster is piecewise bilinear: tell quad where its kinks are
    knots = np.linspace(PAPER_DOMAIN.x_min, PAPER_DOMAIN.x_max, 65) if name == "raster" else None
    for x, y in zip(XS[:10], YS[:10], strict=True):
        ref, _ = integrate.quad(
            lambda s, y=y: float(density.value(np.array(s), np.array(y))),
            PAPER_DOMAIN.x_min,
            x,
            epsabs=1e-13,
            epsrel=1e-12,
            limit=200,
            points=None if knots is None else knots[knots < x],
        )
        assert float(density.cum_x(np.array(x), np.array(y))) == pytest.approx(ref, abs=1e-11)


@pytest.mark.parametrize("name", sorted(ALL_DENSITIES))
def test_value_and_cum_x_agree_with_the_separate_calls(name):
    density = ALL_DENSITIES[name]()
    phi, Phi = density.value_and_cum_x(XS, YS)
    np.testing.assert_array_equal(phi, density.value(XS, YS))
    np.testing.assert_array_equal(Phi, density.cum_x(XS, YS))
    assert np.all(phi >= 0)


def test_raster_interpolates_its_samples():
    density = raster_density()
    nrows, ncols = density.values.shape
    xs = np.linspace(PAPER_DOMAIN.x_min, PAPER_DOMAIN.x_max, ncols)
    ys = np.linspace(PAPER_DOMAIN.y_min, PAPER_DOMAIN.y_max, nrows)
    X, Y = np.meshgrid(xs, ys)
    np.testing.assert_allclose(density.value(X, Y), density.values, atol=1e-12)


@pytest.mark.parametrize("name", sorted(SENSING_MODELS))
def test_sensing_model_is_monotone_with_correct_derivatives(name):
    model = SENSING_MODELS[name](2.0)
    z = np.linspace(0.05, 6.0, 300)
    g, P = model.quality(z), model.prob(z)
    assert np.all(np.diff(g) < 0), "g must be strictly decreasing (paper Sec. II)"
    assert np.all(np.diff(P) < 0), "P(g(z)) must then be strictly decreasing in z"
    assert np.all((P > 0) & (P <= 1))
    assert np.all(model.miss(z) > 0), "kept exact where P rounds to 1"
    np.testing.assert_allclose(model.miss(z), 1.0 - P, rtol=1e-12, atol=1e-15)
    h = 1e-6
    np.testing.assert_allclose(
        model.quality_dz(z), (model.quality(z + h) - model.quality(z - h)) / (2 * h), rtol=1e-6
    )
    gg = np.linspace(0.01, 50.0, 300)
    np.testing.assert_allclose(
        model.detect_dg(gg),
        (model.detect(gg + h) - model.detect(gg - h)) / (2 * h),
        rtol=1e-6,
        atol=1e-9,  # round-off of the difference quotient where P is flat
    )
    np.testing.assert_allclose(
        model.prob_dz(z), (model.prob(z + h) - model.prob(z - h)) / (2 * h), rtol=1e-6, atol=1e-9
    )


def test_paper_model_and_reference_altitude():
    z = np.array([0.5, 1.0, 3.0])
    np.testing.assert_allclose(SENSING_MODELS["inverse_square"](1.0).prob(z), 1 / (z**2 + 1))
    # g = (z_ref/z)²: at z = z_ref·s the metric model equals the paper's at s
    scaled = SENSING_MODELS["inverse_square_ref"](10.0)
    np.testing.assert_allclose(scaled.prob(10.0 * z), 1 / (z**2 + 1), rtol=1e-14)
