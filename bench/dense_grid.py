"""The straightforward implementation of the same formulas, as coverage code usually does it.

Area integrals are sums over the centres of a square grid of spacing h; boundary integrals are
sums over n_arc equally spaced points on each circle. Vectorised with numpy, each robot touches
only the grid block under its disk and its overlapping neighbours, so the comparison with the
exact engine is about the method, not about the language or the neighbour search.
"""

from __future__ import annotations

import numpy as np

from groundstation.coverage.engine import CoverageProblem
from groundstation.coverage.neighbours import padded_table, pairs_within


def dense_grid_evaluate(problem: CoverageProblem, pos: np.ndarray, h: float, n_arc: int) -> dict:
    """H, m_i, m_b,i, c_b,i and ∂H/∂x_i from grid and arc sums."""
    d = problem.domain
    xs = np.arange(d.x_min + h / 2, d.x_max, h)
    ys = np.arange(d.y_min + h / 2, d.y_max, h)
    p, z = pos[:, :2], pos[:, 2]
    r = problem.radius(z)
    prob = problem.sensing.prob(z)
    log_miss_i = np.log(problem.sensing.miss(z))
    n = len(pos)
    X, Y = np.meshgrid(xs, ys)
    phi = problem.density.value(X, Y)
    blocks = []
    log_miss = np.zeros_like(X)
    for i in range(n):
        cx = slice(*np.searchsorted(xs, [p[i, 0] - r[i], p[i, 0] + r[i]]))
        cy = slice(*np.searchsorted(ys, [p[i, 1] - r[i], p[i, 1] + r[i]]))
        inside = (X[cy, cx] - p[i, 0]) ** 2 + (Y[cy, cx] - p[i, 1]) ** 2 < r[i] ** 2
        blocks.append((cy, cx, inside))
        log_miss[cy, cx] += np.where(inside, log_miss_i[i], 0.0)
    H = float(np.sum(-np.expm1(log_miss) * phi) * h * h)
    mass = np.array(
        [
            np.sum(np.where(inside, np.exp(log_miss[cy, cx] - log_miss_i[i]) * phi[cy, cx], 0.0))
            * h
            * h
            for i, (cy, cx, inside) in enumerate(blocks)
        ]
    )
    nb = padded_table(n, *pairs_within(p, r))
    t = np.linspace(0.0, 2 * np.pi, n_arc, endpoint=False)
    unit = np.column_stack([np.cos(t), np.sin(t)])
    q = p[:, None, :] + r[:, None, None] * unit  # (N, n_arc, 2)
    p_nb = np.concatenate([p, [[np.inf, np.inf]]])[nb]
    r_nb = np.append(r, 0.0)[nb]
    lm_nb = np.append(log_miss_i, 0.0)[nb]
    covered = np.sum((q[:, :, None, :] - p_nb[:, None]) ** 2, axis=-1) < r_nb[:, None] ** 2
    W = np.exp(np.sum(np.where(covered, lm_nb[:, None], 0.0), axis=-1))
    w = np.where(
        d.contains(q), prob[:, None] * W * problem.density.value(q[..., 0], q[..., 1]), 0.0
    )
    ds = 2 * np.pi * r / n_arc
    mb = np.sum(w, axis=1) * ds
    first = np.sum(w[..., None] * (q - p[:, None]), axis=1) * ds[:, None]
    grad = np.column_stack(
        [first / r[:, None], problem.sensing.prob_dz(z) * mass + problem.tan_theta * mb]
    )
    safe = np.where(mb > 0, mb, 1.0)
    return {
        "H": H,
        "mass": mass,
        "boundary_mass": mb,
        "centroid": p + first / safe[:, None],
        "gradient": grad,
    }
