"""Simulate the controller offline (single integrator, eq. 9) and write CSV logs and figures.

Writes DIR/trajectory.csv, DIR/metrics.csv, DIR/coverage.png (as the paper's Fig. 2) and
DIR/metrics.png (as Fig. 3). Unless the scenario's [safety] mode is "off", every velocity passes
the safety filter (period dt) and metrics.csv has one column per robot, min_barrier_<id> = h_i^min
(inf while the robot is alone), drawn as Fig. 3b. Exit status 1 if the run stopped early (time
step too long).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

DEFAULT_DURATION_S = 60.0
DEFAULT_DT_S = 0.02


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", type=Path, metavar="SCENARIO.toml")
    parser.add_argument(
        "--duration",
        type=_positive,
        default=DEFAULT_DURATION_S,
        metavar="T",
        help=f"simulated time in seconds (default {DEFAULT_DURATION_S:g})",
    )
    parser.add_argument(
        "--dt",
        type=_positive,
        default=DEFAULT_DT_S,
        metavar="DT",
        help=f"Euler time step in seconds (default {DEFAULT_DT_S:g})",
    )
    parser.add_argument(
        "--out",
        type=Path,
        metavar="DIR",
        help="output directory (default runs/<scenario name>)",
    )


def run(args: argparse.Namespace) -> int:
    import numpy as np
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    from groundstation.config.scenario import load_scenario
    from groundstation.offline.figures import (
        Panel,
        density_image,
        save_coverage_png,
        save_metrics_png,
    )
    from groundstation.offline.recorder import RunRecorder
    from groundstation.offline.simulate import (
        MIN_BARRIER,
        SimStep,
        barrier_filter,
        simulate,
        step_count,
    )
    from groundstation.safety import SafetyFilter
    from protocols.tables import ConfigError

    scenario = load_scenario(args.scenario)
    if args.dt > args.duration:
        raise ConfigError("--dt", f"must not exceed --duration ({args.duration:g} s)")
    out = args.out if args.out is not None else Path("runs") / scenario.path.stem
    steps = step_count(args.duration, args.dt)
    safety = scenario.safety
    # Always filtered: mode "off" drops only the pair barriers, the limits stay on.
    safety_filter = SafetyFilter(safety, scenario.problem.domain, period_s=args.dt)
    velocity_filter = barrier_filter(safety_filter, scenario.problem)
    console = Console(stderr=True)
    progress = Progress(
        TextColumn("simulate"),
        BarColumn(),
        TextColumn(
            f"t = {{task.fields[t]:7.2f}} / {args.duration:g} s   H = {{task.fields[H]:.5f}}"
        ),
        TimeRemainingColumn(),
        console=console,
        disable=not console.is_terminal,
    )
    with RunRecorder(out) as recorder, progress:
        task = progress.add_task("simulate", total=steps, t=0.0, H=0.0)

        def on_step(step: SimStep) -> None:
            recorder.record(
                step.t,
                step.positions,
                step.velocity,
                step.state.H,
                step.robot_metrics,
                step.metrics,
            )
            progress.update(task, completed=step.index, t=step.t, H=step.state.H)

        result = simulate(
            scenario.problem,
            scenario.positions,
            duration=args.duration,
            dt=args.dt,
            velocity_filter=velocity_filter,
            on_step=on_step,
        )

    problem = scenario.problem
    extent, image = density_image(problem.domain, problem.density)
    save_coverage_png(
        out / "coverage.png",
        extent=extent,
        density=image,
        positions=result.positions,
        tan_theta=problem.tan_thetas(result.positions.shape[1]),
        t=result.t,
        H=result.H,
        H_max=result.H_max,
        rings=problem.domain.rings,
    )
    panels = [
        Panel("altitude z", result.positions[:, :, 2]),
        # Proposition 1: the robots come to rest; a log scale shows how close they are.
        Panel("speed ‖u_i‖", np.linalg.norm(result.velocity, axis=2), log=True),
    ]
    panels += [Panel(name, values) for name, values in result.robot_metrics.items()]
    swarm = dict(result.metrics)
    columns = [f"{MIN_BARRIER}_{i}" for i in range(len(scenario.positions))]
    barrier = np.column_stack([swarm.pop(c) for c in columns]) if columns[0] in swarm else None
    if barrier is not None:  # Fig. 3b; a robot without neighbours has no line
        barrier = np.where(np.isfinite(barrier), barrier, np.nan)
        panels.append(Panel("min barrier h_i^min", barrier, reference=0.0))
    panels += [Panel(name, values) for name, values in swarm.items()]
    save_metrics_png(out / "metrics.png", t=result.t, H=result.H, H_max=result.H_max, panels=panels)

    print(
        f"{out}: {len(result.t) - 1} steps to t = {result.t[-1]:g} s, "
        f"H = {result.H[0]:.6f} -> {result.H[-1]:.6f} "
        f"({100 * result.H[-1] / result.H_max:.2f} % of H_max = {result.H_max:.6f})"
    )
    c = safety_filter.counters
    lowest = np.nanmin(barrier) if np.any(np.isfinite(barrier)) else math.inf
    print(
        f"safety filter ({safety.mode}): {c.active} active and {c.infeasible} infeasible "
        f"robot-steps, min h_ij = {lowest:.6g}"
    )
    if result.stop_reason is not None:
        print(f"error: stopped early: {result.stop_reason}", file=sys.stderr)
        return 1
    return 0
