"""The offline simulator: files and columns, Proposition 1, mirror symmetry, the filter hook."""

from __future__ import annotations

import csv
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from groundstation.cli import main
from groundstation.config.scenario import load_scenario
from groundstation.coverage.engine import evaluate
from groundstation.offline.figures import Panel, save_metrics_png
from groundstation.offline.recorder import RunRecorder
from groundstation.offline.simulate import FilteredVelocity, SimStep, simulate
from groundstation.safety import SafetyFilter

PAPER = Path(__file__).resolve().parents[1] / "scenarios" / "paper.toml"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def read_csv(path: Path) -> tuple[list[str], np.ndarray]:
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], np.array(rows[1:], dtype=float)


@pytest.fixture(scope="module")
def paper():
    return load_scenario(PAPER)


def test_simulate_command_writes_the_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    out = tmp_path / "run"
    status = main(["simulate", str(PAPER), "--duration", "0.5", "--dt", "0.02", "--out", str(out)])
    stdout, stderr = capsys.readouterr()
    assert status == 0
    assert stderr == ""  # not a terminal: no progress bar
    assert stdout.startswith(f"{out}: 25 steps to t = 0.5 s, H = ")

    scenario = load_scenario(PAPER)
    n = len(scenario.positions)
    header, traj = read_csv(out / "trajectory.csv")
    assert header == ["t", "id", "x", "y", "z", "ux", "uy", "uz"]
    assert traj.shape == (26 * n, 8)
    t = traj[:, 0].reshape(26, n)
    assert np.all(t == t[:, :1])
    np.testing.assert_allclose(t[:, 0], 0.02 * np.arange(26), atol=1e-12)
    assert traj[:, 1].reshape(26, n).tolist() == [list(range(n))] * 26
    pos = traj[:, 2:5].reshape(26, n, 3)
    vel = traj[:, 5:8].reshape(26, n, 3)
    np.testing.assert_array_equal(pos[0], scenario.positions)
    # The velocity on each row is the one applied from that instant (explicit Euler).
    np.testing.assert_allclose(pos[1:], pos[:-1] + 0.02 * vel[:-1], rtol=1e-10, atol=1e-11)
    # paper.toml turns the pair barriers off; the always-on limits still bound eq. 9's input.
    u_nominal = evaluate(scenario.problem, scenario.positions).u_nominal
    radii = scenario.problem.radius(scenario.positions[:, 2])
    limited = SafetyFilter(scenario.safety, scenario.problem.domain, period_s=0.02).filter(
        scenario.positions, u_nominal, radii
    )
    np.testing.assert_allclose(vel[0], limited.u_safe, rtol=1e-10, atol=1e-12)
    assert np.all(np.linalg.norm(vel[:, :, :2], axis=2) <= scenario.safety.max_speed + 1e-9)

    header, metrics = read_csv(out / "metrics.csv")
    assert header == ["t", "H"] + [f"min_barrier_{i}" for i in range(n)]
    assert metrics.shape == (26, 2 + n)
    np.testing.assert_allclose(metrics[:, 0], t[:, 0], atol=1e-12)
    for k in (0, 25):
        H = evaluate(scenario.problem, pos[k]).H
        assert metrics[k, 1] == pytest.approx(H, rel=1e-9)

    for name in ("coverage.png", "metrics.png"):
        data = (out / name).read_bytes()
        assert data.startswith(PNG_MAGIC)
        assert len(data) > 20_000  # a drawn figure, not an empty canvas


def test_H_never_decreases_along_the_paper_run(paper) -> None:
    """Proposition 1: dH/dt = Σ γ_i ‖∂H/∂x_i‖² ≥ 0; Euler steps of 0.02 s keep it, up to the
    quadrature's noise (pieces are re-split as disks grow)."""
    result = simulate(paper.problem, paper.positions, duration=12.0, dt=0.02)
    assert result.stop_reason is None
    steps = np.diff(result.H)
    assert steps.min() >= -1e-9 * result.H_max, steps.min()
    assert result.H[-1] > 10 * result.H[0]
    assert np.all(result.H <= result.H_max)


def test_paper_scenario_reaches_the_papers_outcome(paper) -> None:
    """Two robots on the left mode, three on the right, and a disk nested in robot 2's."""
    result = simulate(paper.problem, paper.positions, duration=20.0, dt=0.02)
    end = result.positions[-1]
    assert sorted(np.flatnonzero(end[:, 0] < 0).tolist()) == [0, 1]
    r = end[:, 2] * paper.problem.tan_theta
    d = np.hypot(*(end[:, None, :2] - end[None, :, :2]).transpose(2, 0, 1))
    inside_2 = [j for j in range(len(end)) if j != 2 and d[2, j] + r[j] <= r[2]]
    assert inside_2
    assert np.linalg.norm(result.velocity[-1], axis=1).max() < 1e-3


@pytest.mark.parametrize(
    ("start", "mirror"),
    [
        # x -> -x: pairs (0, 1) and (2, 3)
        ([[-1.2, -0.6, 0.3], [1.2, -0.6, 0.3], [-0.4, 0.5, 0.6], [0.4, 0.5, 0.6]], [-1, 1, 1]),
        # y -> -y
        ([[-1.0, -0.5, 0.3], [-1.0, 0.5, 0.3], [0.6, -0.3, 0.5], [0.6, 0.3, 0.5]], [1, -1, 1]),
    ],
    ids=["x-mirror", "y-mirror"],
)
def test_mirror_symmetric_start_stays_symmetric(paper, start, mirror) -> None:
    """The paper's density is symmetric in x and in y, so mirrored pairs must stay mirrored."""
    result = simulate(paper.problem, np.array(start), duration=6.0, dt=0.02)
    pos = result.positions
    mirrored = pos[:, [1, 0, 3, 2]] * np.array(mirror)
    assert np.abs(mirrored - pos).max() < 1e-9
    assert np.abs(pos[-1] - pos[0]).max() > 0.3  # the robots did move


def test_velocity_filter_hook(tmp_path: Path, paper) -> None:
    """A filter replaces the velocity and reports metrics; they reach the result and the CSVs."""
    calls = []

    def halve_and_hold_robot_0(positions: np.ndarray, u_nominal: np.ndarray) -> FilteredVelocity:
        calls.append(u_nominal.copy())
        u = 0.5 * u_nominal
        u[0] = 0.0
        return FilteredVelocity(
            u,
            robot_metrics={"slowdown": np.linalg.norm(u_nominal - u, axis=1)},
            metrics={"lowest_z": float(positions[:, 2].min())},
        )

    steps: list[SimStep] = []
    with RunRecorder(tmp_path) as recorder:

        def on_step(step: SimStep) -> None:
            steps.append(step)
            recorder.record(
                step.t,
                step.positions,
                step.velocity,
                step.state.H,
                step.robot_metrics,
                step.metrics,
            )

        result = simulate(
            paper.problem,
            paper.positions,
            duration=0.2,
            dt=0.02,
            velocity_filter=halve_and_hold_robot_0,
            on_step=on_step,
        )

    assert len(calls) == len(steps) == 11
    assert [s.index for s in steps] == list(range(11))
    np.testing.assert_array_equal(result.positions[:, 0], np.repeat(paper.positions[:1], 11, 0))
    np.testing.assert_allclose(result.velocity[0, 1:], 0.5 * calls[0][1:])
    assert result.robot_metrics["slowdown"].shape == (11, len(paper.positions))
    np.testing.assert_allclose(result.metrics["lowest_z"], result.positions[:, :, 2].min(axis=1))

    header, traj = read_csv(tmp_path / "trajectory.csv")
    assert header == ["t", "id", "x", "y", "z", "ux", "uy", "uz", "slowdown"]
    np.testing.assert_allclose(traj[:, 8], result.robot_metrics["slowdown"].ravel(), rtol=1e-11)
    header, metrics = read_csv(tmp_path / "metrics.csv")
    assert header == ["t", "H", "lowest_z"]
    np.testing.assert_allclose(metrics[:, 2], result.metrics["lowest_z"], rtol=1e-11)

    save_metrics_png(
        tmp_path / "metrics.png",
        t=result.t,
        H=result.H,
        H_max=result.H_max,
        panels=[Panel("slowdown", result.robot_metrics["slowdown"], reference=0.0)],
    )
    assert (tmp_path / "metrics.png").read_bytes().startswith(PNG_MAGIC)


def test_too_long_a_step_stops_the_run(paper) -> None:
    """A disk covering the whole domain has no boundary in it, so u_z = K dP/dz < 0; unfiltered,
    a step of 100 s would take the robot below the ground: the run stops there and says why."""
    from groundstation.coverage.density import Uniform
    from groundstation.coverage.domain import Rect

    domain = Rect(0.0, 1.0, 0.0, 1.0)
    problem = replace(paper.problem, domain=domain, density=Uniform(domain, 1.0))
    result = simulate(problem, np.array([[0.5, 0.5, 3.0]]), duration=200.0, dt=100.0)
    assert result.stop_reason == "at t = 100 s robot 0 would reach z = -3 ≤ 0; the step is too long"
    assert len(result.t) == 1


def test_the_altitude_floor_holds_however_long_the_step(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The same descent through the CLI: the always-on floor (z_min, a barrier capped at h/dt)
    stops it above the ground even with the pair barriers off and a 100 s step."""
    scenario = tmp_path / "high.toml"
    scenario.write_text(
        "[domain]\nx = [0.0, 1.0]\ny = [0.0, 1.0]\n"
        '[density]\nkind = "uniform"\n'
        "[sensing]\nhalf_angle_deg = 30.0\n"
        '[safety]\nmode = "off"\nz_min = 0.5\n'
        "[[robots]]\nposition = [0.5, 0.5, 3.0]\n"
    )
    out = tmp_path / "run"
    status = main(
        ["simulate", str(scenario), "--duration", "400", "--dt", "100", "--out", str(out)]
    )
    capsys.readouterr()
    assert status == 0
    _, traj = read_csv(out / "trajectory.csv")
    assert traj.shape == (5, 8)
    # 100 s steps overshoot between the bounds (a smaller disk then climbs), never beyond them
    assert traj[:, 4].min() == pytest.approx(0.5, abs=1e-9)
    assert traj[:, 4].max() <= 3.0 + 1e-9
