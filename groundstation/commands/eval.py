"""Evaluate a scenario's starting configuration and print H and Theorem 1's quantities as JSON.

Output: {"H", "H_max", "robots": [{"id", "position", "mass", "boundary_mass",
"boundary_centroid" (null where the disk has no boundary inside the domain), "gradient",
"u_nominal"}]}, robots in the file's order.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ..config import load_scenario
from ..coverage.engine import CoverageState, evaluate


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", type=Path, metavar="SCENARIO.toml")


def report(positions: np.ndarray, state: CoverageState) -> dict:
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
    return {"H": state.H, "H_max": state.H_max, "robots": robots}


def run(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    state = evaluate(scenario.problem, scenario.positions)
    # allow_nan=False: the engine promises finite results, and NaN is not JSON.
    print(json.dumps(report(scenario.positions, state), indent=2, allow_nan=False))
    return 0
