"""Structural properties of H and Theorem 1's quantities, and the documented edge cases."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from coverage_cases import PAPER_DOMAIN, problem, raster_density
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from groundstation.coverage.density import Raster
from groundstation.coverage.engine import CoverageProblem, Quadrature, evaluate
from groundstation.coverage.neighbours import pairs_within

robot = st.tuples(st.floats(-1.6, 1.6), st.floats(-1.0, 1.0), st.floats(0.1, 2.0))
configs = st.lists(robot, min_size=1, max_size=8).map(np.array)
SETTINGS = settings(max_examples=40, deadline=None, derandomize=True)


@SETTINGS
@given(pos=configs, density=st.sampled_from(["paper", "skewed", "uniform"]))
def test_H_lies_between_zero_and_H_max(pos, density):
    s = evaluate(problem(density), pos)
    assert -1e-12 <= s.H <= s.H_max * (1 + 1e-12)
    assert np.all(s.mass >= -1e-12)
    assert np.all(s.boundary_mass >= -1e-12)


@SETTINGS
@given(pos=configs)
def test_removing_a_robot_loses_exactly_P_i_m_i(pos):
    """H = H(x without i) + P_i m_i: m_i is the mass robot i adds per unit detection probability."""
    prob = problem("skewed")
    s = evaluate(prob, pos)
    for i in range(len(pos)):
        rest = evaluate(prob, np.delete(pos, i, axis=0)).H if len(pos) > 1 else 0.0
        P_i = prob.sensing.prob(pos[i, 2])
        assert s.H == pytest.approx(rest + P_i * s.mass[i], abs=1e-12)


@SETTINGS
@given(pos=configs)
def test_mirror_symmetry(pos):
    """The paper's density is symmetric in x and in y: mirroring the robots mirrors everything."""
    prob = problem("paper")
    s = evaluate(prob, pos)
    for axis in (0, 1):
        flip = np.ones(3)
        flip[axis] = -1.0
        m = evaluate(prob, pos * flip)
        assert m.H == pytest.approx(s.H, rel=1e-12, abs=1e-15)
        np.testing.assert_allclose(m.mass, s.mass, rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(m.boundary_mass, s.boundary_mass, rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(m.gradient, s.gradient * flip, rtol=1e-9, atol=1e-12)


@SETTINGS
@given(pos=configs, seed=st.integers(0, 2**32 - 1))
def test_robot_order_does_not_matter(pos, seed):
    """Up to the documented tie rule for coincident robots, which depends on the order."""
    assume(len(np.unique(pos, axis=0)) == len(pos))
    prob = problem("skewed")
    order = np.random.default_rng(seed).permutation(len(pos))
    s, t = evaluate(prob, pos), evaluate(prob, pos[order])
    assert t.H == pytest.approx(s.H, rel=1e-12, abs=1e-15)
    np.testing.assert_allclose(t.gradient, s.gradient[order], rtol=1e-9, atol=1e-12)


def test_each_robot_needs_only_its_overlapping_neighbours():
    """Remark 1: evaluating robot i with only the robots whose disks overlap its own is exact."""
    rng = np.random.default_rng(7)
    pos = np.column_stack(
        [rng.uniform(-1.6, 1.6, 25), rng.uniform(-1.0, 1.0, 25), rng.uniform(0.1, 0.35, 25)]
    )
    prob = problem("skewed", 40.0)
    full = evaluate(prob, pos)
    i_idx, j_idx = pairs_within(pos[:, :2], pos[:, 2] * prob.tan_theta)
    for i in range(len(pos)):
        near = np.concatenate([[i], j_idx[i_idx == i], i_idx[j_idx == i]])
        local = evaluate(prob, pos[near])
        assert local.mass[0] == pytest.approx(full.mass[i], rel=1e-12, abs=1e-15)
        assert local.boundary_mass[0] == pytest.approx(full.boundary_mass[i], rel=1e-12, abs=1e-15)
        np.testing.assert_allclose(local.u_nominal[0], full.u_nominal[i], rtol=1e-10, atol=1e-13)


def test_quadrature_has_converged():
    """The default quadrature agrees with a far finer one to near machine precision."""
    rng = np.random.default_rng(3)
    pos = np.column_stack(
        [rng.uniform(-1.6, 1.6, 12), rng.uniform(-1.0, 1.0, 12), rng.uniform(0.2, 1.0, 12)]
    )
    coarse = evaluate(problem("skewed"), pos)
    fine_problem = replace(problem("skewed"), quadrature=Quadrature(40, 0.05))
    fine = evaluate(fine_problem, pos)
    assert coarse.H == pytest.approx(fine.H, rel=1e-12)
    np.testing.assert_allclose(coarse.gradient, fine.gradient, rtol=1e-10, atol=1e-13)


# Edge cases: defined, documented, never NaN.


def _finite(s) -> None:
    for value in (
        s.H,
        s.H_max,
        s.mass,
        s.boundary_mass,
        s.boundary_centroid,
        s.gradient,
        s.u_nominal,
    ):
        assert np.all(np.isfinite(value))


def test_disk_covering_the_whole_domain():
    prob = problem("paper", 45.0)
    s = evaluate(prob, np.array([[0.0, 0.0, 3.0]]))
    _finite(s)
    P = prob.sensing.prob(3.0)
    assert s.H == pytest.approx(P * s.H_max, rel=1e-12)
    assert s.mass[0] == pytest.approx(s.H_max, rel=1e-12)
    assert s.boundary_mass[0] == 0.0
    assert not s.has_boundary[0]
    np.testing.assert_array_equal(s.boundary_centroid[0], [0.0, 0.0])
    np.testing.assert_array_equal(s.gradient[0, :2], [0.0, 0.0])
    # only the pull down remains: u_z = K P'(z)
    assert s.u_nominal[0, 2] == pytest.approx(prob.sensing.prob_dz(3.0), rel=1e-12)


def test_boundary_entirely_outside_the_domain():
    """A robot outside the domain whose disk misses it entirely contributes nothing."""
    prob = problem("paper", 45.0)
    s = evaluate(prob, np.array([[3.0, 3.0, 0.5], [0.0, 0.0, 0.4]]))
    _finite(s)
    assert s.mass[0] == 0.0
    assert s.boundary_mass[0] == 0.0
    np.testing.assert_array_equal(s.u_nominal[0], [0.0, 0.0, 0.0])
    alone = evaluate(prob, np.array([[0.0, 0.0, 0.4]]))
    assert s.H == pytest.approx(alone.H, rel=1e-14)


def test_zero_mass_under_a_disk_holds_the_robot():
    values = raster_density().values.copy()
    values[:, :20] = 0.0  # the left part of the domain carries no weight
    prob = CoverageProblem(PAPER_DOMAIN, Raster(PAPER_DOMAIN, values), problem().sensing, 1.0)
    s = evaluate(prob, np.array([[-1.3, 0.0, 0.2], [0.8, 0.0, 0.4]]))
    _finite(s)
    assert s.mass[0] == pytest.approx(0.0, abs=1e-15)
    np.testing.assert_array_equal(s.u_nominal[0], [0.0, 0.0, 0.0])
    assert np.any(s.u_nominal[1] != 0.0)


@pytest.mark.parametrize("offset", [0.0, 1e-15, 1e-13])
def test_coincident_robots_count_once_each(offset):
    """Two robots at one spot: the lower index covers the other's circle (one-sided value)."""
    prob = problem("uniform", 45.0)
    z = 0.5
    s = evaluate(prob, np.array([[0.1, 0.2, z], [0.1 + offset, 0.2, z]]))
    _finite(s)
    P = prob.sensing.prob(z)
    r = z * prob.tan_theta
    assert s.H == pytest.approx(1.3 * (1 - (1 - P) ** 2) * np.pi * r * r, rel=1e-10)
    # each robot's mass sees the other: m_i = (1 − P) c π r²
    np.testing.assert_allclose(s.mass, 1.3 * (1 - P) * np.pi * r * r, rtol=1e-10)


def test_non_positive_altitude_is_refused():
    with pytest.raises(ValueError, match="altitude"):
        evaluate(problem(), np.array([[0.0, 0.0, 0.0]]))
    with pytest.raises(ValueError, match="finite"):
        evaluate(problem(), np.array([[np.nan, 0.0, 1.0]]))


def test_no_robots():
    s = evaluate(problem(), np.zeros((0, 3)))
    assert s.H == 0.0
    assert s.u_nominal.shape == (0, 3)


@pytest.mark.parametrize("density", ["paper", "raster"])
def test_the_arc_integrals_do_not_depend_on_their_blocks(monkeypatch, density: str) -> None:
    """The quadrature runs in blocks of pieces (`engine._CHUNK`); any block size gives the same
    numbers, including blocks that split one robot's pieces (to round-off: BLAS may sum a
    block's nodes in another order)."""
    rng = np.random.default_rng(5)
    pos = np.column_stack(
        [rng.uniform(-1.6, 1.6, 40), rng.uniform(-1.0, 1.0, 40), rng.uniform(0.2, 0.8, 40)]
    )
    prob = problem("paper")
    if density == "raster":
        prob = replace(prob, density=raster_density())
    whole = evaluate(prob, pos)
    monkeypatch.setattr("groundstation.coverage.engine._CHUNK", 7)
    blocks = evaluate(prob, pos)
    assert blocks.H == pytest.approx(whole.H, rel=1e-14)
    for name in ("mass", "boundary_mass", "boundary_centroid", "gradient", "u_nominal"):
        np.testing.assert_allclose(
            getattr(blocks, name), getattr(whole, name), rtol=1e-12, atol=1e-16, err_msg=name
        )
