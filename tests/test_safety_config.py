"""The [safety] section: defaults, parsing and one-line errors that name the field."""

from __future__ import annotations

from pathlib import Path

import pytest

from groundstation.cli import main
from groundstation.config.scenario import load_scenario
from groundstation.coverage.domain import Rect
from groundstation.safety import DEFAULTS, SafetyConfig, parse_safety
from protocols.tables import ConfigError, Table

BASE = """
[domain]
x = [-1.6, 1.6]
y = [-1.0, 1.0]
[density]
kind = "uniform"
[sensing]
half_angle_deg = 30.0
[[robots]]
position = [0.0, 0.0, 0.5]
"""
DOMAIN = Rect(-1.6, 1.6, -1.0, 1.0)


def scenario(tmp_path: Path, safety: str | None) -> Path:
    path = tmp_path / "s.toml"
    path.write_text(BASE + ("" if safety is None else "[safety]\n" + safety))
    return path


def test_absent_section_gives_the_defaults(tmp_path: Path) -> None:
    assert load_scenario(scenario(tmp_path, None)).safety == DEFAULTS == SafetyConfig()
    assert DEFAULTS.mode == "decentralized"  # on unless a scenario turns it off
    assert DEFAULTS.z_min > 0  # Assumption 1


def test_every_key_is_read(tmp_path: Path) -> None:
    text = """mode = "centralized"
d_safe = 0.2
alpha = "cubic"
alpha_gain = 50
max_speed = 0.4
max_climb = 0.2
z_min = 0.3
z_max = 2.0
fence_margin = 0.1
horizon_s = 2.5
"""
    cfg = load_scenario(scenario(tmp_path, text)).safety
    assert cfg == SafetyConfig("centralized", 0.2, "cubic", 50.0, 0.4, 0.2, 0.3, 2.0, 0.1, 2.5)
    assert cfg.fence(DOMAIN) == Rect(-1.5, 1.5, -0.9, 0.9)


@pytest.mark.parametrize(
    ("text", "field", "reason"),
    [
        ("dsafe = 0.3", "safety.dsafe", "unknown key"),
        ('d_safe = "big"', "safety.d_safe", "must be a number, got a string"),
        ("d_safe = 0", "safety.d_safe", "must be > 0, got 0"),
        ("d_safe = -0.1", "safety.d_safe", "must be > 0"),
        ('mode = "fast"', "safety.mode", "must be one of 'off', 'decentralized', 'centralized'"),
        ('alpha = "quadratic"', "safety.alpha", "must be one of 'linear', 'cubic'"),
        ("alpha_gain = 0.0", "safety.alpha_gain", "must be > 0"),
        ("max_speed = -1", "safety.max_speed", "must be > 0"),
        ("max_climb = true", "safety.max_climb", "must be a number, got a boolean"),
        ("z_min = 0.0", "safety.z_min", "must be > 0"),
        ("z_min = 2.0\nz_max = 1.5", "safety.z_min", "must be < safety.z_max"),
        ("z_min = 1.5\nz_max = 1.5", "safety.z_min", "z_min = 1.5 ≥ z_max = 1.5"),
        ("fence_margin = -0.01", "safety.fence_margin", "must be ≥ 0"),
        ("fence_margin = 1.0", "safety.fence_margin", "half the domain's smaller side (1)"),
        ("horizon_s = 0", "safety.horizon_s", "must be > 0"),
        ("horizon_s = nan", "safety.horizon_s", "must be finite"),
    ],
)
def test_bad_values_name_the_field(tmp_path: Path, text: str, field: str, reason: str) -> None:
    with pytest.raises(ConfigError) as err:
        load_scenario(scenario(tmp_path, text))
    assert err.value.field == field
    assert reason in err.value.reason


def test_cli_reports_one_line_and_status_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    status = main(["eval", str(scenario(tmp_path, "z_min = 3.0\nz_max = 1.0"))])
    out, err = capsys.readouterr()
    assert status == 2
    assert out == ""
    assert err == "error: safety.z_min: must be < safety.z_max, got z_min = 3 ≥ z_max = 1\n"


def test_programmatic_config_is_validated_too() -> None:
    with pytest.raises(ConfigError, match=r"safety\.d_safe"):
        SafetyConfig(d_safe=0.0)
    with pytest.raises(ConfigError, match=r"safety\.z_min: must be < safety\.z_max"):
        SafetyConfig(z_min=1.0, z_max=0.5)
    with pytest.raises(ConfigError, match=r"safety\.fence_margin"):
        parse_safety(Table({"fence_margin": 0.6}, "safety"), Rect(0.0, 1.0, 0.0, 5.0))
