"""Obstacle rows (vehicles that do not take our inputs) against an independent derivation.

The reference row is written again here in the unnormalised form: with d = x_i − ô_k,
ô_k = p_k + v_k·τ and D(τ) = d_safe + ½aτ², h' ≥ h − dt·α(h) over one zero-order-hold period
holds if 2dᵀ(u_i − v_k) ≥ −α(h) + (D(τ + dt)² − D(τ)²)/dt (‖d'‖² ≥ ‖d‖² + 2dt·dᵀ(u_i − v_k)).
The closed loop flies real obstacles whose acceleration is bounded by `obstacle_accel`, with
delayed and frozen (stale) measurements, and checks the true distance at every substep.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.optimize import nnls

from groundstation.coverage.domain import Rect
from groundstation.safety import FilterStatus, Obstacles, SafetyConfig, SafetyFilter
from groundstation.safety.barriers import ClassK, speed_bound
from groundstation.safety.obstacles import obstacle_terms

DT = 0.1
SUB = 10  # substeps per period: the obstacles' piecewise-constant accelerations, the checks
TOL = 1e-6
BIG = Rect(-30.0, 30.0, -30.0, 30.0)
SMALL = Rect(-1.5, 1.5, -1.2, 1.2)
LOOP = SafetyConfig(
    d_safe=1.0, max_speed=2.0, max_climb=2.0, z_min=0.2, z_max=20.0, alpha_gain=2.0,
    obstacle_accel=0.5,
)  # fmt: skip


def alpha_ref(cfg: SafetyConfig, h: float, period: float | None) -> float:
    value = cfg.alpha_gain * (h if cfg.alpha == "linear" else h**3)
    return min(value, h / period) if period is not None and h > 0 else value


def reference_row(cfg: SafetyConfig, x, p, v, tau: float, dt: float | None):
    """(a, b, h) of the row a·u ≥ b (unnormalised) for robot at x and obstacle (p, v, τ)."""
    a_max = cfg.obstacle_accel
    d = x - (p + v * tau)
    d0 = cfg.d_safe + 0.5 * a_max * tau**2
    h = d @ d - d0**2
    if dt is None:  # continuous time: ḣ = 2dᵀ(u − v) − 2D·Ḋ, Ḋ = aτ
        growth = 2.0 * d0 * a_max * tau
    else:
        d1 = cfg.d_safe + 0.5 * a_max * (tau + dt) ** 2
        growth = (d1**2 - d0**2) / dt
    return 2.0 * d, 2.0 * d @ v - alpha_ref(cfg, h, dt) + growth, h


def reference_neighbour(cfg: SafetyConfig, x, r, p, v, tau, r_k) -> bool:
    """Disks overlap, or closer than what can close within the horizon (with the margin)."""
    o = p + v * tau
    H = cfg.horizon_s
    reach = cfg.d_safe + 0.5 * cfg.obstacle_accel * (tau + H) ** 2
    reach += (speed_bound(cfg) + np.linalg.norm(v)) * H
    return bool(np.linalg.norm((x - o)[:2]) < r + r_k or np.linalg.norm(x - o) < reach)


vec = st.tuples(*[st.floats(-3.0, 3.0)] * 3).map(np.array)


@settings(max_examples=150, deadline=None)
# Found by hypothesis in CI (2026-12-19): r_k² underflowed to 0, so the disks did not "overlap".
@example(x=np.zeros(3), p=np.array([0.0, 0.0, 2.0]), v=np.zeros(3), tau=0.0, r=0.0,
         r_k=2.791996895540019e-210, dt=None, alpha="linear", accel=0.0)  # fmt: skip
@given(
    x=vec, p=vec, v=vec, tau=st.floats(0.0, 2.0), r=st.floats(0.0, 1.0), r_k=st.floats(0.0, 1.0),
    dt=st.sampled_from([None, 0.02, 0.1]), alpha=st.sampled_from(["linear", "cubic"]),
    accel=st.floats(0.0, 3.0),
)  # fmt: skip
def test_row_matches_the_derivation(x, p, v, tau, r, r_k, dt, alpha, accel) -> None:
    cfg = SafetyConfig(alpha=alpha, alpha_gain=3.0, obstacle_accel=accel, d_safe=0.4)
    obs = Obstacles(p[None], v[None], np.array([tau]), np.array([r_k]))
    terms = obstacle_terms(
        x[None], np.array([r]), obs, d_safe=cfg.d_safe, accel=accel, horizon_s=cfg.horizon_s,
        alpha=ClassK(alpha, cfg.alpha_gain, dt), v=speed_bound(cfg),
    )  # fmt: skip
    near = reference_neighbour(cfg, x, r, p, v, tau, r_k)
    assert len(terms.ego) == int(near)
    if not near:
        return
    a, b, h = reference_row(cfg, x, p, v, tau, dt)
    scale = np.linalg.norm(a)
    assert terms.h[0] == pytest.approx(h, rel=1e-9, abs=1e-9)
    if scale < 1e-6:
        return  # coincident: the row has no direction (climb), checked elsewhere
    np.testing.assert_allclose(terms.normal[0] * scale, a, rtol=1e-9, atol=1e-9)
    # The code's two clips, both only where no input helps (|bound| > v): the α term at ≥ −4v,
    # the bound at ≤ 4v.
    v_bound = speed_bound(cfg)
    alpha_term = alpha_ref(cfg, h, dt)
    rest = (b + alpha_term) / scale  # nᵀv_k plus the margin's growth
    expected = min(-max(alpha_term / scale, -4.0 * v_bound) + rest, 4.0 * v_bound)
    assert terms.bound[0] == pytest.approx(expected, rel=1e-9, abs=1e-9)
    if abs(b / scale) < v_bound:
        assert terms.bound[0] == pytest.approx(b / scale, rel=1e-9, abs=1e-9)


def unit_clip(vector: np.ndarray, limit: float) -> np.ndarray:
    norm = np.linalg.norm(vector)
    return vector if norm <= limit else vector * (limit / norm)


SCENARIOS = {  # robot start, obstacle start, obstacle velocity direction
    "head-on": ([0.0, 0.0, 8.0], [5.0, 0.0, 8.0], [-1.0, 0.0, 0.0]),
    "crossing": ([0.0, 0.0, 8.0], [0.4, -5.0, 8.2], [0.0, 1.0, 0.0]),
    "from above": ([0.0, 0.0, 8.0], [0.5, 0.2, 12.0], [0.0, 0.0, -1.0]),
    "diagonal": ([0.0, 0.0, 8.0], [4.0, 3.0, 9.0], [-0.8, -0.6, -0.25]),
}


def fly(cfg, scenario, speed, delay_s, freeze, seed, chase) -> float:
    """Closed loop: the true least distance over every substep; asserts no tick is infeasible.

    The obstacle's acceleration is piecewise constant per substep with ‖a‖ ≤ obstacle_accel
    (a random push plus a pull back to its cruise velocity, so it stays near `speed`); its
    measurements are `delay_s` old, and with `freeze` none arrive for 0.6 s once it is near (a
    stale link: the age grows and the last measurement is predicted on).
    """
    rng = np.random.default_rng(seed)
    robot0, obst0, direction = (np.array(a, dtype=float) for a in SCENARIOS[scenario])
    cruise = speed * direction / np.linalg.norm(direction)
    h = DT / SUB
    flt = SafetyFilter(cfg, BIG, period_s=DT)
    x, o, w = robot0.copy(), obst0.copy(), cruise.copy()
    lag = round(delay_s / h)
    history = [(o.copy(), w.copy())] * (lag + 1)  # substep states, newest last
    frozen: tuple[np.ndarray, np.ndarray, int] | None = None
    freeze_from = None  # the tick the link goes stale: when the obstacle is first near
    least = np.inf
    for tick in range(70):
        if freeze_from is None and np.linalg.norm(history[-1][0] - x) < 1.5 * cfg.d_safe:
            freeze_from = tick
        if freeze and freeze_from is not None and tick < freeze_from + 6:
            if frozen is None:
                frozen = (*history[-1 - lag], 0)
            p_meas, v_meas, since = frozen
            age = delay_s + since * h
            frozen = (p_meas, v_meas, since + SUB)
        else:
            frozen = None
            (p_meas, v_meas), age = history[-1 - lag], delay_s
        obs = Obstacles(p_meas[None], v_meas[None], np.array([age]))
        u_nom = (unit_clip(1e3 * (p_meas - x), 1.5) if chase else np.zeros(3))[None]
        res = flt.filter(x[None], u_nom, np.array([0.5]), obstacles=obs)
        assert res.status[0] != FilterStatus.INFEASIBLE, (tick, res)
        u = res.u_safe[0]
        for _ in range(SUB):
            acc = unit_clip(-2.0 * (w - cruise) + rng.normal(0.0, cfg.obstacle_accel, 3),
                            cfg.obstacle_accel)  # fmt: skip
            o = o + w * h + 0.5 * acc * h * h
            w = w + acc * h
            x = x + u * h
            history.append((o.copy(), w.copy()))
            least = min(least, float(np.linalg.norm(x - o)))
        history = history[-lag - 1 :]
    return least


@settings(max_examples=60, deadline=None)
@given(
    scenario=st.sampled_from(sorted(SCENARIOS)),
    speed=st.floats(0.3, 0.8),
    delay_s=st.sampled_from([0.0, 0.05, 0.3]),
    freeze=st.booleans(),
    seed=st.integers(0, 2**16),
    chase=st.booleans(),
    alpha=st.sampled_from(["linear", "cubic"]),
)
def test_closed_loop_never_closer_than_d_safe(
    scenario, speed, delay_s, freeze, seed, chase, alpha
) -> None:
    """The obstacle's true speed stays below speed + a, and speed + a + a·(τ + dt) below the
    robot's speed polygon (0.92·max_speed): the robot can always flee, so it must."""
    cfg = SafetyConfig(**{**LOOP.__dict__, "alpha": alpha, "alpha_gain": 2.0 if alpha ==
                          "linear" else 1.0})  # fmt: skip
    least = fly(cfg, scenario, speed, delay_s, freeze, seed, chase)
    assert least >= cfg.d_safe - TOL


@pytest.mark.parametrize("scenario", sorted(SCENARIOS))
def test_closed_loop_centralized(scenario: str) -> None:
    cfg = SafetyConfig(**{**LOOP.__dict__, "mode": "centralized"})
    least = fly(cfg, scenario, 0.8, 0.3, True, 7, True)
    assert LOOP.d_safe - TOL <= least < LOOP.d_safe + 0.2  # held off, and closely


def test_closed_loop_actually_engages() -> None:
    """Without the obstacle row the chasing robot would hit it: the test above is not vacuous."""
    cfg = SafetyConfig(**{**LOOP.__dict__, "mode": "off"})
    assert fly(cfg, "head-on", 0.8, 0.0, False, 1, True) < 0.1


def spread(rng: np.random.Generator, n: int, d_min: float, box: Rect, z=(0.4, 1.4)):
    pts: list[np.ndarray] = []
    while len(pts) < n:
        p = np.array([rng.uniform(box.x_min, box.x_max), rng.uniform(box.y_min, box.y_max),
                      rng.uniform(*z)])  # fmt: skip
        if all(np.linalg.norm(p - q) > d_min for q in pts):
            pts.append(p)
    return np.array(pts)


def fleet_with_obstacles(seed: int, n: int, k: int, cfg: SafetyConfig):
    """n robots and k obstacles in SMALL's fence, the robots pushed together and at the
    obstacles, the obstacles slow and heading into the crowd; some measurements old."""
    rng = np.random.default_rng(seed)
    both = spread(rng, n + k, 1.05 * cfg.d_safe, Rect(-1.3, 1.3, -1.0, 1.0))
    pos, obs_pos = both[:n], both[n:]
    toward = pos.mean(axis=0) - pos
    u_nom = 1.2 * toward / np.linalg.norm(toward, axis=1, keepdims=True)
    u_nom += rng.normal(0.0, 0.5, pos.shape)
    vel = 0.3 * (pos.mean(axis=0) - obs_pos) + rng.normal(0.0, 0.1, obs_pos.shape)
    age = rng.choice([0.0, 0.0, 0.05, 0.2], k)
    obstacles = Obstacles(obs_pos - vel * age[:, None], vel, age, rng.uniform(0.0, 0.4, k))
    return pos, u_nom, pos[:, 2] * math.tan(math.radians(30.0)), obstacles


def test_filter_robot_matches_the_fleet_with_obstacles() -> None:
    cfg = SafetyConfig(obstacle_accel=1.0)
    for seed in range(3):
        pos, u_nom, radii, obs = fleet_with_obstacles(seed, 20, 4, cfg)
        fleet = SafetyFilter(cfg, SMALL, period_s=0.05).filter(pos, u_nom, radii, obstacles=obs)
        assert FilterStatus.ACTIVE in fleet.status
        agent = SafetyFilter(cfg, SMALL, period_s=0.05)
        for i in range(len(pos)):
            others = [j for j in range(len(pos)) if j != i]
            one = agent.filter_robot(
                pos[i], u_nom[i], radii[i], pos[others], radii[others], obstacles=obs
            )
            np.testing.assert_allclose(one.u_safe[0], fleet.u_safe[i], atol=1e-9)
            assert one.status[0] == fleet.status[i]
            assert one.min_barrier[0] == pytest.approx(fleet.min_barrier[i], abs=1e-12)


class StackedRows:
    """a·u ≥ b rows over the stacked inputs u (3N) of n robots."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.rows: list[np.ndarray] = []
        self.bounds: list[float] = []
        self.is_obstacle: list[bool] = []

    def add(self, i: int, a_i, b: float, j: int | None = None, a_j=None, obstacle=False) -> None:
        a = np.zeros(3 * self.n)
        a[3 * i : 3 * i + 3] = a_i
        if j is not None:
            a[3 * j : 3 * j + 3] = a_j
        self.rows.append(a)
        self.bounds.append(b)
        self.is_obstacle.append(obstacle)


def test_centralized_meets_kkt_with_obstacle_rows() -> None:
    """Eq. 12 with every pair and the obstacle rows of the neighbour rule: feasibility,
    stationarity with λ ≥ 0 on the active rows (NNLS), complementarity, all to 1e-6."""
    dt = 0.05
    engaged = 0
    for seed in range(4):
        cfg = SafetyConfig(mode="centralized", alpha_gain=2.0, obstacle_accel=1.0)
        pos, u_nom, radii, obs = fleet_with_obstacles(10 + seed, 10, 3, cfg)
        n = len(pos)
        res = SafetyFilter(cfg, SMALL, period_s=dt).filter(pos, u_nom, radii, obstacles=obs)
        assert set(res.status) <= {FilterStatus.ACTIVE, FilterStatus.INACTIVE}
        fence = cfg.fence(SMALL)
        rows = StackedRows(n)
        add = rows.add
        rho = cfg.max_speed * math.cos(math.pi / 8)
        for i in range(n):
            p = pos[i]
            for m in range(8):
                ang = 2 * math.pi * m / 8
                add(i, [-math.cos(ang), -math.sin(ang), 0.0], -rho)
            add(i, [0, 0, -1], -cfg.max_climb)
            add(i, [0, 0, 1], -cfg.max_climb)
            add(i, [0, 0, 1], -alpha_ref(cfg, p[2] - cfg.z_min, dt))
            add(i, [0, 0, -1], -alpha_ref(cfg, cfg.z_max - p[2], dt))
            add(i, [1, 0, 0], -alpha_ref(cfg, p[0] - fence.x_min, dt))
            add(i, [-1, 0, 0], -alpha_ref(cfg, fence.x_max - p[0], dt))
            add(i, [0, 1, 0], -alpha_ref(cfg, p[1] - fence.y_min, dt))
            add(i, [0, -1, 0], -alpha_ref(cfg, fence.y_max - p[1], dt))
            for j in range(i + 1, n):
                d = pos[i] - pos[j]
                add(i, 2 * d, -alpha_ref(cfg, d @ d - cfg.d_safe**2, dt), j, -2 * d)
            for k in range(len(obs)):
                o = (obs.positions[k], obs.velocities[k], obs.age_s[k], obs.radii[k])
                if reference_neighbour(cfg, p, radii[i], *o):
                    a, b, _ = reference_row(cfg, p, o[0], o[1], o[2], dt)
                    add(i, a, b, obstacle=True)
        A, b = np.array(rows.rows), np.array(rows.bounds)
        u = res.u_safe.ravel()
        slack = A @ u - b
        assert slack.min() >= -1e-6
        active = slack <= 1e-6
        grad = 2.0 * (u - u_nom.ravel())  # ∇‖u − û‖² = Σ λ_k a_k
        lam, resid = nnls(A[active].T, grad)
        assert resid <= 1e-6, resid
        assert np.max(lam * slack[active], initial=0.0) <= 1e-6
        engaged += int(np.any(active & np.array(rows.is_obstacle)))
    assert engaged  # some obstacle row was active: the KKT check covers them


def test_off_mode_drops_obstacle_rows_but_keeps_the_limits() -> None:
    cfg = SafetyConfig(mode="off")
    pos = np.array([[0.0, 0.0, 1.0]])
    obs = Obstacles(np.array([[0.4, 0.0, 1.0]]), np.array([[-0.5, 0.0, 0.0]]))
    toward = np.array([[0.5, 0.0, 0.0]])
    on = SafetyFilter(SafetyConfig(), SMALL, period_s=0.05).filter(
        pos, toward, np.array([0.1]), obstacles=obs
    )
    assert on.status == (FilterStatus.ACTIVE,)  # the same input is filtered when mode is on
    res = SafetyFilter(cfg, SMALL, period_s=0.05).filter(pos, toward, np.array([0.1]),
                                                         obstacles=obs)  # fmt: skip
    np.testing.assert_allclose(res.u_safe, toward, atol=1e-12)
    assert res.status == (FilterStatus.INACTIVE,)
    assert res.min_barrier[0] == pytest.approx(0.4**2 - cfg.d_safe**2)  # still reported
    fast = np.array([[5.0, 0.0, -9.0]])
    res = SafetyFilter(cfg, SMALL, period_s=0.05).filter(pos, fast, np.array([0.1]),
                                                         obstacles=obs)  # fmt: skip
    assert np.linalg.norm(res.u_safe[0, :2]) <= cfg.max_speed + 1e-9
    assert abs(res.u_safe[0, 2]) <= cfg.max_climb + 1e-9
    assert res.status == (FilterStatus.ACTIVE,)


@pytest.mark.parametrize("mode", ["decentralized", "centralized"])
def test_obstacle_faster_than_the_robot_is_infeasible_never_nan(mode: str) -> None:
    """Head-on at twice max_speed: no input keeps h ≥ 0; the robot flees at full speed along
    the normal (the slack fallback), finite, flagged and counted; a far robot is untouched."""
    cfg = SafetyConfig(mode=mode, d_safe=0.3)
    flt = SafetyFilter(cfg, SMALL, period_s=0.05)
    pos = np.array([[0.0, 0.0, 1.0], [-1.2, -0.9, 0.5]])
    obs = Obstacles(np.array([[0.4, 0.0, 1.0]]), np.array([[-2.0 * cfg.max_speed, 0.0, 0.0]]))
    res = flt.filter(pos, np.zeros((2, 3)), np.full(2, 0.1), obstacles=obs)
    assert res.status == (FilterStatus.INFEASIBLE, FilterStatus.INACTIVE)
    assert res.slack[0] > 0
    assert np.all(np.isfinite(res.u_safe))
    rho = cfg.max_speed * math.cos(math.pi / 8)
    np.testing.assert_allclose(res.u_safe[0], [-rho, 0.0, 0.0], atol=1e-6)
    np.testing.assert_array_equal(res.u_safe[1], 0.0)
    assert flt.counters.infeasible == 1
    assert flt.counters.obstacle_infeasible == 1
    one = SafetyFilter(cfg, SMALL, period_s=0.05)
    res = one.filter_robot(pos[0], np.zeros(3), 0.1, pos[1:], np.array([0.1]), obstacles=obs)
    assert res.status == (FilterStatus.INFEASIBLE,)
    assert one.counters.obstacle_infeasible == 1
    # A pair fault (coincident robots) is infeasible too, but not counted as an obstacle's.
    res = flt.filter(np.array([[0.0, 0, 1.0], [0.0, 0, 1.0]]), np.zeros((2, 3)), np.full(2, 0.1))
    assert res.status == (FilterStatus.INFEASIBLE,) * 2
    assert flt.counters.obstacle_infeasible == 1


def test_stale_obstacle_is_predicted_on_with_a_growing_margin() -> None:
    """The barrier is on p + v·τ with D(τ) = d_safe + ½aτ²: a 2 s old obstacle that was heading
    away is no longer where it was measured, and its margin has grown."""
    cfg = SafetyConfig(obstacle_accel=0.1)
    flt = SafetyFilter(cfg, SMALL, period_s=0.05)
    pos = np.array([[0.0, 0.0, 1.0]])
    obs = Obstacles(np.array([[0.0, 0.5, 1.0]]), np.array([[0.0, 0.1, 0.0]]), np.array([2.0]))
    res = flt.filter(pos, np.zeros((1, 3)), np.array([0.1]), obstacles=obs)
    assert res.min_barrier[0] == pytest.approx(0.7**2 - (0.3 + 0.5 * 0.1 * 4.0) ** 2)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"positions": np.zeros((2, 3)), "velocities": np.zeros((3, 3))}, "expected"),
        ({"positions": np.zeros((2, 2)), "velocities": np.zeros((2, 2))}, "expected"),
        ({"positions": np.zeros(6), "velocities": np.zeros((2, 3))}, "expected"),
        ({"positions": np.zeros((2, 3)), "velocities": np.zeros((2, 3)), "age_s": np.zeros(3)},
         "expected"),
        ({"positions": np.zeros((1, 3)), "velocities": np.zeros((1, 3)), "radii": [[0.1]]},
         "expected"),
        ({"positions": [[0, np.nan, 0]], "velocities": np.zeros((1, 3))}, "positions"),
        ({"positions": np.zeros((1, 3)), "velocities": [[np.inf, 0, 0]]}, "velocities"),
        ({"positions": np.zeros((1, 3)), "velocities": np.zeros((1, 3)), "age_s": [np.nan]},
         "age_s"),
        ({"positions": np.zeros((1, 3)), "velocities": np.zeros((1, 3)), "age_s": [-0.1]},
         "≥ 0"),
        ({"positions": np.zeros((1, 3)), "velocities": np.zeros((1, 3)), "radii": [-1.0]},
         "≥ 0"),
    ],
)  # fmt: skip
def test_obstacles_are_validated(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        Obstacles(**kwargs)


def test_no_obstacles_is_the_plain_filter() -> None:
    """An empty Obstacles (and [] lists) changes nothing."""
    pos = np.array([[0.0, 0.0, 1.0], [0.35, 0.0, 1.0]])
    u = np.array([[0.5, 0.0, 0.0], [-0.5, 0.0, 0.0]])
    plain = SafetyFilter(SafetyConfig(), SMALL, period_s=0.05).filter(pos, u, np.full(2, 0.1))
    empty = Obstacles(np.zeros((0, 3)), [])
    assert len(empty) == 0
    res = SafetyFilter(SafetyConfig(), SMALL, period_s=0.05).filter(
        pos, u, np.full(2, 0.1), obstacles=empty
    )
    np.testing.assert_array_equal(res.u_safe, plain.u_safe)
    assert res.status == plain.status
