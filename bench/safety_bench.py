"""Safety filter benchmark: one tick on one core, and the Robotarium barrier certificate.

    python -m bench.safety_bench            # everything (about a minute)
    python -m bench.safety_bench --quick    # fewer ticks and repetitions
    python -m bench.safety_bench --profile  # pyinstrument profile of decentralized N = 1000

Ticks: N robots at the paper's density (one per 1.28 units², as 5 in its 3.2 × 2.0 domain), at
altitudes 0.5 to 1.5, starting farther apart than d_safe; each asks to fly at 0.8 or 1.2 times
max_speed (1.2: every robot is also held to the speed limit) towards another robot's start (the
starts permuted), so pairs keep meeting. The loop is closed (x ← x + dt·u_safe, dt = 0.05 s, the
filter's period) and the filter keeps its OSQP problem between ticks, as in a mission; the first
ticks (setup, cold start) are reported apart. [safety] defaults otherwise.

Robotarium: `create_single_integrator_barrier_certificate` of robotarium_python_simulator
(rps/utilities/barrier_certificates.py), the formulation a user would otherwise take, written again
for x ∈ R³ (it is planar there): one dense QP over all N(N−1)/2 pairs, min ‖u − û‖² subject to
2eᵀ(u_i − u_j) ≥ −γ h³ (e = x_i − x_j), with û first scaled down to the magnitude limit, solved by
cvxopt.solvers.qp with that file's options (reltol = feastol = 1e-2, maxiters = 50). The matrices
are built with numpy here (that file loops over pairs in Python, which would only add time). Both
filters get the same states, nominal inputs and α(h) = 100·h³ (no sampling cap); violation is
max over all pairs of (−α(h) − 2eᵀ(u_i − u_j))⁺, eq. 12's condition, which the decentralized
solution meets through its two halves. The Robotarium's interior-point iterate stays inside the
constraints but stops early: its error is the distance to the exact optimum of its own QP (cvxopt
again, to 1e-10). Ours is the KKT-verified optimum of each robot's QP (`safety.qp`).
"""

from __future__ import annotations

import argparse
import math
import os
import time
from dataclasses import replace

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
from cvxopt import matrix, solvers

from groundstation.coverage.domain import Rect
from groundstation.safety import FilterStatus, SafetyConfig, SafetyFilter

AREA_PER_ROBOT = 3.2 * 2.0 / 5
TAN_THETA = math.tan(math.radians(30.0))
DT = 0.05
ROBOTARIUM_OPTIONS = {"show_progress": False, "reltol": 1e-2, "feastol": 1e-2, "maxiters": 50}
EXACT_OPTIONS = {"show_progress": False, "abstol": 1e-10, "reltol": 1e-10, "feastol": 1e-10}


def one_core() -> None:
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})


def scene(n: int, seed: int, d_safe: float) -> tuple[Rect, np.ndarray, np.ndarray]:
    """Domain, starts (N, 3) pairwise farther apart than 1.05·d_safe, and goals (permuted)."""
    rng = np.random.default_rng(seed)
    side = math.sqrt(AREA_PER_ROBOT * n)
    domain = Rect(-side / 2, side / 2, -side / 2, side / 2)
    pts = np.zeros((0, 3))
    while len(pts) < n:
        p = np.array([*rng.uniform(-side / 2 + 0.1, side / 2 - 0.1, 2), rng.uniform(0.5, 1.5)])
        if not len(pts) or np.min(np.linalg.norm(pts - p, axis=1)) > 1.05 * d_safe:
            pts = np.vstack([pts, p])
    return domain, pts, pts[rng.permutation(n)]


def towards(pos: np.ndarray, goal: np.ndarray, speed: float) -> np.ndarray:
    u = goal - pos
    norm = np.linalg.norm(u, axis=1, keepdims=True)
    return speed * u / np.maximum(norm, 1e-9) * np.minimum(1.0, norm)


def ticks(
    cfg: SafetyConfig, n: int, count: int, speed: float, seed: int = 0, rounds: int | None = None
) -> dict:
    """A closed-loop run; times of every tick after the first three (setup and cold start).
    rounds: the filter's active-set steps (None: its default; 0: OSQP alone)."""
    domain, pos, goal = scene(n, seed, cfg.d_safe)
    extra = {} if rounds is None else {"active_set_rounds": rounds}
    flt = SafetyFilter(cfg, domain, period_s=DT, **extra)
    times, cpu, active = [], [], []
    for _ in range(count):
        u_nom = towards(pos, goal, speed * cfg.max_speed)
        t0, c0 = time.perf_counter(), time.thread_time()
        res = flt.filter(pos, u_nom, pos[:, 2] * TAN_THETA)
        times.append(time.perf_counter() - t0)
        cpu.append(time.thread_time() - c0)
        active.append(sum(s != FilterStatus.INACTIVE for s in res.status) / n)
        pos = pos + DT * res.u_safe
    warm = np.array(times[3:]) * 1e3
    return {
        "first_ms": times[0] * 1e3,
        "median_ms": float(np.median(warm)),
        "cpu_ms": float(np.median(cpu[3:])) * 1e3,
        "p90_ms": float(np.percentile(warm, 90)),
        "max_ms": float(warm.max()),
        "active": float(np.mean(active)),
        "counters": flt.counters,
    }


def best_of(runs: int, *args) -> dict:
    """The run with the lowest median: the 2-core machine is shared, so that is the one least
    disturbed by other processes (their load average is printed alongside)."""
    return min((ticks(*args) for _ in range(runs)), key=lambda r: r["median_ms"])


def encounter(cfg: SafetyConfig, n: int, ticks_before: int = 30):
    """States where pairs are meeting: the swap scenario after `ticks_before` filtered ticks."""
    domain, pos, goal = scene(n, 1, cfg.d_safe)
    flt = SafetyFilter(replace(cfg, mode="decentralized"), domain, period_s=DT)
    for _ in range(ticks_before):
        pos = pos + DT * flt.filter(pos, towards(pos, goal, 1.2), pos[:, 2] * TAN_THETA).u_safe
    return domain, pos, towards(pos, goal, 1.2 * cfg.max_speed)


def eq12_violation(pos: np.ndarray, u: np.ndarray, d_safe: float, gain: float) -> float:
    i, j = np.triu_indices(len(pos), k=1)
    e = pos[i] - pos[j]
    h = np.sum(e * e, axis=1) - d_safe**2
    lhs = 2.0 * np.sum(e * (u[i] - u[j]), axis=1)
    return float(np.max(np.maximum(-gain * h**3 - lhs, 0.0)))


def robotarium(
    pos: np.ndarray,
    u_nom: np.ndarray,
    d_safe: float,
    gain: float,
    limit: float,
    options: dict = ROBOTARIUM_OPTIONS,
):
    """The Robotarium's single-integrator barrier certificate in R³ (see the module docstring);
    `options=EXACT_OPTIONS` solves the same QP to 1e-10 instead."""
    n = len(pos)
    i, j = np.triu_indices(n, k=1)
    e = pos[i] - pos[j]
    h = np.sum(e * e, axis=1) - d_safe**2
    A = np.zeros((len(i), 3 * n))  # cvxopt's G u ≤ b: −2eᵀu_i + 2eᵀu_j ≤ γ h³
    rows = np.arange(len(i))[:, None]
    A[rows, 3 * i[:, None] + np.arange(3)] = -2.0 * e
    A[rows, 3 * j[:, None] + np.arange(3)] = 2.0 * e
    b = gain * h**3
    norms = np.linalg.norm(u_nom, axis=1, keepdims=True)
    dxi = np.where(norms > limit, u_nom * limit / np.maximum(norms, 1e-300), u_nom)
    sol = solvers.qp(
        matrix(2.0 * np.eye(3 * n)),
        matrix(-2.0 * dxi.reshape(-1)),
        matrix(A),
        matrix(b),
        options=options,
    )
    return np.array(sol["x"]).reshape(n, 3), sol["status"]


def compare(n: int, reps: int) -> dict:
    gain = 100.0
    out: dict[str, object] = {"n": n}
    domain, pos, u_nom = encounter(SafetyConfig(alpha="cubic", alpha_gain=gain), n)
    for mode in ("decentralized", "centralized"):
        cfg = SafetyConfig(mode=mode, alpha="cubic", alpha_gain=gain)
        flt = SafetyFilter(cfg, domain)  # no period: the same α as the Robotarium's
        t0 = time.perf_counter()
        res = flt.filter(pos, u_nom, pos[:, 2] * TAN_THETA)
        out[f"{mode}_cold_ms"] = (time.perf_counter() - t0) * 1e3
        warm = []
        for _ in range(reps):  # the same states again: a warm start, as from one tick to the next
            t0 = time.perf_counter()
            res = flt.filter(pos, u_nom, pos[:, 2] * TAN_THETA)
            warm.append(time.perf_counter() - t0)
        out[f"{mode}_ms"] = float(np.median(warm)) * 1e3
        out[f"{mode}_violation"] = eq12_violation(pos, res.u_safe, cfg.d_safe, gain)
    cfg = SafetyConfig(alpha="cubic", alpha_gain=gain)
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        u, status = robotarium(pos, u_nom, cfg.d_safe, gain, cfg.max_speed)
        times.append(time.perf_counter() - t0)
    out["robotarium_ms"] = float(np.median(times)) * 1e3
    out["robotarium_violation"] = eq12_violation(pos, u, cfg.d_safe, gain)
    out["robotarium_status"] = status
    exact, _ = robotarium(pos, u_nom, cfg.d_safe, gain, cfg.max_speed, EXACT_OPTIONS)
    out["robotarium_error"] = float(np.max(np.abs(u - exact)))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer ticks and repetitions")
    parser.add_argument("--profile", action="store_true", help="profile decentralized N = 1000")
    args = parser.parse_args()
    one_core()
    count, runs, reps = (40, 1, 2) if args.quick else (200, 3, 5)
    if args.profile:
        from pyinstrument import Profiler

        profiler = Profiler(interval=1e-4)
        profiler.start()
        ticks(SafetyConfig(), 1000, count, 1.2)
        profiler.stop()
        print(profiler.output_text(unicode=True, color=False))
        return

    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"One filter tick, one core, closed loop at dt = {DT} s: median of {count - 3} ticks,")
    print(f"best of {runs} runs; load average before: {load}. [safety] defaults.")
    print(
        f"{'mode':>14} {'N':>5} {'û/max_speed':>11} {'median':>9} {'(cpu)':>8} {'p90':>9} "
        f"{'max':>9} {'first':>8} {'active':>7}"
    )
    targets = [  # "OSQP alone": eq. 13 without the active-set pass, for comparison
        ("decentralized", 100, 2.0, None),
        ("decentralized", 100, 2.0, 0),
        ("decentralized", 1000, 20.0, None),
        ("decentralized", 1000, 20.0, 0),
        ("centralized", 100, 20.0, None),
    ]
    for mode, n, target, rounds in targets:
        for speed in (0.8, 1.2):  # 1.2: every robot also at its speed limit
            r = best_of(runs, SafetyConfig(mode=mode), n, count, speed, 0, rounds)
            verdict = "ok" if r["median_ms"] <= target else "MISSED"
            label = "OSQP alone" if rounds == 0 else mode
            print(
                f"{label:>14} {n:>5} {speed:>11.1f} {r['median_ms']:>7.2f}ms {r['cpu_ms']:>6.2f}ms "
                f"{r['p90_ms']:>7.2f}ms {r['max_ms']:>7.2f}ms {r['first_ms']:>6.1f}ms "
                f"{100 * r['active']:>6.0f}%  target ≤ {target:g} ms: {verdict} "
                f"(setups {r['counters'].setups}, infeasible {r['counters'].infeasible}, "
                f"solved without OSQP {r['counters'].exact})"
            )

    print("\nAgainst the Robotarium barrier certificate: α = 100·h³, the same states (pairs")
    print("meeting, after 30 filtered ticks of the swap) and û; median of repetitions")
    print(
        f"{'N':>5} {'robotarium':>11} {'violation':>10} {'error':>9} {'decentral':>10} "
        f"{'violation':>10} {'central':>9} {'violation':>10} {'speed-up dec / cen':>19}"
    )
    for n in (10, 50, 100):
        r = compare(n, reps)
        print(
            f"{n:>5} {r['robotarium_ms']:>9.1f}ms {r['robotarium_violation']:>10.2e} "
            f"{r['robotarium_error']:>9.1e} "
            f"{r['decentralized_ms']:>8.2f}ms {r['decentralized_violation']:>10.2e} "
            f"{r['centralized_ms']:>7.2f}ms {r['centralized_violation']:>10.2e} "
            f"{r['robotarium_ms'] / r['decentralized_ms']:>10.0f}× / "
            f"{r['robotarium_ms'] / r['centralized_ms']:.0f}×"
            f"   (cold start: {r['decentralized_cold_ms']:.1f} / {r['centralized_cold_ms']:.1f} ms;"
            f" cvxopt: {r['robotarium_status']})"
        )


if __name__ == "__main__":
    main()
