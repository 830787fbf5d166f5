"""Offline single-integrator run of the paper's eq. 9: x ← x + dt·u, with a velocity-filter hook.

Pure: numpy in, numpy out, no I/O. Callers watch the run through `on_step` (progress, recording)
and may replace the nominal velocity through `velocity_filter` (the CBF safety filter of the
paper's Sec. IV plugs in here).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from groundstation.coverage.engine import CoverageProblem, CoverageState, evaluate
from groundstation.safety import SafetyFilter


@dataclass(frozen=True)
class FilteredVelocity:
    """What a velocity filter returns for one step.

    u: (N, 3) velocity to apply, domain units per second.
    robot_metrics: name -> (N,) value per robot (e.g. the minimum barrier h_i^min); each becomes a
        column of trajectory.csv and a panel of metrics.png.
    metrics: name -> one value for the whole swarm; each becomes a column of metrics.csv and a
        panel of metrics.png.
    The names and the set of names must stay the same from step to step.
    """

    u: np.ndarray
    robot_metrics: Mapping[str, np.ndarray] = field(default_factory=dict)
    metrics: Mapping[str, float] = field(default_factory=dict)


VelocityFilter = Callable[[np.ndarray, np.ndarray], FilteredVelocity]
"""(positions (N, 3), u_nominal (N, 3)) -> FilteredVelocity; may keep state between calls."""


@dataclass(frozen=True)
class SimStep:
    """One recorded instant: the state at t = index·dt and the velocity applied from there."""

    index: int
    steps: int  # index runs from 0 to steps inclusive
    t: float
    positions: np.ndarray  # (N, 3)
    velocity: np.ndarray  # (N, 3) applied (filtered) velocity
    state: CoverageState  # evaluation at `positions` (H, u_nominal, …)
    robot_metrics: Mapping[str, np.ndarray]
    metrics: Mapping[str, float]


@dataclass(frozen=True)
class SimResult:
    """A run sampled at t_k = k·dt; arrays have one row per recorded instant (T of them)."""

    t: np.ndarray  # (T,) s
    positions: np.ndarray  # (T, N, 3) domain units
    velocity: np.ndarray  # (T, N, 3) applied velocity, domain units per second
    H: np.ndarray  # (T,) coverage performance (eq. 1)
    H_max: float
    robot_metrics: dict[str, np.ndarray]  # name -> (T, N), from the velocity filter
    metrics: dict[str, np.ndarray]  # name -> (T,), from the velocity filter
    stop_reason: str | None  # why the run ended before `duration`; None if it ran to the end


def step_count(duration: float, dt: float) -> int:
    """Number of Euler steps: duration/dt rounded to the nearest integer, at least 1."""
    if not (dt > 0 and duration > 0):
        raise ValueError(f"duration and dt must be positive, got {duration}, {dt}")
    return max(1, round(duration / dt))


def _unfiltered(_positions: np.ndarray, u_nominal: np.ndarray) -> FilteredVelocity:
    return FilteredVelocity(u_nominal)


MIN_BARRIER = "min_barrier"


def barrier_filter(safety_filter: SafetyFilter, problem: CoverageProblem) -> VelocityFilter:
    """The safety filter of Sec. IV as the hook: u_safe, and each robot's h_i^min = min_j h_ij
    (units²) as the swarm metric `min_barrier_<id>`, one column per robot of metrics.csv (inf
    while the robot has no neighbour)."""

    def apply(positions: np.ndarray, u_nominal: np.ndarray) -> FilteredVelocity:
        result = safety_filter.filter(positions, u_nominal, problem.radius(positions[:, 2]))
        metrics = {f"{MIN_BARRIER}_{i}": float(h) for i, h in enumerate(result.min_barrier)}
        return FilteredVelocity(result.u_safe, metrics=metrics)

    return apply


def simulate(
    problem: CoverageProblem,
    positions: np.ndarray,
    *,
    duration: float,
    dt: float,
    velocity_filter: VelocityFilter | None = None,
    on_step: Callable[[SimStep], None] | None = None,
) -> SimResult:
    """Integrate ẋ_i = u_i (eq. 9, optionally filtered) with explicit Euler steps of length dt.

    positions: (N, 3) starting states, z > 0. Runs step_count(duration, dt) steps and records every
    instant including the last. Stops early, with `stop_reason`, if a step would take a robot to
    z ≤ 0 or to a non-finite state (the time step is too long for the dynamics).
    """
    x = np.array(positions, dtype=float).reshape(-1, 3)
    steps = step_count(duration, dt)
    flt = velocity_filter or _unfiltered
    times, xs, us, Hs = [], [], [], []
    robot_rows: dict[str, list[np.ndarray]] = {}
    metric_rows: dict[str, list[float]] = {}
    state = evaluate(problem, x)
    stop_reason = None
    for k in range(steps + 1):
        t = k * dt
        out = flt(x, state.u_nominal)
        u = np.asarray(out.u, dtype=float).reshape(x.shape)
        if k == 0:
            robot_rows = {name: [] for name in out.robot_metrics}
            metric_rows = {name: [] for name in out.metrics}
        elif set(out.robot_metrics) != set(robot_rows) or set(out.metrics) != set(metric_rows):
            raise ValueError("the velocity filter changed the names of its metrics")
        times.append(t)
        xs.append(x)
        us.append(u)
        Hs.append(state.H)
        for name, value in out.robot_metrics.items():
            robot_rows[name].append(np.asarray(value, dtype=float).reshape(len(x)))
        for name, value in out.metrics.items():
            metric_rows[name].append(float(value))
        if on_step is not None:
            on_step(SimStep(k, steps, t, x, u, state, out.robot_metrics, out.metrics))
        if k == steps:
            break
        nxt = x + dt * u
        finite = np.all(np.isfinite(nxt), axis=1)
        bad = np.flatnonzero(~finite | ~(nxt[:, 2] > 0))
        if len(bad):
            i = int(bad[0])
            where = f"z = {nxt[i, 2]:.4g} ≤ 0" if finite[i] else "a non-finite position"
            stop_reason = f"at t = {t + dt:g} s robot {i} would reach {where}; the step is too long"
            break
        x = nxt
        state = evaluate(problem, x)
    return SimResult(
        t=np.array(times),
        positions=np.array(xs),
        velocity=np.array(us),
        H=np.array(Hs),
        H_max=state.H_max,
        robot_metrics={name: np.array(rows) for name, rows in robot_rows.items()},
        metrics={name: np.array(rows) for name, rows in metric_rows.items()},
        stop_reason=stop_reason,
    )
