"""The emulator's ground truth as the end-to-end tests measure it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from groundstation.vehicles.frames import MissionFrame
from sim_vehicle.server import Swarm


@dataclass(frozen=True)
class ClosestPair:
    distance_m: float
    sysids: tuple[int, int]
    #: Their ENU positions (m), one row each.
    positions: np.ndarray


def closest_flying_pair(swarm: Swarm, frame: MissionFrame) -> ClosestPair | None:
    """The closest pair of flying vehicles, on the emulator's truth (None: fewer than two fly)."""
    truths = [swarm.truth(i) for i in range(swarm.count)]
    up = [t for t in truths if t.alive and t.flying]
    if len(up) < 2:
        return None
    pos = frame.enu_from_geodetic(
        np.array([t.lat_deg for t in up]),
        np.array([t.lon_deg for t in up]),
        np.array([t.alt_amsl_m - t.home[2] for t in up]),
    )
    d = np.linalg.norm(pos[:, None] - pos[None], axis=2)
    i, j = np.triu_indices(len(up), 1)
    k = int(np.argmin(d[i, j]))
    a, b = int(i[k]), int(j[k])
    return ClosestPair(float(d[a, b]), (up[a].sysid, up[b].sysid), pos[[a, b]])
