"""The filter in closed loop: x ← x + dt·u_safe, every pair and every bound at every step."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from groundstation.config.scenario import load_scenario
from groundstation.coverage.engine import evaluate
from groundstation.offline.simulate import FilteredVelocity, simulate
from groundstation.safety import FilterStatus, SafetyConfig, SafetyFilter

PAPER = Path(__file__).resolve().parents[1] / "scenarios" / "paper.toml"
SCENARIO = load_scenario(PAPER)
PROBLEM = SCENARIO.problem
DOMAIN = PROBLEM.domain
DT = 0.05
TOL = 1e-6


def all_pairs_h(pos: np.ndarray, d_safe: float) -> np.ndarray:
    d = pos[:, None, :] - pos[None, :, :]
    h = np.sum(d * d, axis=2) - d_safe**2
    return h[np.triu_indices(len(pos), k=1)]


def start(rng: np.random.Generator, n: int, cfg: SafetyConfig, packed: bool) -> np.ndarray:
    """Random positions inside the fence and the altitude band; `packed` puts them on a jittered
    cubic lattice whose spacing is barely above d_safe."""
    fence = cfg.fence(DOMAIN)
    if packed:
        side = int(np.ceil(n ** (1 / 3)))
        grid = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing="ij"), -1).reshape(-1, 3)
        grid = grid[rng.permutation(len(grid))[:n]]
        spacing = cfg.d_safe * rng.uniform(1.002, 1.05)
        jitter = rng.uniform(-1, 1, (n, 3)) * 0.001 * cfg.d_safe
        return grid * spacing + jitter + [rng.uniform(-0.5, 0.3), rng.uniform(-0.5, 0.1), 0.5]
    pts: list[np.ndarray] = []
    while len(pts) < n:
        p = np.array(
            [
                rng.uniform(fence.x_min, fence.x_max),
                rng.uniform(fence.y_min, fence.y_max),
                rng.uniform(cfg.z_min + 0.05, 1.6),
            ]
        )
        if all(np.linalg.norm(p - q) > cfg.d_safe * 1.001 for q in pts):
            pts.append(p)
    return np.array(pts)


def nominal(kind: str, pos: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Inputs that work against the filter: rendezvous at the centroid, swapped goals, or the
    coverage controller itself (eq. 9)."""
    if kind == "coverage":
        return evaluate(PROBLEM, pos).u_nominal
    target = pos.mean(axis=0) if kind == "rendezvous" else goal
    return 3.0 * (target - pos)


def run(cfg: SafetyConfig, pos: np.ndarray, kind: str, steps: int, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    goal = pos[rng.permutation(len(pos))]
    flt = SafetyFilter(cfg, DOMAIN, period_s=DT)
    fence = cfg.fence(DOMAIN)
    worst = {"h": np.inf, "box": 0.0}
    for _ in range(steps):
        h = all_pairs_h(pos, cfg.d_safe)
        worst["h"] = min(worst["h"], h.min())
        res = flt.filter(pos, nominal(kind, pos, goal), PROBLEM.radius(pos[:, 2]))
        u = res.u_safe
        assert np.all(np.isfinite(u))
        assert np.all(np.linalg.norm(u[:, :2], axis=1) <= cfg.max_speed + 1e-9)
        assert np.all(np.abs(u[:, 2]) <= cfg.max_climb + 1e-9)
        assert FilterStatus.INFEASIBLE not in res.status
        pos = pos + DT * u
        worst["box"] = max(
            worst["box"],
            np.max(cfg.z_min - pos[:, 2]),
            np.max(pos[:, 2] - cfg.z_max),
            np.max(fence.x_min - pos[:, 0]),
            np.max(pos[:, 0] - fence.x_max),
            np.max(fence.y_min - pos[:, 1]),
            np.max(pos[:, 1] - fence.y_max),
        )
    worst["h"] = min(worst["h"], all_pairs_h(pos, cfg.d_safe).min())
    worst["counters"] = flt.counters
    return worst


RUNS = []
for k in range(32):
    mode = ("decentralized", "centralized")[k % 4 == 3]
    alpha = ("linear", 4.0) if k % 3 else ("cubic", 100.0)
    kind = ("rendezvous", "swap", "coverage")[k % 3]
    RUNS.append((k, mode, alpha, kind, k % 2 == 0))


@pytest.mark.parametrize(("seed", "mode", "alpha", "kind", "packed"), RUNS)
def test_random_start_keeps_every_barrier(seed, mode, alpha, kind, packed) -> None:
    rng = np.random.default_rng(seed)
    print(f"seed {seed}")
    cfg = SafetyConfig(mode=mode, alpha=alpha[0], alpha_gain=alpha[1], d_safe=0.25, z_max=2.5)
    n = int(rng.integers(5, 13))
    pos = start(rng, n, cfg, packed)
    assert all_pairs_h(pos, cfg.d_safe).min() >= 0.0
    worst = run(cfg, pos, kind, 100, seed)
    print(worst)
    assert worst["h"] >= -TOL, worst
    assert worst["box"] <= TOL, worst
    assert worst["counters"].active > 0  # the nominal inputs did push against the barriers


@pytest.mark.parametrize("mode", ["decentralized", "centralized"])
def test_head_on_pair_passes_safely(mode: str) -> None:
    """Two robots fly at each other along x (2 cm off axis, or the symmetric problem would
    deadlock, as any CBF filter does); they slide around each other and reach their goals."""
    cfg = SafetyConfig(mode=mode, d_safe=0.3)
    pos = np.array([[-1.2, 0.0, 1.0], [1.2, 0.02, 1.0]])
    goal = pos[::-1].copy()
    flt = SafetyFilter(cfg, DOMAIN, period_s=DT)
    closest = np.inf
    for _ in range(300):
        u_nom = goal - pos
        u_nom *= np.minimum(1.0, 1.0 / np.linalg.norm(u_nom, axis=1))[:, None]
        pos = pos + DT * flt.filter(pos, u_nom, PROBLEM.radius(pos[:, 2])).u_safe
        closest = min(closest, np.linalg.norm(pos[0] - pos[1]))
    assert closest**2 - cfg.d_safe**2 >= -TOL
    assert closest < 1.02 * cfg.d_safe  # they did meet
    np.testing.assert_allclose(pos, goal, atol=0.02)  # and passed


def test_paper_scenario_with_filter_converges_slightly_lower() -> None:
    """The paper's Sec. V: with the filter (eq. 13) H converges slightly below the nominal run's,
    and every h_i^min stays ≥ 0 (Fig. 3b). d_safe = 0.27 is below every start distance (0.283)
    and above the nominal run's final closest pair (0.256), so the barrier binds at the end."""
    dt, duration = 0.02, 30.0
    nominal_run = simulate(PROBLEM, SCENARIO.positions, duration=duration, dt=dt)
    results = {}
    for mode in ("decentralized", "centralized"):
        cfg = replace(SCENARIO.safety, mode=mode, d_safe=0.27)
        flt = SafetyFilter(cfg, DOMAIN, period_s=dt)

        def hook(pos: np.ndarray, u: np.ndarray, flt=flt) -> FilteredVelocity:
            res = flt.filter(pos, u, PROBLEM.radius(pos[:, 2]))
            return FilteredVelocity(res.u_safe, {"min_barrier": res.min_barrier})

        run_ = simulate(PROBLEM, SCENARIO.positions, duration=duration, dt=dt, velocity_filter=hook)
        assert run_.stop_reason is None
        assert run_.robot_metrics["min_barrier"].min() >= -TOL
        results[mode] = run_.H[-1]
        assert np.linalg.norm(run_.velocity[-1], axis=1).max() < 1e-4  # converged:
        assert abs(run_.H[-1] - run_.H[-250]) < 1e-7  # H moved < 1e-7 in the last 5 s
    H0 = nominal_run.H[-1]
    print(f"H without filter {H0:.6f}, with: {results}")
    for H in results.values():
        assert H < H0
        assert H0 - H < 1e-3 * nominal_run.H_max
