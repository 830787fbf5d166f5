"""The control rules the central supervisor and every agent share: modes, gains, tolerances,
the operator's start and pause, and the velocity command with its limits.

Position clearance: each vehicle in the computation gets c_i = max(error_floor_m, σ_i) +
DRIFT_SIGMAS·s_i/a, capped at max_error_m (`live.loop` tells why).
"""

from __future__ import annotations

import enum

import numpy as np

from groundstation.safety import SafetyConfig
from groundstation.vehicles.events import EventQueue
from groundstation.vehicles.frames import MissionFrame

#: Staging: proportional gain toward the start position, 1/s (speed limits apply after it).
STAGE_GAIN = 0.5
#: A vehicle's z is floored here for the coverage evaluation (domain units; Assumption 1, z > 0).
Z_EVAL_FLOOR = 1e-3
#: How many drift spreads a clearance counts (see the module docstring). On the emulator with
#: PX4 SITL's velocity errors (`--velocity-bias 0.25`), the closest pair on the truth was 2.29 m
#: with no drift handling (d_safe 2.5 m), 3.00 m with compensation alone, 3.76 m with it and one
#: spread, 4.35 m with two (H 0.5089, 0.5064, 0.5040; 0.5094 offline).
DRIFT_SIGMAS = 1.0


class Mode(enum.Enum):
    HOLD = "hold"
    STAGE = "stage"
    COVER = "cover"


class Health(enum.IntEnum):
    """How a vehicle's telemetry stands for control (`live.loop` tells what each means)."""

    FRESH = 0
    STALE = 1
    LOST = 2
    UNCERTAIN = 3


#: Staging is complete when every vehicle is this close to its start (domain units).
STAGE_TOLERANCE = 0.05
#: A managed descent ends (and LAND is commanded) this close above its target (domain units).
DESCENT_TOLERANCE = 0.03
#: Above the altitude floor, the target of a managed descent (domain units).
DESCENT_ABOVE_FLOOR = 0.05
#: A managed descent that takes longer than this (mission s) ends with LAND where it is.
DESCENT_TIMEOUT_S = 60.0


class StartPause:
    """The operator's start, pause and resume, answered alike by the supervisor and each agent."""

    started: bool
    paused: bool
    events: EventQueue

    def _start_pause(self, verb: str) -> str | None:
        """Apply start, pause or resume; the answer line, None for any other verb."""
        if verb == "start":
            self.started = True
            return "ok: starting"
        if verb == "pause":
            self.paused = True
            self.events.notice("operator: pause (hover)")
            return "ok: paused, hovering"
        if verb == "resume":
            self.paused = False
            self.events.notice("operator: resume")
            return "ok: resumed"
        return None


def command_vel_ned(
    u_domain: np.ndarray, drift_domain: np.ndarray, frame: MissionFrame, safety: SafetyConfig
) -> np.ndarray:
    """(N, 3) NED m/s to send for the filtered velocities ``u_domain``: less each vehicle's
    drift (itself bounded by the speed limits), within the speed and climb limits."""
    drift = limit_velocity(drift_domain, safety.max_speed, safety.max_climb)
    vel = frame.vel_ned_from_domain(np.asarray(u_domain) - drift)
    return limit_velocity(vel, safety.max_speed * frame.scale_m, safety.max_climb * frame.scale_m)


def clearance_m(
    sigma_m: np.ndarray, spread_m_s: np.ndarray, floor_m: float, max_m: float, gain: float
) -> np.ndarray:
    """(N,) clearances (m): each reported 1-sigma uncertainty (``max_m`` where a vehicle reports
    none, NaN) floored at ``floor_m``, plus DRIFT_SIGMAS drift spreads (m/s) over the barrier
    gain (1/s), at most ``max_m``."""
    sigma = np.where(np.isnan(sigma_m), max_m, sigma_m)
    drift = DRIFT_SIGMAS * np.asarray(spread_m_s, dtype=float) / gain
    return np.minimum(np.maximum(sigma, floor_m) + drift, max_m)


def limit_velocity(v: np.ndarray, max_speed: float, max_climb: float) -> np.ndarray:
    """(N, 3) velocities with the horizontal speed and the climb rate clipped; any frame whose
    third axis is vertical (domain units/s ENU, or NED m/s: the clip is symmetric)."""
    v = np.asarray(v, dtype=float).reshape(-1, 3)
    horizontal = np.linalg.norm(v[:, :2], axis=1)
    scale = np.where(horizontal > max_speed, max_speed / np.maximum(horizontal, 1e-12), 1.0)
    return np.column_stack([v[:, :2] * scale[:, None], np.clip(v[:, 2], -max_climb, max_climb)])
