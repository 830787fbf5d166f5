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
import math
from json.encoder import encode_basestring_ascii as _quote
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


def to_json(value: object, indent: str = "") -> str:
    """Indented JSON (2 spaces) that keeps arrays of scalars on one line ([x, y, z] stays
    readable), with the standard encoder's quoting and number forms (`float.__repr__`, as
    `json.dumps` writes floats).

    NaN and infinities are refused (not JSON): the engine promises finite results.
    """
    if isinstance(value, dict):
        if not value:
            return "{}"
        inner = indent + "  "
        items = [f"{inner}{_key(k)}: {to_json(v, inner)}" for k, v in value.items()]
        return "{\n" + ",\n".join(items) + "\n" + indent + "}"
    if isinstance(value, list):
        if not value:
            return "[]"
        if type(value[0]) is dict and all(
            type(v) is dict and list(v) == list(value[0]) for v in value
        ):
            return _records(value, indent)
        if any(isinstance(v, dict | list) for v in value):
            inner = indent + "  "
            items = [inner + to_json(v, inner) for v in value]
            return "[\n" + ",\n".join(items) + "\n" + indent + "]"
        try:  # the common case, coordinates: every item a float (else a TypeError)
            text = ", ".join(map(float.__repr__, value))
        except TypeError:
            return "[" + ", ".join(map(_scalar, value)) + "]"
        if "n" in text:  # "nan" and "inf": a finite float's repr has no n
            raise ValueError(f"Out of range float values are not JSON compliant: {value!r}")
        return "[" + text + "]"
    return _scalar(value)


def _records(rows: list[dict], indent: str) -> str:
    """A list of dicts with the same keys (the robots), as `to_json` writes it, column by
    column: each value rendered once, then every dict filled into one template."""
    inner = indent + "  "
    field = inner + "  "
    keys = list(rows[0])
    if not keys:
        return "[\n" + ",\n".join([inner + "{}"] * len(rows)) + "\n" + indent + "]"
    columns = [_column([row[k] for row in rows], field) for k in keys]
    template = (
        inner + "{\n"
        + ",\n".join(field + _key(k).replace("%", "%%") + ": %s" for k in keys)
        + "\n" + inner + "}"
    )  # fmt: skip
    filled = [template % values for values in zip(*columns, strict=True)]
    return "[\n" + ",\n".join(filled) + "\n" + indent + "]"


def _column(values: list, indent: str) -> list[str]:
    """`to_json` of each value, with the common cases (coordinates, floats) inline."""
    out = []
    for v in values:
        if type(v) is list and v:
            try:
                text = ", ".join(map(float.__repr__, v))
            except TypeError:
                text = ""
            if text and "n" not in text:
                out.append("[" + text + "]")
                continue
        elif type(v) is float and math.isfinite(v):
            out.append(float.__repr__(v))
            continue
        out.append(to_json(v, indent))
    return out


def _key(key: object) -> str:
    return _quote(key) if isinstance(key, str) else json.dumps(key)


def _scalar(value: object) -> str:
    if type(value) is float:
        if not math.isfinite(value):
            raise ValueError(f"Out of range float values are not JSON compliant: {value!r}")
        return float.__repr__(value)
    if type(value) is int:
        return int.__repr__(value)
    if isinstance(value, str):
        return _quote(value)
    return json.dumps(value, allow_nan=False)  # None, booleans, and number subclasses


def run(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    problem, positions = scenario.problem, scenario.positions
    state = evaluate(problem, positions)
    safety = SafetyFilter(scenario.safety, problem.domain).filter(
        positions, state.u_nominal, problem.radius(positions[:, 2])
    )
    print(to_json(report(positions, state, safety)))
    return 0
