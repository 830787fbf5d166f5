"""Each scenario validation error: one line `error: <field>: <reason>`, exit status 2, no traceback.

Each case edits one line of a valid scenario and runs the real CLI entry point on it.
"""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from groundstation.cli import main
from groundstation.config.scenario import load_scenario

VALID = """\
[domain]
x = [-1.6, 1.6]
y = [-1.0, 1.0]

[density]
kind = "gaussian_mixture"
means = [[1.0, 0.0], [-1.0, 0.0]]
covariances = [[[0.3, 0.0], [0.0, 0.3]], [[0.3, 0.0], [0.0, 0.3]]]
weights = [0.5, 0.5]

[sensing]
half_angle_deg = 35.0
model = "inverse_square"

[controller]
gain = 1.0

[[robots]]
position = [-0.35, -0.8, 0.3]
[[robots]]
position = [0.1, -0.75, 0.8]
"""

RASTER = """\
[domain]
x = [0.0, 2.0]
y = [0.0, 1.0]

[density]
kind = "raster"
file = "map.npy"

[sensing]
half_angle_deg = 30.0

[[robots]]
position = [1.0, 0.5, 0.4]
"""


def run_cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    status = main(argv)
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def assert_one_line_error(status: int, err: str, expected: str) -> None:
    assert status == 2
    assert "Traceback" not in err
    assert err == f"error: {expected}\n"


def assert_error_starting(status: int, err: str, prefix: str) -> None:
    """For reasons that quote a library's message: still one line, status 2."""
    assert status == 2
    assert err.startswith(f"error: {prefix}")
    assert err.count("\n") == 1, err


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    return path


def edit(old: str, new: str) -> str:
    assert VALID.count(old) == 1, old
    return VALID.replace(old, new)


CASES = [
    # unknown keys and sections
    ("unknown root key", 'colour = "red"\n' + VALID, "colour: unknown key"),
    ("unknown section", VALID + "[safty]\nd_safe = 0.1\n", "safty: unknown section"),
    ("unknown key", edit("gain = 1.0", "gain = 1.0\ngian = 2.0"), "controller.gian: unknown key"),
    (
        "unknown robot key",
        VALID + "speed = 1.0\n",
        "robots[1].speed: unknown key",
    ),
    (
        "unknown density key",
        edit("weights = [0.5, 0.5]", "weights = [0.5, 0.5]\nvalue = 2.0"),
        "density.value: unknown key",
    ),
    # wrong types
    (
        "number as string",
        edit("gain = 1.0", 'gain = "fast"'),
        "controller.gain: must be a number, got a string",
    ),
    (
        "boolean as number",
        edit("half_angle_deg = 35.0", "half_angle_deg = true"),
        "sensing.half_angle_deg: must be a number, got a boolean",
    ),
    (
        "string inside an array",
        edit("weights = [0.5, 0.5]", 'weights = [0.5, "half"]'),
        "density.weights[1]: must be a number, got a string",
    ),
    (
        "string for an array",
        edit("x = [-1.6, 1.6]", 'x = "wide"'),
        "domain.x: must be an array, got a string",
    ),
    (
        "integer for a string",
        edit('kind = "gaussian_mixture"', "kind = 3"),
        "density.kind: must be a string, got an integer",
    ),
    (
        "value for a section",
        "controller = 1.0\n" + edit("[controller]\ngain = 1.0\n", ""),
        "controller: must be a table, got a number",
    ),
    (
        "wrong length",
        edit("position = [-0.35, -0.8, 0.3]", "position = [-0.35, -0.8]"),
        "robots[0].position: must have 3 elements, got 2",
    ),
    (
        "not finite",
        edit("gain = 1.0", "gain = nan"),
        "controller.gain: must be finite, got nan",
    ),
    (
        "unknown choice",
        edit('model = "inverse_square"', 'model = "pinhole"'),
        "sensing.model: must be one of 'inverse_square', 'inverse_square_ref', 'exponential',"
        " got 'pinhole'",
    ),
    (
        "option of another model",
        edit('model = "inverse_square"', 'model = "inverse_square"\nreference_altitude = 10.0'),
        "sensing.reference_altitude: not used by model 'inverse_square'",
    ),
    # θ outside (0°, 90°)
    (
        "θ = 0",
        edit("half_angle_deg = 35.0", "half_angle_deg = 0.0"),
        "sensing.half_angle_deg: must be > 0, got 0",
    ),
    (
        "θ < 0",
        edit("half_angle_deg = 35.0", "half_angle_deg = -10"),
        "sensing.half_angle_deg: must be > 0, got -10",
    ),
    (
        "θ = 90",
        edit("half_angle_deg = 35.0", "half_angle_deg = 90"),
        "sensing.half_angle_deg: must be < 90, got 90",
    ),
    # z ≤ 0 (Assumption 1), robot outside the domain
    (
        "z = 0",
        edit("position = [0.1, -0.75, 0.8]", "position = [0.1, -0.75, 0.0]"),
        "robots[1].position: altitude must be > 0 (Assumption 1), not 0",
    ),
    (
        "z < 0",
        edit("position = [0.1, -0.75, 0.8]", "position = [0.1, -0.75, -0.5]"),
        "robots[1].position: altitude must be > 0 (Assumption 1), not -0.5",
    ),
    (
        "not finite in a position",
        edit("position = [0.1, -0.75, 0.8]", "position = [0.1, -0.75, nan]"),
        "robots[1].position[2]: must be finite, got nan",
    ),
    (
        "boolean in a position",
        edit("position = [0.1, -0.75, 0.8]", "position = [0.1, true, 0.8]"),
        "robots[1].position[1]: must be a number, got a boolean",
    ),
    (
        "robot that is not a table",
        "robots = [1]\n" + VALID[: VALID.index("[[robots]]")],
        "robots[0]: must be a table, got an integer",
    ),
    (
        "robot outside the domain",
        edit("position = [-0.35, -0.8, 0.3]", "position = [-1.7, -0.8, 0.3]"),
        "robots[0].position: (-1.7, -0.8) is outside the domain",
    ),
    # covariances and weights
    (
        "covariance not symmetric",
        edit(
            "covariances = [[[0.3, 0.0], [0.0, 0.3]], [[0.3, 0.0], [0.0, 0.3]]]",
            "covariances = [[[0.3, 0.1], [0.0, 0.3]], [[0.3, 0.0], [0.0, 0.3]]]",
        ),
        "density.covariances[0]: must be symmetric",
    ),
    (
        "covariance indefinite",
        edit(
            "covariances = [[[0.3, 0.0], [0.0, 0.3]], [[0.3, 0.0], [0.0, 0.3]]]",
            "covariances = [[[0.3, 0.0], [0.0, 0.3]], [[0.3, 0.6], [0.6, 0.3]]]",
        ),
        "density.covariances[1]: must be positive definite",
    ),
    (
        "covariance singular",
        edit(
            "covariances = [[[0.3, 0.0], [0.0, 0.3]], [[0.3, 0.0], [0.0, 0.3]]]",
            "covariances = [[[0.3, 0.3], [0.3, 0.3]], [[0.3, 0.0], [0.0, 0.3]]]",
        ),
        "density.covariances[0]: must be positive definite",
    ),
    (
        "covariances of the wrong count",
        edit(
            "covariances = [[[0.3, 0.0], [0.0, 0.3]], [[0.3, 0.0], [0.0, 0.3]]]",
            "covariances = [[[0.3, 0.0], [0.0, 0.3]]]",
        ),
        "density.covariances: must have 2 elements, got 1",
    ),
    (
        "negative weight",
        edit("weights = [0.5, 0.5]", "weights = [0.5, -0.5]"),
        "density.weights: must not be negative",
    ),
    (
        "all-zero weights",
        edit("weights = [0.5, 0.5]", "weights = [0, 0.0]"),
        "density.weights: must not be all zero",
    ),
    # domain, required parts
    (
        "empty domain",
        edit("y = [-1.0, 1.0]", "y = [1.0, 1.0]"),
        "domain.y: must be [low, high] with low < high, got [1, 1]",
    ),
    (
        "missing section",
        edit('[sensing]\nhalf_angle_deg = 35.0\nmodel = "inverse_square"\n', ""),
        "sensing: is required",
    ),
    ("missing key", edit("half_angle_deg = 35.0\n", ""), "sensing.half_angle_deg: is required"),
    ("no robots", VALID[: VALID.index("[[robots]]")], "robots: is required"),
    (
        "empty robots",
        "robots = []\n" + VALID[: VALID.index("[[robots]]")],
        "robots: must be a non-empty array of tables ([[robots]])",
    ),
    (
        "robots as one table",
        VALID[: VALID.index("[[robots]]")] + "[robots]\nposition = [0.0, 0.0, 1.0]\n",
        "robots: must be a non-empty array of tables ([[robots]])",
    ),
]


@pytest.mark.parametrize(("text", "expected"), [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_validation_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, expected: str
) -> None:
    path = write(tmp_path, text)
    status, out, err = run_cli(["eval", str(path)], capsys)
    assert out == ""
    assert_one_line_error(status, err, expected)


def test_valid_scenario_passes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The base of every case above is itself valid, so each case fails for its one edit."""
    status, out, err = run_cli(["eval", str(write(tmp_path, VALID))], capsys)
    assert (status, err) == (0, "")
    assert out.startswith("{")


@pytest.mark.parametrize(
    ("values", "expected"),
    [
        (np.ones(5), "must be a 2-D grid of at least 2×2 values, not (5,)"),
        (np.ones((2, 3, 4)), "must be a 2-D grid of at least 2×2 values, not (2, 3, 4)"),
        (np.ones((1, 6)), "must be a 2-D grid of at least 2×2 values, not (1, 6)"),
        (np.array([[1.0, 2.0], [-0.5, 1.0]]), "must not hold negative values"),
        (np.zeros((3, 4)), "must not be all zero"),
        (np.array([[1.0, np.inf], [1.0, 1.0]]), "must hold finite values"),
        (np.ones((3, 3), dtype=complex), "must hold real numbers, got dtype complex128"),
    ],
    ids=["1-D", "3-D", "one row", "negative", "all zero", "infinite", "complex"],
)
def test_raster_errors(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], values: np.ndarray, expected: str
) -> None:
    np.save(tmp_path / "map.npy", values)
    status, _, err = run_cli(["eval", str(write(tmp_path, RASTER))], capsys)
    assert_one_line_error(status, err, f"density.file: {expected}")


def test_raster_valid_and_unreadable_files(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = write(tmp_path, RASTER)
    np.save(tmp_path / "map.npy", np.arange(12.0).reshape(3, 4))
    status, _, err = run_cli(["eval", str(path)], capsys)
    assert (status, err) == (0, "")

    (tmp_path / "map.npy").unlink()
    status, _, err = run_cli(["eval", str(path)], capsys)
    assert_one_line_error(
        status, err, f"density.file: file {str(tmp_path / 'map.npy')!r} not found"
    )

    (tmp_path / "map.npy").write_text("not numpy")
    status, _, err = run_cli(["eval", str(path)], capsys)
    assert_error_starting(status, err, "density.file: not a .npy array (")

    (tmp_path / "map.npy").write_bytes(b"")
    status, _, err = run_cli(["eval", str(path)], capsys)
    assert_error_starting(status, err, "density.file: not a .npy array (")

    (tmp_path / "map.npy").unlink()
    np.savez(tmp_path / "map.npz", a=np.ones((3, 3)))
    (tmp_path / "map.npz").rename(tmp_path / "map.npy")
    status, _, err = run_cli(["eval", str(path)], capsys)
    assert_one_line_error(
        status, err, "density.file: must be a single array saved with numpy.save (.npy), not .npz"
    )


def test_unreadable_scenario_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "nope.toml"
    status, _, err = run_cli(["eval", str(missing)], capsys)
    assert_one_line_error(status, err, f"{missing}: file not found")

    status, _, err = run_cli(["eval", str(tmp_path)], capsys)
    assert_error_starting(status, err, f"{tmp_path}: cannot be read (")

    bad = write(tmp_path, VALID.replace("gain = 1.0", "gain = = 1.0"))
    status, _, err = run_cli(["eval", str(bad)], capsys)
    assert_error_starting(status, err, f"{bad}: not valid TOML (")

    bad.write_text("\ufeff" + VALID, encoding="utf-8")  # a byte-order mark is not TOML
    status, _, err = run_cli(["eval", str(bad)], capsys)
    assert_error_starting(status, err, f"{bad}: not valid TOML (")

    bad.write_bytes(b"\xff\xfe[domain]\n")
    status, _, err = run_cli(["eval", str(bad)], capsys)
    assert_one_line_error(status, err, f"{bad}: not valid TOML (not UTF-8 text)")


def test_the_first_bad_robot_in_file_order_is_named(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Robots are checked as one array, and the first one with an error, of any kind, is
    named, as a robot-by-robot check would."""
    head = VALID[: VALID.index("[[robots]]")]

    def robots(*lines: str) -> Path:
        return write(tmp_path, head + "".join(f"[[robots]]\n{line}\n" for line in lines))

    fine = "position = [0.1, -0.9, 0.5]"
    low, far = "position = [0.1, -0.6, 0.0]", "position = [9.0, -0.3, 0.5]"
    typo = "position = [0.1, -0.3, 0.5]\nspeed = 1"
    status, _, err = run_cli(["eval", str(robots(fine, low, typo, fine))], capsys)
    message = "robots[1].position: altitude must be > 0 (Assumption 1), not 0"
    assert_one_line_error(status, err, message)
    status, _, err = run_cli(["eval", str(robots(fine, typo, far, low))], capsys)
    assert_one_line_error(status, err, "robots[1].speed: unknown key")
    positions = load_scenario(robots(fine, "position = [0, -0.6, 1]", fine)).positions
    assert positions.tolist() == [[0.1, -0.9, 0.5], [0.0, -0.6, 1.0], [0.1, -0.9, 0.5]]


def test_a_toml_syntax_error_is_worded_as_tomllib_words_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = VALID.replace("gain = 1.0", "gain = [1.0,")
    with pytest.raises(tomllib.TOMLDecodeError) as expected:
        tomllib.loads(text)
    status, _, err = run_cli(["eval", str(write(tmp_path, text))], capsys)
    path = tmp_path / "scenario.toml"
    assert_one_line_error(status, err, f"{path}: not valid TOML ({expected.value})")


def test_simulate_validates_the_scenario_too(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = write(tmp_path, edit("gain = 1.0", "gain = 0"))
    status, _, err = run_cli(["simulate", str(path), "--out", str(tmp_path / "run")], capsys)
    assert_one_line_error(status, err, "controller.gain: must be > 0, got 0")
    assert not (tmp_path / "run").exists()


def test_bad_command_lines_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write(tmp_path, VALID)
    for argv in (
        [],
        ["fly", str(path)],
        ["eval"],
        ["simulate", str(path), "--dt", "0"],
        ["simulate", str(path), "--duration", "soon"],
    ):
        status, _, err = run_cli(argv, capsys)
        assert status == 2, argv
        assert "usage: groundstation" in err
        assert "Traceback" not in err
    status, _, err = run_cli(["simulate", str(path), "--duration", "1", "--dt", "2"], capsys)
    assert_one_line_error(status, err, "--dt: must not exceed --duration (1 s)")


def test_installed_console_script(tmp_path: Path) -> None:
    """The `groundstation` script installed in the environment, as a user runs it."""
    script = Path(sys.executable).with_name("groundstation")
    assert script.exists(), script
    path = write(tmp_path, edit("half_angle_deg = 35.0", "half_angle_deg = 95.0"))
    proc = subprocess.run(
        [str(script), "eval", str(path)], capture_output=True, text=True, timeout=60, check=False
    )
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert proc.stderr == "error: sensing.half_angle_deg: must be < 90, got 95\n"
