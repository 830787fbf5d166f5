"""Reported position = true position + noise (+ a wandering offset while the GPS is degraded).

Vectorised over all bodies like :mod:`sim_vehicle.dynamics`; the true state is never touched.
"""

from __future__ import annotations

import math

import numpy as np

from sim_vehicle.faults import GpsFault

#: Degraded GPS: extra white noise (m) and a random walk (m per sqrt(s)) of the reported position.
DEGRADED_SIGMA_M = 3.0
DEGRADED_WALK_M = 0.5
#: Without a fix the estimate dead-reckons and drifts like a random walk (m per sqrt(s)).
NO_FIX_WALK_M = 1.0


class PositionSensors:
    def __init__(self, rng: np.random.Generator) -> None:
        self._rng = rng
        self.base_sigma = np.zeros(0)
        self.sigma = np.zeros(0)
        self.walk = np.zeros(0)
        self.offset = np.zeros((0, 3))

    def add_body(self, sigma_m: float) -> None:
        self.base_sigma = np.append(self.base_sigma, sigma_m)
        self.sigma = np.append(self.sigma, sigma_m)
        self.walk = np.append(self.walk, 0.0)
        self.offset = np.vstack([self.offset, np.zeros((1, 3))])

    def set_gps(self, i: int, fault: GpsFault) -> None:
        if fault is GpsFault.OK:
            self.sigma[i] = self.base_sigma[i]
            self.walk[i] = 0.0
            self.offset[i] = 0.0
        elif fault is GpsFault.DEGRADED:
            self.sigma[i] = math.hypot(self.base_sigma[i], DEGRADED_SIGMA_M)
            self.walk[i] = DEGRADED_WALK_M
        else:
            self.walk[i] = NO_FIX_WALK_M

    def sample(self, true_pos_ned: np.ndarray, dt_s: float) -> np.ndarray:
        """Reported positions (N, 3) for this step."""
        if self.walk.any():
            self.offset += (self.walk * math.sqrt(dt_s))[:, None] * self._rng.standard_normal(
                self.offset.shape
            )
        reported = true_pos_ned + self.offset
        if self.sigma.any():
            reported = reported + self.sigma[:, None] * self._rng.standard_normal(reported.shape)
        return reported


class AltitudeJitter:
    """A home altitude that jumps between two levels ``step_m`` apart, as PX4 SITL's did.

    PX4 corrects its home altitude in steps of at least 1 m for 120 s after takeoff
    (HomePosition.cpp, kHomePositionCorrectionTimeWindow). With SIH that moved HOME_POSITION's
    altitude and z about once a second, and with them GLOBAL_POSITION_INT.relative_alt and
    ALTITUDE.altitude_relative (altitude minus home): they jumped between levels 1.1-1.9 m apart
    every few tenths of a second, while LOCAL_POSITION_NED.z and the AMSL altitude stayed
    smooth. Here each body holds a level for a dwell drawn uniformly from ``dwell_s``, then
    takes the other, for as long as it flies. The true state does not move.
    """

    def __init__(
        self, rng: np.random.Generator, step_m: float, dwell_s: tuple[float, float] = (0.1, 0.5)
    ) -> None:
        self._rng = rng
        self.step_m = step_m
        self.dwell_s = dwell_s
        self.high = np.zeros(0, dtype=bool)
        self._switch_at = np.zeros(0)

    def add_body(self) -> None:
        self.high = np.append(self.high, False)
        self._switch_at = np.append(self._switch_at, self._rng.uniform(*self.dwell_s))

    def sample(self, now_s: float, active: np.ndarray) -> np.ndarray:
        """(N,) metres by which each body's home altitude is raised at ``now_s``; 0 where not
        ``active`` (SIH's jumps were in flight)."""
        due = now_s >= self._switch_at
        if due.any():
            self.high[due] = ~self.high[due]
            self._switch_at[due] = now_s + self._rng.uniform(*self.dwell_s, due.sum())
        return np.where(active & self.high, self.step_m, 0.0)


class VelocityBias:
    """What a velocity estimate is off by, as PX4 SITL's with SIH was: each axis a Gauss-Markov
    process of standard deviation ``sigma_m_s`` (vertical: half of it) and correlation time
    ``tau_s``. The body flies command + bias wherever it follows a velocity command, and reports
    the velocity less the bias (`dynamics.Dynamics.vel_bias`); its reported position is true.

    Calibration on SIH (2026-12-16, five vehicles, 1 s means of true minus estimated velocity):
    horizontal 0.25 m/s median, 0.6 m/s at the 95th percentile, i.e. about 0.21 m/s per axis;
    vertical about 0.1 m/s; averaging the apparent drift over 0.5 s and subtracting it left
    0.35 m/s at the 95th percentile, a correlation time of a few seconds.
    """

    def __init__(self, rng: np.random.Generator, sigma_m_s: float, tau_s: float = 2.0) -> None:
        self._rng = rng
        self.sigma = np.array([sigma_m_s, sigma_m_s, 0.5 * sigma_m_s])
        self.tau_s = tau_s
        self.bias = np.zeros((0, 3))

    def add_body(self) -> None:
        start = self.sigma * self._rng.standard_normal(3)
        self.bias = np.vstack([self.bias, start])

    def sample(self, dt_s: float) -> np.ndarray:
        """(N, 3) NED biases (m/s) after a step of ``dt_s``."""
        keep = math.exp(-dt_s / self.tau_s)
        noise = self._rng.standard_normal(self.bias.shape) * (self.sigma * math.sqrt(1 - keep**2))
        self.bias = self.bias * keep + noise
        return self.bias
