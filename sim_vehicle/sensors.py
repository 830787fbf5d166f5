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
