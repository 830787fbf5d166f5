"""A VehicleState written the way the fleet writes it from a placed vehicle's telemetry."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from groundstation.vehicles.autopilots.base import POSITION_MESSAGES
from groundstation.vehicles.fleet import VehicleState

MAV = mavlink2
#: EKF origin and home of the placed vehicle (1e-7 deg, mm AMSL): sim-vehicle's default origin.
ORIGIN_E7 = (-353632620, 1491652370, 584000)
#: SYS_STATUS present, enabled, health and the estimator flags of each SITL when ready.
PX4_READY = (0x0300402F, 0x0301402F, 0x1320C83F, 0x3FF)
ARDUPILOT_READY = (0x5371FC2F, 0x52619C2F, 0x57719C2F, 0x33F)


def place(v: VehicleState, *, height_m: float = 0.0, at: float = 0.0) -> VehicleState:
    """Origin, home at the origin, and local and global solutions that agree, heard at ``at``;
    the origin is the mission frame's (east/north offset 0)."""
    v.origin_e7 = v.home_e7 = ORIGIN_E7
    v.origin_en_m = (0.0, 0.0)
    v.home_local_ned = (0.0, 0.0, 0.0)
    v.lat_e7, v.lon_e7 = ORIGIN_E7[:2]
    set_height(v, height_m)
    v.position_at = v.global_at = at
    for _, msg_id in POSITION_MESSAGES:
        v.msg_seen[msg_id] = at
    return v


def set_height(v: VehicleState, height_m: float) -> None:
    """Above home, in both solutions."""
    x, y, _ = (c if math.isfinite(c) else 0.0 for c in v.local_ned)
    v.local_ned = (x, y, -height_m)
    v.rel_alt_mm = round(height_m * 1000)
    v.alt_mm = ORIGIN_E7[2] + v.rel_alt_mm


def set_position(v: VehicleState, north_m: float, east_m: float) -> None:
    """North and east of the origin, in both solutions (the same tangent plane as the fleet's
    cross-check)."""
    v.local_ned = (north_m, east_m, v.local_ned[2])
    lat0, lon0, _ = ORIGIN_E7
    rad = math.pi / 180.0 * 1e-7
    v.lat_e7 = lat0 + round(north_m / (6_371_000.0 * rad))
    v.lon_e7 = lon0 + round(east_m / (6_371_000.0 * rad * math.cos(lat0 * rad)))
