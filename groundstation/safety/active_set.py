"""Eq. 13's per-robot QPs as dense blocks, solved exactly by a batched primal active-set method.

In eq. 13 each robot's QP is its own: x = [u_x, u_y, u_z, σ], cost ½xᵀPx + qᵀx with P diagonal
(P = diag(2, 2, 2, 2w) for ‖u − û‖² + c·σ + w·σ²), rows lo_k ≤ a_kᵀx ≤ hi_k (its box rows, then
its slots; a padding row is unbounded). Stacked as (N, R, VARS) arrays, all robots take each step
of the method at once.

Method: the primal active-set method for convex QPs (Nocedal & Wright, Numerical Optimization,
Algorithm 16.3) from a feasible point. Each step solves the equality-constrained QP on the working
set W (at most VARS independent rows, `solve_kkt`), then either moves towards its solution until
the first row outside W blocks (that row joins W), or, when it is already there, drops the row of
W whose multiplier has the wrong sign; with none, x is optimal. A block that has not finished
after `rounds` steps, or whose start is not feasible, is left to the caller (OSQP).

Every finished block is checked by `verify`, as OSQP's polished blocks are: all rows met, the
rows of W held with equality and their multipliers of the right sign, each to KKT_TOL. For a
strictly convex QP those are the KKT conditions, so a verified x is the optimum, whatever path
led to it.
"""

from __future__ import annotations

import numpy as np

KKT_TOL = 1e-9  # primal and dual-sign tolerance of a verified block
_ZERO_STEP = 1e-13  # a row the step approaches slower than this (relative) does not block it
_STILL = 1e-11  # a step this small (relative to the point and the cost) is none: check multipliers
_NU_TOL = 1e-12  # a multiplier this far on the wrong side is round-off, not a reason to drop
# Side of a working-set slot: unused, at the lower bound, at the upper bound, an equality row.
UNUSED, LOWER, UPPER, EQUAL = 0, 1, 2, 3


def solve_kkt(
    rows: np.ndarray, used: np.ndarray, b: np.ndarray, q: np.ndarray, p_inv: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """x and ν of min ½xᵀPx + qᵀx s.t. a_kᵀx = b_k for the used rows of each block.

    rows (M, V, V): up to V rows per block; used (M, V); b (M, V); q (M, V); p_inv (V,) = 1/diag P.
    Stationarity Px + q + Aᵀν = 0 gives x = −P⁻¹(q + Aᵀν) and ν = −(AP⁻¹Aᵀ)⁻¹(b + AP⁻¹q);
    an unused slot gets ν = 0. So a row at its lower bound of an optimum has ν ≤ 0, at its upper
    bound ν ≥ 0.
    """
    A = rows * used[..., None]
    Ap = A * p_inv
    At = A.transpose(0, 2, 1)
    G = Ap @ At + np.eye(A.shape[-1]) * ~used[:, None, :]
    rhs = -(np.where(used, b, 0.0) + (Ap @ q[..., None])[..., 0])
    try:
        nu = np.linalg.solve(G, rhs[..., None])[..., 0]
    except np.linalg.LinAlgError:  # dependent rows somewhere: least squares for all
        nu = (np.linalg.pinv(G) @ rhs[..., None])[..., 0]
    return -(q + (At @ nu[..., None])[..., 0]) * p_inv, nu


def verify(
    A: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    x: np.ndarray,
    pick: np.ndarray,
    side: np.ndarray,
    nu: np.ndarray,
) -> np.ndarray:
    """(M,) whether x (M, V) meets the KKT conditions of its block to KKT_TOL.

    A (M, R, V), lo and hi (M, R): the blocks; pick (M, V) the rows of the working set and side
    (M, V) how each is held (UNUSED, LOWER, UPPER, EQUAL); nu (M, V) their multipliers.
    """
    ax = (A @ x[..., None])[..., 0]
    feasible = np.all((ax >= lo - KKT_TOL) & (ax <= hi + KKT_TOL), axis=1)
    r = np.arange(len(x))[:, None]
    bound = np.where(side == UPPER, hi[r, pick], lo[r, pick])
    held = (side == UNUSED) | (np.abs(ax[r, pick] - bound) <= KKT_TOL)
    sign = ((side != LOWER) | (nu <= KKT_TOL)) & ((side != UPPER) | (nu >= -KKT_TOL))
    return feasible & np.all(held & sign, axis=1) & np.all(np.isfinite(x), axis=1)


def solve_blocks(
    A: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    q: np.ndarray,
    p_diag: np.ndarray,
    start: np.ndarray,
    rounds: int,
) -> tuple[np.ndarray, np.ndarray]:
    """The optimum of each block, and (M,) which blocks finished and were verified.

    A (M, R, V), lo and hi (M, R) (±inf for no bound); q (M, V); p_diag (V,) > 0; start (M, V) a
    feasible point of each block (a block whose start is not feasible to KKT_TOL is not solved).
    """
    m, rows, v = A.shape
    if rows < v:  # fewer rows than variables: pad with unbounded ones (W holds up to V rows)
        A = np.concatenate([A, np.zeros((m, v - rows, v))], axis=1)
        lo = np.concatenate([lo, np.full((m, v - rows), -np.inf)], axis=1)
        hi = np.concatenate([hi, np.full((m, v - rows), np.inf)], axis=1)
    p_inv = 1.0 / p_diag
    x = start.astype(float, copy=True)
    r_all = np.arange(m)
    ax = (A @ x[..., None])[..., 0]
    running = np.all((ax >= lo - KKT_TOL) & (ax <= hi + KKT_TOL), axis=1)
    # W starts with the equality rows (σ held at 0), at most V of them.
    equal = lo == hi
    order = np.argsort(~equal, axis=1, kind="stable")[:, :v]
    pick = order.copy()
    side = np.where(equal[r_all[:, None], order], EQUAL, UNUSED)
    nu = np.zeros((m, v))
    done = np.zeros(m, dtype=bool)
    for _ in range(rounds):
        live = np.flatnonzero(running & ~done)
        if not len(live):
            break
        Al, pk, sd = A[live], pick[live], side[live]
        rl = np.arange(len(live))[:, None]
        b = np.where(sd == UPPER, hi[live][rl, pk], lo[live][rl, pk])
        target, nu_l = solve_kkt(Al[rl, pk], sd != UNUSED, b, q[live], p_inv)
        nu[live] = nu_l
        xl = x[live]
        step = target - xl

        # Move towards the working set's optimum; the first row outside W that blocks joins W.
        # A row the step does not approach (to round-off) does not block: one parallel to a row
        # of W would make W dependent.
        ap = (Al @ step[..., None])[..., 0]
        ax = (Al @ xl[..., None])[..., 0]
        in_w = np.zeros(ap.shape, dtype=bool)
        # Only the used slots: an unused one keeps a stale row number (the start's order, or a
        # row dropped), and writing False there would take that row out of W if it is in W again.
        used_r, used_c = np.nonzero(sd != UNUSED)
        in_w[used_r, pk[used_r, used_c]] = True
        lo_l, hi_l = lo[live], hi[live]
        # Round-off in the step scales with the point and with the cost (−q/P, up to 1e4 for
        # the slack's price), not with the point alone.
        size = np.maximum(np.max(np.abs(xl), axis=1), np.max(np.abs(q[live] * p_inv), axis=1))
        tiny = _ZERO_STEP * (1.0 + size)[:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            t_lo = np.where(~in_w & (ap < -tiny) & np.isfinite(lo_l), (lo_l - ax) / ap, np.inf)
            t_hi = np.where(~in_w & (ap > tiny) & np.isfinite(hi_l), (hi_l - ax) / ap, np.inf)
        t = np.maximum(np.minimum(t_lo, t_hi), 0.0)
        row = np.argmin(t, axis=1)
        alpha = t[rl[:, 0], row]
        free = sd == UNUSED
        # A step of round-off size is none: x is at the working set's optimum already (as at a
        # vertex, where V rows of W fix it); the multipliers decide.
        still = np.max(np.abs(step), axis=1) <= _STILL * (1.0 + size)
        blocked = ~still & (alpha < 1.0)
        # A row blocks but W has no room (its rows were not independent): leave it to OSQP.
        running[live[blocked & ~free.any(axis=1)]] = False
        blocked &= free.any(axis=1)
        moved = np.where(blocked[:, None], xl + np.minimum(alpha, 1.0)[:, None] * step, target)
        x[live] = np.where(still[:, None], xl, moved)
        hit, slot = live[blocked], np.argmax(free, axis=1)[blocked]
        pick[hit, slot] = row[blocked]
        at_lo = t_lo[rl[:, 0], row] <= t_hi[rl[:, 0], row]
        side[hit, slot] = np.where(at_lo[blocked], LOWER, UPPER)

        # At the working set's optimum: drop the row whose multiplier is most wrong, or finish.
        reached = ~blocked & running[live]
        wrong = np.where(sd == LOWER, nu_l, np.where(sd == UPPER, -nu_l, 0.0))
        worst = np.argmax(wrong, axis=1)
        finished = reached & (wrong[rl[:, 0], worst] <= _NU_TOL)
        drop = reached & ~finished
        side[live[drop], worst[drop]] = UNUSED
        done[live[finished]] = True
    solved = done & verify(A, lo, hi, x, pick, side, nu)
    return x, solved
