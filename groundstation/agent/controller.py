"""One vehicle's velocity from its own state and its neighbours' only, sans-I/O.

The same steps as the central `ControlLoop` for one row: coverage (eq. 9) -> the decentralised
filter (eq. 13, `SafetyFilter.filter_robot`) -> NED m/s with the link-side limits.

Neighbours (from `NeighbourTable.view`), by the age a of their state:
- fresh (a ≤ stale_after_s): taken where they are now by dead reckoning, x_j + v_j·a with their
  reported velocity, so a late or lost state does not bias the barrier (near the barrier, and at
  convergence, v_j is small and so is the correction). The coverage uses the fresh ones in a
  coverage phase whose disks overlap this vehicle's: Remark 1, u_i depends on those only, so
  evaluating with them gives the exact u_i of the central computation, at a cost that does not
  grow with the swarm.
- silent ("ghost", a > stale_after_s, until the table forgets it): out of the coverage (the others
  re-cover its area), but an obstacle: the vertical segment from its last position down to the
  ground (its GCS-loss failsafe may be landing it), inflated by m(a) = v·min(a, ghost_travel_s),
  v the speed bound: the farthest it can have gone before its autopilot's setpoint timeout
  stopped it (see `config`). The filter is given the point of that segment closest to this
  vehicle, moved toward it by m along the line between them: that keeps the row's direction and
  shortens the distance by exactly m, so the filter keeps ‖x_i − x_j‖ ≥ d_safe + m. Eq. 13
  lets each robot take half of a pair's barrier; against a ghost that does nothing that half is
  conservative (the static-obstacle row allows twice the approach rate). Inside the inflated
  segment the filter's slack fallback moves this vehicle out as fast as its limits allow: it
  holds off rather than flying into where the neighbour was (or is coming down).
Every neighbour not on the ground is an obstacle; the filter's own neighbour rule (overlapping
disks, or closer than its safety reach) picks the rows.
Position uncertainty: each vehicle publishes its clearance (`loop.clearance_m` of the position
uncertainty its autopilot reports), and the filter keeps this vehicle and a neighbour at d_safe
plus the margin plus both clearances, as the central loop does.
Own state: if its own position is stale, or more uncertain than the mission's maximum, the
vehicle is held at zero velocity (never driven from stale data), as in the central loop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from groundstation.agent.neighbours import COVERAGE_PHASES, GROUND_PHASES, NeighbourView, in_phases
from groundstation.config.agent import AgentConfig
from groundstation.coverage.engine import CoverageProblem, evaluate
from groundstation.safety import FilterStatus, SafetyConfig, SafetyFilter, widened
from groundstation.safety.barriers import speed_bound
from groundstation.vehicles.control import STAGE_GAIN, Z_EVAL_FLOOR, Mode, command_vel_ned
from groundstation.vehicles.frames import MissionFrame

#: A neighbour is never moved closer than this fraction of d_safe (the row keeps a direction).
_MIN_GAP = 1e-3


@dataclass(frozen=True)
class AgentStep:
    """One tick's output for this vehicle (domain units unless named)."""

    u_domain: np.ndarray  # (3,) units/s after the filter (zero when held)
    vel_ned: np.ndarray  # (3,) m/s sent
    H_local: float  # H of this vehicle and its coverage neighbours (nan if not covering)
    coverage: tuple[int, ...]  # system ids in the coverage computation
    obstacles: tuple[int, ...]  # system ids in the filter
    ghosts: tuple[int, ...]  # ... of which silent (older than stale_after_s)
    min_distance: float  # to the nearest obstacle's last position, units (inf if none)
    status: FilterStatus
    nonfinite: bool


class AgentController:
    """The controller of one agent, with its safety filter kept across ticks."""

    def __init__(
        self,
        problem: CoverageProblem,
        safety: SafetyConfig,
        frame: MissionFrame,
        agent: AgentConfig,
        *,
        period_s: float,
        stale_after_s: float,
        margin_m: float = 0.0,
        max_error_m: float = 0.0,
        robot: int = 0,
    ) -> None:
        """``margin_m``: kept beyond d_safe and fence_margin, as the central loop's tracking margin;
        ``max_error_m``: the largest clearance counted (metres; the mission's maximum position
        uncertainty); ``robot``: its robot id, for its camera (its neighbours' come with their
        states)."""
        self.problem = problem
        self.robot = robot
        self.frame = frame
        filter_config = widened(safety, margin_m / frame.scale_m)
        self.max_clearance = max_error_m / frame.scale_m
        self.filter = SafetyFilter(
            filter_config, problem.domain, period_s=period_s, max_clearance=self.max_clearance
        )
        self.stale_after_s = stale_after_s
        self.v = speed_bound(safety)
        self.travel_s = agent.ghost_travel_s
        self.min_gap = _MIN_GAP * safety.d_safe
        self.safety = safety
        self.nonfinite_total = 0

    def margin(self, age_s: np.ndarray) -> np.ndarray:
        """m(a), domain units: how far a silent neighbour may have gone since its state."""
        return self.v * np.minimum(np.asarray(age_s), self.travel_s)

    def step(
        self,
        position: np.ndarray,
        own_fresh: bool,
        neighbours: NeighbourView,
        mode: Mode,
        target: np.ndarray | None = None,
        descend: bool = False,
        z_land: float = 0.0,
        clearance_m: float = 0.0,
        drift_domain: np.ndarray | None = None,
    ) -> AgentStep:
        """This vehicle's setpoint. position (3,) domain units; target (3,) for STAGE;
        clearance_m: its own clearance (as it publishes it); drift_domain (3,): the motion its
        velocity reports do not explain (`loop.command_vel_ned` subtracts it)."""
        own = np.asarray(position, dtype=float).reshape(3)
        own_eval = own.copy()
        own_eval[2] = max(own_eval[2], Z_EVAL_FLOOR)
        own_robot = np.array([self.robot])
        radius = float(self.problem.radius(own_eval[2:], own_robot)[0])
        age = neighbours.age_s
        fresh = age <= self.stale_after_s
        reckoned = neighbours.pos_enu_m + np.where(
            fresh[:, None], neighbours.vel_enu_mps * age[:, None], 0.0
        )
        nb_pos = self.frame.domain_from_enu(reckoned).reshape(-1, 3)

        nb_eval = nb_pos.copy()
        nb_eval[:, 2] = np.maximum(nb_eval[:, 2], Z_EVAL_FLOOR)
        nb_r = self.problem.radius(nb_eval[:, 2], neighbours.robots)
        planar2 = np.sum((nb_eval[:, :2] - own_eval[:2]) ** 2, axis=1)
        overlap = planar2 < (radius + nb_r) ** 2
        cover = fresh & in_phases(neighbours.phase, COVERAGE_PHASES) & overlap
        H_local = np.nan
        u_nom = np.zeros(3)
        if mode is Mode.COVER:
            robots = np.concatenate([own_robot, neighbours.robots[cover]])
            state = evaluate(self.problem, np.vstack([own_eval, nb_eval[cover]]), robots)
            H_local = state.H
            u_nom = state.u_nominal[0].copy()
        elif mode is Mode.STAGE:
            assert target is not None
            u_nom = STAGE_GAIN * (np.asarray(target, dtype=float) - own)
        if descend:
            u_nom = np.array([0.0, 0.0, STAGE_GAIN * (z_land - own[2])])
        if not own_fresh:
            u_nom = np.zeros(3)

        obstacle = ~in_phases(neighbours.phase, GROUND_PHASES)
        obs_pos = nb_pos[obstacle]
        # A ghost may be coming down (its failsafe lands it): its column, down to the ground.
        ghost = ~fresh[obstacle]
        obs_pos[ghost, 2] = np.clip(own[2], 0.0, np.maximum(obs_pos[ghost, 2], 0.0))
        delta = own - obs_pos
        dist = np.linalg.norm(delta, axis=1)
        direction = delta / np.maximum(dist, 1e-12)[:, None]
        margin = np.where(ghost, self.margin(age[obstacle]), 0.0)
        gap = np.maximum(dist - margin, self.min_gap)
        shifted = own - direction * gap[:, None]
        clearance = np.concatenate([[clearance_m], neighbours.clearance_m[obstacle]])
        clearance = np.minimum(clearance / self.frame.scale_m, self.max_clearance)
        result = self.filter.filter_robot(
            own_eval, u_nom, radius, shifted, nb_r[obstacle], clearance=clearance
        )
        u = result.u_safe[0] if own_fresh else np.zeros(3)
        drift = np.zeros(3) if drift_domain is None or not own_fresh else drift_domain
        vel = command_vel_ned(u[None], np.reshape(drift, (1, 3)), self.frame, self.safety)[0]
        bad = not np.all(np.isfinite(vel))
        if bad:
            vel, u = np.zeros(3), np.zeros(3)
            self.nonfinite_total += 1
        ids = neighbours.sysids
        return AgentStep(
            u_domain=u,
            vel_ned=vel,
            H_local=H_local,
            coverage=tuple(int(s) for s in ids[cover]),
            obstacles=tuple(int(s) for s in ids[obstacle]),
            ghosts=tuple(int(s) for s in ids[obstacle & ~fresh]),
            min_distance=float(dist.min(initial=np.inf)),
            status=result.status[0],
            nonfinite=bad,
        )
