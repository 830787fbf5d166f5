"""Sensing models: quality g(z) and individual detection probability P(g) (paper Sec. II).

Remark 2 of the paper: any strictly decreasing g and strictly increasing P work. A model is given
by g, P and their derivatives; the engine only needs P(z), the miss probability 1 - P(z) (kept
separately so it stays accurate when P is close to 1) and dP/dz.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

Array = np.ndarray
ScalarFn = Callable[[Array], Array]


@dataclass(frozen=True)
class SensingModel:
    """g(z) and P(g) with derivatives; all functions are vectorised over z (domain units)."""

    name: str
    quality: ScalarFn  # g(z), strictly decreasing
    quality_dz: ScalarFn  # dg/dz
    detect: ScalarFn  # P(g), strictly increasing, in [0, 1]
    detect_dg: ScalarFn  # dP/dg
    miss_of_quality: ScalarFn  # 1 - P(g), computed without cancellation

    def prob(self, z: Array) -> Array:
        """P_i(g(z_i))."""
        return self.detect(self.quality(z))

    def miss(self, z: Array) -> Array:
        """1 - P_i(g(z_i))."""
        return self.miss_of_quality(self.quality(z))

    def prob_dz(self, z: Array) -> Array:
        """dP_i/dz_i by the chain rule."""
        return self.detect_dg(self.quality(z)) * self.quality_dz(z)


def inverse_square(z_ref: float = 1.0, name: str = "inverse_square") -> SensingModel:
    """The paper's model g = (z_ref/z)², P = g/(g+1) = z_ref²/(z² + z_ref²).

    z_ref = 1 is the paper's g = 1/z² in domain units; a metric mission can keep the paper's
    trade-off by setting z_ref to its scale (metres per domain unit).
    """
    zr2 = float(z_ref) ** 2
    return SensingModel(
        name=name,
        quality=lambda z: zr2 / (z * z),
        quality_dz=lambda z: -2.0 * zr2 / (z * z * z),
        detect=lambda g: g / (g + 1.0),
        detect_dg=lambda g: 1.0 / ((g + 1.0) ** 2),
        miss_of_quality=lambda g: 1.0 / (g + 1.0),
    )


def exponential(z_ref: float = 1.0) -> SensingModel:
    """g = z_ref/z and P = 1 - exp(-g): a detector whose misses are a Poisson process."""
    zr = float(z_ref)
    return SensingModel(
        name="exponential",
        quality=lambda z: zr / z,
        quality_dz=lambda z: -zr / (z * z),
        detect=lambda g: -np.expm1(-g),
        detect_dg=lambda g: np.exp(-g),
        miss_of_quality=lambda g: np.exp(-g),
    )


# Models selectable by name in a scenario's [sensing] table; each takes the reference altitude
# (`reference_altitude`, domain units). "inverse_square" is the paper's and has none.
SENSING_MODELS: dict[str, Callable[[float], SensingModel]] = {
    "inverse_square": lambda _z_ref: inverse_square(1.0),
    "inverse_square_ref": lambda z_ref: inverse_square(z_ref, "inverse_square_ref"),
    "exponential": exponential,
}
MODELS_WITH_REFERENCE = frozenset({"inverse_square_ref", "exponential"})
