"""H(x), Theorem 1's per-robot quantities and the controller of eq. 9, computed exactly.

Method. Inside the domain D (a rectangle, or a polygon with holes, `domain`) the joint detection
probability is piecewise constant on the cells of the arrangement of sensing disks. With Green's
theorem, ∬_C φ dA = ∮_∂C Φ dy for any Φ with ∂Φ/∂x = φ (here Φ(x, y) = ∫_{x_min}^x φ(s, y) ds,
in closed form, see `density`). Summing over cells, each piece of a circle contributes
(w_inside − w_outside) ∫ Φ dy, and each piece of D's own boundary (oriented with D on its left:
outer ring counter-clockwise, holes clockwise) contributes w_inside ∫ Φ dy; horizontal edges have
dy = 0 and edges on x = x_min have Φ = 0, so a rectangle keeps only its right edge (`flux_mask`).
So H, every m_i, m_b,i and c_b,i are one-dimensional integrals over pieces of arcs and edges
between breakpoints: circle-circle and circle-edge crossings, and the kinks of a piecewise
density (its region edges and vertex levels, `density.Regions.kinks`). Each piece is done with
Gauss-Legendre quadrature: exponentially convergent for a smooth density, and exact to rounding
for a region density (a trigonometric polynomial on each piece). An arc piece is kept iff its
midpoint is in D; one of a circle that reaches no edge of D is all in or all out.

Per-robot cameras (Remark 2). Robot i has its own r_i = z_i tan θ_i and P_i(z_i) (`Camera`).
Derived again with those: P_N(q) = 1 − ∏_k (1 − P_k 1[q ∈ B_k]), and H = ∬_D P_N φ. Moving p_i
moves only ∂B_i ∩ D (D is fixed), across which P_N jumps by P_N − P_{N∖i} = P_i W_i, so
  ∂H/∂p_i = ∫_{∂B_i∩D} P_i W_i φ n ds = (1/r_i) ∫_{∂B_i∩D} (q − p_i) P_i W_i φ ds,
and z_i changes P_i inside B_i and the radius r_i at rate tan θ_i:
  ∂H/∂z_i = (dP_i/dz_i) ∬_{B_i∩D} W_{∖i} φ dA + tan θ_i ∫_{∂B_i∩D} P_i W_i φ ds
          = (dP_i/dz_i) m_i + tan θ_i m_b,i,
with W_{∖i}(q) = ∏_{k≠i} (1 − P_k 1[q ∈ B_k]). Each robot's P_i, r_i and tan θ_i enter only its
own terms, which is the paper's Theorem 1 with per-robot values; the tests check it against
finite differences and an independent quadrature with mixed cameras.

Weights. On an arc of circle j, let W_j = ∏ (1 − P_k) over the other disks k containing it. Then
  H      = Σ_j P_j ∫_{∂B_j∩D} W_j Φ dy + ∫_{∂D} (1 − ∏_{k covering}(1 − P_k)) Φ dy,
  m_b,j  = P_j ∫_{∂B_j∩D} W_j φ ds        (P_N − P_{N∖j} = P_j W_j on ∂B_j),
  m_i    = ∫_{∂B_i∩D} W_i Φ dy − Σ_{j≠i} P_j ∫_{∂B_j∩B_i∩D} W_{j∖i} Φ dy
           + ∫_{∂D ∩ B_i} W_{∖i} Φ dy,
where W_{j∖i} leaves out disk i. Only overlapping disks enter (Remark 1), so the cost is linear in
N at a fixed density of robots.

Edge cases (never NaN):
- a circle wholly outside the domain (its disk covers the whole domain or lies outside it): m_b = 0,
  the planar gradient is 0, the boundary centroid is undefined (`has_boundary` False; the
  centroid is reported as the robot's own position);
- zero mass under a disk (m_i ≤ 1e-12·H_max): the gain K/m_i of eq. 9 is undefined and the robot
  holds (u_nominal = 0); the gradient is still reported;
- coincident robots (same centre and radius to 1e-12 of the domain size): a point on one circle
  counts as inside the other disk iff the other robot has the lower index. The result is the
  one-sided value of a function that is not differentiable there.
Altitudes must be positive (the paper's Assumption 1): z ≤ 0 raises ValueError.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cache

import numpy as np

from groundstation.coverage.density import Density
from groundstation.coverage.domain import Domain
from groundstation.coverage.neighbours import padded_table, pairs_within
from groundstation.coverage.sensing import SensingModel

TWO_PI = 2.0 * np.pi


@dataclass(frozen=True)
class Quadrature:
    """Gauss-Legendre nodes per piece, and the longest piece: relative to the density's length
    scale (φ varies along it) and in angle (the integrands carry cos θ and sin θ)."""

    nodes: int = 10
    piece_per_scale: float = 0.5
    max_angle: float = np.pi / 4


@cache
def _gauss_legendre(n: int) -> tuple[np.ndarray, np.ndarray]:
    return np.polynomial.legendre.leggauss(n)


@dataclass(frozen=True)
class Camera:
    """One robot's camera: tan θ_i of its half-angle and its detection model g_i, P_i."""

    tan_theta: float
    model: SensingModel


@dataclass(frozen=True)
class CoverageProblem:
    """Everything but the robots' states: domain, density, sensing model, θ and the gain K.

    `cameras`: one per robot of the team (robot ids 0 … M−1), for a swarm of different drones
    (Remark 2); empty, every robot has `sensing` and `tan_theta`. Calls that take `robots` give
    the robot id of each row of their positions (None: rows 0 … N−1 are robots 0 … N−1).
    """

    domain: Domain
    density: Density
    sensing: SensingModel
    tan_theta: float
    gain: float = 1.0
    quadrature: Quadrature = field(default_factory=Quadrature)
    cameras: tuple[Camera, ...] = ()

    def camera(self, robot: int | None) -> Camera:
        """Robot `robot`'s camera; [sensing]'s for a robot without one of its own (None, or an
        id the team does not have, e.g. a vehicle that did not say which robot it is)."""
        if self.cameras and robot is not None and 0 <= robot < len(self.cameras):
            return self.cameras[robot]
        return Camera(self.tan_theta, self.sensing)

    def _cameras_of(self, n: int, robots: np.ndarray | None) -> list[Camera]:
        ids = list(range(n)) if robots is None else np.asarray(robots).reshape(-1).tolist()
        if len(ids) != n:
            raise ValueError(f"{len(ids)} robot ids for {n} positions")
        return [self.camera(int(i)) for i in ids]

    def tan_thetas(self, n: int, robots: np.ndarray | None = None) -> np.ndarray:
        """tan θ_i of n robots (N,)."""
        if not self.cameras:
            return np.full(n, self.tan_theta)
        return np.array([c.tan_theta for c in self._cameras_of(n, robots)])

    def radius(self, z: np.ndarray, robots: np.ndarray | None = None) -> np.ndarray:
        """Sensing radius r_i = z_i·tan θ_i."""
        if not self.cameras:
            return z * self.tan_theta
        return z * self.tan_thetas(np.size(z), robots).reshape(np.shape(z))

    def detection(
        self, z: np.ndarray, robots: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """P_i(z_i), 1 − P_i(z_i) and dP_i/dz_i (N,), each robot with its own model."""
        if not self.cameras:
            s = self.sensing
            return s.prob(z), s.miss(z), s.prob_dz(z)
        models = [c.model for c in self._cameras_of(len(z), robots)]
        out = np.empty((3, len(z)))
        for model in dict.fromkeys(models):
            rows = np.array([m is model for m in models])
            zr = z[rows]
            out[:, rows] = model.prob(zr), model.miss(zr), model.prob_dz(zr)
        return out[0], out[1], out[2]


@dataclass(frozen=True)
class CoverageState:
    """Result of one evaluation; arrays are indexed like the input positions (N robots)."""

    H: float
    H_max: float
    mass: np.ndarray  # (N,) m_i^p
    boundary_mass: np.ndarray  # (N,) m_b,i^p
    boundary_centroid: np.ndarray  # (N, 2) c_b,i^p; the robot's own p_i where undefined
    has_boundary: np.ndarray  # (N,) bool: m_b,i > 0, so c_b,i is defined
    gradient: np.ndarray  # (N, 3) ∂H/∂x_i
    u_nominal: np.ndarray  # (N, 3) eq. 9


def _exclusive_products(factors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Product over the last axis, and for each slot the product of all the other slots.

    Prefix and suffix products rather than a division, which would fail where a factor is 0.
    """
    ones = np.ones((*factors.shape[:-1], 1))
    before = np.cumprod(np.concatenate([ones, factors[..., :-1]], axis=-1), axis=-1)
    after = np.cumprod(np.concatenate([ones, factors[..., :0:-1]], axis=-1), axis=-1)[..., ::-1]
    return np.prod(factors, axis=-1), (before * after)[..., : factors.shape[-1]]


def _segment_crossings(
    p: np.ndarray, r: np.ndarray, a: np.ndarray, b: np.ndarray, reach: np.ndarray
) -> np.ndarray:
    """Angles (N, M) where each circle (p, r) meets a segment a→b, padded with 0 (a breakpoint
    anyway). reach (N, E): the segments each disk reaches; the others are not looked at."""
    c, e = np.nonzero(reach)
    if not len(c):
        return np.zeros((len(p), 0))
    fx, fy = a[e, 0] - p[c, 0], a[e, 1] - p[c, 1]
    dx, dy = b[e, 0] - a[e, 0], b[e, 1] - a[e, 1]
    dd = dx * dx + dy * dy
    fd = fx * dx + fy * dy
    disc = fd * fd - dd * (fx * fx + fy * fy - r[c] ** 2)
    root = np.sqrt(np.maximum(disc, 0.0))
    found = np.zeros((len(p), 2 * reach.shape[1]))
    for k, t in enumerate(((-fd - root) / dd, (-fd + root) / dd)):
        hit = (disc > 0) & (t >= 0.0) & (t <= 1.0)
        angle = np.mod(np.arctan2(fy + t * dy, fx + t * dx), TWO_PI)
        found[c, 2 * e + k] = np.where(hit, angle, 0.0)
    width = int(np.count_nonzero(found, axis=1).max())
    return np.sort(found, axis=1)[:, found.shape[1] - width :]


def _level_crossings(p: np.ndarray, r: np.ndarray, levels: np.ndarray) -> np.ndarray:
    """Angles (N, 2L) where each circle meets the lines y = levels; 0 where it does not."""
    if not len(levels):
        return np.zeros((len(p), 0))
    c = (levels[None, :] - p[:, 1:2]) / np.where(r > 0, r, 1.0)[:, None]
    hit = np.abs(c) < 1.0
    s = np.arcsin(np.clip(c, -1.0, 1.0))
    return np.concatenate(
        [np.where(hit, np.mod(s, TWO_PI), 0.0), np.where(hit, np.pi - s, 0.0)], axis=1
    )


def _kinks(problem: CoverageProblem) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where the density stops being smooth: its region edges (a, b) and its vertex levels
    y = c (where Φ kinks); none for a smooth density."""
    kinks = getattr(problem.density, "kinks", None)
    return (np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0)) if kinks is None else kinks


def evaluate(
    problem: CoverageProblem, positions: np.ndarray, robots: np.ndarray | None = None
) -> CoverageState:
    """Evaluate H and every robot's Theorem 1 quantities and eq. 9 input.

    positions: (N, 3) [x, y, z] in domain units, z > 0; robots (N,): whose camera each row has
    (see `CoverageProblem`; None: rows 0 … N−1).
    """
    pos = np.asarray(positions, dtype=float).reshape(-1, 3)
    n = len(pos)
    if n and not np.all(pos[:, 2] > 0):
        raise ValueError("every altitude must be positive (Assumption 1)")
    if not np.all(np.isfinite(pos)):
        raise ValueError("positions must be finite")
    domain, density, quad = problem.domain, problem.density, problem.quadrature
    p, z = pos[:, :2], pos[:, 2]
    tan = problem.tan_thetas(n, robots)
    r = z * tan
    prob, miss, prob_dz = problem.detection(z, robots)
    nodes, weights = _gauss_legendre(quad.nodes)
    piece = quad.piece_per_scale * density.length_scale
    tol = 1e-12 * domain.size

    # Breakpoints come from the domain's edges and the density's kinks, for the disks that
    # reach them; only circles that reach the domain's edges can leave it.
    dom_a, dom_b = domain.segments()
    kink_a, kink_b, levels = _kinks(problem)
    seg_a, seg_b = np.concatenate([dom_a, kink_a]), np.concatenate([dom_b, kink_b])
    reach = _segment_distance(p, seg_a, seg_b) < r[:, None]  # (N, E)
    dom_reach = reach[:, : len(dom_a)]

    nb = padded_table(n, *pairs_within(p, r))  # (N, K), -1 padded
    valid = nb >= 0
    # A sentinel circle far away, of radius 0 and miss probability 1, stands in for padding.
    far = np.array([[domain.x_max + 1e6 * domain.size, domain.y_max]])
    p_ext = np.concatenate([p, far])
    r_ext, miss_ext = np.append(r, 0.0), np.append(miss, 1.0)
    nb_p, nb_r = p_ext[nb], r_ext[nb]  # (N, K, 2), (N, K)

    # Breakpoints on each circle: crossings with neighbour circles and with the edge lines, plus
    # evenly spaced splits so that no piece is long relative to the density's scale.
    delta = nb_p - p[:, None, :]
    d = np.hypot(delta[..., 0], delta[..., 1])
    ri = r[:, None]
    coincident = valid & (d <= tol) & (np.abs(nb_r - ri) <= tol)
    crossing = valid & (d > tol) & (d > np.abs(ri - nb_r)) & (d < ri + nb_r)
    cos_a = np.clip((d**2 + ri**2 - nb_r**2) / (2.0 * np.where(crossing, d * ri, 1.0)), -1.0, 1.0)
    beta, alpha = np.arctan2(delta[..., 1], delta[..., 0]), np.arccos(cos_a)
    circle_angles = np.where(crossing[..., None], np.stack([beta - alpha, beta + alpha], -1), 0.0)
    n_split = max(
        int(np.ceil(TWO_PI / quad.max_angle)),
        int(np.ceil(TWO_PI * (r.max() if n else 0.0) / piece)),
    )
    splits = np.broadcast_to(np.linspace(0.0, TWO_PI, n_split + 1), (n, n_split + 1))
    angles = np.sort(
        np.concatenate(
            [
                splits,
                _segment_crossings(p, r, seg_a, seg_b, reach),
                _level_crossings(p, r, levels),
                np.mod(circle_angles.reshape(n, 2 * nb.shape[1]), TWO_PI),
            ],
            axis=1,
        ),
        axis=1,
    )
    # Pieces of arc between consecutive breakpoints, kept only where they have length and lie in
    # the domain, flattened to one axis: `owner` is the circle each piece belongs to.
    lo, hi = angles[:, :-1], angles[:, 1:]
    owner, col = np.nonzero(hi > lo)
    half, mid = 0.5 * (hi - lo)[owner, col], 0.5 * (hi + lo)[owner, col]
    mid_xy = p[owner] + r[owner, None] * np.column_stack([np.cos(mid), np.sin(mid)])
    # A circle that reaches no edge is all inside or all outside: one point decides.
    straddles = dom_reach.any(axis=1)
    keep = np.empty(len(owner), dtype=bool)
    edgy = straddles[owner]
    keep[edgy] = domain.contains(mid_xy[edgy])
    whole = domain.contains(p + r[:, None] * np.array([1.0, 0.0]))
    keep[~edgy] = whole[owner[~edgy]]
    owner, half, mid, mid_xy = owner[keep], half[keep], mid[keep], mid_xy[keep]
    rr = r[owner]

    # Which neighbour disks contain each piece, and the products of their miss probabilities.
    nb_o = nb[owner]  # (P, K)
    gap = mid_xy[:, None, :] - nb_p[owner]
    covered = np.sum(gap * gap, axis=-1) < nb_r[owner] ** 2
    covered = np.where(coincident[owner], nb_o < owner[:, None], covered)
    W, W_without = _exclusive_products(np.where(covered, miss_ext[nb_o], 1.0))  # (P,), (P, K)

    I_phi, I_F, I_rel = _arc_integrals(density, p[owner], rr, mid, half, nodes, weights)

    def per_circle(values: np.ndarray, index: np.ndarray = owner) -> np.ndarray:
        # astype: bincount of an empty selection comes back as integers
        return np.bincount(index, weights=values, minlength=n).astype(float)

    boundary_mass = prob * per_circle(W * I_phi)
    first_moment = prob[:, None] * np.column_stack(  # ∫ (q − p)(P_N − P_N∖i) φ ds
        [per_circle(W * I_rel[:, 0]), per_circle(W * I_rel[:, 1])]
    )
    own = W * I_F
    H = float(np.sum(prob[owner] * own))
    mass = per_circle(own)
    # Arcs of neighbour j inside disk i add −P_j W_{j∖i} ∫ Φ dy to m_i.
    inside = covered * W_without * (-prob[owner] * I_F)[:, None]  # (P, K)
    mass += per_circle(inside[covered], nb_o[covered])

    edge_H, edge_mass, H_max = _boundary(
        problem, p, r, miss, piece, nodes, weights, dom_reach[:, domain.flux_mask()]
    )
    H += edge_H
    mass += edge_mass

    has_boundary = boundary_mass > 1e-300
    safe_mb = np.where(has_boundary, boundary_mass, 1.0)
    centroid = np.where(has_boundary[:, None], p + first_moment / safe_mb[:, None], p)
    gradient = np.column_stack(
        [
            first_moment / np.where(r > 0, r, 1.0)[:, None],
            prob_dz * mass + tan * boundary_mass,
        ]
    )
    informed = mass > 1e-12 * H_max
    gain = np.where(informed, problem.gain / np.where(informed, mass, 1.0), 0.0)
    return CoverageState(
        H=H,
        H_max=H_max,
        mass=mass,
        boundary_mass=boundary_mass,
        boundary_centroid=centroid,
        has_boundary=has_boundary,
        gradient=gradient,
        u_nominal=gain[:, None] * gradient,
    )


_CHUNK = 2048  # pieces per block of `_arc_integrals`: its (pieces, nodes) arrays stay in cache


def _arc_integrals(
    density: Density,
    centre: np.ndarray,
    r: np.ndarray,
    mid: np.ndarray,
    half: np.ndarray,
    nodes: np.ndarray,
    weights: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gauss-Legendre along every piece of arc (centre (P, 2), radius r, angles mid ± half):
    ∫ φ ds, ∫ Φ dy and ∫ (q − centre) φ ds (P, 2), in blocks of _CHUNK pieces."""
    I_phi, I_F, I_rel = np.empty(len(r)), np.empty(len(r)), np.empty((len(r), 2))
    for k in range(0, len(r), _CHUNK):
        s = slice(k, k + _CHUNK)
        theta = mid[s, None] + half[s, None] * nodes  # (chunk, G)
        cos_t, sin_t = np.cos(theta), np.sin(theta)
        rr = r[s, None]
        phi, Phi = density.value_and_cum_x(
            centre[s, 0, None] + rr * cos_t, centre[s, 1, None] + rr * sin_t
        )
        scale = half[s] * r[s]  # ds = r dθ
        I_phi[s] = scale * (phi @ weights)
        I_F[s] = scale * ((Phi * cos_t) @ weights)  # ∫ Φ dy with dy = r cos θ dθ
        I_rel[s, 0] = scale * r[s] * ((phi * cos_t) @ weights)
        I_rel[s, 1] = scale * r[s] * ((phi * sin_t) @ weights)
    return I_phi, I_F, I_rel


def _boundary(
    problem: CoverageProblem,
    p: np.ndarray,
    r: np.ndarray,
    miss: np.ndarray,
    piece: float,
    nodes: np.ndarray,
    weights: np.ndarray,
    reach: np.ndarray,
) -> tuple[float, np.ndarray, float]:
    """Contributions of the domain's own boundary, ∫ Φ dy along each flux segment (D on its
    left): to H, to each m_i, and H_max = ∫_D φ. reach (N, E): the flux segments each disk
    reaches."""
    seg_a, seg_b = problem.domain.segments()
    flux = problem.domain.flux_mask()
    a, b = seg_a[flux], seg_b[flux]
    kink_a, kink_b, levels = _kinks(problem)
    touching = np.flatnonzero(reach.any(axis=1))
    d = b - a
    length = np.hypot(d[:, 0], d[:, 1])
    # Breakpoints in t ∈ [0, 1] along each segment: even splits (no piece long relative to the
    # density's scale), crossings with the circles and the density's edges, and its levels.
    n_split = np.maximum(1, np.ceil(length / piece).astype(int))
    k = np.arange(int(n_split.max()) + 1)
    ts = [np.minimum(k[None, :] / n_split[:, None], 1.0)]
    crossings = _t_circle(a, d, p[touching], r[touching], reach[touching].T)
    width = int(np.count_nonzero(crossings, axis=1).max(initial=0))
    ts.append(np.sort(crossings, axis=1)[:, crossings.shape[1] - width :])  # the hits, 0-padded
    if len(levels):
        ts.append(_t_segments(a, d, kink_a, kink_b))
        ts.append(_t_levels(a, d, levels))
    t = np.sort(np.concatenate(ts, axis=1), axis=1)
    lo, hi = t[:, :-1], t[:, 1:]
    edge, col = np.nonzero(hi > lo)
    half, mid = 0.5 * (hi - lo)[edge, col], 0.5 * (hi + lo)[edge, col]
    tq = mid[:, None] + half[:, None] * nodes  # (Q, G)
    xq = a[edge, 0, None] + tq * d[edge, 0, None]
    yq = a[edge, 1, None] + tq * d[edge, 1, None]
    I_F = half * d[edge, 1] * (problem.density.cum_x(xq, yq) @ weights)  # dy = d_y dt
    H_max = float(np.sum(I_F))
    mass = np.zeros(len(p))
    if len(touching) == 0:  # only circles that reach a flux segment can cover a piece of one
        return 0.0, mass, H_max
    mid_xy = a[edge] + mid[:, None] * d[edge]
    rel = mid_xy[:, None, :] - p[touching][None, :, :]
    covered = np.sum(rel * rel, axis=-1) < r[touching] ** 2  # (Q, T)
    W, W_without = _exclusive_products(np.where(covered, miss[touching], 1.0))
    mass[touching] = np.sum(covered * W_without * I_F[:, None], axis=0)
    return float(np.sum((1.0 - W) * I_F)), mass, H_max


def _t_circle(
    a: np.ndarray, d: np.ndarray, p: np.ndarray, r: np.ndarray, reach: np.ndarray
) -> np.ndarray:
    """(E, 2N): parameters t where segment a + t·d meets each circle; 0 where it does not.
    reach (E, N): the pairs to look at (a circle that does not reach a segment cannot meet it)."""
    out = np.zeros((len(a), 2 * len(p)))
    e, c = np.nonzero(reach)
    fx, fy = a[e, 0] - p[c, 0], a[e, 1] - p[c, 1]
    dx, dy = d[e, 0], d[e, 1]
    dd = dx * dx + dy * dy
    fd = fx * dx + fy * dy
    disc = fd * fd - dd * (fx * fx + fy * fy - r[c] ** 2)
    hit = disc > 0
    root = np.sqrt(np.where(hit, disc, 0.0))
    out[e, c] = np.where(hit, np.minimum(np.maximum((-fd - root) / dd, 0.0), 1.0), 0.0)
    out[e, len(p) + c] = np.where(hit, np.minimum(np.maximum((-fd + root) / dd, 0.0), 1.0), 0.0)
    return out


def _t_segments(a: np.ndarray, d: np.ndarray, c: np.ndarray, e: np.ndarray) -> np.ndarray:
    """(E, F): parameters t where segment a + t·d crosses segment c → e; 0 where it does not."""
    s = e - c  # (F, 2)
    denom = d[:, None, 0] * s[None, :, 1] - d[:, None, 1] * s[None, :, 0]
    ok = denom != 0
    safe = np.where(ok, denom, 1.0)
    w = c[None, :, :] - a[:, None, :]
    t = (w[..., 0] * s[None, :, 1] - w[..., 1] * s[None, :, 0]) / safe
    u = (w[..., 0] * d[:, None, 1] - w[..., 1] * d[:, None, 0]) / safe
    hit = ok & (t > 0) & (t < 1) & (u >= 0) & (u <= 1)
    return np.where(hit, t, 0.0)


def _t_levels(a: np.ndarray, d: np.ndarray, levels: np.ndarray) -> np.ndarray:
    """(E, L): parameters t where segment a + t·d crosses y = levels; 0 where it does not."""
    dy = np.where(d[:, 1] != 0, d[:, 1], 1.0)[:, None]
    t = (levels[None, :] - a[:, 1:2]) / dy
    return np.where((d[:, 1:2] != 0) & (t > 0) & (t < 1), t, 0.0)


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, E): distance from each point to each segment."""
    d = b - a
    dd = np.maximum(np.sum(d * d, axis=-1), 1e-300)
    f = p[:, None, :] - a[None, :, :]
    t = np.clip(np.einsum("nek,ek->ne", f, d) / dd, 0.0, 1.0)
    q = f - t[..., None] * d[None, :, :]
    return np.hypot(q[..., 0], q[..., 1])


def coverage_value(
    problem: CoverageProblem, positions: np.ndarray, robots: np.ndarray | None = None
) -> float:
    """H(x) alone."""
    return evaluate(problem, positions, robots).H
