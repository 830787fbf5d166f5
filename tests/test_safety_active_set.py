"""The batched active-set method for eq. 13's blocks, against cvxopt and against the OSQP path."""

from __future__ import annotations

import math

import numpy as np
import pytest
from cvxopt import matrix, solvers

from groundstation.coverage.domain import Rect
from groundstation.safety import FilterStatus, SafetyConfig, SafetyFilter
from groundstation.safety.active_set import LOWER, UNUSED, solve_blocks, solve_kkt, verify

CVXOPT = {"show_progress": False, "abstol": 1e-11, "reltol": 1e-11, "feastol": 1e-11}
DOMAIN = Rect(-1.5, 1.5, -1.2, 1.2)
TAN = math.tan(math.radians(30.0))
DT = 0.05


def random_blocks(rng: np.random.Generator, m: int, rows: int, v: int = 4):
    """m blocks of `rows` random rows around a random feasible point (so the start is feasible):
    some one-sided, some two-sided, some equalities, some unbounded (padding)."""
    A = rng.normal(size=(m, rows, v))
    start = rng.normal(size=(m, v))
    ax = (A @ start[..., None])[..., 0]
    lo = ax - rng.exponential(1.0, (m, rows))
    hi = ax + rng.exponential(1.0, (m, rows))
    kind = rng.integers(0, 4, (m, rows))
    lo = np.where(kind == 1, -np.inf, lo)  # upper bound only
    hi = np.where(kind == 2, np.inf, hi)  # lower bound only
    pad = rng.random((m, rows)) < 0.1
    lo[pad], hi[pad], A[pad] = -np.inf, np.inf, 0.0
    equal = rng.random(m) < 0.3  # row 0 fixes the last variable at the start (as σ = 0)
    A[equal, 0] = np.eye(v)[v - 1]
    lo[equal, 0] = hi[equal, 0] = start[equal, v - 1]
    q = rng.normal(0.0, 5.0, (m, v))  # the unconstrained optimum far outside: many rows active
    return A, lo, hi, q, start


def cvxopt_block(A, lo, hi, q, p_diag) -> np.ndarray:
    G, h, Ae, be = [], [], [], []
    for a, low, high in zip(A, lo, hi, strict=True):
        if low == high:
            Ae.append(a)
            be.append(low)
            continue
        if np.isfinite(high):
            G.append(a)
            h.append(high)
        if np.isfinite(low):
            G.append(-a)
            h.append(-low)
    args = [matrix(np.diag(p_diag)), matrix(q), matrix(np.array(G)), matrix(np.array(h))]
    if Ae:
        args += [matrix(np.array(Ae)), matrix(np.array(be))]
    sol = solvers.qp(*args, options=CVXOPT)
    assert sol["status"] == "optimal"
    return np.array(sol["x"]).ravel()


@pytest.mark.parametrize("seed", range(4))
def test_random_blocks_match_cvxopt(seed: int) -> None:
    rng = np.random.default_rng(seed)
    p_diag = np.array([2.0, 2.0, 2.0, 2.0])
    A, lo, hi, q, start = random_blocks(rng, 60, 10)
    x, solved = solve_blocks(A, lo, hi, q, p_diag, start, rounds=40)
    assert solved.all()  # random data is not degenerate: every block finishes
    for k in range(len(x)):
        ref = cvxopt_block(A[k], lo[k], hi[k], q[k], p_diag)
        np.testing.assert_allclose(x[k], ref, atol=1e-7, err_msg=f"block {k}")


def test_unfinished_or_infeasible_blocks_are_not_solved() -> None:
    rng = np.random.default_rng(7)
    p_diag = np.full(4, 2.0)
    A, lo, hi, q, start = random_blocks(rng, 40, 10)
    _, solved = solve_blocks(A, lo, hi, q, p_diag, start, rounds=1)
    assert not solved.all()  # one step is not enough for blocks with several active rows
    bad = start + 10.0  # not feasible: refused, whatever the rounds
    _, solved = solve_blocks(A, lo, hi, q, p_diag, bad, rounds=40)
    feasible = np.all(
        (lo - 1e-9 <= (A @ bad[..., None])[..., 0]) & ((A @ bad[..., None])[..., 0] <= hi + 1e-9),
        axis=1,
    )
    assert not np.any(solved & ~feasible)


def test_verify_rejects_what_is_not_the_optimum() -> None:
    """One row x_0 ≥ 1 with the unconstrained optimum at x = 0: the optimum is (1, 0, 0, 0)."""
    A = np.zeros((1, 2, 4))
    A[0, 0, 0] = 1.0
    lo, hi = np.array([[1.0, -np.inf]]), np.array([[np.inf, np.inf]])
    q, p_inv = np.zeros((1, 4)), np.full(4, 0.5)
    pick, side = np.array([[0, 1, 1, 1]]), np.array([[LOWER, UNUSED, UNUSED, UNUSED]])
    x, nu = solve_kkt(A[:, pick[0]], side != UNUSED, lo[:, pick[0]], q, p_inv)
    np.testing.assert_allclose(x, [[1.0, 0, 0, 0]])
    assert verify(A, lo, hi, x, pick, side, nu).all()
    assert not verify(
        A, lo, hi, x + np.array([[1e-6, 0, 0, 0]]), pick, side, nu
    ).any()  # off the row
    assert not verify(
        A, lo, hi, x - np.array([[1e-6, 0, 0, 0]]), pick, side, nu
    ).any()  # infeasible
    assert not verify(A, lo, hi, x, pick, side, -nu).any()  # multiplier of the wrong sign
    # With q pulling x_0 above the row it is not active: holding it is not optimal.
    x2, nu2 = solve_kkt(A[:, pick[0]], side != UNUSED, lo[:, pick[0]], -4.0 * np.eye(4)[:1], p_inv)
    assert not verify(A, lo, hi, x2, pick, side, nu2).any()


def fleet(rng: np.random.Generator, n: int, cfg: SafetyConfig, squeeze: float):
    """n robots, a few closer than d_safe (squeeze < 1) and one outside the fence, with
    nominal inputs that push them together fast."""
    pos = np.column_stack(
        [rng.uniform(-1.4, 1.4, n), rng.uniform(-1.1, 1.1, n), rng.uniform(0.3, 1.5, n)]
    )
    pos[1] = pos[0] + [squeeze * cfg.d_safe, 0.0, 0.0]
    pos[2] = [DOMAIN.x_max + 0.05, 0.0, 1.0]
    toward = pos.mean(axis=0) - pos
    u_nom = 2.0 * toward + rng.normal(0.0, 1.0, pos.shape)
    return pos, u_nom, pos[:, 2] * TAN


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("mode", ["decentralized", "off"])
def test_the_pass_and_osqp_give_the_same_filter(seed: int, mode: str) -> None:
    """The same fleet through the active-set pass and through OSQP alone: the same inputs,
    statuses and slacks, also for robots on the slack (inside d_safe) and outside the fence.

    OSQP alone may give up on such a fleet (ADMM at its iteration limit: seed 5 here), and then
    every robot of it hovers; the pass still solves each robot exactly."""
    rng = np.random.default_rng(seed)
    cfg = SafetyConfig(mode=mode, d_safe=0.3, max_speed=1.0, fence_margin=0.1)
    pos, u_nom, radii = fleet(rng, 30, cfg, squeeze=0.8)
    exact = SafetyFilter(cfg, DOMAIN, period_s=DT)
    res = exact.filter(pos, u_nom, radii)
    osqp_only = SafetyFilter(cfg, DOMAIN, period_s=DT, active_set_rounds=0)
    ref = osqp_only.filter(pos, u_nom, radii)
    assert exact.counters.exact > 0
    assert exact.counters.hovered == 0
    if osqp_only.counters.hovered:
        assert osqp_only.counters.hovered == len(pos)  # ADMM gave up: every robot hovers
        return
    np.testing.assert_allclose(res.u_safe, ref.u_safe, atol=1e-7)
    np.testing.assert_allclose(res.slack, ref.slack, atol=1e-7)
    assert res.status == ref.status


def test_most_fleets_are_compared() -> None:
    """OSQP alone solves most of those fleets, some with robots on the slack, so the comparison
    above is not vacuous."""
    cfg = SafetyConfig(d_safe=0.3, max_speed=1.0, fence_margin=0.1)
    solved, relaxed = 0, 0
    for seed in range(6):
        pos, u_nom, radii = fleet(np.random.default_rng(seed), 30, cfg, squeeze=0.8)
        flt = SafetyFilter(cfg, DOMAIN, period_s=DT, active_set_rounds=0)
        flt.filter(pos, u_nom, radii)
        solved += flt.counters.hovered == 0
        relaxed += flt.counters.hovered == 0 and flt.counters.relaxed > 0
    assert solved >= 4
    assert relaxed >= 3


def test_blocks_the_pass_leaves_go_to_osqp() -> None:
    rng = np.random.default_rng(11)
    cfg = SafetyConfig(d_safe=0.3, max_speed=1.0)
    pos, u_nom, radii = fleet(rng, 30, cfg, squeeze=1.2)
    short = SafetyFilter(cfg, DOMAIN, period_s=DT, active_set_rounds=3)
    res = short.filter(pos, u_nom, radii)
    ref = SafetyFilter(cfg, DOMAIN, period_s=DT, active_set_rounds=0).filter(pos, u_nom, radii)
    needed = sum(s != FilterStatus.INACTIVE for s in ref.status)
    assert 0 < short.counters.exact < needed
    assert short.counters.solves == 1
    np.testing.assert_allclose(res.u_safe, ref.u_safe, atol=1e-7)
    assert res.status == ref.status


def test_corners_of_the_speed_polygon_and_the_fence() -> None:
    """Degenerate optima: û far out towards a vertex of the speed polygon (two faces active),
    and a robot in a fence corner pushed out of it (fence and polygon rows meet)."""
    cfg = SafetyConfig(mode="off", max_speed=1.0, fence_margin=0.1)
    vertex = np.pi / 8  # the octagon's faces are at multiples of π/4, its vertices between
    pos = np.array([[0.0, 0.0, 1.0], [1.4, 1.1, 1.0], [-1.4, -1.1, 1.0], [0.5, 0.5, 1.0]])
    u_nom = np.array(
        [
            [10 * math.cos(vertex), 10 * math.sin(vertex), 0.0],
            [5.0, 5.0, 0.0],
            [-5.0, -5.0, 3.0],
            [3.0, 0.0, -9.0],
        ]
    )
    radii = np.full(4, 0.1)
    flt = SafetyFilter(cfg, DOMAIN, period_s=DT)
    res = flt.filter(pos, u_nom, radii)
    ref = SafetyFilter(cfg, DOMAIN, period_s=DT, active_set_rounds=0).filter(pos, u_nom, radii)
    assert flt.counters.exact == 4
    np.testing.assert_allclose(res.u_safe, ref.u_safe, atol=1e-7)
    corner = cfg.max_speed * np.array([math.cos(vertex), math.sin(vertex)])  # circumradius
    np.testing.assert_allclose(res.u_safe[0], [*corner, 0.0], atol=1e-12)


def test_repeated_rows_and_a_costly_slack_still_finish() -> None:
    """Degenerate blocks: every inequality row given twice (two neighbours at one place), and q
    of the slack's size (1e4), whose round-off once let a row of W block again or join W twice."""
    rng = np.random.default_rng(3)
    p_diag = np.array([2.0, 2.0, 2.0, 2.0])
    A, lo, hi, q, start = random_blocks(rng, 40, 6)
    A, lo, hi = (np.concatenate([a, a[:, 1:]], axis=1) for a in (A, lo, hi))
    q[:, 3] = 1e4
    x, solved = solve_blocks(A, lo, hi, q, p_diag, start, rounds=40)
    assert solved.all()
    for k in range(len(x)):
        ref = cvxopt_block(A[k, :6], lo[k, :6], hi[k, :6], q[k], p_diag)
        np.testing.assert_allclose(x[k], ref, atol=1e-6, err_msg=f"block {k}")


def test_a_block_with_fewer_rows_than_variables() -> None:
    A = np.zeros((1, 2, 4))
    A[0, 0, 0] = 1.0
    lo, hi = np.array([[1.0, -np.inf]]), np.array([[np.inf, np.inf]])
    x, solved = solve_blocks(A, lo, hi, np.zeros((1, 4)), np.full(4, 2.0), np.full((1, 4), 2.0), 8)
    assert solved.all()
    np.testing.assert_allclose(x, [[1.0, 0.0, 0.0, 0.0]], atol=1e-12)


def test_coincident_robots_are_solved_by_the_pass() -> None:
    """Two robots at one place give their neighbours identical rows."""
    rng = np.random.default_rng(32)
    cfg = SafetyConfig(d_safe=0.3, max_speed=1.0)
    pos, u_nom, radii = fleet(rng, 40, cfg, squeeze=1.1)
    pos[5] = pos[4]
    flt = SafetyFilter(cfg, DOMAIN, period_s=DT)
    res = flt.filter(pos, u_nom, radii)
    ref = SafetyFilter(cfg, DOMAIN, period_s=DT, active_set_rounds=0).filter(pos, u_nom, radii)
    needed = sum(s != FilterStatus.INACTIVE for s in res.status)
    assert flt.counters.exact == needed
    assert flt.counters.solves == 0
    np.testing.assert_allclose(res.u_safe, ref.u_safe, atol=1e-7)
