"""A scenario that can be flown: its [mission] and [safety], checked together."""

from __future__ import annotations

from pathlib import Path

from groundstation.config.mission import MissionConfig
from groundstation.config.scenario import Scenario, load_scenario
from groundstation.safety import SafetyConfig
from groundstation.safety.config import lag_bound
from protocols.tables import ConfigError


def load_live(path: Path) -> tuple[Scenario, MissionConfig, SafetyConfig]:
    """The scenario with its [mission] and [safety]; ConfigError if there is no [mission], if
    the safety filter is off (no collision avoidance: offline analysis only), or if a linear
    barrier is too stiff for the vehicles' velocity lag."""
    scenario = load_scenario(path)
    if scenario.mission is None:
        raise ConfigError("mission", f"{path} has no [mission] section (needed to fly it)")
    if scenario.safety.mode == "off":
        raise ConfigError(
            "safety.mode", '"off" has no collision avoidance: offline analysis only, never flown'
        )
    check_barrier_vs_lag(scenario.safety, scenario.mission)
    return scenario, scenario.mission, scenario.safety


def check_barrier_vs_lag(safety: SafetyConfig, mission: MissionConfig) -> None:
    """The filter assumes ẋ = u; a multicopter follows u with a first-order lag τ. Near the
    barrier a linear α makes the gap g beyond the filter's distance (d_safe plus the tracking
    margin) obey τ·g'' + g' + a·g = 0, which overshoots (the pair comes closer than the filter
    keeps it) unless a·τ ≤ 1/4 (damping ratio ≥ 1). That holds for pairs that reach the barrier
    at the rate the filter allows; one that comes into view already closing faster (a new or
    returning neighbour) can still overshoot, by up to τ times the excess speed, which is what
    the tracking margin is for, with the telemetry's age (at 1/(4τ) and a period of age, 3 mm).
    Measured on the emulator's dynamics (tests/test_safety_lag.py): a = 1/s with τ = 0.7 s
    brought a head-on pair to 2.09 m, 0.6 m inside the filter's 2.7 m (0.4 m inside d_safe);
    a = 0.35 held it to 2.699 m. The cubic α has zero slope at the barrier and is not checked
    (its slope further out can exceed 1/(4τ))."""
    if safety.alpha != "linear":
        return
    bound = lag_bound(mission.velocity_lag_s)
    if safety.alpha_gain > bound:
        raise ConfigError(
            "safety.alpha_gain",
            f"{safety.alpha_gain:g}/s is too stiff for mission.velocity_lag_s = "
            f"{mission.velocity_lag_s:g} s: vehicles would overshoot the filter's distance; "
            f"use ≤ {bound:.3g}/s",
        )
