"""Non-cooperative obstacles: vehicles that do not take our inputs, as single-robot barrier rows.

Eq. 13 splits a pair's condition in half because both robots filter their inputs. A vehicle that
does not (landing, in RTL, in a mode we do not command) takes no half, so robot i takes the
whole condition. Its measured velocity v_k enters the row, and an acceleration bound a
(`SafetyConfig.obstacle_accel`) covers what the measurement does not tell.

Model. Obstacle k was at p_k with velocity v_k when measured, τ_k ago; since then ‖ö_k‖ ≤ a. So
it is within ½a(t − t_meas)² of the constant-velocity prediction ô_k(t) = p_k + v_k·(t − t_meas)
(integrate the acceleration bound twice). Its barrier is on the prediction with that radius
added: h_ik = ‖x_i − ô_k‖² − D(τ)², D(τ) = d_safe + c_i + ½aτ² (c_i the robot's clearance, its
position uncertainty, 0 by default), and h_ik ≥ 0 means the true distance is at least d_safe.
(For a stale obstacle, one whose measurement is old, the prediction moves on along its last
velocity and the margin grows with τ²: conservatively, it may have gone anywhere
its acceleration allows.)

Derivation (the filter's zero-order hold, period dt; dt = 0 without a period). Let d = x_i − ô_k
now, D₀ = D(τ), D₁ = D(τ + dt). Over one period the robot moves dt·u_i and the prediction
dt·v_k, so d' = d + dt(u_i − v_k) exactly, and
    ‖d'‖² = ‖d‖² + 2dt·dᵀ(u_i − v_k) + dt²‖u_i − v_k‖² ≥ ‖d‖² + 2dt·dᵀ(u_i − v_k).
h' = ‖d'‖² − D₁² ≥ h − dt·α(h) holds if
    2dᵀ(u_i − v_k) ≥ −α(h) + (D₁² − D₀²)/dt,  (D₁² − D₀²)/dt = a(τ + dt/2)(D₀ + D₁),
and with α capped at h/dt (the filter's `ClassK`) h ≥ 0 then gives h' ≥ 0: the true distance
stays ≥ d_safe at every sample. As dt → 0 this is ḣ = 2dᵀ(u_i − v_k) − 2D·Ḋ ≥ −α(h) with
Ḋ = aτ. The row robot i takes, divided by 2‖d‖ like every pair row (a speed):
    nᵀu_i ≥ −α(h)/(2‖d‖) + nᵀv_k + a(τ + dt/2)(D₀ + D₁)/(2‖d‖),   n = d/‖d‖.
So the row asks robot i to move away at the obstacle's own speed along n (the whole condition,
not half of it) plus the uncertainty term: with τ = 0 it is about a·dt/2, the most by which the
obstacle's mean velocity over the coming period can differ from the measured one.

Neighbours: the pairs' rule. Robot i and obstacle k are neighbours if their sensing disks overlap
(the obstacle's radius as given; 0 if not) or if they are closer (3-D) than the obstacle's reach
D(τ + H) + (v + ‖v_k‖)·H with H = horizon_s and v the robot's speed bound: the distance that can
close within the horizon. This is the pairs' d_safe + 2·v·H with the obstacle's speed, and
its growing margin, in place of the second robot's v. A row the robot's own speed limits already
imply (its bound at or below the least nᵀu_i they allow) is dropped, exactly as for pairs.

Feasibility. An obstacle approaching faster than robot i can flee (nᵀv_k + … above what its
speed, altitude and fence rows allow) has no safe input even while h ≥ 0, unlike a pair. Such a
robot (a row bound > 0, so u = 0 is not safe either) goes to the filter's slack fallback.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from groundstation.safety.barriers import COINCIDENT, ClassK


@dataclass(frozen=True)
class Obstacles:
    """Vehicles the filter keeps clear of but does not control (all measured, domain units).

    positions (K, 3) where each was when measured; velocities (K, 3) units/s, measured at the
    same time; age_s (K,) how long ago that was, s ≥ 0 (None: 0, measured now); radii (K,) their
    sensing radii for the disk-overlap neighbour rule (None: 0, the reach rule alone).
    """

    positions: np.ndarray
    velocities: np.ndarray
    age_s: np.ndarray | None = None
    radii: np.ndarray | None = None

    def __post_init__(self) -> None:
        pos, vel = (_points(a) for a in (self.positions, self.velocities))
        k = len(pos)
        age = np.zeros(k) if self.age_s is None else np.asarray(self.age_s, dtype=float)
        radii = np.zeros(k) if self.radii is None else np.asarray(self.radii, dtype=float)
        if pos.shape != (k, 3) or vel.shape != (k, 3) or age.shape != (k,) or radii.shape != (k,):
            raise ValueError(
                f"expected obstacle positions (K, 3), velocities (K, 3), age_s (K,), radii (K,);"
                f" got {pos.shape}, {vel.shape}, {age.shape}, {radii.shape}"
            )
        for name, value in (("positions", pos), ("velocities", vel), ("age_s", age),
                            ("radii", radii)):  # fmt: skip
            if not np.all(np.isfinite(value)):
                raise ValueError(f"obstacle {name} must be finite")
        if np.any(age < 0) or np.any(radii < 0):
            raise ValueError("obstacle age_s and radii must be ≥ 0")
        for name, value in (("positions", pos), ("velocities", vel), ("age_s", age),
                            ("radii", radii)):  # fmt: skip
            object.__setattr__(self, name, value)

    def __len__(self) -> int:
        return len(self.positions)


def _points(value: np.ndarray) -> np.ndarray:
    """As a float array; an empty one (no obstacles, e.g. `[]`) as (0, 3). Never reshaped
    otherwise: a (6,) or (2, 6) array is a caller's error, not three-vectors."""
    out = np.asarray(value, dtype=float)
    return out.reshape(0, 3) if out.size == 0 else out


@dataclass(frozen=True)
class ObstacleTerms:
    """Per (robot, obstacle) neighbour: h on the margin D(τ), unit normal n = (x_i − ô_k)/‖·‖,
    and the bound b of the row nᵀu_i ≥ b (speed units, before any pruning or margin)."""

    ego: np.ndarray
    k: np.ndarray
    h: np.ndarray
    normal: np.ndarray  # (M, 3)
    bound: np.ndarray


def obstacle_terms(
    positions: np.ndarray,
    radii: np.ndarray,
    obstacles: Obstacles,
    *,
    d_safe: float,
    accel: float,
    horizon_s: float,
    alpha: ClassK,
    v: float,
    clearance: np.ndarray | None = None,
) -> ObstacleTerms:
    """The rows of every (robot, obstacle) neighbour pair; see the module docstring.

    positions (N, 3) and radii (N,) of the robots; accel a (units/s²); v the robots' speed
    bound; clearance (N,) each robot's extra distance (None: 0), added to d_safe in D(τ). The
    period is `alpha.period_s` (None: continuous time). The bound is clipped above at 4v (any
    bound above v is infeasible; the clip keeps the slack's QP well scaled).
    """
    dt = 0.0 if alpha.period_s is None else alpha.period_s
    tau = obstacles.age_s
    predicted = obstacles.positions + obstacles.velocities * tau[:, None]
    speed = np.linalg.norm(obstacles.velocities, axis=1)
    extra = np.zeros(len(positions)) if clearance is None else clearance
    widest = d_safe + float(extra.max(initial=0.0))
    reach = widest + 0.5 * accel * (tau + horizon_s) ** 2 + (v + speed) * horizon_s
    # Robots × obstacles by brute force: K is the few vehicles we do not control.
    delta = positions[:, None, :] - predicted[None, :, :]
    planar2 = delta[..., 0] ** 2 + delta[..., 1] ** 2
    dist2 = planar2 + delta[..., 2] ** 2
    # Disks overlap: on distances, not squares, which underflow for radii near 1e-160.
    near = (np.sqrt(planar2) < radii[:, None] + obstacles.radii[None, :]) | (
        dist2 < reach[None, :] ** 2
    )
    ego, k = np.nonzero(near)
    d = delta[ego, k]
    dist = np.sqrt(dist2[ego, k])
    floor = COINCIDENT * d_safe
    apart = dist > floor
    safe_dist = np.where(apart, dist, floor)
    # Coincident (a fault): no direction to leave in; the robot climbs.
    normal = np.where(apart[:, None], d / safe_dist[:, None], np.array([0.0, 0.0, 1.0]))
    t = tau[k]
    base = d_safe + extra[ego]
    d0 = base + 0.5 * accel * t * t
    d1 = base + 0.5 * accel * (t + dt) ** 2
    h = dist * dist - d0 * d0
    rate = np.maximum(alpha(h) / (2.0 * safe_dist), -4.0 * v)
    along = np.einsum("ij,ij->i", normal, obstacles.velocities[k])
    growth = accel * (t + 0.5 * dt) * (d0 + d1) / (2.0 * safe_dist)
    bound = np.minimum(-rate + along + growth, 4.0 * v)
    return ObstacleTerms(ego, k, h, normal, bound)
