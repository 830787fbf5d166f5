"""The filter in closed loop with a lagging vehicle: sim_vehicle's dynamics, telemetry a tick old.

The filter's barrier assumes ẋ = u. The emulator's ArduCopter follows u with a first-order lag
(τ = 0.7 s), its PX4 with 0.6 s, under their acceleration limits (as each autopilot's default
parameters set them), and the ground station sees positions up to one control period old.
Near the barrier the gap beyond d_safe then obeys τ·g'' + g' + a·g = 0 for a linear α(h) = a·h:
it overshoots unless a·τ ≤ 1/4 (`config.live.check_barrier_vs_lag`). These tests fly
vehicles straight at each other and check the distance on the dynamics' truth.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from groundstation.config.live import check_barrier_vs_lag, load_live
from groundstation.safety import SafetyConfig, SafetyFilter
from groundstation.vehicles.autopilots import Autopilot
from protocols.tables import ConfigError
from sim_vehicle.dynamics import AxisMode, Dynamics, Limits
from sim_vehicle.flavours import FLAVOURS
from sim_vehicle.params import ParamStore

SCENARIO, MISSION, SAFETY = load_live(Path(__file__).resolve().parents[1] / "scenarios" /
                                      "paper-live.toml")  # fmt: skip
SCALE = MISSION.scale
PERIOD_S = 1.0 / MISSION.control_rate_hz
PHYSICS_DT_S = 0.01


def limits(flavour: str) -> Limits:
    """The emulated autopilot's response with its default parameters (ArduCopter: WPNAV_SPEED
    10 m/s, WPNAV_ACCEL 2.5 m/s², τ 0.7 s; PX4: MPC_XY_VEL_MAX 12 m/s, MPC_ACC_HOR 3 m/s²,
    τ 0.6 s)."""
    flav = FLAVOURS[flavour]()
    return flav.tuning(ParamStore(flav.param_specs(), {})).limits


def closest_approach_m(
    alpha_gain: float,
    start_enu_m: np.ndarray,
    goal_enu_m: np.ndarray,
    flavour: str = "ardupilot",
) -> float:
    """Fly every vehicle towards its goal at full speed through the live filter (d_safe plus the
    mission's tracking margin); the smallest distance between any two, on the dynamics."""
    cfg = replace(SAFETY, alpha_gain=alpha_gain,
                  d_safe=SAFETY.d_safe + MISSION.tracking_margin_m / SCALE)  # fmt: skip
    flt = SafetyFilter(cfg, SCENARIO.problem.domain, period_s=PERIOD_S)
    dyn = Dynamics(PHYSICS_DT_S)
    for e, n, u in start_enu_m:
        dyn.add_body(limits(flavour), (n, e, -u))
    pairs = np.triu_indices(dyn.n, 1)
    seen_ned = dyn.pos_ned.copy()  # what the last telemetry said: a period old at each tick
    closest = np.inf
    for _ in range(round(25.0 / PERIOD_S)):
        pos = seen_ned[:, [1, 0, 2]] * [1, 1, -1] / SCALE
        u_nom = goal_enu_m / SCALE - pos
        u_nom[:, 2] = 0.0
        u_nom *= SAFETY.max_speed / np.maximum(np.linalg.norm(u_nom, axis=1, keepdims=True), 1e-9)
        u = flt.filter(pos, u_nom, SCENARIO.problem.radius(pos[:, 2])).u_safe * SCALE
        seen_ned = dyn.pos_ned.copy()
        for i, (e, n, up) in enumerate(u):
            dyn.command(i, h_mode=AxisMode.VELOCITY, v_mode=AxisMode.VELOCITY, vel_ned=(n, e, -up))
        for _ in range(round(PERIOD_S / PHYSICS_DT_S)):
            dyn.step()
            d = np.linalg.norm(dyn.pos_ned[:, None] - dyn.pos_ned[None], axis=2)[pairs]
            closest = min(closest, float(d.min()))
    return closest


HEAD_ON = np.array([[-8.0, 0.0, 5.0], [8.0, 0.0, 5.0]])
_ANGLES = np.linspace(0.0, 2.0 * np.pi, 6)[:-1]
RING = np.stack([9.0 * np.cos(_ANGLES), 8.0 * np.sin(_ANGLES), np.full(5, 5.0)], axis=1)
ENCOUNTERS = {"head-on": (HEAD_ON, HEAD_ON[::-1]), "five through the centre": (RING, -RING)}


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
@pytest.mark.parametrize("name", ENCOUNTERS)
def test_shipped_gain_keeps_lagging_vehicles_outside_the_filter_distance(
    name: str, flavour: str
) -> None:
    keep_m = SAFETY.d_safe * SCALE + MISSION.tracking_margin_m
    closest = closest_approach_m(SAFETY.alpha_gain, *ENCOUNTERS[name], flavour=flavour)
    # A tick of telemetry age costs at most millimetres once the loop is critically damped.
    assert closest >= keep_m - 0.01, closest


def test_the_mission_lag_covers_each_autopilot_s_and_its_emulation() -> None:
    """The gain is chosen for mission.velocity_lag_s (a·τ ≤ 1/4): it must be at least the lag of
    every autopilot flown (the supervisor warns otherwise), and each emulated flavour's."""
    for autopilot in Autopilot.registry.values():
        assert autopilot.velocity_lag_s <= MISSION.velocity_lag_s
        assert limits(autopilot.name).velocity_tau_xy_s == autopilot.velocity_lag_s
        assert SAFETY.alpha_gain * autopilot.velocity_lag_s <= 0.25


def test_a_stiffer_gain_overshoots_d_safe_and_is_refused() -> None:
    """The check is needed: a = 1/s (a·τ = 0.7) brings a head-on pair inside d_safe itself."""
    closest = closest_approach_m(1.0, *ENCOUNTERS["head-on"])
    assert closest < SAFETY.d_safe * SCALE, closest
    with pytest.raises(ConfigError, match=r"safety\.alpha_gain.*velocity_lag_s"):
        check_barrier_vs_lag(replace(SAFETY, alpha_gain=1.0), MISSION)
    check_barrier_vs_lag(replace(SAFETY, alpha="cubic", alpha_gain=1.0), MISSION)
    check_barrier_vs_lag(SAFETY, replace(MISSION, velocity_lag_s=0.2 / SAFETY.alpha_gain))


def test_a_live_mission_without_a_gain_gets_the_critically_damped_one(tmp_path: Path) -> None:
    text = (Path(__file__).resolve().parents[1] / "scenarios" / "paper-live.toml").read_text()
    path = tmp_path / "no-gain.toml"
    path.write_text(text.replace("alpha_gain = 0.35", "").replace(
        "velocity_lag_s = 0.7", "velocity_lag_s = 0.5"))  # fmt: skip
    assert load_live(path)[2].alpha_gain == pytest.approx(1.0 / (4.0 * 0.5))
    cubic = tmp_path / "cubic.toml"
    cubic.write_text(path.read_text().replace('alpha = "linear"', 'alpha = "cubic"'))
    assert load_live(cubic)[2].alpha_gain == SafetyConfig().alpha_gain  # the lag bound is linear's
