"""`groundstation eval`: its JSON, checked against the engine and by hand."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.special import ndtr

from groundstation.cli import main
from groundstation.commands.eval import to_json
from groundstation.config.scenario import load_scenario
from groundstation.coverage.engine import evaluate

PAPER = Path(__file__).resolve().parents[1] / "scenarios" / "paper.toml"
ROBOT_KEYS = [
    "id",
    "position",
    "mass",
    "boundary_mass",
    "boundary_centroid",
    "gradient",
    "u_nominal",
    "u_safe",
    "min_barrier",
    "filter",
]


def _reject_constant(name: str) -> None:
    raise AssertionError(f"{name} is not JSON")


def eval_json(path: Path, capsys: pytest.CaptureFixture[str]) -> dict:
    status = main(["eval", str(path)])
    out, err = capsys.readouterr()
    assert (status, err) == (0, "")
    return json.loads(out, parse_constant=_reject_constant)


def test_paper_scenario_matches_the_engine(capsys: pytest.CaptureFixture[str]) -> None:
    doc = eval_json(PAPER, capsys)
    scenario = load_scenario(PAPER)
    state = evaluate(scenario.problem, scenario.positions)

    assert list(doc) == ["H", "H_max", "robots"]
    assert doc["H"] == state.H
    assert doc["H_max"] == state.H_max
    assert [r["id"] for r in doc["robots"]] == list(range(len(scenario.positions)))
    for i, robot in enumerate(doc["robots"]):
        assert list(robot) == ROBOT_KEYS
        assert robot["position"] == scenario.positions[i].tolist()  # file order
        assert robot["mass"] == state.mass[i]
        assert robot["boundary_mass"] == state.boundary_mass[i]
        assert robot["boundary_centroid"] == state.boundary_centroid[i].tolist()
        assert robot["gradient"] == state.gradient[i].tolist()
        assert robot["u_nominal"] == state.u_nominal[i].tolist()
        assert len(robot["boundary_centroid"]) == 2
        assert len(robot["gradient"]) == len(robot["u_nominal"]) == 3
        # eq. 9: u = (K / m) ∂H/∂x, with K = 1 in the paper scenario
        np.testing.assert_allclose(
            robot["u_nominal"], np.array(robot["gradient"]) / robot["mass"], rtol=1e-12
        )
    assert 0 < doc["H"] <= doc["H_max"]


def test_paper_H_max_is_the_mixture_mass_in_the_domain(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """H_max = ∫_D φ; with Σ = 0.3 I each Gaussian factorises into normal CDFs along x and y."""
    doc = eval_json(PAPER, capsys)
    s = math.sqrt(0.3)
    expected = sum(
        0.5
        * (ndtr((1.6 - mx) / s) - ndtr((-1.6 - mx) / s))
        * (ndtr((1.0 - 0.0) / s) - ndtr((-1.0 - 0.0) / s))
        for mx in (1.0, -1.0)
    )
    assert doc["H_max"] == pytest.approx(expected, rel=1e-10)


def write_uniform(tmp_path: Path, robots: list[list[float]], value: float = 2.0) -> Path:
    lines = [
        "[domain]",
        "x = [0.0, 4.0]",
        "y = [0.0, 3.0]",
        "[density]",
        'kind = "uniform"',
        f"value = {value}",
        "[sensing]",
        "half_angle_deg = 45.0",
        "[controller]",
        "gain = 0.5",
    ]
    for p in robots:
        lines += ["[[robots]]", f"position = {p}"]
    path = tmp_path / "uniform.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_single_robot_closed_form(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """One disk inside the domain, φ = c: derived by hand from Theorem 1 with θ = 45° (r = z).

    P = 1/(z²+1), dP/dz = -2z/(z²+1)²; m = c π r² (nobody else covers the disk),
    m_b = P c 2π r, c_b = p (by symmetry), H = P c π r², ∂H/∂z = dP/dz · m + tan θ · m_b.
    """
    c, (x, y, z) = 2.0, (2.0, 1.5, 0.8)
    doc = eval_json(write_uniform(tmp_path, [[x, y, z]], c), capsys)
    P, dP = 1 / (z * z + 1), -2 * z / (z * z + 1) ** 2
    r = z
    mass, boundary = c * math.pi * r * r, P * c * 2 * math.pi * r
    robot = doc["robots"][0]
    assert doc["H_max"] == pytest.approx(c * 12.0, rel=1e-12)
    assert doc["H"] == pytest.approx(P * mass, rel=1e-9)
    assert robot["mass"] == pytest.approx(mass, rel=1e-9)
    assert robot["boundary_mass"] == pytest.approx(boundary, rel=1e-9)
    np.testing.assert_allclose(robot["boundary_centroid"], [x, y], atol=1e-9)
    dz = dP * mass + boundary
    np.testing.assert_allclose(robot["gradient"], [0.0, 0.0, dz], atol=1e-9)
    np.testing.assert_allclose(robot["u_nominal"], [0.0, 0.0, 0.5 * dz / mass], atol=1e-9)


def test_boundary_centroid_is_null_without_a_boundary(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Robot 1's disk (r = 4 from the centre of a 4 × 3 domain) covers all of it: no arc in D."""
    path = write_uniform(tmp_path, [[1.0, 1.0, 0.5], [2.0, 1.5, 4.0], [3.0, 2.0, 0.5]])
    doc = eval_json(path, capsys)
    scenario = load_scenario(path)
    state = evaluate(scenario.problem, scenario.positions)
    assert state.has_boundary.tolist() == [True, False, True]
    centroids = [r["boundary_centroid"] for r in doc["robots"]]
    assert centroids[1] is None
    assert centroids[0] == state.boundary_centroid[0].tolist()
    assert centroids[2] == state.boundary_centroid[2].tolist()
    assert doc["robots"][1]["boundary_mass"] == 0.0
    assert doc["robots"][1]["gradient"][:2] == [0.0, 0.0]


def test_json_layout_keeps_flat_arrays_on_one_line() -> None:
    robot = {
        "id": 0,
        "position": [1.0, -2e-07, 3],
        "c": None,
        "grid": [[1, 2], []],
        "s": "on",
    }
    doc = {"H": 0.5, "robots": [robot], "e": [], "f": {}}
    assert to_json(doc) == (
        "{\n"
        '  "H": 0.5,\n'
        '  "robots": [\n'
        "    {\n"
        '      "id": 0,\n'
        '      "position": [1.0, -2e-07, 3],\n'
        '      "c": null,\n'
        '      "grid": [\n'
        "        [1, 2],\n"
        "        []\n"
        "      ],\n"
        '      "s": "on"\n'
        "    }\n"
        "  ],\n"
        '  "e": [],\n'
        '  "f": {}\n'
        "}"
    )
    assert json.loads(to_json(doc)) == doc


def test_a_list_of_records_is_written_as_each_record_alone() -> None:
    """Dicts with the same keys (the robots) are written column by column: the same text as one
    dict at a time, for every kind of value a column may hold."""
    rows = [
        {
            "a%s": 1.5 * i,
            "p": [1.0, 2, -3e-300],
            "c": None if i % 2 else [0.5, 0.25],
            "d": {"x": [i], "y": {}},
            "s": 'é"\n',
            "b": i == 2,
            "e": [],
            "n": 10**20,
            "f": [True, None],
        }
        for i in range(4)
    ]
    one_at_a_time = "[\n" + ",\n".join("  " + to_json(row, "  ") for row in rows) + "\n]"
    assert to_json(rows) == one_at_a_time
    assert json.loads(to_json(rows)) == rows
    assert to_json([{}, {}]) == "[\n  {},\n  {}\n]"
    swapped = [{"a": 1.0, "b": 2.0}, {"b": 3.0, "a": 4.0}]  # other key order: each as written
    assert to_json(swapped) == "[\n" + ",\n".join("  " + to_json(r, "  ") for r in swapped) + "\n]"
    with pytest.raises(ValueError, match="JSON compliant"):
        to_json([{"p": [1.0, 2.0]}, {"p": [math.nan, 2.0]}])
    with pytest.raises(ValueError, match="JSON compliant"):
        to_json([{"h": 1.0}, {"h": math.inf}])


@pytest.mark.parametrize("bad", [math.nan, [1.0, math.inf], {"x": [1, -math.inf]}, [[math.nan]]])
def test_json_refuses_non_finite_numbers(bad: object) -> None:
    with pytest.raises(ValueError, match="JSON compliant"):
        to_json(bad)
