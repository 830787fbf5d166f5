"""The safety QP on OSQP with a fixed sparsity pattern: set up once, then update values and solve.

Variables, robot-major: x = [u_x, u_y, u_z, σ] per robot (σ ≥ 0 is the robot's slack). Cost
Σ_i ‖u_i − û_i‖² + c_i·σ_i + w·σ_i². Rows:
  per robot (`box_rows` of them): σ_i in [0, 0] (slack off) or [0, ∞) (slack on); u_z in its
    bounds; n_kᵀu_xy in its bounds for each face pair k of the speed polygon;
  pair slots: n_sᵀu_ego + σ_ego ≥ b_s (eq. 13, one robot per row) or
    n_sᵀ(u_ego − u_other) + σ_ego + σ_other ≥ b_s (eq. 12, two robots per row);
  solo slots (eq. 12 only): n_sᵀu_ego + σ_ego ≥ b_s, a robot's row against an obstacle (in eq. 13
    those are ordinary slots).
A slot that carries no pair this tick is a placeholder: bounds (−∞, ∞) and its stored (nonzero)
values, so the pattern never changes when the set of pairs does; only values and bounds are
updated (`update(q, l, u, Ax)`). The pattern is built from COO triplets straight into CSC, so no
explicit zero is dropped, and `_perm` maps our layout to OSQP's CSC data order.

Eq. 13 interleaves the rows robot by robot: A and P are block diagonal with one 4-variable block
per robot, so one OSQP problem is exactly N independent QPs.

Accuracy. ADMM alone converges slowly to 1e-6; polishing (solving the KKT system on the active
set guessed from the duals) makes the result exact. OSQP polishes all blocks at once and rejects
the lot if one guess is wrong, which happens often with hundreds of blocks. So eq. 13 is polished
block by block here (`_polish_blocks`, a 4×4 system per robot, verified: primal feasibility and
multiplier signs to 1e-9, which is the KKT system of a strictly convex QP, hence the optimum).
The ladder: ADMM to EPS_LADDER[0], polish; blocks not verified go on to the next tolerance, in
the whole problem if they are many, else as a small problem of their own (the rest need no more
iterations), which also lets OSQP adapt ρ for them. Eq. 12 uses OSQP's own polishing with the
same ladder. A robot's x is used only if it comes from a solve whose status is solved (or solved
inaccurate) and either its polish was verified or it is ADMM's at the tightest rung; the filter
then still checks every row to 1e-6.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp

from groundstation.safety.active_set import (
    EQUAL,
    LOWER,
    UNUSED,
    UPPER,
    solve_kkt,
    verify,
)

VARS = 4  # u_x, u_y, u_z, σ
SLACK_WEIGHT = 1.0  # w, keeps the problem strictly convex in σ
PLACEHOLDER = np.array([0.5, 0.5, 0.5, 1.0])  # any nonzero values: the row is unbounded
EPS_LADDER = (1e-2, 1e-4, 1e-6, 1e-9)  # ADMM tolerances, tried in turn until verified
_APART = 0.25  # unverified blocks up to this fraction of the problem are solved on their own
# OSQP divides the cost by about its largest entry ‖q‖∞ (its cost scaling), so the Hessian 2I
# becomes about 2/‖q‖∞; ADMM converged fastest with ρ near that (profiled at several speeds
# and length units), so ρ = RHO_TIMES_Q/‖q‖∞, reset when it is off by more than RHO_SLACK×.
RHO_TIMES_Q = 2.0
RHO_SLACK = 2.0
SETTINGS = {
    # ρ is set from the cost, not adapted (RHO_TIMES_Q): ADMM converged 3-10× faster that way
    # than with OSQP's adaptive ρ, which also refactors whenever it moves, and runs are
    # reproducible (the adaptive interval would depend on the measured setup time).
    "rho": 1e-3,
    "adaptive_rho": False,
    "eps_prim_inf": 1e-9,
    "eps_dual_inf": 1e-9,
    "polish_refine_iter": 5,
    "max_iter": 20000,
    "warm_starting": True,
    "verbose": False,
}
SOLVED = osqp.SolverStatus.OSQP_SOLVED
SOLVED_INACCURATE = osqp.SolverStatus.OSQP_SOLVED_INACCURATE


@dataclass(frozen=True)
class QPSolution:
    """Result: OSQP status, x as (N, VARS) (None unless finite), each robot's worst row, which
    robots' x can be trusted and which is the verified (polished) optimum."""

    status: int
    x: np.ndarray | None
    robot_violation: np.ndarray  # (N,) worst bound violation of the robot's rows; inf if no x
    trusted: np.ndarray  # (N,) bool: verified polish, or OSQP's solution at the tightest rung
    polished: np.ndarray  # (N,) bool
    iterations: int


class SlotQP:
    """One OSQP problem over `n` robots with `S` pair slots (see the module docstring).

    slot_ego (S,): the robot of each slot; slot_other (S,) or None: the second robot (eq. 12).
    With `interleave` (eq. 13) slot_ego must be sorted; robots may have different slot counts.
    solo_ego (So,) or None: the robot of each solo slot (eq. 12 only), after the pair slots.
    """

    def __init__(
        self,
        n: int,
        polygon_normals: np.ndarray,
        slot_ego: np.ndarray,
        slot_other: np.ndarray | None,
        *,
        interleave: bool,
        adaptive_rho: bool = False,
        solo_ego: np.ndarray | None = None,
    ) -> None:
        if solo_ego is None:
            solo_ego = np.zeros(0, dtype=np.intp)
        if interleave and len(solo_ego):
            raise ValueError("eq. 13 takes single-robot rows as slots, not solo slots")
        self.n = n
        self.slots = len(slot_ego)
        self.solos = len(solo_ego)
        self.box_rows = 2 + len(polygon_normals)
        self.entries_per_slot = VARS if slot_other is None else 2 * VARS
        self.interleave = interleave
        self._normals = polygon_normals
        robots = np.arange(n)
        B = self.box_rows
        self.slot_count = np.bincount(slot_ego, minlength=n)
        if interleave:  # robot i's box rows, then its slots, contiguous
            first_slot = np.concatenate([[0], np.cumsum(self.slot_count)[:-1]])
            self.row_start = np.concatenate([[0], np.cumsum(B + self.slot_count)[:-1]])
            self.box_row = self.row_start[:, None] + np.arange(B)
            rank = np.arange(self.slots) - first_slot[slot_ego]
            self.slot_row = self.row_start[slot_ego] + B + rank
            # Each robot's rows as a padded (n, R) table, −1 past its own rows (for the polish).
            width = B + int(self.slot_count.max(initial=0))
            local = np.arange(width)
            self._block_rows = np.where(
                local < (B + self.slot_count)[:, None], self.row_start[:, None] + local, -1
            )
        else:
            self.box_row = robots[:, None] * B + np.arange(B)
            self.slot_row = n * B + np.arange(self.slots)
        self.solo_row = n * B + self.slots + np.arange(self.solos)
        self.m = n * B + self.slots + self.solos

        rows, cols, vals = [], [], []

        def add(r: np.ndarray, c: np.ndarray, v: np.ndarray | float) -> None:
            rows.append(r)
            cols.append(c)
            vals.append(np.broadcast_to(v, r.shape).astype(float))

        add(self.box_row[:, 0], VARS * robots + 3, 1.0)  # σ_i
        add(self.box_row[:, 1], VARS * robots + 2, 1.0)  # u_z
        for k, normal in enumerate(polygon_normals):
            for axis in (0, 1):
                if normal[axis] != 0.0:
                    add(self.box_row[:, 2 + k], VARS * robots + axis, normal[axis])
        self._slot_offset = sum(len(r) for r in rows)
        owners = [slot_ego] if slot_other is None else [slot_ego, slot_other]
        slot_r = np.repeat(self.slot_row, self.entries_per_slot)
        slot_c = np.stack([VARS * o[:, None] + np.arange(VARS) for o in owners], axis=1)
        self.placeholder = np.tile(
            np.concatenate([PLACEHOLDER, PLACEHOLDER * [-1, -1, -1, 1]][: len(owners)]),
            (self.slots, 1),
        )
        add(slot_r, slot_c.reshape(-1), self.placeholder.reshape(-1))
        self._solo_offset = sum(len(r) for r in rows)
        solo_c = VARS * solo_ego[:, None] + np.arange(VARS)
        add(np.repeat(self.solo_row, VARS), solo_c.reshape(-1), np.tile(PLACEHOLDER, self.solos))
        r, c = np.concatenate(rows), np.concatenate(cols)
        self._coo_values = np.concatenate(vals)
        order = sp.csc_matrix(
            (np.arange(1, len(r) + 1, dtype=float), (r, c)), shape=(self.m, VARS * n)
        )
        order.sort_indices()
        self._perm = order.data.astype(np.intp) - 1
        # OSQP wants a csc_matrix with 32-bit indices.
        self._A = sp.csc_matrix(
            (
                self._coo_values[self._perm],
                order.indices.astype(np.int32),
                order.indptr.astype(np.int32),
            ),
            shape=order.shape,
        )
        # Row owners for the per-robot violation (a pair row of eq. 12 belongs to both robots).
        self._owner = np.empty(self.m, dtype=np.intp)
        self._owner[self.box_row] = robots[:, None]
        self._owner[self.slot_row] = slot_ego
        self._owner[self.solo_row] = solo_ego
        self._slot_ego = slot_ego
        self._second = None if slot_other is None else (self.slot_row, slot_other)
        if interleave:  # where each COO entry sits in the robots' dense (n, R, VARS) blocks
            owner = c // VARS
            local = r - self.row_start[owner]
            width = self._block_rows.shape[1]
            self._block_index = (owner * width + local) * VARS + c % VARS

        self._p_diag = np.tile([2.0, 2.0, 2.0, 2.0 * SLACK_WEIGHT], n)
        index = np.arange(VARS * n + 1, dtype=np.int32)
        P = sp.csc_matrix((self._p_diag, index[:-1], index), shape=(VARS * n, VARS * n))
        self._l = np.zeros(self.m)
        self._u = np.zeros(self.m)
        self._eps = EPS_LADDER[0]
        self._adaptive = adaptive_rho
        self._rho = SETTINGS["rho"]
        self._solver = osqp.OSQP()
        self._solver.setup(
            P,
            np.zeros(VARS * n),
            self._A,
            self._l,
            self._u,
            eps_abs=self._eps,
            eps_rel=self._eps,
            polishing=not interleave,
            **(
                SETTINGS
                | ({"adaptive_rho": True, "adaptive_rho_interval": 25} if adaptive_rho else {})
            ),
        )

    def solve(
        self,
        q: np.ndarray,
        box_lo: np.ndarray,
        box_hi: np.ndarray,
        slot_lo: np.ndarray,
        slot_values: np.ndarray,
        needed: np.ndarray | None = None,
        *,
        first_rung: int = 0,
        warm: tuple[np.ndarray, np.ndarray] | None = None,
        solo_lo: np.ndarray | None = None,
        solo_values: np.ndarray | None = None,
    ) -> QPSolution:
        """Update this tick's values and solve, warm-started from the last solution (or `warm`).

        q: (n, VARS); box_lo, box_hi: (n, box_rows); slot_lo: (S,) (−inf for a placeholder);
        slot_values: (S, entries_per_slot) coefficients in the layout of the constructor;
        needed: (n,) bool, the robots whose result will be used (default all), for eq. 13's
        block polish (the others are reported as not polished); first_rung: where to start on
        EPS_LADDER; warm: (x (n, VARS), y (m,)) to start from; solo_lo (So,) and solo_values
        (So, VARS): the solo slots' bounds and coefficients (needed when there are solo slots).
        """
        lo, hi = self._l, self._u
        lo[self.box_row] = box_lo
        hi[self.box_row] = box_hi
        lo[self.slot_row] = slot_lo
        hi[self.slot_row] = np.inf
        values = self._coo_values
        values[self._slot_offset : self._solo_offset] = slot_values.reshape(-1)
        if self.solos:
            if solo_lo is None or solo_values is None:
                raise ValueError("this problem has solo slots: give solo_lo and solo_values")
            lo[self.solo_row] = solo_lo
            hi[self.solo_row] = np.inf
            values[self._solo_offset :] = solo_values.reshape(-1)
        self._A.data[:] = values[self._perm]
        q = q.reshape(self.n, VARS)
        if not self._adaptive:
            rho = RHO_TIMES_Q / max(float(np.abs(q).max(initial=0.0)), 1.0)
            if not self._rho / RHO_SLACK < rho < self._rho * RHO_SLACK:
                self._solver.update_settings(rho=rho)
                self._rho = rho
        self._solver.update(q=q.reshape(-1), l=lo, u=hi, Ax=self._A.data)
        if warm is not None:
            self._solver.warm_start(x=warm[0].reshape(-1), y=warm[1])
        which = np.arange(self.n) if needed is None else np.flatnonzero(needed)
        if self.interleave:
            x, status, trusted, polished, iterations = self._solve_blocks(q, which, first_rung)
        else:
            x, status, trusted, polished, iterations = self._solve_coupled(first_rung)
        self._set_eps(EPS_LADDER[0])
        if x is None:
            self._solver.warm_start(x=np.zeros(VARS * self.n), y=np.zeros(self.m))
            return QPSolution(status, None, np.full(self.n, np.inf), trusted, polished, iterations)
        violation = self._robot_violation(x)
        return QPSolution(status, x, violation, trusted, polished, iterations)

    def _rung(self, rung: int) -> tuple[int, int, np.ndarray | None, np.ndarray | None]:
        """One OSQP solve at EPS_LADDER[rung]: status, iterations, x (n, VARS) and y if usable."""
        self._set_eps(EPS_LADDER[rung])
        res = self._solver.solve(raise_error=False)
        status = int(res.info.status_val)
        usable = status in (SOLVED, SOLVED_INACCURATE) and res.x is not None
        if usable and np.all(np.isfinite(res.x)):
            return status, int(res.info.iter), res.x.reshape(self.n, VARS).copy(), res
        return status, int(res.info.iter), None, None

    def _solve_coupled(self, first_rung: int):
        """Eq. 12: OSQP's own polish, tightening until it succeeds (or the last rung)."""
        x, status, iterations = None, SOLVED, 0
        trusted = np.zeros(self.n, dtype=bool)
        polished = np.zeros(self.n, dtype=bool)
        for rung in range(first_rung, len(EPS_LADDER)):
            status, its, x_rung, res = self._rung(rung)
            iterations += its
            if x_rung is None:
                break
            x = x_rung
            if res.info.status_polish == 1:
                polished[:] = True
                break
        trusted[:] = polished.all() or (x is not None and rung == len(EPS_LADDER) - 1)
        return x, status, trusted, polished, iterations

    def _solve_blocks(self, q: np.ndarray, which: np.ndarray, first_rung: int):
        """Eq. 13: block polish after each rung; a few unverified blocks go on apart.

        A robot's x is trusted if its block polish is verified, or if it is OSQP's solution at
        the last (tightest) rung.
        """
        x, status, iterations = None, SOLVED, 0
        trusted = np.zeros(self.n, dtype=bool)
        polished = np.zeros(self.n, dtype=bool)
        for rung in range(first_rung, len(EPS_LADDER)):
            status, its, x_rung, res = self._rung(rung)
            iterations += its
            if x_rung is None:
                break
            if x is None:
                x = x_rung
            else:  # robots verified on an earlier rung keep their polished x
                x[which] = x_rung[which]
            x_pol, ok = self._polish_blocks(q, x_rung, res.y, which)
            x[which[ok]] = x_pol[ok]
            polished[which[ok]] = True
            which = which[~ok]
            if rung == len(EPS_LADDER) - 1:
                trusted[which] = True
            if not len(which) or rung == len(EPS_LADDER) - 1:
                break
            if len(which) <= _APART * self.n:
                # Blocks are independent: iterating all of them for a few stubborn ones would
                # waste the time of the rest. Solve those apart, from where they are.
                # (From their x only: with the main problem's y, whose scale is not the small
                # problem's, adaptive ρ was seen to need thousands of iterations.)
                sub = self._subproblem(which)
                slots = np.flatnonzero(np.isin(self._slot_ego, which))
                part = sub.solve(
                    q[which],
                    self._l[self.box_row[which]],
                    self._u[self.box_row[which]],
                    self._l[self.slot_row[slots]],
                    self._slot_values()[slots],
                    warm=(x[which], np.zeros(sub.m)),
                )
                iterations += part.iterations
                if part.x is not None:
                    x[which] = part.x
                trusted[which] = part.trusted
                polished[which] = part.polished
                break
        trusted |= polished
        return x, status, trusted, polished, iterations

    def _slot_values(self) -> np.ndarray:
        values = self._coo_values[self._slot_offset : self._solo_offset]
        return values.reshape(self.slots, self.entries_per_slot)

    def _subproblem(self, robots: np.ndarray) -> SlotQP:
        """A new eq. 13 problem with the blocks of `robots` only (same slots per robot).

        Small, so it can afford OSQP's adaptive ρ, which the stubborn blocks need.
        """
        return SlotQP(
            len(robots),
            self._normals,
            np.repeat(np.arange(len(robots)), self.slot_count[robots]),
            None,
            interleave=True,
            adaptive_rho=True,
        )

    def _set_eps(self, eps: float) -> None:
        if eps != self._eps:
            self._solver.update_settings(eps_abs=eps, eps_rel=eps)
            self._eps = eps

    def _robot_violation(self, x: np.ndarray) -> np.ndarray:
        ax = self._A @ x.reshape(-1)
        row_violation = np.maximum(np.maximum(self._l - ax, ax - self._u), 0.0)
        violation = np.zeros(self.n)
        np.maximum.at(violation, self._owner, row_violation)
        if self._second is not None:
            rows, other = self._second
            np.maximum.at(violation, other, row_violation[rows])
        return violation

    def _polish_blocks(
        self, q: np.ndarray, x: np.ndarray, y: np.ndarray, which: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """For the robots `which`: solve the KKT system on the active set guessed from (x, y).

        OSQP's rule guesses the active set: a row is at its lower bound if (Ax − l) < −y, at its
        upper bound if (u − Ax) < y, and an equality row always; `active_set.solve_kkt` solves
        the KKT system on it and `active_set.verify` checks the result (every row within
        KKT_TOL, the active rows met, ν of the right sign). Returns (x, verified) for `which`.
        """
        R = self._block_rows.shape[1]
        A = np.zeros(self.n * R * VARS)
        A[self._block_index] = self._coo_values
        A = A.reshape(self.n, R, VARS)[which]
        rows = self._block_rows[which]
        pad = rows < 0  # past the robot's own rows: unbounded, never active
        lo = np.where(pad, -np.inf, self._l[rows])
        hi = np.where(pad, np.inf, self._u[rows])
        yb = np.where(pad, 0.0, y[rows])
        xs, qs = x[which], q[which]
        ax = (A @ xs[..., None])[..., 0]
        equal = lo == hi
        lower = equal | ((ax - lo) < -yb)
        upper = ~lower & ((hi - ax) < yb)
        active = lower | upper
        # At most VARS rows: equality rows first, then by |y|. A degenerate vertex (more rows
        # active than variables, common at a corner of the speed polygon) still has multipliers
        # on VARS of them, and the check below tells whether this choice is one.
        priority = np.where(active, np.where(equal, -np.inf, -np.abs(yb)), np.inf)
        pick = np.argsort(priority, axis=1, kind="stable")[:, :VARS]
        r = np.arange(len(which))[:, None]
        chosen = active[r, pick]
        side = np.where(
            chosen,
            np.where(equal[r, pick], EQUAL, np.where(lower[r, pick], LOWER, UPPER)),
            UNUSED,
        )
        b = np.where(side == UPPER, hi[r, pick], lo[r, pick])
        xp, nu = solve_kkt(A[r, pick], chosen, b, qs, 1.0 / self._p_diag[:VARS])
        return xp, verify(A, lo, hi, xp, pick, side, nu)
