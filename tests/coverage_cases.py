"""Shared problems for the coverage-engine tests."""

from __future__ import annotations

import numpy as np

from groundstation.coverage.density import GaussianMixture, Raster, Uniform
from groundstation.coverage.domain import Rect
from groundstation.coverage.engine import CoverageProblem
from groundstation.coverage.sensing import SENSING_MODELS

PAPER_DOMAIN = Rect(-1.6, 1.6, -1.0, 1.0)


def paper_density(domain: Rect = PAPER_DOMAIN) -> GaussianMixture:
    """Section V: two modes at (±1, 0), Σ = 0.3 I, weights 1/2."""
    return GaussianMixture(
        domain,
        means=np.array([[1.0, 0.0], [-1.0, 0.0]]),
        covariances=np.array([0.3 * np.eye(2)] * 2),
        weights=np.array([0.5, 0.5]),
    )


def skewed_density(domain: Rect = PAPER_DOMAIN) -> GaussianMixture:
    """Full covariances with correlation, unequal weights: exercises every term of Φ."""
    return GaussianMixture(
        domain,
        means=np.array([[0.7, 0.3], [-0.9, -0.4], [0.0, 0.8]]),
        covariances=np.array(
            [[[0.25, 0.12], [0.12, 0.18]], [[0.4, -0.15], [-0.15, 0.2]], [[0.1, 0.0], [0.0, 0.5]]]
        ),
        weights=np.array([0.5, 0.3, 0.2]),
    )


def raster_density(domain: Rect = PAPER_DOMAIN) -> Raster:
    """A smooth bump sampled on a 41 × 65 grid (rows y, columns x), zero in one corner."""
    xs = np.linspace(domain.x_min, domain.x_max, 65)
    ys = np.linspace(domain.y_min, domain.y_max, 41)
    X, Y = np.meshgrid(xs, ys)
    return Raster(domain, np.maximum(0.0, 1.0 + 0.5 * np.sin(2 * X) * np.cos(3 * Y) - 0.3 * X))


DENSITIES = {
    "paper": paper_density,
    "skewed": skewed_density,
    "uniform": lambda d=PAPER_DOMAIN: Uniform(d, 1.3),
}


def problem(
    density: str = "paper",
    half_angle_deg: float = 40.0,
    model: str = "inverse_square",
    gain: float = 1.0,
    z_ref: float = 1.0,
) -> CoverageProblem:
    return CoverageProblem(
        domain=PAPER_DOMAIN,
        density=DENSITIES[density](),
        sensing=SENSING_MODELS[model](z_ref),
        tan_theta=float(np.tan(np.radians(half_angle_deg))),
        gain=gain,
    )


def central_difference(H, pos: np.ndarray, step: float) -> np.ndarray:
    """∂H/∂x_i by central differences, (N, 3)."""
    out = np.zeros_like(pos)
    for i in range(len(pos)):
        for k in range(3):
            up, down = pos.copy(), pos.copy()
            up[i, k] += step
            down[i, k] -= step
            out[i, k] = (H(up) - H(down)) / (2.0 * step)
    return out
