"""Evaluate a scenario's starting configuration and print H and Theorem 1's quantities as JSON.

Output: {"H", "H_max", "robots": [{"id", "position", "mass", "boundary_mass",
"boundary_centroid" (null where the disk has no boundary inside the domain), "gradient",
"u_nominal", "u_safe", "min_barrier", "filter"}]}, robots in the file's order. The last three are
the [safety] filter's: its velocity, h_i^min = min_j h_ij (null when the robot has no neighbour)
and "inactive" | "active" | "infeasible" (one tick, no sampling period).
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import numpy as np

from groundstation.config.scenario import load_scenario
from groundstation.coverage.engine import CoverageState, evaluate
from groundstation.safety import FilterResult, SafetyFilter


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", type=Path, metavar="SCENARIO.toml")


def report(positions: np.ndarray, state: CoverageState, safety: FilterResult | None = None) -> dict:
    """The JSON document of one evaluation; later fields are added, these keep their names."""
    robots = [
        {
            "id": i,
            "position": positions[i].tolist(),
            "mass": float(state.mass[i]),
            "boundary_mass": float(state.boundary_mass[i]),
            "boundary_centroid": (
                state.boundary_centroid[i].tolist() if state.has_boundary[i] else None
            ),
            "gradient": state.gradient[i].tolist(),
            "u_nominal": state.u_nominal[i].tolist(),
        }
        for i in range(len(positions))
    ]
    if safety is not None:
        for i, robot in enumerate(robots):
            h = float(safety.min_barrier[i])
            robot["u_safe"] = safety.u_safe[i].tolist()
            robot["min_barrier"] = h if np.isfinite(h) else None
            robot["filter"] = str(safety.status[i])
    return {"H": state.H, "H_max": state.H_max, "robots": robots}


def to_json(value: object) -> str:
    """Indented JSON (2 spaces) that keeps arrays of numbers on one line ([x, y, z] stays
    readable). The standard encoder does the indenting; each flat array goes through it as a
    placeholder string, replaced by its one-line form afterwards.

    NaN is refused (not JSON): the engine promises finite results.
    """
    flat: list[str] = []

    def mark(v: object) -> object:
        if isinstance(v, dict):
            return {k: mark(x) for k, x in v.items()}
        if isinstance(v, list):
            if v and not any(isinstance(x, dict | list) for x in v):
                flat.append(json.dumps(v, allow_nan=False))
                return f"{_MARK}{len(flat) - 1}"
            return [mark(x) for x in v]
        if isinstance(v, str) and v.startswith(_MARK):
            raise ValueError(f"a string may not start with {_MARK!r}")
        return v

    text = json.dumps(mark(value), indent=2, allow_nan=False)
    return _MARKED.sub(lambda m: flat[int(m.group(1))], text)


#: Placeholders: a NUL is escaped by the encoder, so no real string looks like "\u0000@N".
_MARK = "\x00@"
_MARKED = re.compile(r'"\\u0000@(\d+)"')


def run(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    problem, positions = scenario.problem, scenario.positions
    state = evaluate(problem, positions)
    safety = SafetyFilter(scenario.safety, problem.domain).filter(
        positions, state.u_nominal, problem.radius(positions[:, 2])
    )
    print(to_json(report(positions, state, safety)))
    return 0
