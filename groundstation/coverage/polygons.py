"""Building a `Polygon` domain from rings of vertices: cleaned, validated and oriented.

A ring may repeat its first vertex at the end (GeoJSON and KML do) and may run either way round.
Refused, with the ring and the vertex named: fewer than 3 distinct vertices, zero area, a
non-finite vertex, two edges of a ring that cross or touch (other than neighbours at their shared
vertex), a hole with a vertex outside the polygon or an edge crossing it, two holes that overlap.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from groundstation.coverage.domain import Polygon, ring_segments, signed_area


class ShapeError(ValueError):
    """An invalid polygon; the message is one line naming the ring, the vertex and the reason."""


def polygon_domain(
    outer: Sequence[Sequence[float]] | np.ndarray,
    holes: Sequence[Sequence[Sequence[float]] | np.ndarray] = (),
) -> Polygon:
    """The polygon `outer` with the keep-out zones `holes`; raises ShapeError if invalid."""
    rings = [clean_ring(outer, "polygon")]
    rings += [clean_ring(hole, f"holes[{k}]") for k, hole in enumerate(holes)]
    names = ["polygon", *(f"holes[{k}]" for k in range(len(holes)))]
    for ring, name in zip(rings, names, strict=True):
        _check_simple(ring, name)
    outer_ring = rings[0]
    for k, hole in enumerate(rings[1:]):
        name = names[k + 1]
        outside = ~_inside(hole, outer_ring)
        if outside.any():
            v = int(np.argmax(outside))
            raise ShapeError(f"{name}: vertex {v} {_pt(hole[v])} is not inside the polygon")
        _check_apart(hole, outer_ring, name, "the polygon")
        for m, other in enumerate(rings[1 : k + 1]):
            _check_apart(hole, other, name, names[m + 1])
            inner = _inside(hole[:1], other)[0] or _inside(other[:1], hole)[0]
            if inner:
                raise ShapeError(f"{name} and {names[m + 1]} overlap (one lies inside the other)")
    ccw = outer_ring if signed_area(outer_ring) > 0 else outer_ring[::-1]
    cw = tuple(h if signed_area(h) < 0 else h[::-1] for h in rings[1:])
    return Polygon(np.ascontiguousarray(ccw), tuple(np.ascontiguousarray(h) for h in cw))


def clean_ring(vertices: Sequence[Sequence[float]] | np.ndarray, name: str) -> np.ndarray:
    """(M, 2) float vertices without a closing repeat or consecutive duplicates."""
    ring = np.asarray(vertices, dtype=float)
    if ring.ndim != 2 or ring.shape[1] != 2:
        raise ShapeError(f"{name}: must be a list of [x, y] vertices, got shape {ring.shape}")
    bad = ~np.all(np.isfinite(ring), axis=1)
    if bad.any():
        raise ShapeError(f"{name}: vertex {int(np.argmax(bad))} is not finite")
    # Drops a vertex equal to the next one: repeats, and a closing copy of the first vertex.
    keep = np.any(ring != np.roll(ring, -1, axis=0), axis=1)
    if len(ring) and not keep.any():
        keep[0] = True
    ring = ring[keep]
    if len(ring) < 3:
        raise ShapeError(f"{name}: has {len(ring)} distinct vertices; a polygon needs at least 3")
    spread = ring - ring.mean(axis=0)
    if np.linalg.svd(spread, compute_uv=False)[-1] <= 1e-12 * float(np.abs(spread).max()):
        raise ShapeError(f"{name}: has zero area (its vertices are on one line)")
    return ring


def _pt(xy: np.ndarray) -> str:
    return f"({xy[0]:.6g}, {xy[1]:.6g})"


def _check_simple(ring: np.ndarray, name: str) -> None:
    """No two edges of the ring meet, except neighbours at their shared vertex."""
    a, b = ring_segments((ring,))
    hit = _intersect(a, b, a, b)
    m = len(ring)
    idx = np.arange(m)
    near = (np.abs(idx[:, None] - idx[None, :]) <= 1) | (
        np.abs(idx[:, None] - idx[None, :]) == m - 1
    )
    hit &= ~near
    # Neighbours may still fold back over each other: collinear and overlapping.
    fold = _collinear_overlap(a, b, np.roll(a, -1, axis=0), np.roll(b, -1, axis=0))
    if fold.any():
        v = (int(np.argmax(fold)) + 1) % m
        raise ShapeError(f"{name}: self-intersecting: the edges at vertex {v} {_pt(ring[v])} "
                         "fold back over each other")  # fmt: skip
    if hit.any():
        i, j = (int(k) for k in np.argwhere(hit)[0])
        where = _meeting_point(a[i], b[i], a[j], b[j])
        raise ShapeError(f"{name}: self-intersecting: edge {i}–{(i + 1) % m} crosses edge "
                         f"{j}–{(j + 1) % m} at {_pt(where)}")  # fmt: skip


def _check_apart(ring: np.ndarray, other: np.ndarray, name: str, other_name: str) -> None:
    a, b = ring_segments((ring,))
    c, d = ring_segments((other,))
    hit = _intersect(a, b, c, d)
    if hit.any():
        i, j = (int(k) for k in np.argwhere(hit)[0])
        where = _meeting_point(a[i], b[i], c[j], d[j])
        raise ShapeError(f"{name}: edge {i}–{(i + 1) % len(ring)} meets {other_name} at "
                         f"{_pt(where)}")  # fmt: skip


def _cross(o: np.ndarray, p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """z of (p − o) × (q − o), broadcast."""
    return (p[..., 0] - o[..., 0]) * (q[..., 1] - o[..., 1]) - (p[..., 1] - o[..., 1]) * (
        q[..., 0] - o[..., 0]
    )


def _on_segment(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Whether p, known collinear with a–b, lies within its bounding box."""
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    return np.all((p >= lo) & (p <= hi), axis=-1)


def _intersect(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(E, F): whether segment a_i b_i and segment c_j d_j share a point (touching counts)."""
    A, B = a[:, None, :], b[:, None, :]
    C, D = c[None, :, :], d[None, :, :]
    d1, d2 = _cross(C, D, A), _cross(C, D, B)
    d3, d4 = _cross(A, B, C), _cross(A, B, D)
    proper = (np.sign(d1) * np.sign(d2) < 0) & (np.sign(d3) * np.sign(d4) < 0)
    touch = (
        ((d1 == 0) & _on_segment(C, D, A))
        | ((d2 == 0) & _on_segment(C, D, B))
        | ((d3 == 0) & _on_segment(A, B, C))
        | ((d4 == 0) & _on_segment(A, B, D))
    )
    return proper | touch


def _collinear_overlap(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Consecutive edges a→b and c→d (b = c) that double back along one line."""
    direction = np.einsum("ij,ij->i", b - a, d - c)
    return (_cross(a, b, d) == 0) & (direction < 0)


def _meeting_point(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
    r, s = b - a, d - c
    denom = r[0] * s[1] - r[1] * s[0]
    if denom == 0:  # collinear: report an endpoint that lies on the other segment
        for p in (a, b, c, d):
            if _on_segment(a, b, p) and _on_segment(c, d, p):
                return p
        return a
    t = ((c[0] - a[0]) * s[1] - (c[1] - a[1]) * s[0]) / denom
    return a + t * r


def _inside(points: np.ndarray, ring: np.ndarray) -> np.ndarray:
    return Polygon(ring).contains(points)
