"""--forward: a pymavlink peer as the mirror (QGroundControl's place) during an emulated flight.

It must see every vehicle; what it sends must reach no vehicle unless --forward-commands, and
even then its setpoints must not reach a vehicle under control. Checked on the emulator's
ground truth and counters.
"""

from __future__ import annotations

import asyncio
import time

import pytest
from flights import SPEEDUP, WALL_TIMEOUT_S, fly, mission_phase
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from groundstation.live.service import MissionService
from groundstation.live.supervisor import SwarmPhase
from protocols.mavlink.link import Endpoint
from sim_vehicle.server import Swarm

pytestmark = [pytest.mark.slow, pytest.mark.asyncio, pytest.mark.xdist_group("flights")]
MAV = mavlink2


async def heard(peer, seconds: float) -> dict[str, set[int]]:
    """Message types and the systems that sent them, as the mirror peer receives them."""
    out: dict[str, set[int]] = {}
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        while (msg := peer.recv_match(blocking=False)) is not None:
            out.setdefault(msg.get_type(), set()).add(msg.get_srcSystem())
        await asyncio.sleep(0.005)
    return out


@pytest.mark.parametrize("relay", [False, True])
async def test_a_mirror_sees_every_vehicle_and_commands_only_when_relayed(
    tmp_path, free_udp_port: int, relay: bool
) -> None:
    peer = mavutil.mavlink_connection(f"udpin:127.0.0.1:{free_udp_port}", source_system=254)
    seen: dict[str, object] = {}

    async def qgc(swarm: Swarm, service: MissionService) -> None:
        await mission_phase(service, SwarmPhase.COVERING, WALL_TIMEOUT_S)
        first = await heard(peer, 1.0)
        seen["heartbeats"] = first.get("HEARTBEAT", set())
        # A mode change to LAND for vehicle 3, a parameter read from vehicle 2, and a setpoint
        # for vehicle 1 (under control) of 4 m/s north.
        custom = MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        peer.mav.command_long_send(3, 1, MAV.MAV_CMD_DO_SET_MODE, 0, custom, 9, 0, 0, 0, 0, 0)
        peer.mav.param_request_read_send(2, 1, b"GUID_TIMEOUT", -1)
        for _ in range(20):
            peer.mav.set_position_target_local_ned_send(
                0, 1, 1, MAV.MAV_FRAME_LOCAL_NED, 0x0DC7, 0, 0, 0, 4.0, 0, 0, 0, 0, 0, 0, 0
            )
            await asyncio.sleep(0.05 / SPEEDUP)
        after = await heard(peer, 2.0)
        seen["param_from"] = after.get("PARAM_VALUE", set())
        seen["mode_3"] = swarm.truth(2).mode
        seen["speed_1"] = max(abs(swarm.truth(0).vel_ned[0]), abs(swarm.truth(0).vel_ned[1]))
        seen["counts"] = dict(service.mirror_counts)

    flight = await fly(
        tmp_path,
        during=qgc,
        option_changes={
            "forward": (Endpoint("udpout", "127.0.0.1", free_udp_port),),
            "forward_commands": relay,
        },
    )
    peer.close()
    assert seen["heartbeats"] == {1, 2, 3, 4, 5}  # every vehicle, under its own system id
    counts = seen["counts"]
    assert seen["speed_1"] < 1.0  # our setpoints kept vehicle 1 (max_speed 1 m/s here)
    if relay:
        assert seen["param_from"] == {2}  # relayed, and its answer came back on the mirror
        assert seen["mode_3"] == "LAND"
        assert counts["blocked"] >= 20  # every setpoint for vehicle 1
        assert counts["relayed"] >= 2
    else:
        assert seen["param_from"] == set()
        assert seen["mode_3"] == "GUIDED"
        assert counts["relayed"] == 0
        assert counts["dropped"] >= 22
        assert flight.service.supervisor.phase is SwarmPhase.DONE
    assert flight.min_distance_m >= flight.service.safety.d_safe * flight.service.config.scale
