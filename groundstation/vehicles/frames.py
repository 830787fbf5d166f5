"""Frames and units: geodetic <-> mission ENU metres <-> domain units, and NED at the link.

- Geodetic: WGS-84 latitude/longitude in degrees (GLOBAL_POSITION_INT carries them in 1e-7 deg).
- Mission ENU: metres about the mission origin (the geodetic point of the domain's (0, 0)),
  x east, y north, z up. Horizontal coordinates come from pymap3d (a maintained geodesy library,
  not a flat-earth formula). The vertical coordinate is the vehicle's height above its home
  (HOME_POSITION.z - LOCAL_POSITION_NED.z, `fleet`): the paper's z is height above the covered
  ground, and every home is on that ground. (The ENU "up" of a point 30 m away differs from it
  by the earth's curvature, 0.07 mm, which is noise.)
- Domain units: ENU metres / scale (the controller's units; scale = 1 is metric).
- NED: MAVLink local velocities, north-east-down m/s; converted once, on the way out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pymap3d

#: Mean earth radius (m) and 1e-7 degree in radians, for `north_east_m`.
_EARTH_M = 6_371_000.0
_E7_RAD = 1e-7 * math.pi / 180.0


def north_east_m(ref_e7: tuple[int, ...], lat_e7: int, lon_e7: int) -> tuple[float, float]:
    """Metres north and east of ``ref_e7`` (latitude, longitude in 1e-7 deg) on its tangent
    plane. Only for fixes metres apart, where it is exact to a part in 10³ (steps between
    samples, origin against global solution); the mission frame itself uses pymap3d."""
    north = (lat_e7 - ref_e7[0]) * _E7_RAD * _EARTH_M
    east = (lon_e7 - ref_e7[1]) * _E7_RAD * _EARTH_M * math.cos(ref_e7[0] * _E7_RAD)
    return north, east


@dataclass(frozen=True)
class MissionFrame:
    """The mission origin and the metres-per-domain-unit scale."""

    lat_deg: float
    lon_deg: float
    alt_m: float  # AMSL of the origin; only used for the geodetic -> ENU projection
    scale_m: float  # metres per domain unit

    def enu_from_geodetic(
        self, lat_deg: np.ndarray, lon_deg: np.ndarray, rel_alt_m: np.ndarray
    ) -> np.ndarray:
        """(N, 3) ENU metres from arrays of latitude, longitude (deg) and height above home (m)."""
        lat = np.asarray(lat_deg, dtype=float)
        east, north, _up = pymap3d.geodetic2enu(
            lat, np.asarray(lon_deg, dtype=float), np.full(lat.shape, self.alt_m),
            self.lat_deg, self.lon_deg, self.alt_m,
        )  # fmt: skip
        return np.column_stack([east, north, np.asarray(rel_alt_m, dtype=float)])

    def geodetic_from_enu(self, pos_enu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Latitude and longitude (deg) of ENU points (N, 2|3) on the origin's level."""
        pos = np.atleast_2d(np.asarray(pos_enu, dtype=float))
        lat, lon, _ = pymap3d.enu2geodetic(
            pos[:, 0], pos[:, 1], np.zeros(len(pos)), self.lat_deg, self.lon_deg, self.alt_m
        )
        return np.asarray(lat), np.asarray(lon)

    def domain_from_enu(self, pos_enu: np.ndarray) -> np.ndarray:
        return np.asarray(pos_enu, dtype=float) / self.scale_m

    def enu_from_domain(self, pos_domain: np.ndarray) -> np.ndarray:
        return np.asarray(pos_domain, dtype=float) * self.scale_m

    def vel_ned_from_domain(self, u_domain: np.ndarray) -> np.ndarray:
        """(N, 3) NED m/s from (N, 3) domain-unit velocities (x east, y north, z up)."""
        u = np.asarray(u_domain, dtype=float).reshape(-1, 3) * self.scale_m
        return np.column_stack([u[:, 1], u[:, 0], -u[:, 2]])

    def domain_from_vel_ned(self, vel_ned: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`vel_ned_from_domain`."""
        v = np.asarray(vel_ned, dtype=float).reshape(-1, 3) / self.scale_m
        return np.column_stack([v[:, 1], v[:, 0], -v[:, 2]])
