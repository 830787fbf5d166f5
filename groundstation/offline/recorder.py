"""A run directory's CSV logs, streamed row by row so an interrupted run keeps what it recorded.

trajectory.csv: t, id, x, y, z, ux, uy, uz, then one column per per-robot metric (one row per
robot per instant). metrics.csv: t, H, then one column per swarm metric (one row per instant).
Positions in domain units, velocities in domain units per second, t in seconds. Numbers are
written with 12 significant digits.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from groundstation.offline.run_folder import RunFolder

TRAJECTORY_CSV = "trajectory.csv"
METRICS_CSV = "metrics.csv"
TRAJECTORY_COLUMNS = ("t", "id", "x", "y", "z", "ux", "uy", "uz")
METRICS_COLUMNS = ("t", "H")


def _fmt(value: float) -> str:
    return f"{value:.12g}"


class RunRecorder(RunFolder):
    """Appends one instant at a time to DIR/trajectory.csv and DIR/metrics.csv.

    The extra metric columns are fixed by the first `record` call; later calls must give the same
    names. Use as a context manager (files are flushed and closed on exit).
    """

    def __init__(self, out_dir: str | Path) -> None:
        super().__init__(out_dir)
        self._robot_names: tuple[str, ...] | None = None
        self._metric_names: tuple[str, ...] = ()
        # The headers wait for the first record, which fixes the extra metric columns.
        self._trajectory = self._csv(TRAJECTORY_CSV)
        self._metrics = self._csv(METRICS_CSV)

    def record(
        self,
        t: float,
        positions: np.ndarray,
        velocity: np.ndarray,
        H: float,
        robot_metrics: Mapping[str, np.ndarray] | None = None,
        metrics: Mapping[str, float] | None = None,
    ) -> None:
        """One instant: positions and velocity (N, 3), H, and optional extra metrics."""
        robot_metrics = robot_metrics or {}
        metrics = metrics or {}
        if self._robot_names is None:
            self._robot_names = tuple(robot_metrics)
            self._metric_names = tuple(metrics)
            self._trajectory.writerow((*TRAJECTORY_COLUMNS, *self._robot_names))
            self._metrics.writerow((*METRICS_COLUMNS, *self._metric_names))
        elif set(robot_metrics) != set(self._robot_names) or set(metrics) != set(
            self._metric_names
        ):
            raise ValueError("metric names changed during the run")
        ts = _fmt(t)
        extra = np.column_stack(
            [np.asarray(robot_metrics[n], float) for n in self._robot_names]
            or [np.zeros((len(positions), 0))]
        )
        for i, (p, u, e) in enumerate(zip(positions, velocity, extra, strict=True)):
            self._trajectory.writerow((ts, i, *map(_fmt, p), *map(_fmt, u), *map(_fmt, e)))
        self._metrics.writerow((ts, _fmt(H), *(_fmt(metrics[n]) for n in self._metric_names)))
