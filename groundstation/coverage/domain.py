"""The coverage domain D: an axis-aligned rectangle, or a simple polygon with holes (keep-out
zones), in domain units.

Both give the engine the same three things:
- `contains(xy)`: closed-set membership (for a polygon, the even-odd rule over every ring; a
  point on an edge may fall either way, which the engine never depends on);
- `segments()`: every boundary segment (a, b), oriented with D on the left (outer ring
  counter-clockwise, holes clockwise), to clip the sensing circles with;
- `flux_mask()`: which of those segments have a ∮ Φ dy that can be non-zero, with
  Φ(x, y) = ∫_{x_min}^x φ ds: horizontal ones have dy = 0 and vertical ones on x = x_min
  have Φ = 0, so a rectangle keeps only its right edge.
The bounding box (x_min … y_max, width, height, size) is the densities' frame and the figures'.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Rect:
    """Axis-aligned rectangle [x_min, x_max] × [y_min, y_max]."""

    x_min: float
    x_max: float
    y_min: float
    y_max: float

    def __post_init__(self) -> None:
        if not (self.x_min < self.x_max and self.y_min < self.y_max):
            raise ValueError(f"empty rectangle {self}")

    @property
    def width(self) -> float:
        return self.x_max - self.x_min

    @property
    def height(self) -> float:
        return self.y_max - self.y_min

    @property
    def size(self) -> float:
        """Length of the diagonal, the domain's characteristic size."""
        return float(np.hypot(self.width, self.height))

    @property
    def bbox(self) -> Rect:
        return self

    @property
    def area(self) -> float:
        return self.width * self.height

    @property
    def rings(self) -> tuple[np.ndarray, ...]:
        """The boundary as one counter-clockwise ring of corners (M, 2)."""
        x0, x1, y0, y1 = self.x_min, self.x_max, self.y_min, self.y_max
        return (np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]),)

    def contains(self, xy: np.ndarray) -> np.ndarray:
        """Closed-set membership of points `xy` (..., 2)."""
        x, y = xy[..., 0], xy[..., 1]
        return (x >= self.x_min) & (x <= self.x_max) & (y >= self.y_min) & (y <= self.y_max)

    def segments(self) -> tuple[np.ndarray, np.ndarray]:
        return ring_segments(self.rings)

    def flux_mask(self) -> np.ndarray:
        return np.array([False, True, False, False])  # the right edge of `rings`


@dataclass(frozen=True)
class Polygon:
    """A simple polygon (convex or not) with optional holes, each hole inside it and the holes
    apart. Build it with `polygon_domain` (which validates and orients the rings); the rings here
    are already oriented: `outer` counter-clockwise, every hole clockwise, no repeated vertex."""

    outer: np.ndarray  # (M, 2)
    holes: tuple[np.ndarray, ...] = ()
    _box: Rect = field(init=False, repr=False, compare=False)
    _segments: tuple[np.ndarray, np.ndarray] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        lo, hi = self.outer.min(axis=0), self.outer.max(axis=0)
        object.__setattr__(self, "_box", Rect(lo[0], hi[0], lo[1], hi[1]))
        object.__setattr__(self, "_segments", ring_segments(self.rings))

    @property
    def rings(self) -> tuple[np.ndarray, ...]:
        return (self.outer, *self.holes)

    @property
    def bbox(self) -> Rect:
        return self._box

    x_min = property(lambda self: self._box.x_min)
    x_max = property(lambda self: self._box.x_max)
    y_min = property(lambda self: self._box.y_min)
    y_max = property(lambda self: self._box.y_max)
    width = property(lambda self: self._box.width)
    height = property(lambda self: self._box.height)
    size = property(lambda self: self._box.size)

    @property
    def area(self) -> float:
        return float(sum(signed_area(ring) for ring in self.rings))

    def contains(self, xy: np.ndarray) -> np.ndarray:
        """Membership of points `xy` (..., 2) by the even-odd rule over every ring."""
        xy = np.asarray(xy, dtype=float)
        a, b = self._segments
        return _crossings(xy.reshape(-1, 2), a, b).reshape(xy.shape[:-1]) & self._box.contains(xy)

    def segments(self) -> tuple[np.ndarray, np.ndarray]:
        return self._segments

    def flux_mask(self) -> np.ndarray:
        a, b = self._segments
        return (a[:, 1] != b[:, 1]) & ~((a[:, 0] == self.x_min) & (b[:, 0] == self.x_min))


Domain = Rect | Polygon


def signed_area(ring: np.ndarray) -> float:
    """Shoelace area: positive for a counter-clockwise ring."""
    x, y = ring[:, 0], ring[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def ring_segments(rings: tuple[np.ndarray, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Every ring's edges as start points (E, 2) and end points (E, 2)."""
    return (np.concatenate(rings), np.concatenate([np.roll(ring, -1, axis=0) for ring in rings]))


def _crossings(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Whether a ray from each point towards +x crosses the segments an odd number of times."""
    x, y = points[:, :1], points[:, 1:]
    spans = (a[:, 1] > y) != (b[:, 1] > y)  # (P, E); half-open, so a vertex counts once
    dy = np.where(spans, b[:, 1] - a[:, 1], 1.0)
    x_cross = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / dy
    return (np.count_nonzero(spans & (x < x_cross), axis=1) % 2).astype(bool)
