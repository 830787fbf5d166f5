"""The filter's QPs against independent solutions: eq. 13 per robot with cvxopt, eq. 12 by KKT.

The reference rows are written again here in the paper's form (2dᵀu ≥ −α(h)/2, no normalisation,
no redundant-row pruning, every neighbour of N_i), so the tests check the formulation, the
pruning, the OSQP pattern and the block polish together.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from cvxopt import matrix, solvers
from scipy.optimize import nnls

from groundstation.coverage.domain import Rect
from groundstation.safety import FilterStatus, SafetyConfig, SafetyFilter
from groundstation.safety.barriers import SPEED_POLYGON_SIDES, ClassK, redundancy_radius
from groundstation.safety.filter import ACTIVE_SET_ROUNDS

DOMAIN = Rect(-1.5, 1.5, -1.2, 1.2)
TAN = math.tan(math.radians(30.0))
DT = 0.05
CVXOPT = {
    "show_progress": False,
    "abstol": 1e-10,
    "reltol": 1e-10,
    "feastol": 1e-10,
    "maxiters": 200,
}


def alpha_ref(cfg: SafetyConfig, h: float, period: float | None = DT) -> float:
    value = cfg.alpha_gain * (h if cfg.alpha == "linear" else h**3)
    return min(value, h / period) if period is not None and h > 0 else value


def spread(rng: np.random.Generator, n: int, d_min: float, z=(0.4, 1.4)) -> np.ndarray:
    """n random positions in the fence, pairwise (3-D) farther apart than d_min."""
    pts: list[np.ndarray] = []
    while len(pts) < n:
        p = np.array([rng.uniform(-1.3, 1.3), rng.uniform(-1.0, 1.0), rng.uniform(*z)])
        if all(np.linalg.norm(p - q) > d_min for q in pts):
            pts.append(p)
    return np.array(pts)


def crowding(rng: np.random.Generator, pos: np.ndarray, speed: float) -> np.ndarray:
    """Nominal inputs that push the robots into each other (towards their centroid) plus noise."""
    toward = pos.mean(axis=0) - pos
    toward /= np.linalg.norm(toward, axis=1, keepdims=True)
    return speed * toward + rng.normal(0.0, 0.5 * speed, pos.shape)


def box_rows(cfg: SafetyConfig, p: np.ndarray, fence: Rect) -> tuple[list, list]:
    """G u ≤ h rows of one robot: speed polygon, climb, altitude and fence barriers."""
    G, h = [], []
    m = SPEED_POLYGON_SIDES
    rho = cfg.max_speed * math.cos(math.pi / m)
    for k in range(m):  # every face of the inscribed regular m-gon
        a = 2 * math.pi * k / m
        G.append([math.cos(a), math.sin(a), 0.0])
        h.append(rho)
    G += [[0, 0, 1], [0, 0, -1], [0, 0, -1], [0, 0, 1]]
    h += [
        cfg.max_climb,
        cfg.max_climb,
        alpha_ref(cfg, p[2] - cfg.z_min),
        alpha_ref(cfg, cfg.z_max - p[2]),
    ]
    G += [[-1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0]]
    h += [
        alpha_ref(cfg, p[0] - fence.x_min),
        alpha_ref(cfg, fence.x_max - p[0]),
        alpha_ref(cfg, p[1] - fence.y_min),
        alpha_ref(cfg, fence.y_max - p[1]),
    ]
    return G, h


def neighbours(cfg: SafetyConfig, pos: np.ndarray, radii: np.ndarray, i: int) -> list[int]:
    """N_i: overlapping disks or 3-D distance below d_safe + 2·‖(max_speed, max_climb)‖·horizon."""
    reach = cfg.d_safe + 2 * math.hypot(cfg.max_speed, cfg.max_climb) * cfg.horizon_s
    out = []
    for j in range(len(pos)):
        if j == i:
            continue
        planar = np.linalg.norm(pos[i, :2] - pos[j, :2])
        if planar < radii[i] + radii[j] or np.linalg.norm(pos[i] - pos[j]) < reach:
            out.append(j)
    return out


def eq13_reference(cfg, pos, u_nom, radii, i) -> np.ndarray:
    """Eq. 13 for robot i, solved by cvxopt's interior-point QP."""
    G, h = box_rows(cfg, pos[i], cfg.fence(DOMAIN))
    for j in neighbours(cfg, pos, radii, i):
        d = pos[i] - pos[j]
        G.append(list(-2.0 * d))
        h.append(alpha_ref(cfg, d @ d - cfg.d_safe**2) / 2.0)
    sol = solvers.qp(
        matrix(2.0 * np.eye(3)),
        matrix(-2.0 * u_nom[i]),
        matrix(np.array(G, dtype=float)),
        matrix(np.array(h, dtype=float)),
        options=CVXOPT,
    )
    assert sol["status"] == "optimal"
    return np.array(sol["x"]).ravel()


CASES = [
    (seed, SafetyConfig(alpha=alpha, alpha_gain=gain, d_safe=0.3, max_speed=1.0))
    for seed, (alpha, gain) in enumerate([("linear", 4.0), ("linear", 1.0), ("cubic", 100.0)] * 3)
]


@pytest.mark.parametrize("rounds", [ACTIVE_SET_ROUNDS, 0])
@pytest.mark.parametrize(("seed", "cfg"), CASES)
def test_decentralized_equals_cvxopt_per_robot(seed: int, cfg: SafetyConfig, rounds: int) -> None:
    """Through the active-set pass (the default), and through OSQP alone (rounds 0)."""
    rng = np.random.default_rng(seed)
    print(f"seed {seed}")
    pos = spread(rng, 14, 1.02 * cfg.d_safe)
    radii = pos[:, 2] * TAN
    flt = SafetyFilter(cfg, DOMAIN, period_s=DT, active_set_rounds=rounds)
    for tick in range(3):  # the pattern is reused; neighbour sets change between ticks
        pos_t = pos + tick * 0.03 * rng.normal(size=pos.shape)
        u_nom = crowding(rng, pos_t, 1.5)
        res = flt.filter(pos_t, u_nom, radii)
        assert FilterStatus.ACTIVE in res.status
        assert FilterStatus.INFEASIBLE not in res.status
        for i in range(len(pos)):
            ref = eq13_reference(cfg, pos_t, u_nom, radii, i)
            np.testing.assert_allclose(res.u_safe[i], ref, atol=1e-6, err_msg=f"robot {i}")
            if res.status[i] == FilterStatus.INACTIVE:
                np.testing.assert_array_equal(res.u_safe[i], u_nom[i])
    assert flt.counters.setups <= 2
    assert (flt.counters.exact > 0) == (rounds > 0)


def test_filter_robot_matches_the_fleet() -> None:
    """The agent's call, with only its neighbours (and a few far robots), gives the same input."""
    rng = np.random.default_rng(11)
    cfg = SafetyConfig()
    pos = spread(rng, 30, 1.05 * cfg.d_safe)
    radii = pos[:, 2] * TAN
    u_nom = crowding(rng, pos, 1.2)
    fleet = SafetyFilter(cfg, DOMAIN, period_s=DT).filter(pos, u_nom, radii)
    agent = SafetyFilter(cfg, DOMAIN, period_s=DT)
    for i in range(len(pos)):
        others = [j for j in range(len(pos)) if j != i]
        one = agent.filter_robot(pos[i], u_nom[i], radii[i], pos[others], radii[others])
        np.testing.assert_allclose(one.u_safe[0], fleet.u_safe[i], atol=1e-9)
        assert one.status[0] == fleet.status[i]
        assert one.min_barrier[0] == pytest.approx(fleet.min_barrier[i], abs=1e-12)


def test_centralized_meets_kkt() -> None:
    """Eq. 12 over every pair (none pruned here): feasibility, stationarity with λ ≥ 0 on the
    active rows (NNLS), complementarity, all to 1e-6."""
    for seed in range(4):
        rng = np.random.default_rng(100 + seed)
        print(f"seed {100 + seed}")
        cfg = SafetyConfig(mode="centralized", alpha_gain=2.0)
        pos = spread(rng, 12, 1.02 * cfg.d_safe)
        n = len(pos)
        u_nom = crowding(rng, pos, 1.5)
        res = SafetyFilter(cfg, DOMAIN, period_s=DT).filter(pos, u_nom, pos[:, 2] * TAN)
        assert set(res.status) <= {FilterStatus.ACTIVE, FilterStatus.INACTIVE}
        rows, bounds = [], []  # a·u ≥ b over the stacked u (3N)
        for i in range(n):
            G, h = box_rows(cfg, pos[i], cfg.fence(DOMAIN))
            for g, hh in zip(G, h, strict=True):
                a = np.zeros(3 * n)
                a[3 * i : 3 * i + 3] = -np.array(g, dtype=float)
                rows.append(a)
                bounds.append(-hh)
            for j in range(i + 1, n):
                d = pos[i] - pos[j]
                a = np.zeros(3 * n)
                a[3 * i : 3 * i + 3] = 2 * d
                a[3 * j : 3 * j + 3] = -2 * d
                rows.append(a)
                bounds.append(-alpha_ref(cfg, d @ d - cfg.d_safe**2))
        A, b = np.array(rows), np.array(bounds)
        u = res.u_safe.ravel()
        slack = A @ u - b
        assert slack.min() >= -1e-6
        active = slack <= 1e-6
        assert active.any()
        grad = 2.0 * (u - u_nom.ravel())  # ∇‖u − û‖² = Σ λ_k a_k
        lam, resid = nnls(A[active].T, grad)
        assert resid <= 1e-6, resid
        assert np.max(lam * slack[active]) <= 1e-6


def test_class_k_and_redundancy_radius() -> None:
    h = np.array([-0.5, 0.0, 0.02, 0.5, 3.0])
    np.testing.assert_allclose(ClassK("linear", 4.0)(h), 4.0 * h)
    np.testing.assert_allclose(ClassK("cubic", 100.0)(h), 100.0 * h**3)
    capped = ClassK("cubic", 100.0, period_s=0.05)(h)
    np.testing.assert_allclose(
        capped, np.where(h > 0, np.minimum(100 * h**3, h / 0.05), 100 * h**3)
    )
    for alpha in (ClassK("linear", 4.0), ClassK("cubic", 100.0, 0.05), ClassK("linear", 0.5)):
        d, v = 0.3, math.hypot(1.0, 0.5)
        r = redundancy_radius(alpha, d, v)
        # At r* the barrier rate equals the largest closing speed: rows beyond it are implied.
        assert float(alpha(r * r - d * d)) == pytest.approx(4 * r * v, rel=1e-9)
        if alpha.kind == "linear" and alpha.period_s is None:  # closed form of the root
            a = alpha.gain
            assert r == pytest.approx((2 * v + math.sqrt(4 * v * v + a * a * d * d)) / a)
        for rr in (1.01 * r, 2 * r, 10 * r):
            assert float(alpha(rr * rr - d * d)) >= 4 * rr * v


def test_outputs_respect_every_bound() -> None:
    """Random starts inside and outside the box, packed and not, both modes: speeds, climb, and
    the altitude and fence barriers hold; pair halves hold for every robot not relaxed."""
    rng = np.random.default_rng(7)
    for trial in range(12):
        mode = ("decentralized", "centralized")[trial % 2]
        cfg = SafetyConfig(mode=mode, alpha=("linear", "cubic")[trial % 3 == 0])
        if cfg.alpha == "cubic":
            cfg = SafetyConfig(mode=mode, alpha="cubic", alpha_gain=100.0)
        n = 10
        pos = spread(rng, n, (0.6 if trial % 4 else 1.0) * cfg.d_safe, z=(0.05, 3.4))
        pos[: trial % 3, :2] *= 1.2  # a few robots outside the fence
        u_nom = rng.normal(0.0, 3.0, (n, 3))
        res = SafetyFilter(cfg, DOMAIN, period_s=DT).filter(pos, u_nom, pos[:, 2] * TAN)
        u = res.u_safe
        assert np.all(np.isfinite(u))
        assert np.all(np.isfinite(res.slack))
        assert np.all(np.linalg.norm(u[:, :2], axis=1) <= cfg.max_speed + 1e-9)
        assert np.all(np.abs(u[:, 2]) <= cfg.max_climb + 1e-9)
        for i in range(n):
            G, h = box_rows(cfg, pos[i], cfg.fence(DOMAIN))
            inside = cfg.z_min <= pos[i, 2] <= cfg.z_max and cfg.fence(DOMAIN).contains(pos[i, :2])
            if inside:  # outside, the barrier bound is clipped to the speed limits
                assert np.all(np.array(G) @ u[i] <= np.array(h) + 1e-6), (trial, i)
        relaxed = np.array([s == FilterStatus.INFEASIBLE for s in res.status])
        if mode == "decentralized":
            for i in np.flatnonzero(~relaxed):
                for j in neighbours(cfg, pos, pos[:, 2] * TAN, i):
                    d = pos[i] - pos[j]
                    hij = d @ d - cfg.d_safe**2
                    assert 2 * d @ u[i] >= -alpha_ref(cfg, hij) / 2 - 1e-6, (trial, i, j)


def test_infeasible_cases_are_flagged_never_nan() -> None:
    for mode in ("decentralized", "centralized"):
        cfg = SafetyConfig(mode=mode)
        flt = SafetyFilter(cfg, DOMAIN, period_s=DT)
        # Coincident robots (a fault): no direction to separate in; i climbs, j descends.
        pos = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [1.0, 0.5, 1.0]])
        res = flt.filter(pos, np.zeros((3, 3)), np.full(3, 0.3))
        assert res.status[:2] == (FilterStatus.INFEASIBLE,) * 2
        assert res.slack[0] > 0
        assert res.slack[1] > 0
        np.testing.assert_allclose(res.u_safe[0], [0, 0, cfg.max_climb], atol=1e-6)
        np.testing.assert_allclose(res.u_safe[1], [0, 0, -cfg.max_climb], atol=1e-6)
        # A robot below the floor under a neighbour closer than d_safe: the floor says climb,
        # the pair says descend; and three robots in a row, squeezed.
        pos = np.array(
            [[0.0, 0.0, 0.1], [0.0, 0.0, 0.35], [1.0, 0.0, 1.0], [1.1, 0.0, 1.0], [1.2, 0.0, 1.0]]
        )
        res = flt.filter(pos, np.zeros((5, 3)), np.full(5, 0.2))
        assert res.status[0] == FilterStatus.INFEASIBLE
        assert res.status[3] == FilterStatus.INFEASIBLE
        assert np.all(np.isfinite(res.u_safe))
        assert np.all(np.isfinite(res.min_barrier))
        assert np.all(np.linalg.norm(res.u_safe[:, :2], axis=1) <= cfg.max_speed + 1e-9)
        assert np.all(np.abs(res.u_safe[:, 2]) <= cfg.max_climb + 1e-9)
        # The floor is never relaxed: robot 0 climbs as its barrier asks, α(z_min − z).
        assert res.u_safe[0, 2] == pytest.approx(cfg.alpha_gain * (cfg.z_min - 0.1), abs=1e-6)
        assert flt.counters.infeasible >= 4
        assert flt.counters.relaxed >= 4


def test_inside_d_safe_but_escapable_is_exact() -> None:
    """A pair inside d_safe that can still separate as the barrier asks: slack stays 0, status
    active, and the halves of the (negative-h) rows hold."""
    cfg = SafetyConfig(alpha_gain=0.5)
    pos = np.array([[0.0, 0.0, 1.0], [0.25, 0.0, 1.0]])
    res = SafetyFilter(cfg, DOMAIN, period_s=DT).filter(pos, np.zeros((2, 3)), np.full(2, 0.1))
    assert res.status == (FilterStatus.ACTIVE, FilterStatus.ACTIVE)
    assert np.all(res.slack == 0.0)
    d = pos[0] - pos[1]
    h = d @ d - cfg.d_safe**2
    assert h < 0
    assert 2 * d @ res.u_safe[0] >= -cfg.alpha_gain * h / 2 - 1e-9
    assert 2 * -d @ res.u_safe[1] >= -cfg.alpha_gain * h / 2 - 1e-9


def test_untrusted_solver_result_hovers() -> None:
    """If OSQP cannot finish (here: a real solve with an iteration budget of 1), every robot that
    needed the QP gets u = 0 and is flagged; robots already safe keep û. (Without the
    active-set pass, which would solve them before OSQP.)"""
    rng = np.random.default_rng(3)
    cfg = SafetyConfig()
    pos = spread(rng, 8, 1.05 * cfg.d_safe)
    u_nom = crowding(rng, pos, 1.5)
    flt = SafetyFilter(cfg, DOMAIN, period_s=DT, active_set_rounds=0)
    flt.filter(pos, -u_nom, pos[:, 2] * TAN)  # sets up the problem; its solution is far off
    first = SafetyFilter(cfg, DOMAIN, period_s=DT).filter(pos, u_nom, pos[:, 2] * TAN)
    flt._fleet_qp._solver.update_settings(max_iter=1)
    res = flt.filter(pos, u_nom, pos[:, 2] * TAN)
    needed = np.array([s != FilterStatus.INACTIVE for s in first.status])
    assert needed.any()
    for i, s in enumerate(res.status):
        if needed[i]:
            assert s == FilterStatus.INFEASIBLE
            np.testing.assert_array_equal(res.u_safe[i], 0.0)
        else:
            np.testing.assert_array_equal(res.u_safe[i], u_nom[i])
    assert flt.counters.hovered == needed.sum()


def test_pattern_grows_only_when_needed() -> None:
    """Slots are placeholders when unused: changing neighbours reuse the OSQP setup; a robot
    with more neighbours than the capacity makes it set up again, larger. (OSQP alone: the
    active-set pass would solve these without it.)"""
    cfg = SafetyConfig()
    flt = SafetyFilter(cfg, DOMAIN, period_s=DT, active_set_rounds=0)
    radii = np.full(4, 0.1)
    line = np.array([[-1.0, 0.0, 1.0], [-0.6, 0.0, 1.0], [0.6, 0.0, 1.0], [1.0, 0.0, 1.0]])
    closing = np.array([[1.0, 0, 0], [-1.0, 0, 0], [1.0, 0, 0], [-1.0, 0, 0]])
    flt.filter(line, closing, radii)  # pairs (0, 1) and (2, 3) have rows
    assert flt.counters.setups == 1
    res = flt.filter(line[[0, 2, 1, 3]], closing[[0, 2, 1, 3]], radii)  # now (0, 2) and (1, 3)
    assert flt.counters.setups == 1
    assert res.status == (FilterStatus.ACTIVE,) * 4
    crowd = np.array([[0, 0, 1.0], [0.35, 0, 1.0], [-0.35, 0, 1.0], [0, 0.35, 1.0]])
    inward = -crowd + [0, 0, 1.0]
    res = flt.filter(crowd, inward, radii)
    assert flt.counters.setups == 2  # robot 0 has three neighbours now
    for i in range(4):
        ref = eq13_reference(cfg, crowd, inward, radii, i)
        np.testing.assert_allclose(res.u_safe[i], ref, atol=1e-6)


def test_off_mode_drops_the_pair_rows_but_keeps_the_limits() -> None:
    cfg = SafetyConfig(mode="off", horizon_s=0.2)  # safety reach 0.3 + 2·1.118·0.2 = 0.75
    pos = np.array([[0.0, 0.0, 1.0], [0.2, 0.0, 1.0], [1.4, 1.1, 0.3]])
    radii = np.array([0.1, 0.1, 0.01])
    slow = np.array([[0.5, 0, 0], [-0.5, 0, 0], [0, 0, -0.05]])  # closing in, within the limits
    res = SafetyFilter(cfg, DOMAIN).filter(pos, slow, radii)
    np.testing.assert_allclose(res.u_safe, slow, atol=1e-9)  # no pair barrier stops them
    assert res.status == (FilterStatus.INACTIVE,) * 3
    assert res.min_barrier[0] == pytest.approx(0.04 - cfg.d_safe**2)  # still reported
    assert res.min_barrier[2] == np.inf  # alone: no overlap and beyond the safety reach
    fast = np.array([[5.0, 0, 0], [-5.0, 0, 0], [0, 0, -9.0]])
    res = SafetyFilter(cfg, DOMAIN).filter(pos, fast, radii)
    assert np.all(np.linalg.norm(res.u_safe[:, :2], axis=1) <= cfg.max_speed + 1e-9)
    assert np.all(np.abs(res.u_safe[:, 2]) <= cfg.max_climb + 1e-9)
    assert res.status == (FilterStatus.ACTIVE,) * 3
