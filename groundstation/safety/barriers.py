"""The rows of the safety QP, each a barrier condition ḣ ≥ −α(h) for ẋ_i = u_i (paper Sec. IV).

Pairs. h_ij = ‖d‖² − d_ij² with d = x_i − x_j (3-D), ḣ_ij = 2dᵀ(u_i − u_j), d_ij = d_safe, or
d_safe + c_i + c_j when the robots carry clearances c (their position uncertainty: the barrier is
on the positions as reported, so each robot's error is added to the distance). Every row is divided
by 2‖d‖, so it reads nᵀ(u_i − u_j) ≥ −rate_ij with n = d/‖d‖ and rate_ij = α(h_ij)/(2‖d‖), a speed:
eq. 12 as is, and eq. 13 as nᵀu_i ≥ −rate_ij/2 for each of the two robots (each takes half).
Unit normals keep OSQP well scaled and make every row violation a speed.

A pair row is dropped when a robot's own rows already imply it, which is exact, not an
approximation: first when rate_ij ≥ 2·v (v = √(max_speed² + max_climb²) bounds ‖u_i‖, so
|nᵀ(u_i − u_j)| ≤ 2v), which bounds the rows to pairs closer than `redundancy_radius`; then when
the bound is below `floor`, the least nᵀu_i over the robot's speed disk and vertical bounds.

Box. Altitude floor/ceiling and geofence are barriers on the linear functions z − z_min, z_max − z,
x − x_lo, … so they give bounds on single components: u_z ≥ −α(z − z_min), u_z ≤ α(z_max − z),
u_x ≥ −α(x − x_lo), and so on. These are intersected with the speed limits: |u_z| ≤ max_climb and
a regular polygon inscribed in the disk ‖u_xy‖ ≤ max_speed (an inner approximation: never faster
than max_speed, at least cos(π/sides)·max_speed in every direction). Outside the box (after a
fault) the barrier bound asks for a return faster than allowed; it is clipped to what the speed
limits allow, so the box rows alone are always feasible and a robot outside returns at full speed.
A robot with clearance c_i (as in the pairs) keeps c_i more from each side of the geofence
(x_lo + c_i, …), so that its true position stays inside while its report is within c_i of it.
The altitude floor and ceiling take none: they limit the altitude the autopilot itself holds.

Discrete time. With a sampling period dt (zero-order hold) a linear barrier moves exactly by
dt·ḣ, and a pair barrier by 2dt·dᵀΔu + dt²‖Δu‖² ≥ 2dt·dᵀΔu. So capping α(h) at h/dt for h ≥ 0
gives h_(k+1) ≥ h_k − dt·α(h_k) ≥ 0: every barrier holds at every sample, not only in the limit
dt → 0 (for the cubic α with a large h and gain the uncapped condition can overshoot).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from groundstation.coverage.domain import Rect
from groundstation.coverage.neighbours import pairs_within
from groundstation.safety.config import SafetyConfig

SPEED_POLYGON_SIDES = 8  # a multiple of 4, so that the x and y axes are face normals
# Robots closer than this fraction of d_safe count as coincident: the pair has no direction, and
# the row uses +z for the lower index (i climbs, j descends) with ‖d‖ floored here.
COINCIDENT = 1e-9


@dataclass(frozen=True)
class ClassK:
    """α(h) = gain·h or gain·h³ (odd, so also defined for h < 0), capped at h/period_s for h ≥ 0."""

    kind: str
    gain: float
    period_s: float | None = None

    def __call__(self, h: np.ndarray) -> np.ndarray:
        h = np.asarray(h, dtype=float)
        value = self.gain * (h if self.kind == "linear" else h * h * h)
        if self.period_s is not None:
            value = np.where(h > 0, np.minimum(value, h / self.period_s), value)
        return value


@dataclass(frozen=True)
class SpeedPolygon:
    """Regular polygon inscribed in ‖u_xy‖ ≤ max_speed as two-sided rows |n_kᵀu_xy| ≤ inradius.

    normals: (R, 2) unit face normals, row 0 is +x and row R/2 is +y; square: the half side of the
    largest axis-aligned square inside, so any (u_x, u_y) with |u_x|, |u_y| ≤ square is allowed.
    """

    normals: np.ndarray
    inradius: float
    square: float

    @classmethod
    def inscribed(cls, max_speed: float, sides: int = SPEED_POLYGON_SIDES) -> SpeedPolygon:
        rows = sides // 2
        angle = np.pi * np.arange(rows) / rows
        normals = np.column_stack([np.cos(angle), np.sin(angle)])
        normals[np.abs(normals) < 1e-15] = 0.0
        inradius = max_speed * np.cos(np.pi / sides)
        square = inradius / float(np.max(np.abs(normals).sum(axis=1)))
        return cls(normals, float(inradius), square)

    @property
    def x_row(self) -> int:
        return 0

    @property
    def y_row(self) -> int:
        return len(self.normals) // 2


def speed_bound(config: SafetyConfig) -> float:
    """v, an upper bound of ‖u_i‖ for every input the filter can return."""
    return float(np.hypot(config.max_speed, config.max_climb))


def safety_reach(config: SafetyConfig) -> float:
    """3-D distance below which two robots are always neighbours: d_safe + 2·v·horizon_s.

    The issue names d_safe + 2·max_speed·horizon_s; h is 3-D, so the closing speed of a pair is
    bounded by 2·v with the climb included, which gives this (larger, so safer) set.
    """
    return config.d_safe + 2.0 * speed_bound(config) * config.horizon_s


def redundancy_radius(alpha: ClassK, d_safe: float, v: float) -> float:
    """r* with α(r² − d_safe²) = 4·r·v: a pair row is implied by the speed limits iff ‖d‖ ≥ r*.

    α(r² − d²)/r grows with r above d_safe for both class-K functions (and with the cap), so the
    root is unique; found by bisection once per filter.
    """

    def excess(r: float) -> float:
        return float(alpha(r * r - d_safe * d_safe)) - 4.0 * r * v

    lo, hi = d_safe, 2.0 * d_safe
    while excess(hi) < 0.0:
        lo, hi = hi, 2.0 * hi
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if excess(mid) < 0.0:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-12 * hi:
            break
    return hi


def neighbour_pairs(
    positions: np.ndarray, radii: np.ndarray, reach: float
) -> tuple[np.ndarray, np.ndarray]:
    """Pairs i < j whose sensing disks overlap (the paper's N_i) or that are closer than `reach`.

    positions: (N, 3); radii: (N,) sensing radii. One planar search with max(r_i, reach/2) finds
    a superset of both (max(r_i, R/2) + max(r_j, R/2) ≥ r_i + r_j and ≥ R); then the exact tests.
    """
    i, j = pairs_within(positions[:, :2], np.maximum(radii, 0.5 * reach))
    d = positions[i] - positions[j]
    planar2 = d[:, 0] ** 2 + d[:, 1] ** 2
    keep = (planar2 < (radii[i] + radii[j]) ** 2) | (planar2 + d[:, 2] ** 2 < reach * reach)
    return i[keep], j[keep]


@dataclass(frozen=True)
class PairTerms:
    """Per pair i < j: h_ij, unit normal n = (x_i − x_j)/‖·‖, rate α(h)/(2‖d‖) clipped (speeds)."""

    i: np.ndarray
    j: np.ndarray
    h: np.ndarray
    normal: np.ndarray  # (P, 3)
    rate: np.ndarray

    def needed(self, v: float) -> np.ndarray:
        """Mask of the rows the speed limits do not already imply (rate < 2v)."""
        return self.rate < 2.0 * v


def pair_terms(
    positions: np.ndarray,
    i: np.ndarray,
    j: np.ndarray,
    d_safe: float,
    alpha: ClassK,
    v: float,
    clearance: np.ndarray | None = None,
) -> PairTerms:
    """Barrier values and rows of the pairs (i, j); positions (N, 3).

    clearance (N,): each robot's extra distance (its position uncertainty); pair (i, j) then
    keeps d_safe + c_i + c_j instead of d_safe (None: 0 for all). The rate is clipped below at
    −4v: a pair already inside its distance may ask for a separation no input allows; clipping
    keeps it infeasible (so the slack of the fallback decides) but well scaled.
    """
    d = positions[i] - positions[j]
    dist = np.sqrt(np.einsum("ij,ij->i", d, d))
    if clearance is not None:
        d_safe = d_safe + clearance[i] + clearance[j]
    h = dist * dist - d_safe * d_safe
    floor = COINCIDENT * d_safe
    apart = dist > floor
    safe_dist = np.where(apart, dist, floor)
    normal = np.where(apart[:, None], d / safe_dist[:, None], np.array([0.0, 0.0, 1.0]))
    rate = np.maximum(alpha(h) / (2.0 * safe_dist), -4.0 * v)
    return PairTerms(i, j, h, normal, rate)


def floor(normal: np.ndarray, lo_z: np.ndarray, hi_z: np.ndarray, max_speed: float) -> np.ndarray:
    """min of nᵀu over ‖u_xy‖ ≤ max_speed, lo_z ≤ u_z ≤ hi_z, per row: a row nᵀu ≥ b with b at or
    below it is implied (the disk contains the speed polygon, so this holds for the polygon too).

    normal (P, 3); lo_z, hi_z (P,) the vertical bounds of each row's robot.
    """
    planar = np.hypot(normal[:, 0], normal[:, 1])
    return -max_speed * planar + np.minimum(normal[:, 2] * lo_z, normal[:, 2] * hi_z)


def min_barrier(n: int, pairs: PairTerms) -> np.ndarray:
    """(n,) min over the pairs of each robot of h_ij; +inf for a robot in no pair ('alone')."""
    out = np.full(n, np.inf)
    np.minimum.at(out, pairs.i, pairs.h)
    np.minimum.at(out, pairs.j, pairs.h)
    return out


@dataclass(frozen=True)
class BoxBounds:
    """Per robot bounds of the single-robot rows: z row and the speed polygon's rows.

    lo, hi: (N, 1 + R), column 0 is u_z, column 1 + k is n_kᵀu_xy. outside: (N,) the robot is
    below the floor, above the ceiling or outside the fence (some box barrier is negative).
    """

    lo: np.ndarray
    hi: np.ndarray
    outside: np.ndarray


def box_bounds(
    positions: np.ndarray,
    config: SafetyConfig,
    fence: Rect,
    alpha: ClassK,
    polygon: SpeedPolygon,
    clearance: np.ndarray | None = None,
) -> BoxBounds:
    """Bounds from altitude floor/ceiling, geofence and speed limits (see the module docstring);
    clearance (N,): robot i keeps c_i more from the geofence (None: 0)."""
    n = len(positions)
    x, y, z = positions.T
    inset = np.zeros(n) if clearance is None else clearance
    rows = len(polygon.normals)
    lo = np.empty((n, 1 + rows))
    hi = np.empty((n, 1 + rows))
    c = config.max_climb
    lo[:, 0] = np.clip(-alpha(z - config.z_min), -c, c)
    hi[:, 0] = np.clip(alpha(config.z_max - z), -c, c)
    lo[:, 1:] = -polygon.inradius
    hi[:, 1:] = polygon.inradius
    s, r = polygon.square, polygon.inradius
    x_lo, x_hi = fence.x_min + inset, fence.x_max - inset
    y_lo, y_hi = fence.y_min + inset, fence.y_max - inset
    for col, coord, low, high in (
        (1 + polygon.x_row, x, x_lo, x_hi),
        (1 + polygon.y_row, y, y_lo, y_hi),
    ):
        lo[:, col] = np.maximum(-r, np.minimum(-alpha(coord - low), s))
        hi[:, col] = np.minimum(r, np.maximum(alpha(high - coord), -s))
    outside = (z < config.z_min) | (z > config.z_max)
    outside |= (x < x_lo) | (x > x_hi) | (y < y_lo) | (y > y_hi)
    return BoxBounds(lo, hi, outside)
