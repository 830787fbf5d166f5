"""What every vehicle reports in one physics step, converted once for the whole swarm.

Geodetic conversion with pymap3d costs ~90 us per scalar call but ~0.3 ms for 1000 bodies at once,
so positions are converted in one vectorised call per step (only in steps that send position
messages) and handed to the message builders as plain Python lists.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pymap3d

from sim_vehicle.dynamics import GRAVITY_M_S2, Dynamics


@dataclass(frozen=True)
class Snapshot:
    """Reported state of every body, indexed by body; integers in MAVLink units."""

    lat_e7: list[int]
    lon_e7: list[int]
    alt_mm: list[int]  # above mean sea level
    rel_alt_mm: list[int]  # above home
    home_up_m: list[float]  # how far home's altitude is raised (`sensors.AltitudeJitter`)
    alt_m: list[float]
    x: list[float]  # local NED about each body's own origin (m)
    y: list[float]
    z: list[float]
    vx: list[float]  # NED (m/s)
    vy: list[float]
    vz: list[float]
    vx_cm: list[int]
    vy_cm: list[int]
    vz_cm: list[int]
    groundspeed: list[float]
    hdg_cdeg: list[int]
    roll: list[float]
    pitch: list[float]
    yaw: list[float]
    yawspeed: list[float]


def take_snapshot(
    dyn: Dynamics,
    reported_pos_ned: np.ndarray,
    origin_lat: np.ndarray,
    origin_lon: np.ndarray,
    origin_alt: np.ndarray,
    home_up_m: np.ndarray | None = None,
) -> Snapshot:
    """``home_up_m`` (N,): each home's altitude raised by this (`sensors.AltitudeJitter`)."""
    pos = reported_pos_ned
    lat, lon, alt = pymap3d.ned2geodetic(
        pos[:, 0], pos[:, 1], pos[:, 2], origin_lat, origin_lon, origin_alt
    )
    home_up = np.zeros(len(pos)) if home_up_m is None else home_up_m
    rel = -pos[:, 2] - home_up
    vel = dyn.vel_ned - dyn.applied_bias  # what the vehicle believes it flies
    yaw = dyn.yaw
    # Tilt that produces the commanded horizontal acceleration, in the body frame.
    c, s = np.cos(yaw), np.sin(yaw)
    acc_fwd = c * dyn.accel_ned[:, 0] + s * dyn.accel_ned[:, 1]
    acc_right = -s * dyn.accel_ned[:, 0] + c * dyn.accel_ned[:, 1]
    pitch = -np.arctan2(acc_fwd, GRAVITY_M_S2)
    roll = np.arctan2(acc_right, GRAVITY_M_S2)
    hdg = np.rint(np.degrees(np.mod(yaw, 2 * np.pi)) * 100.0).astype(np.int64) % 36000

    def ints(a: np.ndarray) -> list[int]:
        return np.rint(a).astype(np.int64).tolist()

    return Snapshot(
        lat_e7=ints(lat * 1e7),
        lon_e7=ints(lon * 1e7),
        alt_mm=ints(alt * 1e3),
        rel_alt_mm=ints(rel * 1e3),
        home_up_m=home_up.tolist(),
        alt_m=np.asarray(alt, dtype=float).tolist(),
        x=pos[:, 0].tolist(),
        y=pos[:, 1].tolist(),
        z=pos[:, 2].tolist(),
        vx=vel[:, 0].tolist(),
        vy=vel[:, 1].tolist(),
        vz=vel[:, 2].tolist(),
        vx_cm=ints(vel[:, 0] * 100.0),
        vy_cm=ints(vel[:, 1] * 100.0),
        vz_cm=ints(vel[:, 2] * 100.0),
        groundspeed=np.hypot(vel[:, 0], vel[:, 1]).tolist(),
        hdg_cdeg=hdg.tolist(),
        roll=roll.tolist(),
        pitch=pitch.tolist(),
        yaw=yaw.tolist(),
        yawspeed=dyn.yaw_rate.tolist(),
    )
