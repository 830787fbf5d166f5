"""Vectorised point-mass dynamics: calibration to SITL, limits, ground contact, independence."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_vehicle.dynamics import AxisMode, Dynamics, Limits
from sim_vehicle.flavours import ArduPilotFlavour, PX4Flavour
from sim_vehicle.params import ParamStore

DT = 0.02
V, P = AxisMode.VELOCITY, AxisMode.POSITION


def limits_of(flavour) -> Limits:
    return flavour.tuning(ParamStore(flavour.param_specs())).limits


def hovering_body(limits: Limits, alt_m: float = 10.0) -> tuple[Dynamics, int]:
    dyn = Dynamics(DT)
    i = dyn.add_body(limits, (0.0, 0.0, -alt_m))
    dyn.command(i, h_mode=V, v_mode=P, pos_ned=(0.0, 0.0, -alt_m))
    return dyn, i


def run(dyn: Dynamics, seconds: float) -> None:
    for _ in range(round(seconds / DT)):
        dyn.step()


def test_one_metre_per_second_for_three_seconds_moves_like_arducopter_sitl() -> None:
    dyn, i = hovering_body(limits_of(ArduPilotFlavour()))
    dyn.command(i, h_mode=V, v_mode=P, vel_ned=(1.0, 0.0, 0.0), pos_ned=(0.0, 0.0, -10.0))
    run(dyn, 3.0)
    assert dyn.pos_ned[i, 0] == pytest.approx(2.3, abs=0.1)  # SITL: 2.3 m


@pytest.mark.parametrize("flavour", [ArduPilotFlavour(), PX4Flavour()])
def test_small_steps_follow_the_first_order_lag_closed_form(flavour) -> None:
    limits = limits_of(flavour)
    tau = limits.velocity_tau_xy_s
    dyn, i = hovering_body(limits)
    dyn.command(i, h_mode=V, v_mode=P, vel_ned=(0.0, 0.5, 0.0), pos_ned=(0.0, 0.0, -10.0))
    for k in range(1, 151):
        dyn.step()
        t = k * DT
        # Exact response of dv/dt = (v_sp - v) / tau to a step of 0.5 m/s (the limits do not bind).
        assert dyn.vel_ned[i, 1] == pytest.approx(0.5 * (1 - math.exp(-t / tau)), abs=0.01)
        x = 0.5 * (t - tau * (1 - math.exp(-t / tau)))
        assert dyn.pos_ned[i, 1] == pytest.approx(x, abs=0.02)


def test_speed_and_acceleration_limits_bind_for_large_commands() -> None:
    limits = limits_of(ArduPilotFlavour())
    dyn, i = hovering_body(limits)
    dyn.command(i, h_mode=V, v_mode=P, vel_ned=(30.0, 30.0, 0.0), pos_ned=(0.0, 0.0, -10.0))
    previous = dyn.vel_ned[i].copy()
    peak_accel = 0.0
    for _ in range(round(15.0 / DT)):
        dyn.step()
        accel = np.hypot(*(dyn.vel_ned[i, :2] - previous[:2])) / DT
        peak_accel = max(peak_accel, accel)
        previous = dyn.vel_ned[i].copy()
    assert peak_accel <= limits.accel_xy_m_s2 + 1e-9
    assert peak_accel == pytest.approx(limits.accel_xy_m_s2, rel=1e-6)
    assert np.hypot(*dyn.vel_ned[i, :2]) == pytest.approx(limits.speed_xy_m_s, rel=1e-3)


def test_climb_and_descent_rates_are_limited() -> None:
    limits = limits_of(PX4Flavour())
    dyn, i = hovering_body(limits, alt_m=50.0)
    dyn.command(i, h_mode=P, v_mode=V, vel_ned=(0.0, 0.0, -20.0))
    run(dyn, 5.0)
    assert -dyn.vel_ned[i, 2] == pytest.approx(limits.speed_up_m_s, rel=1e-3)
    dyn.command(i, h_mode=P, v_mode=V, vel_ned=(0.0, 0.0, 20.0))
    run(dyn, 5.0)
    assert dyn.vel_ned[i, 2] == pytest.approx(limits.speed_down_m_s, rel=1e-3)


@pytest.mark.parametrize(("target", "axis"), [((0.0, 0.0, -2.0), 2), ((10.0, 0.0, 0.0), 0)])
def test_position_targets_are_reached_without_overshoot(target, axis) -> None:
    dyn = Dynamics(DT)
    i = dyn.add_body(limits_of(ArduPilotFlavour()), (0.0, 0.0, -0.0 if axis == 2 else -5.0))
    goal = list(target)
    if axis == 0:
        goal[2] = -5.0
    dyn.command(i, h_mode=P, v_mode=P, pos_ned=tuple(goal))
    extreme = 0.0
    for _ in range(round(12.0 / DT)):
        dyn.step()
        extreme = max(extreme, abs(dyn.pos_ned[i, axis]))
    assert dyn.pos_ned[i, axis] == pytest.approx(goal[axis], abs=0.05)
    assert extreme <= abs(goal[axis]) * 1.02


def test_the_ground_stops_descent_and_falling_bodies() -> None:
    limits = limits_of(ArduPilotFlavour())
    dyn = Dynamics(DT)
    on_ground = dyn.add_body(limits)
    falling = dyn.add_body(limits, (0.0, 0.0, -30.0))
    dyn.command(on_ground, h_mode=V, v_mode=V, vel_ned=(1.0, 0.0, 1.0))  # pushes into the ground
    dyn.cut_thrust(falling)
    lowest = 0.0
    for _ in range(round(6.0 / DT)):
        dyn.step()
        lowest = max(lowest, dyn.pos_ned[:, 2].max())
    assert lowest <= 0.0
    assert dyn.on_ground.all()
    assert np.allclose(dyn.vel_ned, 0.0)
    assert dyn.pos_ned[on_ground, 0] == 0.0  # no sliding along the ground


def test_non_finite_commands_are_refused() -> None:
    dyn = Dynamics(DT)
    i = dyn.add_body(limits_of(PX4Flavour()))
    with pytest.raises(ValueError, match="non-finite"):
        dyn.command(i, h_mode=V, v_mode=V, vel_ned=(math.nan, 0.0, 0.0))
    with pytest.raises(ValueError, match="non-finite"):
        dyn.command(i, h_mode=P, v_mode=P, pos_ned=(0.0, math.inf, 0.0))


def test_bodies_in_one_array_evolve_as_if_alone() -> None:
    limits = limits_of(ArduPilotFlavour())
    commands = [((1.0, 0.0, 0.0), (0.0, 0.0, -5.0)), ((0.0, -2.0, -1.0), (3.0, 1.0, -8.0))]
    together = Dynamics(DT)
    alone = []
    for vel, pos in commands:
        i = together.add_body(limits, (0.0, 0.0, -5.0))
        together.command(i, h_mode=V, v_mode=P, vel_ned=vel, pos_ned=pos)
        single = Dynamics(DT)
        j = single.add_body(limits, (0.0, 0.0, -5.0))
        single.command(j, h_mode=V, v_mode=P, vel_ned=vel, pos_ned=pos)
        alone.append(single)
    run(together, 4.0)
    for i, single in enumerate(alone):
        run(single, 4.0)
        np.testing.assert_allclose(together.pos_ned[i], single.pos_ned[0], atol=1e-12)


def test_yaw_turns_to_a_heading_or_at_a_rate_and_is_held_otherwise() -> None:
    dyn, i = hovering_body(limits_of(PX4Flavour()))
    dyn.command_yaw(i, math.pi / 2)
    run(dyn, 5.0)
    assert dyn.yaw[i] == pytest.approx(math.pi / 2, abs=1e-3)
    start = float(dyn.yaw[i])
    dyn.command_yaw(i, None, 0.2)
    run(dyn, 1.0)
    assert dyn.yaw[i] == pytest.approx(start + 0.2, abs=1e-9)
    dyn.command_yaw(i)
    run(dyn, 1.0)
    assert dyn.yaw[i] == pytest.approx(start + 0.2, abs=1e-9)
    with pytest.raises(ValueError, match="non-finite"):
        dyn.command_yaw(i, math.nan)
