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
    _segments: tuple[np.ndarray, np.ndarray] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (self.x_min < self.x_max and self.y_min < self.y_max):
            raise ValueError(f"empty rectangle {self}")
        object.__setattr__(self, "_segments", ring_segments(self.rings))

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
        return self._segments

    def flux_mask(self) -> np.ndarray:
        return _RIGHT_EDGE


@dataclass(frozen=True)
class Polygon:
    """A simple polygon (convex or not) with optional holes, each hole inside it and the holes
    apart. Build it with `polygon_domain` (which validates and orients the rings); the rings here
    are already oriented: `outer` counter-clockwise, every hole clockwise, no repeated vertex."""

    outer: np.ndarray  # (M, 2)
    holes: tuple[np.ndarray, ...] = ()
    _box: Rect = field(init=False, repr=False, compare=False)
    _segments: tuple[np.ndarray, np.ndarray] = field(init=False, repr=False, compare=False)
    _slabs: Slabs = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        lo, hi = self.outer.min(axis=0), self.outer.max(axis=0)
        object.__setattr__(self, "_box", Rect(lo[0], hi[0], lo[1], hi[1]))
        object.__setattr__(self, "_segments", ring_segments(self.rings))
        object.__setattr__(self, "_slabs", Slabs(*self._segments))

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
        odd = self._slabs.crossings(xy.reshape(-1, 2)) % 2 == 1
        return odd.reshape(xy.shape[:-1]) & self._box.contains(xy)

    def segments(self) -> tuple[np.ndarray, np.ndarray]:
        return self._segments

    def flux_mask(self) -> np.ndarray:
        a, b = self._segments
        return (a[:, 1] != b[:, 1]) & ~((a[:, 0] == self.x_min) & (b[:, 0] == self.x_min))


Domain = Rect | Polygon
_RIGHT_EDGE = np.array([False, True, False, False])  # of `Rect.rings`: the flux segment


def signed_area(ring: np.ndarray) -> float:
    """Shoelace area: positive for a counter-clockwise ring."""
    x, y = ring[:, 0], ring[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def ring_segments(rings: tuple[np.ndarray, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Every ring's edges as start points (E, 2) and end points (E, 2)."""
    return (np.concatenate(rings), np.concatenate([np.roll(ring, -1, axis=0) for ring in rings]))


class Slabs:
    """The edges (a, b) sorted into horizontal slabs between consecutive vertex heights, so that a
    ray from a point towards +x is tested against the few edges of its slab, not all of them."""

    def __init__(self, a: np.ndarray, b: np.ndarray) -> None:
        self.a, self.b = a, b
        self.levels = np.unique(np.concatenate([a[:, 1], b[:, 1]]))
        mid = 0.5 * (self.levels[:-1] + self.levels[1:])
        spans = (a[:, 1] > mid[:, None]) != (b[:, 1] > mid[:, None])  # (S, E)
        width = max(1, int(spans.sum(axis=1).max(initial=0)))
        # Each slab's edges, padded with -1; an edge spans its slab's open interval, and the
        # half-open rule (a vertex counts once) then agrees with it on the slab's lower level.
        order = np.argsort(~spans, axis=1, kind="stable")[:, :width]
        self.edges = np.where(np.take_along_axis(spans, order, axis=1), order, -1)

    def spanning(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For heights y (P,): the edges (P, K) that span each (valid (P, K); padding is edge 0,
        not valid) and where each crosses the line, x_e(y) (P, K)."""
        slab = np.searchsorted(self.levels, y, side="right") - 1
        inside = (slab >= 0) & (slab < len(self.edges))
        idx = self.edges[np.minimum(np.maximum(slab, 0), len(self.edges) - 1)]  # (P, K)
        valid = (idx >= 0) & inside[:, None]
        e = np.where(valid, idx, 0)
        ax, ay, bx, by = self.a[e, 0], self.a[e, 1], self.b[e, 0], self.b[e, 1]
        dy = np.where(by != ay, by - ay, 1.0)
        return valid, e, ax + (y[:, None] - ay) * (bx - ax) / dy

    def crossings(self, points: np.ndarray) -> np.ndarray:
        """(P,) how many edges a ray from each point towards +x crosses (0 outside the slabs)."""
        valid, _e, x_cross = self.spanning(points[:, 1])
        return np.count_nonzero(valid & (points[:, :1] < x_cross), axis=1)
