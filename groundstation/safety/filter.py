"""The safety filter: every nominal velocity passes through it (paper Sec. IV, eqs. 12 and 13).

`SafetyFilter(config, domain, period_s=None)` keeps its OSQP problems between ticks.
- `filter(positions, u_nominal, radii, obstacles=None)`: the whole fleet, in the configured mode.
- `filter_robot(position, u_nominal, radius, neighbour_positions, neighbour_radii,
  obstacles=None)`: eq. 13 for one robot from its neighbours' states only (the decentralised
  agent's call). Given the same neighbours and obstacles it returns what `filter` returns for
  that robot in decentralized mode.
`obstacles` (`Obstacles`): vehicles that do not take our inputs, with their measured velocities.
Each robot near one takes the whole barrier condition against it (`obstacles` derives the row),
in both modes; in centralized mode those rows are single-robot rows of eq. 12.

Neighbours N_i: robots whose sensing disks overlap robot i's (the paper's set), plus every robot
closer (3-D) than `safety_reach` = d_safe + 2·v·horizon_s, since two low robots can be dangerously
close with disjoint disks. Centralized mode (eq. 12) couples every pair; it keeps the rows of all
pairs closer than the redundancy radius r* (farther ones are implied by the speed limits, see
`barriers`), so it is eq. 12 over all pairs, exactly. Pair and obstacle rows ask for
PAIR_MARGIN = 1e-9 more than the barrier condition where that keeps u = 0 feasible, so round-off
cannot leave a pair on the wrong side.

Solvers. Eq. 13's QPs are per robot: the batched active-set method of `active_set` solves them
first, and a result is used only when it meets its KKT conditions to 1e-9 (then it is the
optimum); robots it has not finished after `active_set_rounds` steps go to OSQP (`qp`), as do
eq. 12's coupled rows.

Per robot result:
- "inactive": û_i already satisfies every row; u_safe = û_i exactly (decentralized), or the
  centralized solution moved it by less than 1e-7·max(1, ‖û_i‖∞);
- "active": the QP changed the input and every row holds (to 1e-6, speed units);
- "infeasible": the fallback was used, in one of two ways.
  Slack: a robot with a barrier already negative (inside d_safe of someone, below the floor,
  above the ceiling or outside the fence), or with an obstacle row that u = 0 does not meet (an
  obstacle coming at it), may have no input satisfying all rows. For exactly those robots the
  slack σ_i ≥ 0 is switched on in every pair and obstacle row: it costs c_i·σ_i + σ_i² with
  c_i = 1e3·(v + ‖û_i‖), an exact penalty, so σ_i = 0 whenever the rows can be met and otherwise
  the robot leaves as fast as its limits allow, violating its collision rows (one σ_i for all of
  them) as little as possible. Speed, altitude and fence rows are never relaxed (they are always
  feasible, `barriers`). A polygon's wall rows (`walls`) are single-robot rows like an
  obstacle's: a robot found inside the fence's margin may take the slack while it leaves. Every
  other robot's QP is feasible at u = 0 (all its barriers are ≥ 0 and no obstacle row asks it to
  move), so the problem always is. Status "infeasible" iff
  σ_i > 1e-6; `counters.obstacle_infeasible` counts those that had an obstacle row.
  Hover: if OSQP's result cannot be trusted for a robot (`qp`: no solved status, or neither a
  verified polish nor the tightest tolerance; or a row of it violated by more than 1e-6, or x not
  finite), the robot gets u = 0, which satisfies
  its half of every pair row with h ≥ 0 and every box row inside the box (not an obstacle row
  that asks it to move: against a moving obstacle hover is the last resort, not a safe input).
  In centralized mode the rows couple robots, so an untrusted result makes every robot hover.
min_barrier_i = min of h_ij over the pairs the filter considered (N_i, and in centralized mode
also the robots within r*) and of h_ik over its obstacle neighbours (on the obstacle's margin
D(τ), see `obstacles`); +inf when there are none ("alone"). Each h is on the distance its row
keeps: d_safe, plus c_i + c_j for robots given clearances.

Clearance. The barriers act on positions as the vehicles report them, so a robot whose report
may be off by c_i (its position uncertainty) is given clearance c_i: pair (i, j) keeps
d_safe + c_i + c_j, robot i keeps d_safe + c_i from an obstacle (plus the obstacle's margin)
and fence_margin + c_i from the fence (the box sides and the walls of a polygon domain). The
true distance then stays ≥ d_safe, and the true position inside the fence, while each report is
within its c of the truth. The filter is built for clearances up to `max_clearance`, which sizes
its neighbour reach and r*.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import StrEnum

import numpy as np

from groundstation.coverage.domain import Domain
from groundstation.coverage.neighbours import pairs_within
from groundstation.safety.active_set import solve_blocks
from groundstation.safety.barriers import (
    BoxBounds,
    ClassK,
    PairTerms,
    SpeedPolygon,
    box_bounds,
    floor,
    min_barrier,
    neighbour_pairs,
    pair_terms,
    redundancy_radius,
    safety_reach,
    speed_bound,
)
from groundstation.safety.config import SafetyConfig
from groundstation.safety.obstacles import Obstacles, ObstacleTerms, obstacle_terms
from groundstation.safety.qp import (
    PLACEHOLDER,
    SLACK_WEIGHT,
    SOLVED_INACCURATE,
    VARS,
    QPSolution,
    SlotQP,
)
from groundstation.safety.walls import fence_walls, wall_terms

ACCEPT_TOL = 1e-6  # largest row violation (speed units) accepted from OSQP
# Pair rows ask for this much more (speed units, see `_with_margin`), so that round-off in a
# verified solution (about 1e-13) never leaves a pair on the wrong side of its barrier condition.
PAIR_MARGIN = 1e-9
SLACK_TOL = 1e-6  # σ_i above this marks the robot infeasible
SLACK_COST = 1e3  # c_i = SLACK_COST·(v + ‖û_i‖)
UNCHANGED_TOL = 1e-7  # centralized: ‖u_i − û_i‖∞ below this·max(1, ‖û_i‖∞) counts as inactive
ACTIVE_SET_ROUNDS = 16  # eq. 13: steps of the active-set pass before OSQP takes over a robot
_GROWTH = 1.25  # eq. 13: slot capacity grows by this factor when a tick needs more
_LOOKAHEAD_S = 0.25  # eq. 12: slots cover the pairs that may need a row this soon


class FilterStatus(StrEnum):
    INACTIVE = "inactive"
    ACTIVE = "active"
    INFEASIBLE = "infeasible"


_STATUS = (FilterStatus.INACTIVE, FilterStatus.ACTIVE, FilterStatus.INFEASIBLE)


@dataclass(frozen=True)
class FilterCounters:
    """Cumulative since the filter was made; robot counts are robot-ticks."""

    ticks: int = 0
    solves: int = 0  # OSQP solves (none on ticks where û was safe or the active-set pass did all)
    exact: int = 0  # robot-ticks of eq. 13 solved by the active-set pass, without OSQP
    setups: int = 0  # OSQP setups: the first solve, and when the pattern had to grow
    active: int = 0
    infeasible: int = 0  # robot-ticks on a fallback, slack or hover
    relaxed: int = 0  # ... of which solved with σ_i > SLACK_TOL
    hovered: int = 0  # ... of which given u = 0
    inaccurate: int = 0  # solves accepted as "solved inaccurate" after the residual check
    obstacle_infeasible: int = 0  # infeasible robot-ticks of robots with an obstacle row


@dataclass(frozen=True)
class FilterResult:
    """One tick. u_safe (N, 3) units/s; min_barrier (N,) units², +inf when alone; slack (N,)."""

    u_safe: np.ndarray
    min_barrier: np.ndarray
    status: tuple[FilterStatus, ...]
    slack: np.ndarray
    counters: FilterCounters


@dataclass(frozen=True)
class _Rows:
    """Single-robot rows for the robots 0 … n_ego − 1: nᵀu_ego ≥ b (eq. 13 halves, obstacles)."""

    ego: np.ndarray
    normal: np.ndarray
    bound: np.ndarray

    def __add__(self, other: _Rows) -> _Rows:
        return _Rows(
            np.concatenate([self.ego, other.ego]),
            np.concatenate([self.normal, other.normal]),
            np.concatenate([self.bound, other.bound]),
        )

    def met(self, u: np.ndarray) -> np.ndarray:
        """(rows,) whether u (N, 3) meets each row."""
        return np.einsum("ij,ij->i", self.normal, u[self.ego]) >= self.bound


_NO_ROWS = _Rows(np.zeros(0, dtype=np.intp), np.zeros((0, 3)), np.zeros(0))


class SafetyFilter:
    """Stateful barrier filter; `period_s` (the control period) caps α at h/period_s."""

    def __init__(
        self,
        config: SafetyConfig,
        domain: Domain,
        *,
        period_s: float | None = None,
        max_clearance: float = 0.0,
        active_set_rounds: int = ACTIVE_SET_ROUNDS,
    ) -> None:
        """``max_clearance``: the largest per-robot clearance `filter` will be given (units);
        the neighbour reach and r* are sized for pairs that keep d_safe + 2·max_clearance.
        ``active_set_rounds``: eq. 13's steps of the active-set pass (`active_set`) before a
        robot goes to OSQP; 0 sends every robot to OSQP."""
        if period_s is not None and not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s must be positive, got {period_s}")
        if not (math.isfinite(max_clearance) and max_clearance >= 0):
            raise ValueError(f"max_clearance must be ≥ 0, got {max_clearance}")
        if active_set_rounds < 0:
            raise ValueError(f"active_set_rounds must be ≥ 0, got {active_set_rounds}")
        self.config = config
        self.max_clearance = max_clearance
        self.active_set_rounds = active_set_rounds
        self.fence = config.fence(domain)
        self.walls = fence_walls(domain)
        self.alpha = ClassK(config.alpha, config.alpha_gain, period_s)
        self.polygon = SpeedPolygon.inscribed(config.max_speed)
        self.v = speed_bound(config)
        self.reach = safety_reach(config) + 2.0 * max_clearance
        self.r_star = redundancy_radius(self.alpha, config.d_safe + 2.0 * max_clearance, self.v)
        self._counters = FilterCounters()
        self._fleet_qp: SlotQP | None = None
        self._robot_qp: SlotQP | None = None
        self._pattern = np.zeros(0, dtype=np.int64)  # centralized: pair codes i·N + j of the slots
        self._solo_capacity = 0  # centralized: obstacle-row slots per robot

    @property
    def counters(self) -> FilterCounters:
        return self._counters

    def filter(
        self,
        positions: np.ndarray,
        u_nominal: np.ndarray,
        radii: np.ndarray,
        *,
        obstacles: Obstacles | None = None,
        clearance: np.ndarray | None = None,
    ) -> FilterResult:
        """Filter every robot's nominal input.

        positions (N, 3) domain units; u_nominal (N, 3) units/s; radii (N,) sensing radii;
        obstacles: vehicles to keep clear of that do not take our inputs (None: no obstacles);
        clearance (N,): each robot's extra distance in [0, max_clearance] (None: 0), so that
        pair (i, j) keeps d_safe + c_i + c_j, obstacles d_safe + c_i plus their margin, and the
        fence fence_margin + c_i.
        """
        pos, u_nom, radii = _check(positions, u_nominal, radii)
        extra = self._clearance(clearance, len(pos))
        n = len(pos)
        centralized = self.config.mode == "centralized"
        # Eq. 12 needs every pair closer than r*, which may reach beyond N_i.
        reach = max(self.reach, self.r_star) if centralized else self.reach
        i, j = neighbour_pairs(pos, radii, reach)
        terms = pair_terms(pos, i, j, self.config.d_safe, self.alpha, self.v, extra)
        barrier = min_barrier(n, terms)
        obstacle = self._obstacle_terms(pos, radii, obstacles, barrier, extra)
        if n == 0:
            return self._result(u_nom.copy(), barrier, np.zeros(n, dtype=np.intp), np.zeros(n))
        box = box_bounds(pos, self.config, self.fence, self.alpha, self.polygon, extra)
        terms, obstacle = self._enforced(pos, terms, obstacle)
        obstacle = self._with_walls(pos, obstacle, extra)
        solo = _obstacle_rows(obstacle, box, self.config.max_speed)
        candidates = _candidates(n, terms, box, obstacle)
        if centralized:
            return self._centralized(pos, u_nom, terms, solo, box, barrier, candidates)
        rows = _split_rows(terms, self.v, box, self.config.max_speed)
        return self._decentralized(u_nom, rows, solo, box, barrier, candidates, fleet=True)

    def _clearance(self, clearance: np.ndarray | None, n: int) -> np.ndarray | None:
        if clearance is None:
            return None
        extra = np.asarray(clearance, dtype=float)
        if extra.shape != (n,) or not np.all(np.isfinite(extra)):
            raise ValueError(f"clearance must be finite with shape ({n},), got {extra.shape}")
        if np.any(extra < 0) or np.any(extra > self.max_clearance):
            raise ValueError(f"clearance must be in [0, {self.max_clearance:g}]")
        return extra

    def _obstacle_terms(
        self,
        pos: np.ndarray,
        radii: np.ndarray,
        obstacles: Obstacles | None,
        barrier: np.ndarray,
        clearance: np.ndarray | None,
    ) -> ObstacleTerms | None:
        """The robots' rows against `obstacles`; their h also lowers `barrier` (in place)."""
        if obstacles is None or not len(obstacles):
            return None
        c = self.config
        extra = None if clearance is None else clearance[: len(pos)]
        terms = obstacle_terms(
            pos, radii, obstacles, d_safe=c.d_safe, accel=c.obstacle_accel,
            horizon_s=c.horizon_s, alpha=self.alpha, v=self.v, clearance=extra,
        )  # fmt: skip
        np.minimum.at(barrier, terms.ego, terms.h)
        return terms

    def _with_walls(
        self, pos: np.ndarray, obstacle: ObstacleTerms | None, clearance: np.ndarray | None
    ) -> ObstacleTerms | None:
        """The obstacle rows and the fence's wall rows (`walls`), whatever the mode: the fence
        is always on, each robot at fence_margin plus its clearance. Walls do not lower the
        barrier: that is the collision margin."""
        if self.walls is None:
            return obstacle
        c = self.config
        margin = c.fence_margin if clearance is None else c.fence_margin + clearance
        walls = wall_terms(
            pos, *self.walls, margin=margin, alpha=self.alpha, v=self.v,
            reach=2.0 * self.v * c.horizon_s,
        )  # fmt: skip
        if obstacle is None:
            return walls
        return ObstacleTerms(*(np.concatenate([x, y]) for x, y in zip(
            (obstacle.ego, obstacle.k, obstacle.h, obstacle.normal, obstacle.bound),
            (walls.ego, walls.k, walls.h, walls.normal, walls.bound), strict=True)))  # fmt: skip

    def _enforced(
        self, pos: np.ndarray, terms: PairTerms, obstacle: ObstacleTerms | None
    ) -> tuple[PairTerms, ObstacleTerms | None]:
        """The collision rows to enforce: none when mode is "off" (the limits stay on)."""
        if self.config.mode != "off":
            return terms, obstacle
        none = np.zeros(0, dtype=np.intp)
        return pair_terms(pos, none, none, self.config.d_safe, self.alpha, self.v), None

    def filter_robot(
        self,
        position: np.ndarray,
        u_nominal: np.ndarray,
        radius: float,
        neighbour_positions: np.ndarray,
        neighbour_radii: np.ndarray,
        *,
        obstacles: Obstacles | None = None,
        clearance: np.ndarray | None = None,
    ) -> FilterResult:
        """Eq. 13 for one robot from its neighbours' states (any superset of N_i will do).

        position (3,), u_nominal (3,), radius: the robot's; neighbour_positions (K, 3) and
        neighbour_radii (K,): the others it knows of, which filter their inputs too; obstacles:
        those that do not (any superset of the near ones); clearance (1 + K,): the robot's own
        then its neighbours' (None: 0), as in `filter`. Returns a FilterResult of length 1.
        Uses eq. 13 whatever the mode ("off": the limits alone, no collision rows).
        """
        nb = np.asarray(neighbour_positions, dtype=float).reshape(-1, 3)
        pos, u_nom, radii = _check(
            np.vstack([np.reshape(position, (1, 3)), nb]),
            np.reshape(u_nominal, (1, 3)),
            np.concatenate([[radius], np.reshape(neighbour_radii, -1)]),
            n_ego=1,
        )
        # The same tests as `pairs_within`, so that the fleet and the robot agree on N_i.
        delta = pos[1:] - pos[0]
        planar2 = np.sum(delta[:, :2] ** 2, axis=1)
        near = (planar2 < (radii[0] + radii[1:]) ** 2) | (np.sum(delta**2, axis=1) < self.reach**2)
        j = 1 + np.flatnonzero(near)
        i = np.zeros(len(j), dtype=np.intp)
        extra = self._clearance(clearance, len(pos))
        terms = pair_terms(pos, i, j, self.config.d_safe, self.alpha, self.v, extra)
        barrier = np.array([terms.h.min() if len(j) else np.inf])
        obstacle = self._obstacle_terms(pos[:1], radii[:1], obstacles, barrier, extra)
        terms, obstacle = self._enforced(pos, terms, obstacle)
        own = None if extra is None else extra[:1]
        obstacle = self._with_walls(pos[:1], obstacle, own)
        box = box_bounds(pos[:1], self.config, self.fence, self.alpha, self.polygon, own)
        rows = _split_rows(terms, self.v, box, self.config.max_speed)
        solo = _obstacle_rows(obstacle, box, self.config.max_speed)
        candidates = _candidates(1, terms, box, obstacle)
        return self._decentralized(u_nom, rows, solo, box, barrier, candidates, fleet=False)

    # -- eq. 13 ---------------------------------------------------------------------------------

    def _decentralized(
        self,
        u_nom: np.ndarray,
        pair_rows: _Rows,
        solo: _Rows,
        box: BoxBounds,
        barrier: np.ndarray,
        candidates: np.ndarray,
        *,
        fleet: bool,
    ) -> FilterResult:
        """Eq. 13: the pair halves and the obstacle rows are all single-robot rows (slots)."""
        n = len(u_nom)
        rows = pair_rows + solo
        feasible = _box_feasible(u_nom, box, self.polygon)
        feasible[rows.ego[~rows.met(u_nom)]] = False
        code = np.where(feasible, 0, 1)
        if feasible.all():
            return self._result(u_nom.copy(), barrier, code, np.zeros(n))

        degree = np.bincount(rows.ego, minlength=n)
        cost = self._cost(u_nom)
        box_lo, box_hi = self._box_rows(box, candidates)
        x, trusted = np.zeros((n, VARS)), np.zeros(n, dtype=bool)
        if self.active_set_rounds:
            which = np.flatnonzero(~feasible)
            x[which], trusted[which] = self._exact(rows, degree, cost, box_lo, box_hi, which)
            self._count(exact=int(trusted.sum()))
        rest = ~feasible & ~trusted
        if rest.any():
            # OSQP solves every robot that needs the QP, as it would without the pass, so that
            # the robots the pass leaves get exactly what OSQP alone gives them (solved apart,
            # a few stubborn blocks fared worse); those the pass solved keep its optimum.
            qp = self._slot_qp(n, degree, fleet)
            x_qp, trusted_qp = self._osqp(qp, rows, degree, cost, box_lo, box_hi, ~feasible)
            x[rest], trusted[rest] = x_qp[rest], trusted_qp[rest]
        u, slack = x[:, :3].copy(), np.maximum(x[:, 3], 0.0)
        hover = ~trusted & ~feasible
        u[hover] = 0.0
        slack[hover] = 0.0
        u[feasible] = u_nom[feasible]  # the optimum is û itself
        relaxed = ~hover & ~feasible & (slack > SLACK_TOL)
        code[relaxed | hover] = 2
        self._count(relaxed=int(relaxed.sum()), hovered=int(hover.sum()))
        return self._result(u, barrier, code, np.where(relaxed, slack, 0.0), solo)

    def _exact(
        self,
        rows: _Rows,
        degree: np.ndarray,
        cost: np.ndarray,
        box_lo: np.ndarray,
        box_hi: np.ndarray,
        which: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Eq. 13 for the robots `which` by the active-set method: (x (M, VARS), verified (M,)).

        Each block has the rows of `qp` in its order (σ, u_z, the speed polygon, then the
        robot's slots) and starts from a feasible point: u in its box rows nearest 0 (0 unless
        the robot is outside them; the speed polygon always holds it, see `barriers`), σ as
        small as its slots allow (0 unless the slack is on).
        """
        m, box = len(which), box_lo.shape[1]
        local = np.full(len(degree), -1)
        local[which] = np.arange(m)
        mine = local[rows.ego] >= 0
        ego = local[rows.ego[mine]]
        order = np.argsort(ego, kind="stable")
        ego = ego[order]
        count = np.bincount(ego, minlength=m)
        rank = np.arange(len(ego)) - np.concatenate([[0], np.cumsum(count)[:-1]])[ego]
        width = box + int(count.max(initial=0))
        A = np.zeros((m, width, VARS))
        A[:, 0, 3] = 1.0  # σ
        A[:, 1, 2] = 1.0  # u_z
        A[:, 2:box, :2] = self.polygon.normals
        A[ego, box + rank, :3] = rows.normal[mine][order]
        A[ego, box + rank, 3] = 1.0
        lo, hi = np.full((m, width), -np.inf), np.full((m, width), np.inf)
        lo[:, :box], hi[:, :box] = box_lo[which], box_hi[which]
        lo[ego, box + rank] = rows.bound[mine][order]
        start = np.zeros((m, VARS))
        for axis, col in ((0, 2 + self.polygon.x_row), (1, 2 + self.polygon.y_row), (2, 1)):
            start[:, axis] = np.clip(0.0, lo[:, col], hi[:, col])
        slot_values = (A[:, box:, :3] @ start[:, :3, None])[..., 0]
        need = np.max(lo[:, box:] - slot_values, axis=1, initial=0.0)
        start[:, 3] = np.where(hi[:, 0] > 0.0, need, 0.0)
        p_diag = np.array([2.0, 2.0, 2.0, 2.0 * SLACK_WEIGHT])
        return solve_blocks(A, lo, hi, cost[which], p_diag, start, self.active_set_rounds)

    def _slot_qp(self, n: int, degree: np.ndarray, fleet: bool) -> SlotQP:
        """The eq. 13 OSQP problem, kept between ticks; set up again when a robot needs more
        slots than it has."""
        qp = self._fleet_qp if fleet else self._robot_qp
        qp = qp if qp is not None and qp.n == n else None
        need = int(degree.max(initial=0))
        capacity = int(qp.slot_count[0]) if qp is not None and n else 0
        if qp is None or need > capacity:
            # The same number of slots for every robot (a robot's neighbours change every tick,
            # the largest count slowly), grown geometrically so OSQP rarely sets up again.
            # Per-robot counts were tried: far fewer rows, but a setup every few ticks.
            capacity = max(need, 1, math.ceil(_GROWTH * capacity))
            slot_ego = np.repeat(np.arange(n), capacity)
            qp = SlotQP(n, self.polygon.normals, slot_ego, None, interleave=True)
            self._count(setups=1)
            if fleet:
                self._fleet_qp = qp
            else:
                self._robot_qp = qp
        return qp

    def _osqp(
        self,
        qp: SlotQP,
        rows: _Rows,
        degree: np.ndarray,
        cost: np.ndarray,
        box_lo: np.ndarray,
        box_hi: np.ndarray,
        needed: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Eq. 13 on OSQP for the robots `needed`: x (N, VARS) and which robots to trust."""
        order = np.argsort(rows.ego, kind="stable")
        ego = rows.ego[order]
        first_slot = np.concatenate([[0], np.cumsum(qp.slot_count)[:-1]])
        first_row = np.concatenate([[0], np.cumsum(degree)[:-1]])
        slot = first_slot[ego] + np.arange(len(ego)) - first_row[ego]
        values = qp.placeholder.copy()
        values[slot, :3] = rows.normal[order]
        slot_lo = np.full(qp.slots, -np.inf)
        slot_lo[slot] = rows.bound[order]
        sol = qp.solve(cost, box_lo, box_hi, slot_lo, values, needed)
        self._count(solves=1)
        u, slack, trusted = self._accept(sol, qp.n)
        return np.column_stack([u, slack]), trusted

    # -- eq. 12 ---------------------------------------------------------------------------------

    def _centralized(
        self,
        pos: np.ndarray,
        u_nom: np.ndarray,
        terms: PairTerms,
        solo: _Rows,
        box: BoxBounds,
        barrier: np.ndarray,
        candidates: np.ndarray,
    ) -> FilterResult:
        n = len(pos)
        keep = terms.needed(self.v)
        i, j, normal = terms.i[keep], terms.j[keep], terms.normal[keep]
        bound = _with_margin(-terms.rate[keep])
        speed = self.config.max_speed
        implied = floor(normal, box.lo[i, 0], box.hi[i, 0], speed) + floor(
            -normal, box.lo[j, 0], box.hi[j, 0], speed
        )
        keep = bound > implied
        i, j, normal, bound = i[keep], j[keep], normal[keep], bound[keep]
        du = u_nom[i] - u_nom[j]
        if (
            _box_feasible(u_nom, box, self.polygon).all()
            and np.all(np.einsum("ij,ij->i", normal, du) >= bound)
            and solo.met(u_nom).all()
        ):
            return self._result(u_nom.copy(), barrier, np.zeros(n, dtype=np.intp), np.zeros(n))

        codes = i.astype(np.int64) * n + j
        slot = np.searchsorted(self._pattern, codes)
        known = slot < len(self._pattern)
        known[known] = self._pattern[slot[known]] == codes[known]
        degree = np.bincount(solo.ego, minlength=n)
        need = int(degree.max(initial=0))
        qp = self._fleet_qp
        if qp is None or qp.n != n or not known.all() or need > self._solo_capacity:
            # Slots for every pair that could need a row within _LOOKAHEAD_S at the largest
            # closing speed, so that the pattern rarely has to grow; obstacle rows get the
            # same number of slots per robot, grown geometrically (as eq. 13's slots).
            ahead = self.r_star + 2.0 * self.v * _LOOKAHEAD_S
            ai, aj = pairs_within(pos, np.full(n, 0.5 * ahead))
            self._pattern = np.union1d(codes, ai.astype(np.int64) * n + aj)
            pi, pj = self._pattern // n, self._pattern % n
            if need > self._solo_capacity:
                self._solo_capacity = max(need, math.ceil(_GROWTH * self._solo_capacity))
            solo_ego = np.repeat(np.arange(n), self._solo_capacity)
            qp = self._fleet_qp = SlotQP(
                n, self.polygon.normals, pi, pj, interleave=False, solo_ego=solo_ego
            )
            self._count(setups=1)
            slot = np.searchsorted(self._pattern, codes)
        values = qp.placeholder.copy()
        values[slot, 0:3] = normal
        values[slot, 4:7] = -normal
        slot_lo = np.full(qp.slots, -np.inf)
        slot_lo[slot] = bound
        order = np.argsort(solo.ego, kind="stable")
        ego = solo.ego[order]
        first_row = np.concatenate([[0], np.cumsum(degree)[:-1]])
        solo_slot = ego * self._solo_capacity + np.arange(len(ego)) - first_row[ego]
        solo_values = np.tile(PLACEHOLDER, (qp.solos, 1))
        solo_values[solo_slot, :3] = solo.normal[order]
        solo_lo = np.full(qp.solos, -np.inf)
        solo_lo[solo_slot] = solo.bound[order]

        sol = qp.solve(
            self._cost(u_nom),
            *self._box_rows(box, candidates),
            slot_lo,
            values,
            solo_lo=solo_lo,
            solo_values=solo_values,
        )
        u, slack, trusted = self._accept(sol, n)
        if not trusted.all():
            u[:] = 0.0
            slack[:] = 0.0
            code = np.full(n, 2)
            self._count(solves=1, hovered=n)
            return self._result(u, barrier, code, slack, solo)
        change = np.max(np.abs(u - u_nom), axis=1)
        code = np.where(change <= UNCHANGED_TOL * np.maximum(1.0, np.max(np.abs(u_nom), 1)), 0, 1)
        relaxed = candidates & (slack > SLACK_TOL)
        code[relaxed] = 2
        self._count(solves=1, relaxed=int(relaxed.sum()))
        return self._result(u, barrier, code, np.where(relaxed, slack, 0.0), solo)

    # -- shared ---------------------------------------------------------------------------------

    def _cost(self, u_nom: np.ndarray) -> np.ndarray:
        """q of ‖u − û‖² + c·σ: (−2û, c) per robot, also where σ is held at 0 (OSQP scales the
        cost by its largest entry, so c sets the scale its ρ was tuned for; see `qp.SETTINGS`)."""
        q = np.empty((len(u_nom), VARS))
        q[:, :3] = -2.0 * u_nom
        q[:, 3] = SLACK_COST * (self.v + np.linalg.norm(u_nom, axis=1))
        return q

    def _box_rows(self, box: BoxBounds, candidates: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of the per-robot rows: σ (slack on for the candidates), u_z, speed polygon."""
        n = len(candidates)
        lo = np.concatenate([np.zeros((n, 1)), box.lo], axis=1)
        hi = np.concatenate([np.where(candidates, np.inf, 0.0)[:, None], box.hi], axis=1)
        return lo, hi

    def _accept(self, sol: QPSolution, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """u, σ and which robots' results can be trusted (see the module docstring)."""
        if sol.x is None:
            return np.zeros((n, 3)), np.zeros(n), np.zeros(n, dtype=bool)
        if sol.status == SOLVED_INACCURATE:
            self._count(inaccurate=1)
        trusted = sol.trusted & (sol.robot_violation <= ACCEPT_TOL)
        return sol.x[:, :3].copy(), np.maximum(sol.x[:, 3], 0.0), trusted

    def _count(self, **increments: int) -> None:
        c = self._counters
        self._counters = replace(c, **{k: getattr(c, k) + v for k, v in increments.items()})

    def _result(
        self,
        u: np.ndarray,
        barrier: np.ndarray,
        code: np.ndarray,
        slack: np.ndarray,
        solo: _Rows = _NO_ROWS,
    ) -> FilterResult:
        """`solo`: the obstacle rows, to count the infeasible robots that had one."""
        infeasible = code == 2
        self._count(
            ticks=1,
            active=int(np.sum(code == 1)),
            infeasible=int(infeasible.sum()),
            obstacle_infeasible=int(np.unique(solo.ego[infeasible[solo.ego]]).size),
        )
        status = tuple(_STATUS[c] for c in code.tolist())
        return FilterResult(u, barrier, status, slack, self._counters)


def _check(
    positions: np.ndarray, u_nominal: np.ndarray, radii: np.ndarray, n_ego: int | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    pos = np.asarray(positions, dtype=float)
    u_nom = np.asarray(u_nominal, dtype=float)
    r = np.asarray(radii, dtype=float)
    n = len(pos) if n_ego is None else n_ego
    if pos.ndim != 2 or pos.shape[1] != 3 or u_nom.shape != (n, 3) or r.shape != (len(pos),):
        raise ValueError(
            f"expected positions (N, 3), u_nominal (N, 3), radii (N,); got {pos.shape}, "
            f"{u_nom.shape}, {r.shape}"
        )
    for name, value in (("positions", pos), ("u_nominal", u_nom), ("radii", r)):
        if not np.all(np.isfinite(value)):
            raise ValueError(f"{name} must be finite")
    return pos, u_nom, r


def _split_rows(terms: PairTerms, v: float, box: BoxBounds, max_speed: float) -> _Rows:
    """Eq. 13's halves of the pair rows, for the robots of `box`, less the implied ones."""
    keep = terms.needed(v)
    normal = terms.normal[keep]
    bound = _with_margin(-0.5 * terms.rate[keep])
    ego = np.concatenate([terms.i[keep], terms.j[keep]])
    normal = np.concatenate([normal, -normal])
    bound = np.concatenate([bound, bound])
    mask = ego < len(box.lo)
    ego, normal, bound = ego[mask], normal[mask], bound[mask]
    mask = bound > floor(normal, box.lo[ego, 0], box.hi[ego, 0], max_speed)
    return _Rows(ego[mask], normal[mask], bound[mask])


def _obstacle_rows(obstacle: ObstacleTerms | None, box: BoxBounds, max_speed: float) -> _Rows:
    """The obstacle rows (each robot takes the whole condition), less the implied ones."""
    if obstacle is None:
        return _NO_ROWS
    ego, normal = obstacle.ego, obstacle.normal
    bound = _with_margin(obstacle.bound)
    mask = bound > floor(normal, box.lo[ego, 0], box.hi[ego, 0], max_speed)
    return _Rows(ego[mask], normal[mask], bound[mask])


def _with_margin(bound: np.ndarray) -> np.ndarray:
    """bound + PAIR_MARGIN, but never above 0 where the barrier is still ≥ 0 (bound ≤ 0): u = 0
    must stay feasible there, or a robot held on two sides at h = 0 would have no input."""
    return np.where(bound <= 0.0, np.minimum(bound + PAIR_MARGIN, 0.0), bound + PAIR_MARGIN)


def _box_feasible(u: np.ndarray, box: BoxBounds, polygon: SpeedPolygon) -> np.ndarray:
    """(N,) whether each u_i meets its vertical and speed-polygon rows."""
    values = np.column_stack([u[:, 2], u[:, :2] @ polygon.normals.T])
    return np.all((values >= box.lo) & (values <= box.hi), axis=1)


def _candidates(
    n: int, terms: PairTerms, box: BoxBounds, obstacle: ObstacleTerms | None
) -> np.ndarray:
    """Robots for which u = 0 may break a row: a negative barrier, or an obstacle row with a
    positive bound (an obstacle coming at it). The only ones whose QP may be infeasible."""
    out = box.outside[:n].copy()
    inside = terms.h < 0.0
    for side in (terms.i[inside], terms.j[inside]):
        out[side[side < n]] = True
    if obstacle is not None:
        out[obstacle.ego[(obstacle.h < 0.0) | (obstacle.bound > 0.0)]] = True
    return out
