"""The fence of a polygon domain: every boundary segment, outer ring and keep-out zones alike,
is a static obstacle at its closest point, kept `fence_margin` away.

So the fence is D's outer boundary shrunk by the margin with every keep-out zone grown by it,
for convex and non-convex shapes alike (a convex decomposition would trap robots in one piece).
A rectangle keeps its exact box rows (`barriers.box_bounds`) and has no walls.

Barrier. For segment e and robot i, p_e(x) is the closest point of e to x_i (horizontally) and
h_ie = ‖x_i − p_e‖² − m², m = fence_margin. A segment is convex, so it lies behind the plane
through p_e normal to n = (x_i − p_e)/‖x_i − p_e‖, and for any step δ,
    dist(x_i + δ, e) ≥ ‖x_i − p_e‖ + nᵀδ.
With δ = dt·u_i (the filter's zero-order hold) and the row
    nᵀu_i ≥ −α(h)/(2‖x_i − p_e‖),
dist'² ≥ ‖d‖² + 2dt‖d‖nᵀu_i ≥ h + m² − dt·α(h), so h' ≥ h − dt·α(h) ≥ 0 with α capped at
h/dt: a robot that starts ≥ m from every edge stays so at every sample, as for a pair. (The row
is `obstacles`' with a still obstacle, no growth and the whole condition on the robot.) Between
two samples the robot moves dt·v at most; it cannot cross an edge while dt·v < 2m.

Corners. Where two edges meet at a corner of the fence that points into the domain (a reflex
vertex of D, or a convex vertex of a keep-out zone), both rows name the same closest point, the
vertex, and together they keep the robot on a circle of radius m around it: a convex obstacle,
which a robot slides around. In a corner that points out of the domain (a convex vertex of D),
the rows of the two edges meet at an angle less than 180°; u = 0 always meets both (h ≥ 0), so
the QP stays feasible and no robot is trapped by the rows alone. A robot stops there only where
its nominal velocity points into the corner, i.e. where the constrained gradient is zero: a
Karush-Kuhn-Tucker point of H on the fence, as at any straight stretch of the fence.

Clearance. A robot whose reported position may be off by c_i (`filter`'s clearance, as for
its pairs) keeps m = fence_margin + c_i, so that its true position keeps fence_margin. PX4
SITL showed why: with SIH's velocity estimate off by 0.4 m/s, a vehicle held at fence_margin
on its reports came 0.53 m closer to the edge while the drift compensation caught up.

Near edges only: those within m plus the distance the robot can cover in the horizon; the
rest cannot bind before the next tick.
"""

from __future__ import annotations

import numpy as np

from groundstation.coverage.domain import Domain, Polygon
from groundstation.safety.barriers import COINCIDENT, ClassK
from groundstation.safety.obstacles import ObstacleTerms


def fence_walls(domain: Domain) -> tuple[np.ndarray, np.ndarray] | None:
    """The segments to keep clear of: a polygon's every edge; none for a rectangle."""
    return domain.segments() if isinstance(domain, Polygon) else None


def wall_terms(
    positions: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    *,
    margin: float | np.ndarray,
    alpha: ClassK,
    reach: float,
    v: float,
) -> ObstacleTerms:
    """The rows of every (robot, near segment) pair; `k` is the segment's index.

    positions (N, 3) domain units; a, b (E, 2) the segments; margin: the distance to keep, one
    for all or (N,) one per robot; reach: rows for the segments closer than reach + margin_i;
    v the robots' speed bound (the bound is clipped at 4v like the obstacles', to keep the
    slack's QP well scaled).
    """
    xy = positions[:, :2]
    m = np.broadcast_to(np.asarray(margin, dtype=float), (len(xy),))
    d = b - a
    dd = np.maximum(np.sum(d * d, axis=1), 1e-300)
    f = xy[:, None, :] - a[None, :, :]  # (N, E, 2)
    t = np.clip(np.einsum("nek,ek->ne", f, d) / dd, 0.0, 1.0)
    gap = f - t[..., None] * d[None]  # x − p_e
    dist2 = np.sum(gap * gap, axis=-1)
    ego, k = np.nonzero(dist2 < ((reach + m) ** 2)[:, None])
    g = gap[ego, k]
    dist = np.sqrt(dist2[ego, k])
    margin = m[ego]
    floor = COINCIDENT * np.maximum(margin, 1e-9)
    apart = dist > floor
    safe_dist = np.where(apart, dist, floor)
    # On the edge itself (a fault: h < 0 anyway) the inward normal of the edge is the way back.
    inward = np.column_stack([-d[k, 1], d[k, 0]]) / np.sqrt(dd[k])[:, None]
    n2 = np.where(apart[:, None], g / safe_dist[:, None], inward)
    normal = np.column_stack([n2, np.zeros(len(ego))])
    h = dist * dist - margin * margin
    rate = np.maximum(alpha(h) / (2.0 * safe_dist), -4.0 * v)
    return ObstacleTerms(ego, k, h, normal, np.minimum(-rate, 4.0 * v))
