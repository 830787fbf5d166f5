"""Coverage engine benchmark: accuracy against an independent reference, and speed.

    python -m bench.coverage_bench            # everything (about two minutes)
    python -m bench.coverage_bench --quick    # fewer repetitions, smaller reference set

Accuracy: on the paper's density, the engine's default quadrature against (a) an independent
method — adaptive scipy quadrature in polar coordinates for m_i and along each circle for m_b,i
and c_b,i, with H assembled robot by robot from H(x_1..x_k) = H(x_1..x_{k-1}) + P_k m_k — and
(b) the engine with a far finer quadrature; plus the error of the usual 0.05-grid estimate.

Speed: one evaluation of all robots on one core, robots spread so that each has about six
overlapping neighbours, on the paper's bimodal density stretched over the larger domain. The
dense-grid implementation of bench/dense_grid.py, tuned to 1e-3 accuracy, is timed on the same
configurations.
"""

from __future__ import annotations

import argparse
import itertools
import os
import time
from dataclasses import replace

import numpy as np
from scipy import integrate

from bench.dense_grid import dense_grid_evaluate
from groundstation.coverage.density import GaussianMixture
from groundstation.coverage.domain import Rect
from groundstation.coverage.engine import CoverageProblem, Quadrature, evaluate
from groundstation.coverage.neighbours import pairs_within
from groundstation.coverage.sensing import inverse_square

os.environ.setdefault("OMP_NUM_THREADS", "1")

PAPER = Rect(-1.6, 1.6, -1.0, 1.0)


def paper_problem(domain: Rect = PAPER, half_angle_deg: float = 30.0) -> CoverageProblem:
    sx = domain.width / 3.2  # the paper's density stretched with the domain
    sy = domain.height / 2.0
    density = GaussianMixture(
        domain,
        np.array([[1.0 * sx, 0.0], [-1.0 * sx, 0.0]])
        + np.array([domain.x_min + domain.x_max, 0.0]),
        np.array([np.diag([0.3 * sx * sx, 0.3 * sy * sy])] * 2),
        np.array([0.5, 0.5]),
    )
    return CoverageProblem(
        domain, density, inverse_square(), float(np.tan(np.radians(half_angle_deg)))
    )


# -- independent reference ----------------------------------------------------------------------


def _weight(problem: CoverageProblem, pos: np.ndarray, q: np.ndarray, skip: int) -> float:
    """∏ (1 − P_k) over robots k ≠ skip whose disks contain q (coincident circles not handled)."""
    d2 = np.sum((pos[:, :2] - q) ** 2, axis=1)
    inside = d2 < problem.radius(pos[:, 2]) ** 2
    inside[skip] = False
    return float(np.prod(problem.sensing.miss(pos[inside, 2])))


def _ray_breaks(problem, pos, i, theta) -> list[float]:
    """Radii along the ray from p_i at angle θ where coverage or the domain changes."""
    p, r = pos[i, :2], problem.radius(pos[i, 2])
    u = np.array([np.cos(theta), np.sin(theta)])
    out = []
    for j in range(len(pos)):
        if j == i:
            continue
        c, rj = pos[j, :2] - p, problem.radius(pos[j, 2])
        b = c @ u
        disc = b * b - (c @ c - rj * rj)
        if disc > 0:
            out += [b - np.sqrt(disc), b + np.sqrt(disc)]
    d = problem.domain
    for k, bound in ((0, d.x_min), (0, d.x_max), (1, d.y_min), (1, d.y_max)):
        if abs(u[k]) > 1e-15:
            out.append((bound - p[k]) / u[k])
    return sorted(x for x in out if 0 < x < r)


def _event_points(problem, pos) -> list[np.ndarray]:
    """Points where the arrangement changes: circle-circle and circle-edge crossings, corners."""
    d = problem.domain
    pts = [
        np.array(c)
        for c in ((d.x_min, d.y_min), (d.x_min, d.y_max), (d.x_max, d.y_min), (d.x_max, d.y_max))
    ]
    r = problem.radius(pos[:, 2])
    for j in range(len(pos)):
        for k in range(j + 1, len(pos)):
            c = pos[k, :2] - pos[j, :2]
            dist = np.hypot(*c)
            if abs(r[j] - r[k]) < dist < r[j] + r[k]:
                a = (dist * dist + r[j] ** 2 - r[k] ** 2) / (2 * dist)
                h = np.sqrt(r[j] ** 2 - a * a)
                base = pos[j, :2] + a * c / dist
                perp = np.array([-c[1], c[0]]) / dist
                pts += [base + h * perp, base - h * perp]
        for axis, bound in ((0, d.x_min), (0, d.x_max), (1, d.y_min), (1, d.y_max)):
            off = bound - pos[j, axis]
            if abs(off) < r[j]:
                h = np.sqrt(r[j] ** 2 - off * off)
                for sgn in (-1, 1):
                    q = pos[j, :2].copy()
                    q[axis] = bound
                    q[1 - axis] += sgn * h
                    pts.append(q)
    return pts


def _circle_breaks(problem, pos, i) -> list[float]:
    """Angles around p_i where the radial integrand or the boundary integrand changes form:
    rays through event points, rays tangent to other circles, and crossings of circle i."""
    p = pos[i, :2]
    out = [np.arctan2(*(q - p)[::-1]) for q in _event_points(problem, pos)]
    for j in range(len(pos)):
        c = pos[j, :2] - p
        dist, rj = np.hypot(*c), problem.radius(pos[j, 2])
        if j != i and rj < dist:
            beta, a = np.arctan2(c[1], c[0]), np.arcsin(rj / dist)
            out += [beta - a, beta + a]
    return sorted(set(np.mod(out, 2 * np.pi)))


def reference(problem: CoverageProblem, pos: np.ndarray) -> dict:
    """Adaptive scipy quadrature, robot by robot; slow but independent of the engine's method."""
    phi = problem.density.value
    n = len(pos)
    opts = {"epsabs": 1e-13, "epsrel": 1e-12, "limit": 400}

    def mass(i: int, robots: np.ndarray) -> float:
        p, r = robots[i, :2], problem.radius(robots[i, 2])

        def radial(theta: float) -> float:
            u = np.array([np.cos(theta), np.sin(theta)])
            knots = [0.0, *_ray_breaks(problem, robots, i, theta), r]
            total = 0.0
            for a, b in itertools.pairwise(knots):
                q_mid = p + 0.5 * (a + b) * u
                if not problem.domain.contains(q_mid):
                    continue
                w = _weight(problem, robots, q_mid, i)
                total += (
                    w
                    * integrate.quad(lambda rho: rho * float(phi(*(p + rho * u))), a, b, **opts)[0]
                )
            return total

        knots = [0.0, *_circle_breaks(problem, robots, i), 2 * np.pi]
        return sum(integrate.quad(radial, a, b, **opts)[0] for a, b in itertools.pairwise(knots))

    out = {"mass": np.zeros(n), "boundary_mass": np.zeros(n), "centroid": np.zeros((n, 2))}
    for i in range(n):
        out["mass"][i] = mass(i, pos)
        p, r = pos[i, :2], problem.radius(pos[i, 2])
        P_i = float(problem.sensing.prob(pos[i, 2]))
        knots = [0.0, *_circle_breaks(problem, pos, i), 2 * np.pi]
        moments = np.zeros(3)
        for a, b in itertools.pairwise(knots):
            q_mid = p + r * np.array([np.cos(0.5 * (a + b)), np.sin(0.5 * (a + b))])
            if not problem.domain.contains(q_mid):
                continue
            w = P_i * _weight(problem, pos, q_mid, i)
            for k, f in enumerate((np.ones_like, np.cos, np.sin)):
                moments[k] += (
                    w
                    * integrate.quad(
                        lambda t, f=f, p=p, r=r: (
                            f(t) * r * float(phi(*(p + r * np.array([np.cos(t), np.sin(t)]))))
                        ),
                        a,
                        b,
                        **opts,
                    )[0]
                )
        out["boundary_mass"][i] = moments[0]
        out["centroid"][i] = p + r * moments[1:] / moments[0] if moments[0] > 0 else p
    out["H"] = sum(float(problem.sensing.prob(pos[k, 2])) * mass(k, pos[: k + 1]) for k in range(n))
    dP = problem.sensing.prob_dz(pos[:, 2])
    planar = (out["centroid"] - pos[:, :2]) * (out["boundary_mass"] / problem.radius(pos[:, 2]))[
        :, None
    ]
    out["gradient"] = np.column_stack(
        [planar, dP * out["mass"] + problem.tan_theta * out["boundary_mass"]]
    )
    return out


def relative_errors(got: dict, ref: dict) -> dict[str, float]:
    """Largest error of each quantity over the robots, relative to that quantity's scale."""
    out = {"H": abs(got["H"] - ref["H"]) / abs(ref["H"])}
    for key in ("mass", "boundary_mass", "centroid", "gradient"):
        scale = max(np.abs(ref[key]).max(), 1e-300)
        out[key] = float(np.abs(np.asarray(got[key]) - ref[key]).max() / scale)
    return out


def engine_dict(state) -> dict:
    return {
        "H": state.H,
        "mass": state.mass,
        "boundary_mass": state.boundary_mass,
        "centroid": state.boundary_centroid,
        "gradient": state.gradient,
    }


def accuracy_configurations(count: int) -> list[np.ndarray]:
    rng = np.random.default_rng(2024)
    configs = [
        np.array(
            [
                [-1.2, -0.7, 0.4],
                [-0.6, -0.8, 0.4],
                [0.0, -0.7, 0.9],
                [0.6, -0.8, 0.4],
                [1.2, -0.7, 0.4],
            ]
        ),
        np.array(
            [
                [-0.9, 0.1, 1.3],
                [-0.8, -0.1, 1.4],
                [0.0, 0.0, 2.0],
                [0.8, -0.1, 1.4],
                [0.9, 0.1, 1.3],
            ]
        ),
        np.array([[0.9, 0.0, 1.1], [0.95, 0.05, 0.5], [1.5, 0.9, 0.6]]),  # nested, corner
    ]
    while len(configs) < count:
        n = int(rng.integers(2, 7))
        configs.append(
            np.column_stack(
                [rng.uniform(-1.6, 1.6, n), rng.uniform(-1, 1, n), rng.uniform(0.2, 1.5, n)]
            )
        )
    return configs


def run_accuracy(count: int) -> None:
    problem = paper_problem()
    fine = replace(problem, quadrature=Quadrature(48, 0.02, np.pi / 32))
    worst = {"independent": {}, "finer quadrature": {}, "0.05 grid": {}}
    for pos in accuracy_configurations(count):
        ref = reference(problem, pos)
        got = engine_dict(evaluate(problem, pos))
        pairs = {
            "independent": (got, ref),
            "finer quadrature": (got, engine_dict(evaluate(fine, pos))),
            "0.05 grid": (dense_grid_evaluate(problem, pos, 0.05, 126), ref),
        }
        for name, (a, b) in pairs.items():
            for key, err in relative_errors(a, b).items():
                worst[name][key] = max(worst[name].get(key, 0.0), err)
    print(f"\nAccuracy on the paper's density, {count} configurations (largest relative error)")
    keys = ["H", "mass", "boundary_mass", "centroid", "gradient"]
    print(f"| {'compared with':<26} | " + " | ".join(f"{k:>13}" for k in keys) + " |")
    print("|" + "-" * 28 + "|" + "|".join("-" * 15 for _ in keys) + "|")
    labels = {
        "independent": "engine vs adaptive scipy",
        "finer quadrature": "engine vs 48-node GL",
        "0.05 grid": "0.05 grid vs adaptive",
    }
    for name, errs in worst.items():
        print(f"| {labels[name]:<26} | " + " | ".join(f"{errs[k]:13.1e}" for k in keys) + " |")


# -- speed --------------------------------------------------------------------------------------


def spread_configuration(n: int, neighbours: float = 6.0, seed: int = 0):
    """N robots at random in a domain sized so each disk overlaps about `neighbours` others."""
    r = 0.3
    area = n * np.pi * (2 * r) ** 2 / neighbours
    height = np.sqrt(area / 1.6)
    domain = Rect(-0.8 * height, 0.8 * height, -0.5 * height, 0.5 * height)
    problem = paper_problem(domain, 45.0)
    rng = np.random.default_rng(seed)
    pos = np.column_stack(
        [
            rng.uniform(domain.x_min, domain.x_max, n),
            rng.uniform(domain.y_min, domain.y_max, n),
            r * rng.uniform(0.8, 1.2, n),
        ]
    )
    return problem, pos


def best_time(fn, budget_s: float) -> float:
    fn()
    times = []
    start = time.perf_counter()
    while time.perf_counter() - start < budget_s or len(times) < 3:
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def tune_dense_grid(target: float = 1e-3) -> tuple[float, int]:
    """Coarsest grid spacing, then fewest arc points, with every quantity within `target`
    (relative to its scale) at N = 100."""
    problem, pos = spread_configuration(100)
    exact = engine_dict(evaluate(problem, pos))

    def worst(h: float, n_arc: int) -> float:
        return max(relative_errors(dense_grid_evaluate(problem, pos, h, n_arc), exact).values())

    h = next(h for h in 0.3 * np.geomspace(0.2, 0.005, 12) if worst(h, 8192) <= target)
    n_arc = next(m for m in (64, 128, 256, 512, 1024, 2048, 4096, 8192) if worst(h, m) <= target)
    return float(h), n_arc


def run_speed(sizes: list[int], budget_s: float) -> None:
    h, n_arc = tune_dense_grid()
    print(
        f"\nDense grid tuned to 1e-3 at N = 100: spacing {h:.4f} (r = 0.3),"
        f" {n_arc} points per circle"
    )
    print("\n| N | neighbours | engine ms | dense grid ms | speed-up | grid error |")
    print("|---|---|---|---|---|---|")
    for n in sizes:
        problem, pos = spread_configuration(n)
        s = evaluate(problem, pos)
        i, _ = pairs_within(pos[:, :2], problem.radius(pos[:, 2]))
        t_engine = best_time(lambda pb=problem, x=pos: evaluate(pb, x), budget_s)
        t_grid = best_time(lambda pb=problem, x=pos: dense_grid_evaluate(pb, x, h, n_arc), budget_s)
        err = relative_errors(dense_grid_evaluate(problem, pos, h, n_arc), engine_dict(s))
        print(
            f"| {n} | {2 * len(i) / n:.1f} | {t_engine * 1e3:.2f} | {t_grid * 1e3:.1f} |"
            f" {t_grid / t_engine:.0f}× | {max(err.values()):.1e} |"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    run_accuracy(4 if args.quick else 10)
    run_speed([5, 20, 100, 300, 1000], 0.5 if args.quick else 2.0)


if __name__ == "__main__":
    main()
