"""`groundstation run | plot | demo` command lines: bad input is one line and exit status 2."""

from __future__ import annotations

from pathlib import Path

import pytest

from groundstation.cli import main

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"


def test_run_needs_a_mission_section(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", str(SCENARIOS / "paper.toml")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: mission:")
    assert "has no [mission] section" in err
    assert err.count("\n") == 1


def test_run_rejects_a_bad_mission_field(tmp_path: Path, capsys) -> None:
    text = (SCENARIOS / "paper-live.toml").read_text().replace("scale = 10.0", "scale = -1")
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    assert main(["run", str(bad)]) == 2
    assert capsys.readouterr().err.strip() == "error: mission.scale: must be > 0, got -1"


def test_plot_of_a_folder_that_is_not_a_run(tmp_path: Path, capsys) -> None:
    assert main(["plot", str(tmp_path)]) == 2
    assert "scenario.toml: file not found" in capsys.readouterr().err


def test_commands_are_registered(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for name in ("run", "plot", "demo"):
        assert name in out


@pytest.mark.parametrize(
    ("old", "new", "error"),
    [
        ('mode = "decentralized"', 'mode = "off"', "error: safety.mode: "),
        ("alpha_gain = 0.35", "alpha_gain = 1.0",
         "error: safety.alpha_gain: 1/s is too stiff for mission.velocity_lag_s = 0.7 s: vehicles "
         "would overshoot the filter's distance; use ≤ 0.357/s"),
    ],
    ids=["filter off", "barrier too stiff for the vehicles' lag"],
)  # fmt: skip
def test_run_refuses_an_unsafe_safety_section(tmp_path: Path, capsys, old, new, error) -> None:
    text = (SCENARIOS / "paper-live.toml").read_text()
    assert old in text
    bad = tmp_path / "unsafe.toml"
    bad.write_text(text.replace(old, new))
    assert main(["run", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(error)
    assert err.count("\n") == 1
