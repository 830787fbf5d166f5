"""A live run's folder, written as the run goes (an interrupted run keeps what it recorded).

- ``telemetry.tlog``: every MAVLink frame in and out, each prefixed by its time as a big-endian
  64-bit count of microseconds since the Unix epoch (the format of pymavlink's ``mavlogfile``, so
  ``mavlogdump.py`` and ``mavutil.mavlink_connection(path)`` read it). Mission time is mapped to
  epoch time from the run's start, so a sped-up run replays at mission time.
- ``states.csv``: per control tick and vehicle: t, sysid, robot, phase, mode, armed, health,
  x, y, z (domain units), rel_alt_m, link_age_s, battery_pct, signing (the vehicle's signing
  state: signed, unsigned, bad signature, replay; empty when the links are not signed).
- ``setpoints.csv``: per control tick and controlled vehicle: t, sysid, robot, health,
  x, y, z (the position the controller used, domain units; empty when lost),
  ux, uy, uz (domain units/s), vn, ve, vd (m/s NED sent).
- ``metrics.csv``: per tick: t, H, min_barrier, active, latency_ms, compute_ms, mode, phase.
- ``events.log``: one line per event, ``t=SECONDS text``.
- ``scenario.toml``: a copy of the scenario that was flown (``groundstation plot`` reads it).
"""

from __future__ import annotations

import shutil
import struct
import time
from pathlib import Path

import numpy as np

from groundstation.offline.run_folder import RunFolder

STATES_COLUMNS = ("t", "sysid", "robot", "phase", "mode", "armed", "health", "x", "y", "z",
                  "rel_alt_m", "link_age_s", "battery_pct", "signing")  # fmt: skip
SETPOINT_COLUMNS = ("t", "sysid", "robot", "health", "x", "y", "z", "ux", "uy", "uz",
                    "vn", "ve", "vd")  # fmt: skip
# H_max = ∫_D φ and the density's version (0 as loaded, +1 at each operator `density FILE`).
METRICS_COLUMNS = ("t", "H", "min_barrier", "active", "latency_ms", "compute_ms", "mode", "phase",
                   "H_max", "density")  # fmt: skip
_STAMP = struct.Struct(">Q")


def _f(value: float) -> str:
    return f"{value:.9g}"


class LiveRecorder(RunFolder):
    """The writers of one run folder; use as a context manager."""

    def __init__(
        self,
        out_dir: str | Path,
        scenario_path: Path | None = None,
        data_files: tuple[str, ...] = (),
    ) -> None:
        """``data_files``: the scenario's files (geo areas, rasters) as it names them; each
        relative one is copied beside the copy of the scenario, so the run folder loads alone."""
        super().__init__(out_dir)
        if scenario_path is not None:
            shutil.copyfile(scenario_path, self.out_dir / "scenario.toml")
            for name in data_files:
                relative = Path(name)
                if not relative.is_absolute() and ".." not in relative.parts:
                    target = self.out_dir / relative
                    target.parent.mkdir(parents=True, exist_ok=True)
                    shutil.copyfile(scenario_path.parent / relative, target)
        self._epoch0 = time.time()
        self._tlog = self._open("telemetry.tlog", "wb")
        self._events = self._open("events.log", buffering=1)
        self.states = self._csv("states.csv", STATES_COLUMNS)
        self.setpoints = self._csv("setpoints.csv", SETPOINT_COLUMNS)
        self.metrics = self._csv("metrics.csv", METRICS_COLUMNS)
        self.now = 0.0  # mission time of the frames being logged (set by the service)

    def frame(self, _outgoing: bool, data: bytes) -> None:
        self._tlog.write(_STAMP.pack(int((self._epoch0 + self.now) * 1e6)) + data)

    def event(self, t: float, text: str) -> None:
        self._events.write(f"t={t:.3f} {text}\n")

    def state_rows(self, rows: list[tuple]) -> None:
        self.states.writerows(rows)

    def setpoint_rows(
        self,
        t: float,
        sysids: np.ndarray,
        robots: list[int],
        health: np.ndarray,
        pos: np.ndarray,
        u: np.ndarray,
        vel_ned: np.ndarray,
    ) -> None:
        ts = _f(t)
        self.setpoints.writerows(
            (ts, int(s), r, int(h), *map(_f, p), *map(_f, uu), *map(_f, vv))
            for s, r, h, p, uu, vv in zip(sysids, robots, health, pos, u, vel_ned, strict=True)
        )

    def metrics_row(
        self,
        t: float,
        H: float,
        min_barrier: float,
        active: int,
        latency_ms: float,
        compute_ms: float,
        mode: str,
        phase: str,
        H_max: float,
        density: int,
    ) -> None:
        self.metrics.writerow((_f(t), _f(H), _f(min_barrier), active, _f(latency_ms),
                               _f(compute_ms), mode, phase, _f(H_max), density))  # fmt: skip
