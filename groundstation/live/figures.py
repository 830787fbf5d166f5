"""Figures of a live run, from its run folder: coverage.png and metrics.png, as `simulate` draws.

Only the coverage phase is drawn (metrics.csv mode "cover"): the paper's figures start where
its controller starts. Each robot's track comes from setpoints.csv (the positions the controller
used); ticks where a robot was lost keep its last known position.
"""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import numpy as np

from groundstation.config.density_file import flown_density
from groundstation.config.scenario import load_scenario
from groundstation.coverage.engine import evaluate
from groundstation.offline.figures import Panel, density_image, save_coverage_png, save_metrics_png
from protocols.tables import ConfigError


def _rows(path: Path) -> list[dict[str, str]]:
    if not path.exists():
        raise ConfigError(str(path), "not found (is this a run folder of `groundstation run`?)")
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _fill(track: np.ndarray) -> np.ndarray:
    """Forward-fill NaN rows of a (T, 3) track, then back-fill the leading ones."""
    out = track.copy()
    for k in range(1, len(out)):
        if np.isnan(out[k, 0]):
            out[k] = out[k - 1]
    for k in range(len(out) - 2, -1, -1):
        if np.isnan(out[k, 0]):
            out[k] = out[k + 1]
    return out


def plot_run(run_dir: Path) -> tuple[Path, Path]:
    """Draw RUN_DIR/coverage.png and RUN_DIR/metrics.png; returns their paths."""
    scenario = load_scenario(run_dir / "scenario.toml")
    metrics = [r for r in _rows(run_dir / "metrics.csv") if r["mode"] == "cover"]
    if not metrics:
        raise ConfigError(str(run_dir / "metrics.csv"), "the run never reached coverage")
    times = [r["t"] for r in metrics]
    index = {t: k for k, t in enumerate(times)}
    robots = len(scenario.positions)
    pos = np.full((len(times), robots, 3), np.nan)
    latency = np.array([float(r["latency_ms"]) for r in metrics])
    for r in _rows(run_dir / "setpoints.csv"):
        k = index.get(f"{float(r['t']):.9g}")
        robot = int(r["robot"])
        if k is None or not 0 <= robot < robots:
            continue
        states = _position_of(r)
        if states is not None:
            pos[k, robot] = states
    flown = [i for i in range(robots) if np.isfinite(pos[:, i, 0]).any()]
    pos = np.stack([_fill(pos[:, i]) for i in flown], axis=1)
    t = np.array([float(x) for x in times])
    H = np.array([float(r["H"]) for r in metrics])
    problem = scenario.problem
    H_max = evaluate(problem, pos[-1], np.array(flown)).H_max
    # The operator may have replaced the density in flight (`density FILE`): each row has its
    # H_max and the density's version, and the run folder a copy of each file.
    versions = np.array([int(r.get("density") or 0) for r in metrics])
    marks = [float(t[k]) for k in np.flatnonzero(np.diff(versions)) + 1]
    h_max_t = np.array([float(r.get("H_max") or H_max) for r in metrics])
    latest = flown_density(run_dir, scenario, int(versions[-1])) if versions[-1] > 0 else None
    if latest is not None:
        problem = dataclasses.replace(problem, density=latest)
    extent, image = density_image(problem.domain, problem.density)
    coverage_png = run_dir / "coverage.png"
    metrics_png = run_dir / "metrics.png"
    save_coverage_png(
        coverage_png, extent=extent, density=image, positions=pos,
        tan_theta=problem.tan_thetas(len(flown), np.array(flown)), t=t, H=H, H_max=h_max_t[-1],
        rings=problem.domain.rings,
    )  # fmt: skip
    barrier = np.array([float(r["min_barrier"]) for r in metrics])
    panels = [
        Panel("altitude z", pos[:, :, 2]),
        Panel("min barrier h", np.where(np.isfinite(barrier), barrier, np.nan), reference=0.0),
        Panel("active vehicles", np.array([float(r["active"]) for r in metrics])),
        Panel("loop latency ms", latency),
    ]
    save_metrics_png(metrics_png, t=t, H=H, H_max=h_max_t, panels=panels, marks=marks)
    return coverage_png, metrics_png


def _position_of(row: dict[str, str]) -> np.ndarray | None:
    values = np.array([float(row[k]) for k in ("x", "y", "z")])
    return values if np.all(np.isfinite(values)) else None
