"""Density functions φ over the domain, each with its x-antiderivative.

The engine turns every area integral into a boundary integral by Green's theorem,
∬_R φ dA = ∮_∂R Φ dy with Φ(x, y) = ∫_{x_min}^x φ(s, y) ds, so each density provides φ and Φ in
closed form. All methods are vectorised: x and y are arrays of one shape (domain units).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.special import ndtr

from groundstation.coverage.domain import Domain, Polygon, Rect, Slabs, ring_segments

_INV_SQRT_2PI = 1.0 / np.sqrt(2.0 * np.pi)


@dataclass(frozen=True)
class Uniform:
    """φ = value everywhere in the domain."""

    domain: Domain
    value_: float = 1.0

    def value(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.full(np.broadcast_shapes(np.shape(x), np.shape(y)), self.value_)

    def cum_x(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return self.value_ * (x - self.domain.x_min) + 0.0 * y

    def value_and_cum_x(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.value(x, y), self.cum_x(x, y)

    @property
    def length_scale(self) -> float:
        """Smallest length over which φ changes appreciably (sets the quadrature spacing)."""
        return self.domain.size


@dataclass(frozen=True)
class GaussianMixture:
    """φ(q) = Σ_k w_k N(q; μ_k, Σ_k) with full 2×2 covariances (normalised Gaussians)."""

    domain: Domain
    means: np.ndarray  # (K, 2)
    covariances: np.ndarray  # (K, 2, 2), symmetric positive definite
    weights: np.ndarray  # (K,), ≥ 0
    # Per component: N(q) = N(y; μy, Σyy) · N(x; μx + b (y - μy), s²) with b = Σxy/Σyy and
    # s² = Σxx - Σxy²/Σyy; this factorisation gives Φ in closed form with the normal CDF.
    _factors: tuple[np.ndarray, ...] = field(init=False, repr=False, compare=False)
    _length: float = field(init=False, repr=False, compare=False)  # √ of the least eigenvalue

    def __post_init__(self) -> None:
        cov = np.asarray(self.covariances, float)
        syy = cov[:, 1, 1]
        b = cov[:, 0, 1] / syy
        s = np.sqrt(cov[:, 0, 0] - cov[:, 0, 1] ** 2 / syy)
        sy = np.sqrt(syy)
        object.__setattr__(self, "_factors", (b, s, sy))
        object.__setattr__(self, "_length", float(np.sqrt(np.linalg.eigvalsh(cov).min())))

    def value(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return self.value_and_cum_x(x, y, cum=False)[0]

    def cum_x(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return self.value_and_cum_x(x, y)[1]

    def value_and_cum_x(
        self, x: np.ndarray, y: np.ndarray, *, cum: bool = True
    ) -> tuple[np.ndarray, np.ndarray]:
        """φ and Φ together, sharing the per-component terms (the engine's hot path)."""
        b, s, sy = self._factors
        shape = np.broadcast_shapes(np.shape(x), np.shape(y))
        phi, Phi = np.zeros(shape), np.zeros(shape) if cum else np.zeros(0)
        for k in range(len(self.weights)):
            mx, my = self.means[k]
            dy = y - my
            tx = (x - mx - b[k] * dy) / s[k]
            ey = np.exp(-0.5 * (dy / sy[k]) ** 2)
            phi += (self.weights[k] / (2.0 * np.pi * sy[k] * s[k])) * ey * np.exp(-0.5 * tx * tx)
            if cum:
                t0 = (self.domain.x_min - mx - b[k] * dy) / s[k]
                Phi += (self.weights[k] * _INV_SQRT_2PI / sy[k]) * ey * (ndtr(tx) - ndtr(t0))
        return phi, Phi

    @property
    def length_scale(self) -> float:
        return self._length


@dataclass(frozen=True)
class Raster:
    """Bilinear interpolation of samples on a grid whose first and last points lie on the edges
    of `domain` (the grid's extent).

    `values[r, c]` is φ at (x_c, y_r) with x_c = linspace(x_min, x_max, ncols) and
    y_r = linspace(y_min, y_max, nrows): rows are y from low to high, columns x from low to high.
    `bounded`: a geo-referenced grid, with an extent of its own; φ = 0 outside it (and Φ stays
    its x-antiderivative there), and its edges are kinks for the engine. Otherwise the extent is
    the domain's box and is never left.
    """

    domain: Rect
    values: np.ndarray  # (nrows, ncols), ≥ 0, both ≥ 2
    bounded: bool = False
    _cum_rows: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        v = np.asarray(self.values, float)
        dx = self.domain.width / (v.shape[1] - 1)
        # Trapezoid integral of each row from x_min to every column knot: exact for linear pieces.
        cum = np.zeros_like(v)
        cum[:, 1:] = np.cumsum(0.5 * dx * (v[:, 1:] + v[:, :-1]), axis=1)
        object.__setattr__(self, "_cum_rows", cum)

    def _locate(self, x: np.ndarray, y: np.ndarray):
        nrows, ncols = self.values.shape
        d = self.domain
        fx = np.clip((x - d.x_min) / d.width * (ncols - 1), 0.0, ncols - 1)
        fy = np.clip((y - d.y_min) / d.height * (nrows - 1), 0.0, nrows - 1)
        c = np.minimum(fx.astype(int), ncols - 2)
        r = np.minimum(fy.astype(int), nrows - 2)
        return r, c, fx - c, fy - r

    @property
    def kinks(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        if not self.bounded:
            return None
        a, b = self.domain.segments()
        return a, b, np.array([self.domain.y_min, self.domain.y_max])

    def _rows_in(self, y: np.ndarray) -> np.ndarray | float:
        """1 where y is within the grid's rows (or unbounded), else 0."""
        if not self.bounded:
            return 1.0
        return ((y >= self.domain.y_min) & (y <= self.domain.y_max)).astype(float)

    def value(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        x, y = np.asarray(x, float), np.asarray(y, float)
        r, c, tx, ty = self._locate(x, y)
        v = self.values
        lo = v[r, c] + tx * (v[r, c + 1] - v[r, c])
        hi = v[r + 1, c] + tx * (v[r + 1, c + 1] - v[r + 1, c])
        if self.bounded:
            return (lo + ty * (hi - lo)) * self.domain.contains(np.stack([x, y], axis=-1))
        return lo + ty * (hi - lo)

    def cum_x(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        # _locate clips x to the extent: left of it Φ = 0, right of it the whole row's integral.
        y = np.asarray(y, float)
        r, c, tx, ty = self._locate(np.asarray(x, float), y)
        v, cum = self.values, self._cum_rows
        dx = self.domain.width / (v.shape[1] - 1)

        def row(rr: np.ndarray) -> np.ndarray:
            # ∫ of the linear piece from knot c to x: dx (v_c t + (v_{c+1} - v_c) t² / 2)
            a, b = v[rr, c], v[rr, c + 1]
            return cum[rr, c] + dx * tx * (a + 0.5 * tx * (b - a))

        lo, hi = row(r), row(r + 1)
        return (lo + ty * (hi - lo)) * self._rows_in(y)

    def value_and_cum_x(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.value(x, y), self.cum_x(x, y)

    @property
    def length_scale(self) -> float:
        nrows, ncols = self.values.shape
        return 4.0 * min(self.domain.width / (ncols - 1), self.domain.height / (nrows - 1))


@dataclass(frozen=True)
class Regions:
    """Piecewise constant: φ = background + Σ_k weight_k · 1[q ∈ region_k] (regions may have
    holes; where regions overlap their weights add).

    Φ in closed form: along the line y, the part of region k left of x has length
    Σ_e s_e·max(0, x − x_e(y)) over the edges e that span y, x_e(y) where e crosses the line and
    s_e = +1 for an edge running down (the line enters the region there, the outer ring being
    counter-clockwise), −1 for one running up (holes run clockwise, so they subtract). That is
    ∫_{−∞}^x, not ∫_{x_min}^x; Green's theorem only needs ∂Φ/∂x = φ. Φ kinks where the line
    meets an edge and where y passes a vertex: `kinks` gives the engine those breakpoints, so
    its quadrature is exact on every piece (the integrand is a trigonometric polynomial there).
    """

    domain: Domain
    regions: tuple[Polygon, ...]
    weights: np.ndarray  # (K,), ≥ 0
    background: float = 0.0
    _edges: tuple[np.ndarray, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        a, b, w = [], [], []
        for region, weight in zip(self.regions, np.asarray(self.weights, float), strict=True):
            ra, rb = ring_segments(region.rings)
            a.append(ra)
            b.append(rb)
            w.append(np.full(len(ra), weight))
        a2, b2 = np.concatenate(a), np.concatenate(b)
        sign = np.where(b2[:, 1] < a2[:, 1], 1.0, -1.0) * np.concatenate(w)
        levels = np.unique(a2[:, 1])
        object.__setattr__(self, "_edges", (a2, b2, sign, levels, Slabs(a2, b2)))

    @property
    def kinks(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        a, b, _, levels, _ = self._edges
        return a, b, levels

    def value_and_cum_x(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        sign, slabs = self._edges[2], self._edges[4]
        x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        shape = x.shape
        xf = x.reshape(-1)
        # The edges spanning each point's height (half-open, like `Polygon.contains`).
        valid, e, x_cross = slabs.spanning(y.reshape(-1))
        left = xf[:, None] - x_cross  # x − x_e(y)
        s = np.where(valid, sign[e], 0.0)
        phi = self.background + np.sum(np.where(left > 0, s, 0.0), axis=1)
        Phi = self.background * (xf - self.domain.x_min) + np.sum(np.maximum(left, 0.0) * s, axis=1)
        return phi.reshape(shape), Phi.reshape(shape)

    def value(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return self.value_and_cum_x(x, y)[0]

    def cum_x(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return self.value_and_cum_x(x, y)[1]

    @property
    def length_scale(self) -> float:
        return self.domain.size


Density = Uniform | GaussianMixture | Raster | Regions
