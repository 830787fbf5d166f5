"""One control tick, sans-I/O: fleet snapshot -> coverage -> safety filter -> NED m/s setpoints.

For the vehicles that take setpoints (``controlled``), by the age of their position:
- fresh (≤ stale_after_s): in the computation, where dead reckoning puts it now, and driven;
- uncertain (fresh, but reporting a position uncertainty above ``max_error_m``): in the
  computation, held at zero velocity (when in doubt, the vehicle hovers);
- stale (≤ lost_after_s): in the computation (others keep clear of its last position) but held at
  zero velocity; a setpoint is never computed from stale data (an estimator glitch that lasts
  ends here: glitched samples are never accepted, `fleet`);
- lost (> lost_after_s, or no valid position): out of the computation, so the others re-cover
  its area (the paper's redundancy); it is sent zero velocity, which is what it gets if its link
  comes back, and it rejoins the computation with its first fresh position.
Obstacles: a lost vehicle that was last seen airborne (its GCS-loss failsafe may be landing it or
taking it home) and every airborne vehicle that does not take our setpoints (``others``: landing,
in RTL, launching, not ours) are passed to the filter as `Obstacles` at their last position, with
their last measured velocity and the age of that measurement. The others keep clear of them (the
whole barrier row, margin d_safe + ½·obstacle_accel·age², `safety.obstacles`) and re-cover their
area (they are not in the coverage computation). One is forgotten after ``forget_after_s``: the
mission's ``obstacle_timeout_s``, or sooner once its margin would exceed the domain's diagonal
(it could then be anywhere in it, and the row would only push every robot at the fence).
A vehicle on the ground (disarmed, or landed) is not an obstacle.
Position uncertainty: each vehicle in the computation gets a clearance c_i = max(error_floor_m,
σ_i) + DRIFT_SIGMAS·s_i/a, capped at max_error_m. σ_i is its reported 1-sigma 3-D uncertainty
(max_error_m when it reports none): for independent, roughly isotropic errors the separation's
error along the pair's line has a standard deviation of √((σ_i² + σ_j²)/3), so σ_i + σ_j is
about 2.4 of those for equal σ. s_i is the spread of its drift (`position_track`: how far the
motion its positions show strays from what its velocity reports explain, after compensation)
and a the barrier gain: a linear barrier held against an uncommanded approach at speed δ gives
way by about δ/a before it holds. The filter keeps pair (i, j) at d_safe + margin_m + c_i + c_j,
and robot i at fence_margin + margin_m + c_i from the fence.
Drift: the apparent velocity a vehicle's velocity reports do not explain (PX4 SITL: 0.25 m/s
typical) is what it moves by beyond its command, since the autopilot flies its velocity estimate
to the setpoint. Dead reckoning and obstacle predictions use the velocity plus the drift, and the
drift is subtracted from what is sent (bounded by the speed limit), so that the vehicle moves by
the filtered u.
Modes: HOLD (zero nominal velocity), STAGE (fly to the scenario's start positions), COVER (eq. 9).
Vehicles marked ``descend`` instead sink straight down toward ``z_land`` (a managed descent before
LAND: the optimum nests vehicles above each other closer than d_safe horizontally, so letting the
autopilots land from there would bring them within d_safe; descending under the filter spreads
them first). Every mode goes through the safety filter, so even a hovering swarm is pushed apart
if it is inside d_safe. Nothing non-finite leaves: such a row becomes zero velocity, counted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from groundstation.coverage.engine import CoverageProblem, evaluate
from groundstation.safety import Obstacles, SafetyConfig, SafetyFilter, widened
from groundstation.vehicles.control import (
    STAGE_GAIN,
    Z_EVAL_FLOOR,
    Health,
    Mode,
    clearance_m,
    command_vel_ned,
)
from groundstation.vehicles.fleet import FleetSnapshot
from groundstation.vehicles.frames import MissionFrame


@dataclass(frozen=True)
class TickResult:
    """Setpoints for ``sysids`` (the controlled vehicles) and what the tick saw."""

    t: float
    sysids: np.ndarray  # (M,)
    vel_ned: np.ndarray  # (M, 3) m/s
    u_domain: np.ndarray  # (M, 3) units/s (zero for held rows)
    health: np.ndarray  # (M,) Health
    pos_domain: np.ndarray  # (M, 3) NaN where lost
    H: float  # of the vehicles in the computation (nan if none)
    speed_max: float  # max ‖u‖ sent (after the filter) over the driven vehicles, units/s
    min_barrier: float  # min of ‖x_i − x_j‖² − d_safe² over every pair in the computation, and
    # of the obstacles' barriers on their margin (`safety.obstacles`); inf if none
    active: int  # vehicles in the computation
    obstacles: int  # vehicles passed to the filter as obstacles
    newest_rx: float  # arrival time of the newest position used (for latency)
    nonfinite: int


class ControlLoop:
    """The controller between fleet and link, with the safety filter kept across ticks."""

    def __init__(
        self,
        problem: CoverageProblem,
        safety: SafetyConfig,
        frame: MissionFrame,
        *,
        period_s: float,
        stale_after_s: float = 1.0,
        lost_after_s: float = 3.0,
        obstacle_timeout_s: float = 30.0,
        margin_m: float = 0.0,
        error_floor_m: float = 0.0,
        max_error_m: float | None = None,
    ) -> None:
        """``margin_m``: kept beyond d_safe and fence_margin (`safety.widened`). The filter's
        barrier assumes ẋ = u exactly; a real multicopter follows a velocity command with a lag
        (first-order response, acceleration limits) and is seen through telemetry that is up to
        a period old, so near the barrier it overshoots by a few centimetres. The margin absorbs
        that. ``error_floor_m`` and ``max_error_m``: the least and the most position uncertainty
        a vehicle's clearance counts (see the module docstring); None: uncertainty is not
        counted (clearance 0)."""
        self.problem = problem
        self.safety = safety
        self.frame = frame
        self.error_floor_m = error_floor_m
        self.max_error_m = max_error_m
        filter_config = widened(safety, margin_m / frame.scale_m)
        self.filter = SafetyFilter(
            filter_config, problem.domain, period_s=period_s,
            max_clearance=(max_error_m or 0.0) / frame.scale_m,
        )  # fmt: skip
        self.stale_after_s = stale_after_s
        self.lost_after_s = lost_after_s
        d = problem.domain
        diagonal = math.sqrt((d.x_max - d.x_min) ** 2 + (d.y_max - d.y_min) ** 2 + safety.z_max**2)
        a = safety.obstacle_accel
        outgrown = math.sqrt(2.0 * diagonal / a) if a > 0 else math.inf  # ½·a·τ² = diagonal
        self.forget_after_s = min(obstacle_timeout_s, outgrown)
        self.nonfinite_total = 0

    def classify(self, snap: FleetSnapshot) -> np.ndarray:
        age = snap.position_age_s
        valid = np.all(np.isfinite(snap.pos_domain), axis=1)
        fresh = np.full(len(age), Health.FRESH)
        if self.max_error_m is not None:
            fresh[snap.sigma_m > self.max_error_m] = Health.UNCERTAIN  # NaN (unknown): False
        health = np.where(age <= self.stale_after_s, fresh, Health.STALE)
        return np.where(valid & (age <= self.lost_after_s), health, Health.LOST)

    def clearance(self, snap: FleetSnapshot) -> np.ndarray | None:
        """(N,) each vehicle's clearance in domain units (see the module docstring)."""
        if self.max_error_m is None:
            return None
        c = clearance_m(snap.sigma_m, snap.drift_spread_m_s, self.error_floor_m, self.max_error_m,
                        self.safety.alpha_gain)  # fmt: skip
        return c / self.frame.scale_m

    def obstacles(
        self, snap: FleetSnapshot, health: np.ndarray, others: FleetSnapshot | None
    ) -> Obstacles:
        """The lost airborne vehicles of ``snap`` and the airborne ones of ``others``, unless
        forgotten (measurement older than ``forget_after_s``)."""
        parts = [(snap, health == Health.LOST)]
        if others is not None:
            parts.append((others, np.ones(len(others.sysids), dtype=bool)))
        pos, vel, age = [], [], []
        for part, candidate in parts:
            valid = np.all(np.isfinite(part.pos_domain), axis=1)
            keep = candidate & valid & part.airborne & (part.position_age_s <= self.forget_after_s)
            pos.append(part.pos_domain[keep])
            vel.append((part.vel_domain + part.drift_domain)[keep])
            age.append(part.position_age_s[keep])
        return Obstacles(np.concatenate(pos), np.concatenate(vel), np.concatenate(age))

    def tick(
        self,
        snap: FleetSnapshot,
        mode: Mode,
        targets: np.ndarray | None = None,
        descend: np.ndarray | None = None,
        z_land: float = 0.0,
        others: FleetSnapshot | None = None,
        robots: np.ndarray | None = None,
    ) -> TickResult:
        """Setpoints for every vehicle of ``snap``; robots (N,): each one's robot id, for its
        camera (None: rows 0 … N−1 are robots 0 … N−1).

        targets (N, 3): start positions, for STAGE; descend (N,) bool: vehicles sinking to z_land;
        others: the known vehicles that do not take our setpoints (obstacles when airborne).
        """
        n = len(snap.sysids)
        health = self.classify(snap)
        inside = health != Health.LOST
        fresh = health == Health.FRESH
        # Fresh vehicles are taken where they are now, x + v·age (dead reckoning with the velocity
        # measured with the position and its drift, as the agent does for its neighbours):
        # positions arrive up to a telemetry period apart, and later under load, and an old one
        # biases the barrier by v·age. Stale ones are held, so their last position stands.
        age = snap.position_age_s[:, None]
        moving = snap.vel_domain + snap.drift_domain
        reckoned = snap.pos_domain + np.where(fresh[:, None], moving * age, 0.0)
        pos = reckoned[inside]
        pos_eval = pos.copy()
        pos_eval[:, 2] = np.maximum(pos_eval[:, 2], Z_EVAL_FLOOR)
        H = np.nan
        u_nom = np.zeros_like(pos)
        if len(pos):
            ids = None if robots is None else np.asarray(robots)[inside]
            state = evaluate(self.problem, pos_eval, ids)
            H = state.H
            if mode is Mode.COVER:
                u_nom = state.u_nominal.copy()
            elif mode is Mode.STAGE:
                assert targets is not None
                u_nom = STAGE_GAIN * (targets[inside] - pos)
        if descend is not None and descend.any():
            sink = descend[inside]
            u_nom[sink] = 0.0
            u_nom[sink, 2] = STAGE_GAIN * (z_land - pos[sink, 2])
        driven = fresh[inside]
        u_nom[~driven] = 0.0
        u = np.zeros((n, 3))
        min_h = np.inf
        obstacles = self.obstacles(snap, health, others)
        if len(pos):
            radii = self.problem.radius(pos_eval[:, 2], ids)
            clearance = self.clearance(snap)
            if clearance is not None:
                clearance = clearance[inside]
            result = self.filter.filter(
                pos_eval, u_nom, radii, obstacles=obstacles, clearance=clearance
            )
            u_in = np.where(driven[:, None], result.u_safe, 0.0)
            u[inside] = u_in
            min_h = min_barrier(pos, self.safety.d_safe, obstacles, self.safety.obstacle_accel)
        speed_max = float(np.max(np.linalg.norm(u[health == Health.FRESH], axis=1), initial=0.0))
        drift = np.where(fresh[:, None], snap.drift_domain, 0.0)
        vel = command_vel_ned(u, drift, self.frame, self.safety)
        bad = ~np.all(np.isfinite(vel), axis=1)
        vel[bad] = 0.0
        u[bad] = 0.0
        self.nonfinite_total += int(bad.sum())
        used = snap.position_age_s[inside]
        newest = float(snap.t - used.min()) if len(used) else np.nan
        return TickResult(
            t=snap.t,
            sysids=snap.sysids,
            vel_ned=vel,
            u_domain=u,
            health=health,
            pos_domain=np.where(inside[:, None], snap.pos_domain, np.nan),
            H=H,
            speed_max=speed_max,
            min_barrier=min_h,
            active=int(inside.sum()),
            obstacles=len(obstacles),
            newest_rx=newest,
            nonfinite=int(bad.sum()),
        )


def min_barrier(pos: np.ndarray, d_safe: float, obstacles: Obstacles, accel: float) -> float:
    """min of ‖x_i − x_j‖² − d_safe² over the pairs of ``pos`` (N, 3), and of ‖x_i − ô_k‖² −
    D(τ_k)² over the robots and obstacles (ô the predicted position, D = d_safe + ½·a·τ², as
    `safety.obstacles` keeps them); inf if there is nothing to compare. What the service saw,
    whatever the filter's margins and clearances."""
    out = np.inf
    if len(pos) > 1:
        nearest, _ = cKDTree(pos).query(pos, k=2)  # itself, then its nearest other
        out = float(nearest[:, 1].min()) ** 2 - d_safe * d_safe
    if len(obstacles) and len(pos):
        tau = obstacles.age_s
        predicted = obstacles.positions + obstacles.velocities * tau[:, None]
        d2 = np.sum((pos[:, None, :] - predicted[None, :, :]) ** 2, axis=2)
        margin = d_safe + 0.5 * accel * tau * tau
        out = min(out, float((d2 - margin[None, :] ** 2).min()))
    return out


def vehicle_step(
    problem: CoverageProblem,
    safety_filter: SafetyFilter,
    position: np.ndarray,
    neighbours: np.ndarray,
) -> np.ndarray:
    """One vehicle's controller from its own and its neighbours' states: eq. 9, then eq. 13.

    position (3,) and neighbours (K, 3), domain units, all fresh. Exact when ``neighbours``
    holds every robot whose disk overlaps this one's (Remark 1) and every robot within the
    filter's safety reach; extra robots do not change the result. Returns u (3,) units/s. This
    is the step a per-vehicle agent runs; :meth:`ControlLoop.tick` computes the same for all.
    """
    own = np.reshape(np.asarray(position, dtype=float), (1, 3))
    nb = np.asarray(neighbours, dtype=float).reshape(-1, 3)
    pos = np.vstack([own, nb])
    pos[:, 2] = np.maximum(pos[:, 2], Z_EVAL_FLOOR)
    u_nominal = evaluate(problem, pos).u_nominal[0]
    radii = problem.radius(pos[:, 2])
    result = safety_filter.filter_robot(pos[0], u_nominal, radii[0], pos[1:], radii[1:])
    return result.u_safe[0]
