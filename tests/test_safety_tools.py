"""`eval` and `simulate` with the [safety] filter on: the JSON fields, the CSV columns, Fig. 3b."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from groundstation.cli import main
from groundstation.config.scenario import load_scenario
from groundstation.coverage.engine import evaluate
from groundstation.safety import SafetyFilter

PAPER = Path(__file__).resolve().parents[1] / "scenarios" / "paper.toml"


def filtered_paper(tmp_path: Path, mode: str = "decentralized") -> Path:
    """paper.toml with its [safety] mode switched on (d_safe 0.27, as in its comment)."""
    text = PAPER.read_text().replace('mode = "off"', f'mode = "{mode}"\nd_safe = 0.27')
    assert f'mode = "{mode}"' in text
    path = tmp_path / "paper-cbf.toml"
    path.write_text(text)
    return path


def read_csv(path: Path) -> tuple[list[str], np.ndarray]:
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], np.array(rows[1:], dtype=float)


def min_barrier_by_hand(pos: np.ndarray, radii: np.ndarray, cfg) -> np.ndarray:
    """min over N_i (overlapping disks, or closer than the safety reach) of h_ij; inf if none."""
    reach = cfg.d_safe + 2 * math.hypot(cfg.max_speed, cfg.max_climb) * cfg.horizon_s
    out = np.full(len(pos), np.inf)
    for i in range(len(pos)):
        for j in range(len(pos)):
            d = pos[i] - pos[j]
            near = np.linalg.norm(d[:2]) < radii[i] + radii[j] or np.linalg.norm(d) < reach
            if j != i and near:
                out[i] = min(out[i], d @ d - cfg.d_safe**2)
    return out


@pytest.mark.parametrize("mode", ["off", "decentralized", "centralized"])
def test_eval_reports_the_filter(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], mode: str
) -> None:
    path = PAPER if mode == "off" else filtered_paper(tmp_path, mode)
    assert main(["eval", str(path)]) == 0
    doc = json.loads(capsys.readouterr().out)
    scenario = load_scenario(path)
    state = evaluate(scenario.problem, scenario.positions)
    radii = scenario.problem.radius(scenario.positions[:, 2])
    expected = SafetyFilter(scenario.safety, scenario.problem.domain).filter(
        scenario.positions, state.u_nominal, radii
    )
    by_hand = min_barrier_by_hand(scenario.positions, radii, scenario.safety)
    for i, robot in enumerate(doc["robots"]):
        assert robot["u_safe"] == expected.u_safe[i].tolist()
        assert robot["filter"] == expected.status[i]
        assert robot["min_barrier"] == pytest.approx(by_hand[i], rel=1e-12)
    # eq. 9 asks for up to 9.7 units/s here; the limits, on in every mode, allow max_speed = 1
    assert {r["filter"] for r in doc["robots"]} == {"active"}
    assert max(np.linalg.norm(r["u_safe"][:2]) for r in doc["robots"]) <= 1.0 + 1e-9


def test_eval_min_barrier_is_null_when_alone(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "two.toml"
    path.write_text(
        '[domain]\nx = [0.0, 10.0]\ny = [0.0, 4.0]\n[density]\nkind = "uniform"\n'
        "[sensing]\nhalf_angle_deg = 30.0\n[safety]\nhorizon_s = 0.5\nmax_climb = 0.2\n"
        "[[robots]]\nposition = [1.0, 2.0, 1.0]\n[[robots]]\nposition = [9.0, 2.0, 1.0]\n"
    )
    assert main(["eval", str(path)]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert [r["min_barrier"] for r in doc["robots"]] == [None, None]
    assert [r["filter"] for r in doc["robots"]] == ["active", "active"]  # eq. 9 climbs at 0.5
    assert [r["u_safe"][2] for r in doc["robots"]] == [0.2, 0.2]


def test_simulate_with_the_filter_writes_fig_3b(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path, out = filtered_paper(tmp_path), tmp_path / "run"
    status = main(["simulate", str(path), "--duration", "3", "--dt", "0.02", "--out", str(out)])
    stdout, stderr = capsys.readouterr()
    assert (status, stderr) == (0, "")
    assert "safety filter (decentralized): " in stdout
    assert "0 infeasible robot-steps" in stdout
    scenario = load_scenario(path)
    cfg, n = scenario.safety, len(scenario.positions)

    header, metrics = read_csv(out / "metrics.csv")
    assert header == ["t", "H", *(f"min_barrier_{i}" for i in range(n))]
    _, traj = read_csv(out / "trajectory.csv")
    pos = traj[:, 2:5].reshape(-1, n, 3)
    vel = traj[:, 5:8].reshape(-1, n, 3)
    assert len(pos) == len(metrics) == 151
    for k in (0, 1, 75, 150):
        radii = scenario.problem.radius(pos[k, :, 2])
        np.testing.assert_allclose(
            metrics[k, 2:], min_barrier_by_hand(pos[k], radii, cfg), rtol=1e-9, atol=1e-12
        )
    assert metrics[:, 2:].min() >= -1e-6  # every h_i^min stays ≥ 0, as the paper's Fig. 3b
    assert np.linalg.norm(vel[:, :, :2], axis=2).max() <= cfg.max_speed + 1e-9
    assert np.abs(vel[:, :, 2]).max() <= cfg.max_climb + 1e-9
    assert (out / "metrics.png").stat().st_size > 20_000
