"""The whole flight, per flavour, by a stock pymavlink client over real loopback sockets.

Times are measured on the vehicle's own clock (``time_boot_ms``), so a speed-up changes how long
the test takes, not what it measures.
"""

from __future__ import annotations

import asyncio
import math
import struct

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_vehicle.config import SwarmConfig
from sim_vehicle.probe import Probe
from sim_vehicle.server import Swarm

MAV = mavlink
ACCEPTED = MAV.MAV_RESULT_ACCEPTED
ARMED = MAV.MAV_MODE_FLAG_SAFETY_ARMED
PREARM = MAV.MAV_SYS_STATUS_PREARM_CHECK
SPEEDUP = 4.0
SETPOINT_SPEED = 1.0  # m/s north

pytestmark = pytest.mark.timeout(90)


def fly_north(p: Probe, seconds: float) -> tuple[list, int]:
    """Stream 1 m/s north at 5 Hz (vehicle time) for ``seconds``.

    Returns the LOCAL_POSITION_NED samples seen and the vehicle time of the last setpoint.
    """
    samples = [p.wait("LOCAL_POSITION_NED")]
    t0 = samples[0].time_boot_ms
    while samples[-1].time_boot_ms - t0 < seconds * 1000:
        p.send_velocity_ned(SETPOINT_SPEED, 0.0, 0.0)
        sent_at = samples[-1].time_boot_ms
        for _ in range(2):  # LOCAL_POSITION_NED at 10 Hz
            samples.append(p.wait("LOCAL_POSITION_NED"))
    return samples, sent_at


def check_velocity_response(samples: list) -> None:
    start, end = samples[0], samples[-1]
    moved_n, moved_e = end.x - start.x, end.y - start.y
    assert moved_n > 1.5, f"moved only {moved_n:.2f} m north"
    assert abs(moved_e) < 0.1
    # Steady state over the last second: the commanded speed, in the commanded direction.
    tail = [s for s in samples if s.time_boot_ms >= end.time_boot_ms - 1000]
    speed_n = sum(s.vx for s in tail) / len(tail)
    assert speed_n == pytest.approx(SETPOINT_SPEED, abs=0.1)
    assert max(abs(s.vy) for s in tail) < 0.05


def wait_stop(p: Probe) -> tuple[int, int]:
    """Time (ms) of the last sample still moving and of the first one stopped."""
    last_moving = p.wait("LOCAL_POSITION_NED").time_boot_ms
    while True:
        s = p.wait("LOCAL_POSITION_NED")
        if math.hypot(s.vx, s.vy) < 0.05:
            return last_moving, s.time_boot_ms
        if math.hypot(s.vx, s.vy) > 0.8 * SETPOINT_SPEED:
            last_moving = s.time_boot_ms


def takeoff_seconds(p: Probe, takeoff: tuple[float, ...], alt_m: float) -> float:
    t0 = p.wait("GLOBAL_POSITION_INT").time_boot_ms
    assert p.command(MAV.MAV_CMD_NAV_TAKEOFF, *takeoff) == ACCEPTED
    up = p.wait("GLOBAL_POSITION_INT", lambda m: m.relative_alt >= (alt_m - 0.1) * 1000)
    return (up.time_boot_ms - t0) / 1000.0


def land_and_disarm(p: Probe) -> None:
    assert p.command(MAV.MAV_CMD_NAV_LAND) == ACCEPTED
    p.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == MAV.MAV_LANDED_STATE_ON_GROUND)
    p.wait("HEARTBEAT", lambda m: not m.base_mode & ARMED)


def ardupilot_flow(p: Probe) -> dict:
    hb = p.wait("HEARTBEAT")
    assert hb.autopilot == MAV.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.type == MAV.MAV_TYPE_QUADROTOR
    # Streams come only when asked for.
    for name, hz in (
        ("GLOBAL_POSITION_INT", 10),
        ("LOCAL_POSITION_NED", 10),
        ("SYS_STATUS", 2),
        ("EKF_STATUS_REPORT", 2),
        ("EXTENDED_SYS_STATE", 2),
    ):
        assert p.set_rate(name, hz) == ACCEPTED
    assert p.param_read("SYSID_THISMAV").param_value == 1
    assert p.param_set("GUID_TIMEOUT", 2.0).param_value == 2.0
    # Before the EKF uses GPS a GUIDED takeoff is refused (as in SITL).
    assert p.set_mode(1, 4) == ACCEPTED
    assert p.command(MAV.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0) == MAV.MAV_RESULT_FAILED
    p.wait("SYS_STATUS", lambda m: m.onboard_control_sensors_health & PREARM)
    p.wait(
        "EKF_STATUS_REPORT",
        lambda m: m.flags & MAV.EKF_POS_HORIZ_ABS and not m.flags & MAV.EKF_CONST_POS_MODE,
    )
    p.wait("HEARTBEAT", lambda m: m.custom_mode == 4)
    assert p.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    p.wait("HEARTBEAT", lambda m: m.base_mode & ARMED)
    result = {"takeoff_s": takeoff_seconds(p, (0, 0, 0, 0, 0, 0, 2.0), 2.0)}
    p.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == MAV.MAV_LANDED_STATE_IN_AIR)
    samples, last_sent = fly_north(p, 3.0)
    check_velocity_response(samples)
    last_moving, stopped = wait_stop(p)
    result["held_s"] = (last_moving - last_sent) / 1000.0
    result["stop_s"] = (stopped - last_moving) / 1000.0
    land_and_disarm(p)
    return result


def px4_flow(p: Probe) -> dict:
    hb = p.wait("HEARTBEAT")
    assert hb.autopilot == MAV.MAV_AUTOPILOT_PX4
    # PX4 streams its defaults without being asked; a higher rate is still available.
    p.wait("SYS_STATUS")
    for name in ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"):
        assert p.set_rate(name, 10) == ACCEPTED
    sysid = p.param_read("MAV_SYS_ID")
    assert sysid.param_type == MAV.MAV_PARAM_TYPE_INT32
    # PX4 sends integer parameters bytewise.
    assert struct.unpack("<i", struct.pack("<f", sysid.param_value))[0] == 1
    assert p.param_set("COM_OF_LOSS_T", 1.5).param_value == 1.5
    p.wait("SYS_STATUS", lambda m: m.onboard_control_sensors_health & PREARM)
    p.wait("ESTIMATOR_STATUS", lambda m: m.flags & MAV.ESTIMATOR_POS_HORIZ_ABS)
    assert p.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    p.wait("HEARTBEAT", lambda m: m.base_mode & ARMED)
    # PX4 reads param7 as an altitude AMSL: 2 m above where the vehicle stands, as QGC sends it.
    amsl_m = p.wait("GLOBAL_POSITION_INT").alt / 1000.0 + 2.0
    result = {"takeoff_s": takeoff_seconds(p, (0, 0, 0, 0, 0, 0, amsl_m), 2.0)}
    loiter = (4 << 16) | (3 << 24)
    p.wait("HEARTBEAT", lambda m: m.custom_mode == loiter)
    # OFFBOARD needs setpoints first.
    assert p.set_mode(1, 6) == MAV.MAV_RESULT_TEMPORARILY_REJECTED
    for _ in range(5):
        p.send_velocity_ned(0.0, 0.0, 0.0)
        p.wait("LOCAL_POSITION_NED")
    assert p.set_mode(1, 6) == ACCEPTED
    samples, last_sent = fly_north(p, 3.0)
    check_velocity_response(samples)
    p.wait("STATUSTEXT", lambda m: "offboard" in m.text)
    left = p.wait("LOCAL_POSITION_NED").time_boot_ms
    result["left_offboard_after_s"] = (left - last_sent) / 1000.0
    p.wait("HEARTBEAT", lambda m: m.custom_mode == loiter)
    wait_stop(p)
    land_and_disarm(p)
    return result


async def run_flow(config: SwarmConfig, url_of, flow) -> tuple[dict, Swarm]:
    async with Swarm(config) as swarm:
        probe = await asyncio.to_thread(Probe, url_of(swarm))
        try:
            result = await asyncio.to_thread(flow, probe)
        finally:
            probe.close()
        return result, swarm


def test_ardupilot_flow_over_tcp() -> None:
    config = SwarmConfig(count=1, flavour="ardupilot", tcp_base=0, boot_time_s=3.0, speedup=SPEEDUP)
    result, swarm = asyncio.run(
        run_flow(config, lambda s: "tcp:{}:{}".format(*s.endpoints(0).tcp), ardupilot_flow)
    )
    # Climb at WPNAV_SPEED_UP (2.5 m/s) with the lag of the altitude loop.
    assert 0.8 < result["takeoff_s"] < 4.0
    # GUID_TIMEOUT was set to 2 s: the velocity is held that long, then the vehicle stops.
    assert 1.9 <= result["held_s"] <= 2.5
    assert result["stop_s"] < 3.0
    truth = swarm.truth(0)
    assert not truth.armed
    assert not truth.flying
    assert truth.pos_ned[0] > 3.0  # it flew north before landing


def test_px4_flow_over_udp() -> None:
    async def main() -> tuple[dict, Swarm]:
        # The client listens first (like MAVSDK on 14540); the vehicle sends to it.
        probe = await asyncio.to_thread(Probe, "udpin:127.0.0.1:0")
        port = probe.conn.port.getsockname()[1]
        config = SwarmConfig(
            count=1,
            flavour="px4",
            tcp_base=None,
            udp_out=("127.0.0.1", port),
            boot_time_s=3.0,
            speedup=SPEEDUP,
        )
        async with Swarm(config) as swarm:
            try:
                result = await asyncio.to_thread(px4_flow, probe)
            finally:
                probe.close()
            return result, swarm

    result, swarm = asyncio.run(main())
    assert 0.8 < result["takeoff_s"] < 4.0
    # COM_OF_LOSS_T was set to 1.5 s (logic runs at 10 Hz, samples at 10 Hz).
    assert 1.4 <= result["left_offboard_after_s"] <= 1.8
    truth = swarm.truth(0)
    assert not truth.armed
    assert truth.pos_ned[0] > 2.0
