"""An independent reference for the engine on polygon domains: adaptive quadrature by slices.

Area integrals (H, m_i, H_max): for each y the line crosses D, the disks and the density's
regions at points found here from the shapes themselves; between two crossings the weight is
constant, and ∫ φ dx is Φ(x_b) − Φ(x_a) (Φ checked against quadrature of φ in the tests). The
integral over y is scipy's adaptive `quad` between every y where the arrangement changes
(vertices, disk tops and bottoms, circle-circle and circle-edge crossings).

Arc integrals (m_b,i, the boundary centroid): `quad` in θ around each circle between the angles
where the weight changes, located by sampling the circle densely and bisecting: no crossing
formula shared with the engine.
"""

from __future__ import annotations

import itertools

import numpy as np
from scipy.integrate import quad

from groundstation.coverage.engine import CoverageProblem

QUAD = {"epsabs": 1e-12, "epsrel": 1e-11, "limit": 400}


def edge_distance(domain, xy: np.ndarray) -> np.ndarray:
    """(N,) distance from each point to the nearest edge of a polygon domain (its fence's
    oracle in the closed-loop tests)."""
    a, b = domain.segments()
    d = b - a
    f = xy[:, None, :] - a[None]
    t = np.clip(np.einsum("nek,ek->ne", f, d) / np.sum(d * d, axis=1), 0.0, 1.0)
    return np.min(np.linalg.norm(f - t[..., None] * d, axis=-1), axis=1)


def _segments(problem: CoverageProblem) -> tuple[np.ndarray, np.ndarray]:
    a, b = problem.domain.segments()
    kinks = getattr(problem.density, "kinks", None)
    if kinks is not None:
        a, b = np.concatenate([a, kinks[0]]), np.concatenate([b, kinks[1]])
    return a, b


def _y_events(problem: CoverageProblem, p: np.ndarray, r: np.ndarray) -> np.ndarray:
    a, b = _segments(problem)
    ys = [a[:, 1], b[:, 1], p[:, 1] - r, p[:, 1] + r]
    for i in range(len(p)):  # circle-circle crossings
        for j in range(i + 1, len(p)):
            d = np.linalg.norm(p[j] - p[i])
            if abs(r[i] - r[j]) < d < r[i] + r[j]:
                x = (d * d + r[i] ** 2 - r[j] ** 2) / (2 * d)
                h = np.sqrt(max(r[i] ** 2 - x * x, 0.0))
                u = (p[j] - p[i]) / d
                for s in (-1, 1):
                    ys.append([p[i, 1] + x * u[1] + s * h * u[0]])
        for e in range(len(a)):  # circle-segment crossings
            d, f = b[e] - a[e], a[e] - p[i]
            A, B, C = d @ d, 2 * f @ d, f @ f - r[i] ** 2
            disc = B * B - 4 * A * C
            if disc > 0:
                for t in ((-B - np.sqrt(disc)) / (2 * A), (-B + np.sqrt(disc)) / (2 * A)):
                    if 0 <= t <= 1:
                        ys.append([a[e, 1] + t * d[1]])
    dom = problem.domain
    y = np.concatenate([np.atleast_1d(v) for v in ys])
    return np.unique(np.clip(y, dom.y_min, dom.y_max))


def area_integral(problem: CoverageProblem, positions: np.ndarray, weight) -> float:
    """∬_D weight(covered) φ dA; weight maps (M, N) bools (point m in disk n) to (M,)."""
    p, z = positions[:, :2], positions[:, 2]
    r = problem.radius(z)
    a, b = _segments(problem)
    dom = problem.domain

    def line(y: float) -> float:
        xs = [np.array([dom.x_min, dom.x_max])]
        spans = (a[:, 1] - y) * (b[:, 1] - y) <= 0
        dy = b[spans, 1] - a[spans, 1]
        ok = dy != 0
        xs.append(a[spans][ok, 0] + (y - a[spans][ok, 1]) * (b[spans][ok, 0] - a[spans][ok, 0])
                  / dy[ok])  # fmt: skip
        reach = r**2 - (y - p[:, 1]) ** 2
        hit = reach > 0
        half = np.sqrt(reach[hit])
        xs += [p[hit, 0] - half, p[hit, 0] + half]
        x = np.unique(np.clip(np.concatenate(xs), dom.x_min, dom.x_max))
        mid = 0.5 * (x[1:] + x[:-1])
        pts = np.column_stack([mid, np.full_like(mid, y)])
        covered = np.sum((pts[:, None, :] - p[None]) ** 2, axis=-1) < r**2
        w = weight(covered) * problem.domain.contains(pts)
        Phi = problem.density.cum_x(x, np.full_like(x, y))
        return float(np.sum(w * np.diff(Phi)))

    ys = _y_events(problem, p, r)
    return float(sum(quad(line, lo, hi, **QUAD)[0] for lo, hi in itertools.pairwise(ys)))


def reference_H(problem: CoverageProblem, positions: np.ndarray) -> float:
    P = problem.detection(positions[:, 2])[0]
    return area_integral(problem, positions, lambda c: 1.0 - np.prod(np.where(c, 1 - P, 1.0), 1))


def reference_H_max(problem: CoverageProblem, positions: np.ndarray) -> float:
    return area_integral(problem, positions, lambda c: np.ones(len(c)))


def reference_mass(problem: CoverageProblem, positions: np.ndarray, i: int) -> float:
    """m_i = ∬_{B_i ∩ D} Π_{j≠i} (1 − P_j 1_j) φ dA."""
    P = problem.detection(positions[:, 2])[0]
    others = np.arange(len(positions)) != i

    def weight(c: np.ndarray) -> np.ndarray:
        return c[:, i] * np.prod(np.where(c[:, others], 1 - P[others], 1.0), axis=1)

    return area_integral(problem, positions, weight)


def reference_boundary(problem: CoverageProblem, positions: np.ndarray, i: int):
    """(m_b,i, ∫_{∂B_i ∩ D} (q − p_i) (P_N − P_{N∖i}) φ ds), by quadrature in θ."""
    p, z = positions[:, :2], positions[:, 2]
    r = problem.radius(z)
    P = problem.detection(z)[0]
    others = np.arange(len(p)) != i

    def integrand_weight(theta: np.ndarray) -> np.ndarray:
        q = p[i] + r[i] * np.column_stack([np.cos(theta), np.sin(theta)])
        inside = np.sum((q[:, None, :] - p[None, others]) ** 2, axis=-1) < r[others] ** 2
        w = P[i] * np.prod(np.where(inside, 1 - P[others], 1.0), axis=1)
        return w * problem.domain.contains(q), q

    piecewise = getattr(problem.density, "kinks", None) is not None

    def key(theta: np.ndarray) -> np.ndarray:
        """What must stay constant on a piece: the weight, and φ too if it is piecewise."""
        w, q = integrand_weight(theta)
        return w * (problem.density.value(q[:, 0], q[:, 1]) + 1.0 if piecewise else 1.0)

    samples = np.linspace(0.0, 2 * np.pi, 40001)
    values = key(samples)
    cuts = [0.0, 2 * np.pi]
    for k in np.flatnonzero(values[1:] != values[:-1]):
        lo, hi = samples[k], samples[k + 1]
        for _ in range(60):  # bisect to the change
            m = 0.5 * (lo + hi)
            (lo, hi) = (m, hi) if key(np.array([m]))[0] == values[k] else (lo, m)
        cuts.append(0.5 * (lo + hi))
    cuts = np.unique(cuts)

    def f(theta: float, k: int) -> float:
        w, q = integrand_weight(np.array([theta]))
        phi = problem.density.value(q[:, 0], q[:, 1])[0]
        factor = (1.0, q[0, 0] - p[i, 0], q[0, 1] - p[i, 1])[k]
        return float(w[0] * phi * factor * r[i])

    out = [
        sum(quad(f, lo, hi, args=(k,), **QUAD)[0] for lo, hi in itertools.pairwise(cuts))
        for k in range(3)
    ]
    return out[0], np.array(out[1:])
