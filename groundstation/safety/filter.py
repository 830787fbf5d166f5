"""The safety filter: every nominal velocity passes through it (paper Sec. IV, eqs. 12 and 13).

`SafetyFilter(config, domain, period_s=None)` keeps its OSQP problems between ticks.
- `filter(positions, u_nominal, radii)`: the whole fleet, in the configured mode.
- `filter_robot(position, u_nominal, radius, neighbour_positions, neighbour_radii)`: eq. 13 for one
  robot from its neighbours' states only (the decentralised agent's call). Given the same
  neighbours it returns what `filter` returns for that robot in decentralized mode.

Neighbours N_i: robots whose sensing disks overlap robot i's (the paper's set), plus every robot
closer (3-D) than `safety_reach` = d_safe + 2·v·horizon_s, since two low robots can be dangerously
close with disjoint disks. Centralized mode (eq. 12) couples every pair; it keeps the rows of all
pairs closer than the redundancy radius r* (farther ones are implied by the speed limits, see
`barriers`), so it is eq. 12 over all pairs, exactly.

Per robot result:
- "inactive": û_i already satisfies every row; u_safe = û_i exactly (decentralized), or the
  centralized solution moved it by less than 1e-7·max(1, ‖û_i‖∞);
- "active": the QP changed the input and every row holds (to 1e-6, speed units);
- "infeasible": the fallback was used, in one of two ways.
  Slack: a robot with a barrier already negative (inside d_safe of someone, below the floor,
  above the ceiling or outside the fence) may have no input satisfying all rows. For exactly those
  robots the slack σ_i ≥ 0 is switched on in every pair row: it costs c_i·σ_i + σ_i² with
  c_i = 1e3·(v + ‖û_i‖), an exact penalty, so σ_i = 0 whenever the rows can be met and otherwise
  the robot leaves as fast as its limits allow, violating the pair rows as little as possible.
  Speed, altitude and fence rows are never relaxed (they are always feasible, `barriers`). Every
  other robot's QP is feasible at u = 0 (all its barriers are ≥ 0), so the problem always is.
  Status "infeasible" iff σ_i > 1e-6.
  Hover: if OSQP's result cannot be trusted (status not solved, or solved inaccurate with a row of
  that robot violated by more than 1e-6, or x not finite), the robot gets u = 0, which satisfies
  its half of every pair row with h ≥ 0 and every box row inside the box. In centralized mode the
  rows couple robots, so an untrusted result makes every robot hover.
min_barrier_i = min of h_ij over the pairs the filter considered (N_i, and in centralized mode
also the robots within r*); +inf when there are none ("alone").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import StrEnum

import numpy as np

from ..coverage.domain import Rect
from ..coverage.neighbours import pairs_within
from .barriers import (
    BoxBounds,
    ClassK,
    PairTerms,
    SpeedPolygon,
    box_bounds,
    min_barrier,
    neighbour_pairs,
    pair_terms,
    redundancy_radius,
    safety_reach,
    speed_bound,
)
from .config import SafetyConfig
from .qp import SOLVED, SOLVED_INACCURATE, VARS, QPSolution, SlotQP

ACCEPT_TOL = 1e-6  # largest row violation (speed units) accepted from OSQP
SLACK_TOL = 1e-6  # σ_i above this marks the robot infeasible
SLACK_COST = 1e3  # c_i = SLACK_COST·(v + ‖û_i‖)
UNCHANGED_TOL = 1e-7  # centralized: ‖u_i − û_i‖∞ below this·max(1, ‖û_i‖∞) counts as inactive
_GROWTH = 1.5  # eq. 13: slot capacity grows by this factor when a tick needs more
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
    solves: int = 0  # OSQP solves (ticks where every û was already safe need none)
    setups: int = 0  # OSQP setups: the first solve, and when the pattern had to grow
    active: int = 0
    infeasible: int = 0  # robot-ticks on a fallback, slack or hover
    relaxed: int = 0  # ... of which solved with σ_i > SLACK_TOL
    hovered: int = 0  # ... of which given u = 0
    inaccurate: int = 0  # solves accepted as "solved inaccurate" after the residual check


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
    """Pair rows of eq. 13 for the robots 0 … n_ego − 1: nᵀu_ego ≥ b."""

    ego: np.ndarray
    normal: np.ndarray
    bound: np.ndarray


class SafetyFilter:
    """Stateful barrier filter; `period_s` (the control period) caps α at h/period_s."""

    def __init__(
        self, config: SafetyConfig, domain: Rect, *, period_s: float | None = None
    ) -> None:
        if period_s is not None and not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s must be positive, got {period_s}")
        self.config = config
        self.fence = config.fence(domain)
        self.alpha = ClassK(config.alpha, config.alpha_gain, period_s)
        self.polygon = SpeedPolygon.inscribed(config.max_speed)
        self.v = speed_bound(config)
        self.reach = safety_reach(config)
        self.r_star = redundancy_radius(self.alpha, config.d_safe, self.v)
        self._counters = FilterCounters()
        self._fleet_qp: SlotQP | None = None
        self._robot_qp: SlotQP | None = None
        self._pattern = np.zeros(0, dtype=np.int64)  # centralized: pair codes i·N + j of the slots

    @property
    def counters(self) -> FilterCounters:
        return self._counters

    def filter(
        self, positions: np.ndarray, u_nominal: np.ndarray, radii: np.ndarray
    ) -> FilterResult:
        """Filter every robot's nominal input.

        positions (N, 3) domain units; u_nominal (N, 3) units/s; radii (N,) sensing radii.
        """
        pos, u_nom, radii = _check(positions, u_nominal, radii)
        n = len(pos)
        centralized = self.config.mode == "centralized"
        # Eq. 12 needs every pair closer than r*, which may reach beyond N_i.
        reach = max(self.reach, self.r_star) if centralized else self.reach
        i, j = neighbour_pairs(pos, radii, reach)
        terms = pair_terms(pos, i, j, self.config.d_safe, self.alpha, self.v)
        barrier = min_barrier(n, terms)
        if self.config.mode == "off" or n == 0:
            return self._result(u_nom.copy(), barrier, np.zeros(n, dtype=np.intp), np.zeros(n))
        box = box_bounds(pos, self.config, self.fence, self.alpha, self.polygon)
        if centralized:
            return self._centralized(pos, u_nom, terms, box, barrier)
        rows = _split_rows(terms, self.v, n)
        return self._decentralized(u_nom, terms, rows, box, barrier, fleet=True)

    def filter_robot(
        self,
        position: np.ndarray,
        u_nominal: np.ndarray,
        radius: float,
        neighbour_positions: np.ndarray,
        neighbour_radii: np.ndarray,
    ) -> FilterResult:
        """Eq. 13 for one robot from its neighbours' states (any superset of N_i will do).

        position (3,), u_nominal (3,), radius: the robot's; neighbour_positions (K, 3) and
        neighbour_radii (K,): the others it knows of. Returns a FilterResult of length 1. Uses
        eq. 13 whatever the mode, except "off", which passes û through.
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
        terms = pair_terms(pos, i, j, self.config.d_safe, self.alpha, self.v)
        barrier = np.array([terms.h.min() if len(j) else np.inf])
        if self.config.mode == "off":
            return self._result(u_nom.copy(), barrier, np.zeros(1, dtype=np.intp), np.zeros(1))
        box = box_bounds(pos[:1], self.config, self.fence, self.alpha, self.polygon)
        rows = _split_rows(terms, self.v, 1)
        return self._decentralized(u_nom, terms, rows, box, barrier, fleet=False)

    # -- eq. 13 ---------------------------------------------------------------------------------

    def _decentralized(
        self,
        u_nom: np.ndarray,
        terms: PairTerms,
        rows: _Rows,
        box: BoxBounds,
        barrier: np.ndarray,
        *,
        fleet: bool,
    ) -> FilterResult:
        n = len(u_nom)
        feasible = _box_feasible(u_nom, box, self.polygon)
        violated = np.einsum("ij,ij->i", rows.normal, u_nom[rows.ego]) < rows.bound
        feasible[rows.ego[violated]] = False
        code = np.where(feasible, 0, 1)
        if feasible.all():
            return self._result(u_nom.copy(), barrier, code, np.zeros(n))

        degree = np.bincount(rows.ego, minlength=n)
        need = int(degree.max()) if len(rows.ego) else 0
        qp = self._fleet_qp if fleet else self._robot_qp
        capacity = qp.slots // n if qp is not None and qp.n == n else 0
        if qp is None or qp.n != n or need > capacity:
            # Grow geometrically so that a slowly rising neighbour count rarely sets up again.
            capacity = max(need, 1, math.ceil(_GROWTH * capacity))
            slot_ego = np.repeat(np.arange(n), capacity)
            qp = SlotQP(n, self.polygon.normals, slot_ego, None, interleave=True)
            self._count(setups=1)
            if fleet:
                self._fleet_qp = qp
            else:
                self._robot_qp = qp
        order = np.argsort(rows.ego, kind="stable")
        ego = rows.ego[order]
        start = np.concatenate([[0], np.cumsum(degree)[:-1]])
        slot = ego * capacity + np.arange(len(ego)) - start[ego]
        values = qp.placeholder.copy()
        values[slot, :3] = rows.normal[order]
        slot_lo = np.full(qp.slots, -np.inf)
        slot_lo[slot] = rows.bound[order]

        candidates = _candidates(n, terms, box)
        sol = qp.solve(
            self._cost(u_nom), *self._box_rows(box, candidates), slot_lo, values, ~feasible
        )
        u, slack, trusted = self._accept(sol, n)
        hover = ~trusted & ~feasible
        u[hover] = 0.0
        slack[hover] = 0.0
        u[feasible] = u_nom[feasible]  # the optimum is û itself
        relaxed = ~hover & ~feasible & (slack > SLACK_TOL)
        code[relaxed | hover] = 2
        self._count(solves=1, relaxed=int(relaxed.sum()), hovered=int(hover.sum()))
        return self._result(u, barrier, code, np.where(relaxed, slack, 0.0))

    # -- eq. 12 ---------------------------------------------------------------------------------

    def _centralized(
        self,
        pos: np.ndarray,
        u_nom: np.ndarray,
        terms: PairTerms,
        box: BoxBounds,
        barrier: np.ndarray,
    ) -> FilterResult:
        n = len(pos)
        keep = terms.needed(self.v)
        i, j, normal, bound = terms.i[keep], terms.j[keep], terms.normal[keep], -terms.rate[keep]
        du = u_nom[i] - u_nom[j]
        if _box_feasible(u_nom, box, self.polygon).all() and np.all(
            np.einsum("ij,ij->i", normal, du) >= bound
        ):
            return self._result(u_nom.copy(), barrier, np.zeros(n, dtype=np.intp), np.zeros(n))

        codes = i.astype(np.int64) * n + j
        slot = np.searchsorted(self._pattern, codes)
        known = slot < len(self._pattern)
        known[known] = self._pattern[slot[known]] == codes[known]
        qp = self._fleet_qp
        if qp is None or qp.n != n or not known.all():
            # Slots for every pair that could need a row within _LOOKAHEAD_S at the largest
            # closing speed, so that the pattern rarely has to grow.
            ahead = self.r_star + 2.0 * self.v * _LOOKAHEAD_S
            ai, aj = pairs_within(pos, np.full(n, 0.5 * ahead))
            self._pattern = np.union1d(codes, ai.astype(np.int64) * n + aj)
            pi, pj = self._pattern // n, self._pattern % n
            qp = self._fleet_qp = SlotQP(n, self.polygon.normals, pi, pj, interleave=False)
            self._count(setups=1)
            slot = np.searchsorted(self._pattern, codes)
        values = qp.placeholder.copy()
        values[slot, 0:3] = normal
        values[slot, 4:7] = -normal
        slot_lo = np.full(qp.slots, -np.inf)
        slot_lo[slot] = bound

        candidates = _candidates(n, terms, box)
        sol = qp.solve(self._cost(u_nom), *self._box_rows(box, candidates), slot_lo, values)
        u, slack, trusted = self._accept(sol, n)
        if not trusted.all():
            u[:] = 0.0
            slack[:] = 0.0
            code = np.full(n, 2)
            self._count(solves=1, hovered=n)
            return self._result(u, barrier, code, slack)
        change = np.max(np.abs(u - u_nom), axis=1)
        code = np.where(change <= UNCHANGED_TOL * np.maximum(1.0, np.max(np.abs(u_nom), 1)), 0, 1)
        relaxed = candidates & (slack > SLACK_TOL)
        code[relaxed] = 2
        self._count(solves=1, relaxed=int(relaxed.sum()))
        return self._result(u, barrier, code, np.where(relaxed, slack, 0.0))

    # -- shared ---------------------------------------------------------------------------------

    def _cost(self, u_nom: np.ndarray) -> np.ndarray:
        """q of ‖u − û‖² + c·σ: (−2û, c) per robot."""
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
        if sol.x is None or sol.status not in (SOLVED, SOLVED_INACCURATE):
            return np.zeros((n, 3)), np.zeros(n), np.zeros(n, dtype=bool)
        trusted = sol.robot_violation <= ACCEPT_TOL
        if sol.status == SOLVED_INACCURATE and trusted.all():
            self._count(inaccurate=1)
        return sol.x[:, :3].copy(), np.maximum(sol.x[:, 3], 0.0), trusted

    def _count(self, **increments: int) -> None:
        c = self._counters
        self._counters = replace(c, **{k: getattr(c, k) + v for k, v in increments.items()})

    def _result(
        self, u: np.ndarray, barrier: np.ndarray, code: np.ndarray, slack: np.ndarray
    ) -> FilterResult:
        self._count(ticks=1, active=int(np.sum(code == 1)), infeasible=int(np.sum(code == 2)))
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


def _split_rows(terms: PairTerms, v: float, n_ego: int) -> _Rows:
    """Eq. 13's halves of the needed pair rows, for the robots below n_ego."""
    keep = terms.needed(v)
    normal = terms.normal[keep]
    bound = -0.5 * terms.rate[keep]
    ego = np.concatenate([terms.i[keep], terms.j[keep]])
    mask = ego < n_ego
    return _Rows(
        ego[mask],
        np.concatenate([normal, -normal])[mask],
        np.concatenate([bound, bound])[mask],
    )


def _box_feasible(u: np.ndarray, box: BoxBounds, polygon: SpeedPolygon) -> np.ndarray:
    """(N,) whether each u_i meets its vertical and speed-polygon rows."""
    values = np.column_stack([u[:, 2], u[:, :2] @ polygon.normals.T])
    return np.all((values >= box.lo) & (values <= box.hi), axis=1)


def _candidates(n: int, terms: PairTerms, box: BoxBounds) -> np.ndarray:
    """Robots with a negative barrier: the only ones whose QP may be infeasible (slack on)."""
    out = box.outside[:n].copy()
    inside = terms.h < 0.0
    for side in (terms.i[inside], terms.j[inside]):
        out[side[side < n]] = True
    return out
