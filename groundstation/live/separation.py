"""How close vehicles came to each other on their own local estimates, from a run's telemetry.

Each vehicle's LOCAL_POSITION_NED is placed through its own GPS_GLOBAL_ORIGIN (the origin of its
local frame), the one in force when the sample was sent: east and north of that origin in the
mission frame (pymap3d), plus (y, x). Two vertical references:
- ``pad`` (the ground station's, `fleet`): height above the point where it was first placed
  (its pad, all pads on the covered ground), from −z alone: the vehicle's own local estimate;
- ``amsl``: up of its origin's altitude above the mission origin's, plus −z: where its global
  altitude puts it (PX4 SITL's origins differed by up to a metre on one level ground).
No glitch filter and no dead reckoning: what the autopilots themselves reported, independent of
the ground station's own view. A vehicle counts once it is more than ``above_m`` over its pad;
pairs are compared on a common time grid, positions interpolated linearly between samples no
further apart than ``max_gap_s``.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
import pymap3d
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from groundstation.vehicles.frames import MissionFrame

MAV = mavlink2


@dataclass(frozen=True)
class Approach:
    """The closest two vehicles came: metres apart, when (s since the first sample), who."""

    distance_m: float
    t: float
    sysids: tuple[int, int]


@dataclass
class _Track:
    origin_enu: np.ndarray | None = None
    t: list[float] = field(default_factory=list)
    enu: list[np.ndarray] = field(default_factory=list)  # up through the origin's altitude
    origin_up: list[float] = field(default_factory=list)  # that origin's up, per sample

    def up_above_pad(self) -> np.ndarray:
        """(T,) height above the first placed sample, from the local solution alone (−z)."""
        local = np.asarray(self.enu)[:, 2] - np.asarray(self.origin_up)
        return local - local[0]


class LocalTracks:
    """Every vehicle's local solution in one mission frame; feed it a run's messages in order."""

    def __init__(self, frame: MissionFrame) -> None:
        self.frame = frame
        self.tracks: dict[int, _Track] = {}
        self.t0: float | None = None

    def add(self, t: float, msg) -> None:
        """One message received at ``t`` (s); only autopilots' origins and local solutions count."""
        if msg.get_srcComponent() != MAV.MAV_COMP_ID_AUTOPILOT1:
            return
        kind = msg.get_msgId()
        if kind == MAV.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
            f = self.frame
            e, n, u = pymap3d.geodetic2enu(
                msg.latitude * 1e-7,
                msg.longitude * 1e-7,
                msg.altitude * 1e-3,
                f.lat_deg,
                f.lon_deg,
                f.alt_m,
            )
            self._track(msg).origin_enu = np.array([e, n, u], dtype=float)  # fmt: skip
        elif kind == MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            track = self._track(msg)
            if track.origin_enu is None or not np.isfinite([msg.x, msg.y, msg.z]).all():
                return
            self.t0 = t if self.t0 is None else self.t0
            track.t.append(t - self.t0)
            track.enu.append(track.origin_enu + np.array([msg.y, msg.x, -msg.z]))
            track.origin_up.append(float(track.origin_enu[2]))

    def _track(self, msg) -> _Track:
        return self.tracks.setdefault(msg.get_srcSystem(), _Track())

    def closest(
        self,
        *,
        vertical: str = "pad",
        above_m: float = 1.0,
        step_s: float = 0.05,
        max_gap_s: float = 1.0,
    ) -> dict[tuple[int, int], Approach]:
        """The closest approach of each pair that was ever up (``above_m`` over its pad) at
        once, by system ids (lower first), with heights above the pads (``vertical="pad"``)
        or through the origins' altitudes (``"amsl"``)."""
        ids = sorted(s for s, tr in self.tracks.items() if len(tr.t) >= 2)
        if len(ids) < 2:
            return {}
        end = max(self.tracks[s].t[-1] for s in ids)
        grid = np.arange(0.0, end + step_s, step_s)
        pos, up = {}, {}
        for s in ids:
            track = self.tracks[s]
            t = np.asarray(track.t)
            enu = np.asarray(track.enu)
            height = track.up_above_pad()
            if vertical == "pad":
                enu = np.column_stack([enu[:, :2], height])
            pos[s] = np.column_stack([np.interp(grid, t, enu[:, k]) for k in range(3)])
            covered = _covered(grid, t, max_gap_s)
            up[s] = covered & (np.interp(grid, t, height) > above_m)
        out: dict[tuple[int, int], Approach] = {}
        for k, a in enumerate(ids):
            for b in ids[k + 1 :]:
                both = up[a] & up[b]
                if not both.any():
                    continue
                d = np.linalg.norm(pos[a] - pos[b], axis=1)
                d[~both] = np.inf
                i = int(np.argmin(d))
                out[(a, b)] = Approach(float(d[i]), float(grid[i]), (a, b))
        return out


def _covered(grid: np.ndarray, t: np.ndarray, max_gap_s: float) -> np.ndarray:
    """Grid times inside the samples' span with a sample on each side at most max_gap_s apart."""
    after = np.searchsorted(t, grid)
    inside = (after > 0) & (after < len(t))
    gap = np.full(len(grid), np.inf)
    gap[inside] = t[after[inside]] - t[after[inside] - 1]
    exact = np.isin(grid, t)
    return (inside & (gap <= max_gap_s)) | exact


def closest_pair(approaches: Iterable[Approach]) -> Approach | None:
    return min(approaches, key=lambda a: a.distance_m, default=None)
