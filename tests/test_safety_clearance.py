"""Per-robot clearances (position uncertainty): pair (i, j) keeps d_safe + c_i + c_j, and robot i
keeps fence_margin + c_i from the fence.

The filter's barriers act on reported positions; a robot whose report may be c_i off gets
clearance c_i, so the true distance stays ≥ d_safe while every report is within its c.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from polygon_reference import edge_distance
from test_safety_qp import crowding, spread

from groundstation.coverage.domain import Rect
from groundstation.coverage.polygons import polygon_domain
from groundstation.safety import Obstacles, SafetyConfig, SafetyFilter

DOMAIN = Rect(-1.5, 1.5, -1.2, 1.2)
TAN = math.tan(math.radians(30.0))
DT = 0.05
CONFIG = SafetyConfig(d_safe=0.3, alpha_gain=2.0, max_speed=0.5, max_climb=0.3)


@pytest.mark.parametrize("mode", ["decentralized", "centralized"])
def test_zero_clearance_is_no_clearance(mode: str) -> None:
    rng = np.random.default_rng(2)
    cfg = SafetyConfig(**{**CONFIG.__dict__, "mode": mode})
    with_c = SafetyFilter(cfg, DOMAIN, period_s=DT, max_clearance=0.1)
    without = SafetyFilter(cfg, DOMAIN, period_s=DT)
    for _ in range(20):
        pos = spread(rng, 8, 0.31)
        u = crowding(rng, pos, 0.4)
        radii = pos[:, 2] * TAN
        a = with_c.filter(pos, u, radii, clearance=np.zeros(8))
        b = without.filter(pos, u, radii)
        np.testing.assert_allclose(a.u_safe, b.u_safe, atol=1e-9)
        np.testing.assert_allclose(a.min_barrier, b.min_barrier)


@pytest.mark.parametrize("mode", ["decentralized", "centralized"])
def test_a_head_on_pair_stops_at_d_safe_plus_both_clearances(mode: str) -> None:
    """Closed loop, single integrator, zero-order hold: the pair closes until its distance is
    d_safe + c_1 + c_2 (to a millimetre), never less; with no clearance it comes to d_safe."""
    cfg = SafetyConfig(**{**CONFIG.__dict__, "mode": mode})
    flt = SafetyFilter(cfg, DOMAIN, period_s=DT, max_clearance=0.2)
    for clearance in ([0.0, 0.0], [0.05, 0.15], [0.2, 0.2]):
        pos = np.array([[-0.8, 0.0, 1.0], [0.8, 0.0, 1.0]])
        closest = np.inf
        for _ in range(400):
            u_nom = np.array([[0.5, 0.0, 0.0], [-0.5, 0.0, 0.0]])
            u = flt.filter(pos, u_nom, pos[:, 2] * TAN, clearance=np.array(clearance)).u_safe
            pos = pos + DT * u
            closest = min(closest, float(np.linalg.norm(pos[0] - pos[1])))
        keep = cfg.d_safe + sum(clearance)
        assert closest >= keep - 1e-9, (clearance, closest)
        assert closest <= keep + 1e-3, (clearance, closest)


def test_each_robot_alone_gets_what_the_fleet_gets() -> None:
    """filter_robot with its own and its neighbours' clearances = filter's row for it."""
    rng = np.random.default_rng(5)
    flt = SafetyFilter(CONFIG, DOMAIN, period_s=DT, max_clearance=0.1)
    solo = SafetyFilter(CONFIG, DOMAIN, period_s=DT, max_clearance=0.1)
    for _ in range(15):
        pos = spread(rng, 6, 0.5)
        u = crowding(rng, pos, 0.4)
        radii = pos[:, 2] * TAN
        c = rng.uniform(0.0, 0.1, 6)
        fleet = flt.filter(pos, u, radii, clearance=c)
        for i in range(6):
            others = np.delete(np.arange(6), i)
            one = solo.filter_robot(pos[i], u[i], radii[i], pos[others], radii[others],
                                    clearance=np.concatenate([[c[i]], c[others]]))  # fmt: skip
            np.testing.assert_allclose(one.u_safe[0], fleet.u_safe[i], atol=1e-6)
            assert one.min_barrier[0] == pytest.approx(fleet.min_barrier[i])


def test_an_obstacle_is_kept_at_d_safe_plus_the_robot_s_clearance() -> None:
    """A robot driven at a still obstacle stops where it would without clearance, c further."""

    def closest(c: float) -> float:
        flt = SafetyFilter(CONFIG, DOMAIN, period_s=DT, max_clearance=0.2)
        obstacle = Obstacles(np.array([[0.5, 0.0, 1.0]]), np.zeros((1, 3)))
        pos, nearest = np.array([[-0.5, 0.0, 1.0]]), np.inf
        for _ in range(300):
            u = flt.filter(pos, np.array([[0.5, 0.0, 0.0]]), pos[:, 2] * TAN,
                           obstacles=obstacle, clearance=np.array([c])).u_safe  # fmt: skip
            pos = pos + DT * u
            nearest = min(nearest, float(np.linalg.norm(pos[0] - [0.5, 0.0, 1.0])))
        return nearest

    plain, cleared = closest(0.0), closest(0.15)
    assert plain >= CONFIG.d_safe
    assert cleared >= CONFIG.d_safe + 0.15
    assert cleared - plain == pytest.approx(0.15, abs=2e-3)


def test_clearances_outside_what_the_filter_was_built_for_are_refused() -> None:
    flt = SafetyFilter(CONFIG, DOMAIN, period_s=DT, max_clearance=0.1)
    pos = np.array([[0.0, 0.0, 1.0], [0.5, 0.0, 1.0]])
    u, radii = np.zeros((2, 3)), np.full(2, 0.5)
    for bad in ([0.0, 0.2], [-0.01, 0.0], [math.nan, 0.0], [0.0]):
        with pytest.raises(ValueError, match="clearance"):
            flt.filter(pos, u, radii, clearance=np.array(bad))


def _edge_gap(domain, xy: np.ndarray) -> float:
    """Distance from a point to the nearest edge of `domain` (a Rect's sides or a polygon's)."""
    if isinstance(domain, Rect):
        x, y = xy
        return min(x - domain.x_min, domain.x_max - x, y - domain.y_min, domain.y_max - y)
    return float(edge_distance(domain, xy[None])[0])


# A slanted outer edge and a square keep-out zone, so that rows other than the axis-aligned
# box sides are exercised.
PEN = polygon_domain([[-1.5, -1.2], [1.5, -1.2], [1.0, 1.2], [-1.5, 1.2]],
                     [[[-0.3, -0.3], [-0.3, 0.3], [0.3, 0.3], [0.3, -0.3]]])  # fmt: skip


@pytest.mark.parametrize("mode", ["decentralized", "centralized", "off"])
@pytest.mark.parametrize(
    ("domain", "start", "push"),
    [
        (DOMAIN, [0.9, 0.2], [1.0, 0.0]),  # at the box's right side
        (PEN, [0.5, 0.0], [1.0, 0.2]),  # at the slanted outer edge
        (PEN, [-1.0, 0.1], [1.0, 0.0]),  # at the keep-out zone
    ],
)
def test_the_fence_keeps_the_true_position_when_the_report_is_off_by_the_clearance(
    mode: str, domain, start: list[float], push: list[float]
) -> None:
    """A robot driven at the fence whose report is c too far from it (the worst error its
    clearance c covers): its true position stays ≥ fence_margin from the edge at every sample,
    and comes within 1 mm of it; with no clearance the truth goes c past the fence."""
    cfg = SafetyConfig(**{**CONFIG.__dict__, "mode": mode, "fence_margin": 0.1})
    c = 0.06  # less than fence_margin, so that the truth stays inside D without clearance too

    def closest(clearance: float) -> float:
        flt = SafetyFilter(cfg, domain, period_s=DT, max_clearance=c)
        true = np.array([[*start, 1.0]])
        u_nom = np.array([[*push, 0.0]]) * 0.5 / np.linalg.norm(push)
        nearest = np.inf
        for _ in range(300):
            # The report errs by c away from the nearest edge, the way the fence could not see.
            gap = _edge_gap(domain, true[0, :2])
            step = np.array([[1e-6, 0.0], [0.0, 1e-6]])
            grad = np.array([_edge_gap(domain, true[0, :2] + s) - gap for s in step]) / 1e-6
            report = true.copy()
            report[0, :2] += c * grad / np.linalg.norm(grad)
            u = flt.filter(report, u_nom, report[:, 2] * TAN,
                           clearance=np.array([clearance])).u_safe  # fmt: skip
            true = true + DT * u
            nearest = min(nearest, _edge_gap(domain, true[0, :2]))
        return nearest

    cleared, plain = closest(c), closest(0.0)
    assert cfg.fence_margin - 1e-9 <= cleared <= cfg.fence_margin + 1e-3, cleared
    assert plain == pytest.approx(cfg.fence_margin - c, abs=1e-3)
