"""Bad input over real sockets is dropped and counted; the emulator keeps answering.

Random bytes, truncated frames, bad checksums, wrong target ids and NaN/inf setpoint fields.
NaN must never reach the dynamics: the vehicle's true state stays finite and it does not move.
"""

from __future__ import annotations

import asyncio
import math
import random

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from protocols.mavlink.codec import Packer
from protocols.mavlink.link import UDP_RECEIVE_BUFFER
from protocols.mavlink.transport import UdpEndpoint, connect_stream
from sim_vehicle.config import SwarmConfig
from sim_vehicle.server import Swarm

MAV = mavlink2
SEED = 1234
pytestmark = pytest.mark.timeout(60)
VELOCITY_ONLY = 0x0DC7
POSITION_ONLY = 0x0DF8


class Gcs:
    """A ground station on one of our transports that can also write raw bytes."""

    def __init__(self) -> None:
        self.packer = Packer(255, 190)
        self.inbox: asyncio.Queue = asyncio.Queue()
        self.write = None

    def on_messages(self, _peer, messages, _now) -> None:
        for m in messages:
            self.inbox.put_nowait(m)

    def pack(self, msg, *, mavlink1: bool = False) -> bytes:
        packer = Packer(255, 190, mavlink_version=1) if mavlink1 else self.packer
        data = packer.pack(msg)
        assert data is not None
        return data

    def send(self, msg, *, mavlink1: bool = False) -> None:
        self.write(self.pack(msg, mavlink1=mavlink1))

    async def expect(self, msg_type: str, cond=lambda _m: True, timeout: float = 5.0):
        async with asyncio.timeout(timeout):
            while True:
                m = await self.inbox.get()
                if m.get_type() == msg_type and cond(m):
                    return m

    async def command(self, command: int, *params: float, target: int = 1, **kw) -> int:
        p = [*params, *[0.0] * (7 - len(params))]
        self.send(MAV.MAVLink_command_long_message(target, 1, command, 0, *p), **kw)
        ack = await self.expect("COMMAND_ACK", lambda m: m.command == command)
        return ack.result


def setpoint(mask: int, x=0.0, y=0.0, z=0.0, vx=0.0, vy=0.0, vz=0.0, yaw=0.0, target: int = 1):
    return MAV.MAVLink_set_position_target_local_ned_message(
        0, target, 1, MAV.MAV_FRAME_LOCAL_NED, mask, x, y, z, vx, vy, vz, 0, 0, 0, yaw, 0
    )


async def take_off(gcs: Gcs, swarm: Swarm) -> None:
    assert await gcs.command(MAV.MAV_CMD_DO_SET_MODE, 1, 4) == MAV.MAV_RESULT_ACCEPTED
    assert await gcs.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1) == MAV.MAV_RESULT_ACCEPTED
    takeoff = (0, 0, 0, 0, 0, 0, 2.0)
    assert await gcs.command(MAV.MAV_CMD_NAV_TAKEOFF, *takeoff) == MAV.MAV_RESULT_ACCEPTED
    await swarm.wait_until(lambda: swarm.truth(0).nav == "hold", timeout_s=20)


def test_garbage_damage_wrong_targets_and_nan_setpoints_over_tcp() -> None:
    rng = random.Random(SEED)

    async def main() -> None:
        config = SwarmConfig(flavour="ardupilot", tcp_base=0, boot_time_s=0.0, speedup=4.0)
        async with Swarm(config) as swarm:
            gcs = Gcs()
            conn = await connect_stream(gcs.on_messages, *swarm.endpoints(0).tcp)
            gcs.write = conn.send
            await gcs.expect("HEARTBEAT")
            arm = MAV.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
            conn.send(bytes(rng.randrange(256) for _ in range(4000)))
            frame = bytearray(gcs.pack(arm))
            conn.send(bytes(frame[: len(frame) // 2]))  # truncated, then the stream goes on
            frame[-2] ^= 0x55
            conn.send(bytes(frame))  # bad CRC: must not arm
            gcs.send(MAV.MAVLink_command_long_message(7, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
            gcs.send(MAV.MAVLink_command_long_message(1, 9, 400, 0, 1, 0, 0, 0, 0, 0, 0))
            # Still answering, also to MAVLink 1.
            request = (MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION,)
            ok = MAV.MAV_RESULT_ACCEPTED
            assert await gcs.command(MAV.MAV_CMD_REQUEST_MESSAGE, *request, mavlink1=True) == ok
            assert not swarm.truth(0).armed
            await take_off(gcs, swarm)
            here = swarm.truth(0).pos_ned
            for bad in (
                setpoint(VELOCITY_ONLY, vx=math.nan),
                setpoint(VELOCITY_ONLY, vy=math.inf),
                setpoint(POSITION_ONLY, x=-math.inf),
                setpoint(VELOCITY_ONLY & ~(1 << 10), vx=1.0, yaw=math.nan),
                setpoint(VELOCITY_ONLY, vx=1e6),
                setpoint(0x0FFF),  # ignores everything
                setpoint(VELOCITY_ONLY, vx=1.0, target=9),
            ):
                gcs.send(bad)
            # A round trip guarantees the setpoints above have been processed.
            assert await gcs.command(MAV.MAV_CMD_REQUEST_MESSAGE, *request) == ok
            vehicle = swarm.vehicle(0)
            counters = swarm.counters(0)
            assert np.isfinite(vehicle.dyn.pos_ned).all()
            assert np.isfinite(vehicle.dyn.vel_sp).all()
            assert np.isfinite(vehicle.dyn.yaw_sp).all()
            assert np.isfinite(vehicle.dyn.yaw_rate_sp).all()
            assert counters["vehicle"]["setpoints_applied"] == 0
            assert counters["vehicle"]["setpoint_errors"] == {
                "non_finite": 4,
                "out_of_range": 1,
                "unsupported_mask": 1,
            }
            assert counters["vehicle"]["wrong_target"] >= 3
            assert counters["link"]["bad_crc"] >= 1
            assert counters["link"]["garbage_bytes"] > 0
            assert math.dist(swarm.truth(0).pos_ned, here) < 0.05
            # NaN in the *ignored* fields is fine (some clients fill them so).
            gcs.send(setpoint(VELOCITY_ONLY, x=math.nan, y=math.nan, z=math.nan, vx=1.0))
            await swarm.wait_until(lambda: swarm.truth(0).vel_ned[0] > 0.5, timeout_s=10)
            conn.close()

    asyncio.run(main())


def test_random_and_truncated_datagrams_over_udp() -> None:
    rng = random.Random(SEED + 1)

    async def main() -> None:
        gcs = Gcs()
        udp = await UdpEndpoint.open(
            gcs.on_messages, ("127.0.0.1", 0), receive_buffer=UDP_RECEIVE_BUFFER
        )
        config = SwarmConfig(
            flavour="px4", tcp_base=None, udp_out=udp.local_address, boot_time_s=0.0, speedup=4.0
        )
        async with Swarm(config) as swarm:
            await gcs.expect("HEARTBEAT")
            vehicle_address = swarm.endpoints(0).udp_local
            gcs.write = lambda data: udp.sendto(data, vehicle_address)
            for _ in range(50):
                gcs.write(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))))
            good = gcs.pack(MAV.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
            for cut in range(1, len(good)):
                gcs.write(good[:cut])
            request = (MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION,)
            assert await gcs.command(MAV.MAV_CMD_REQUEST_MESSAGE, *request) == 0
            link = swarm.counters(0)["link"]
            assert link["truncated"] >= len(good) - 1
            assert link["garbage_bytes"] > 0
            assert link["frames_ok"] == 1  # only the request: no stray arm from the fragments
            assert not swarm.truth(0).armed
        udp.close()

    asyncio.run(main())
