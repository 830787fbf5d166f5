"""MAVSDK (the pip package, a ctypes binding of the C++ library) flies emulated vehicles.

ArduPilot flavour over TCP, as SITL's SERIAL0; PX4 flavour over UDP to a listening MAVSDK, as PX4
SITL's offboard link. MAVSDK's own timeouts run on wall time, so the speed-up stays modest.
"""

from __future__ import annotations

import asyncio
import logging

import pytest
from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sim_vehicle.config import SwarmConfig
from sim_vehicle.server import Swarm

SPEEDUP = 2.0
pytestmark = pytest.mark.timeout(90)
log = logging.getLogger(__name__)


async def first(stream, predicate, timeout: float = 20.0):
    """The first item of an async generator satisfying ``predicate``."""
    async with asyncio.timeout(timeout):
        async for item in stream:
            if predicate(item):
                return item
    raise AssertionError("stream ended")


def healthy(h) -> bool:
    return h.is_global_position_ok and h.is_home_position_ok and h.is_armable


async def take_off_and_check(tel: TelemetryAsync, action: ActionAsync, alt_m: float) -> None:
    await first(tel.subscribe_health(), healthy)
    await action.arm()
    await first(tel.subscribe_armed(), bool)
    await action.takeoff()
    await first(tel.subscribe_position(), lambda p: p.relative_altitude_m > alt_m - 0.1)


async def land_and_check(tel: TelemetryAsync, action: ActionAsync) -> None:
    await action.land()
    await first(tel.subscribe_armed(), lambda armed: not armed, timeout=30.0)


def test_mavsdk_flies_the_ardupilot_flavour_over_tcp() -> None:
    async def main() -> None:
        config = SwarmConfig(flavour="ardupilot", tcp_base=0, boot_time_s=2.0, speedup=SPEEDUP)
        async with Swarm(config) as swarm:
            host, port = swarm.endpoints(0).tcp
            mav_config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
            async with Mavsdk(mav_config) as mavsdk:
                await mavsdk.add_any_connection(f"tcpout://{host}:{port}")
                system = await mavsdk.first_autopilot(timeout_s=10.0)
                assert system is not None
                assert await system.autopilot_type() == Autopilot.ARDUPILOT
                tel, action = TelemetryAsync(system), ActionAsync(system)
                # ArduPilot streams position only on request: MAVSDK's set_rate calls ask.
                gpi = mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
                assert swarm.vehicle(0).streams.interval(gpi) is None
                await tel.set_rate_position(5.0)
                await tel.set_rate_home(1.0)
                await tel.set_rate_health(2.0)
                await tel.set_rate_landed_state(2.0)
                await action.set_takeoff_altitude(2.0)
                await take_off_and_check(tel, action, 2.0)
                assert swarm.truth(0).mode == "GUIDED"  # MAVSDK switched to it for the takeoff
                assert swarm.truth(0).flying
                await land_and_check(tel, action)
        assert swarm.counters(0)["vehicle"]["commands_invalid"] == 0

    asyncio.run(main())


def test_mavsdk_flies_the_px4_flavour_offboard_over_udp(free_udp_port: int) -> None:
    async def main() -> None:
        mav_config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(mav_config) as mavsdk:
            await mavsdk.add_any_connection(f"udpin://127.0.0.1:{free_udp_port}")
            config = SwarmConfig(
                flavour="px4",
                tcp_base=None,
                udp_out=("127.0.0.1", free_udp_port),
                boot_time_s=2.0,
                speedup=SPEEDUP,
            )
            async with Swarm(config) as swarm:
                system = await mavsdk.first_autopilot(timeout_s=10.0)
                assert system is not None
                assert await system.autopilot_type() == Autopilot.PX4
                tel, action, offboard = (
                    TelemetryAsync(system),
                    ActionAsync(system),
                    OffboardAsync(system),
                )
                # MAVSDK reads MIS_TAKEOFF_ALT through the parameter protocol.
                assert await action.get_takeoff_altitude() == pytest.approx(2.5)
                await take_off_and_check(tel, action, 2.5)
                await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
                await offboard.start()
                await offboard.set_velocity_ned(VelocityNedYaw(1.0, 0.0, 0.0, 0.0))
                start = swarm.truth(0).pos_ned
                await swarm.wait_until(lambda: swarm.truth(0).pos_ned[0] > start[0] + 3.0, 20.0)
                truth = swarm.truth(0)
                assert truth.mode == "OFFBOARD"
                assert truth.vel_ned[0] == pytest.approx(1.0, abs=0.05)
                assert abs(truth.pos_ned[1] - start[1]) < 0.1
                seen = await first(tel.subscribe_velocity_ned(), lambda v: v.north_m_s > 0.9)
                assert seen.east_m_s == pytest.approx(0.0, abs=0.05)
                await offboard.stop()
                await land_and_check(tel, action)
                assert not swarm.truth(0).flying

    asyncio.run(main())
