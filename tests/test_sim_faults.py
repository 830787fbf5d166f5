"""Fault injection through the Swarm API, observed by a ground station on a real UDP socket.

Loss is drawn from the swarm's seeded generators (seed logged by the config), so counts are
reproducible; bounds are still wide enough to hold for any seed.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from itertools import pairwise

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from protocols.link_faults import LinkFaults
from protocols.mavlink.codec import Packer
from protocols.mavlink.link import UDP_RECEIVE_BUFFER
from protocols.mavlink.transport import UdpEndpoint
from sim_vehicle.config import SwarmConfig
from sim_vehicle.faults import FaultEvent, FaultKind, GpsFault
from sim_vehicle.server import Swarm

MAV = mavlink2
SEED = 99
SPEEDUP = 4.0
# Wall-clock rates and durations: in the flights' worker, one after another with them, not in
# parallel with a flight's emulator and agents.
pytestmark = [pytest.mark.timeout(60), pytest.mark.xdist_group("flights")]
log = logging.getLogger(__name__)


class Gcs:
    """One UDP port for the whole swarm (a radio network), routing by system id."""

    def __init__(self) -> None:
        self.packer = Packer(255, 190)
        self.received: list[tuple[tuple[str, int], mavlink2.MAVLink_message]] = []
        self.udp: UdpEndpoint | None = None
        self._changed = asyncio.Event()

    def on_messages(self, peer, messages, _now) -> None:
        self.received += [(peer.address, m) for m in messages]
        self._changed.set()

    def of(self, msg_type: str, sysid: int = 1) -> list:
        return [
            m for _, m in self.received if m.get_type() == msg_type and m.get_srcSystem() == sysid
        ]

    async def wait(self, predicate, timeout: float = 10.0) -> None:
        async with asyncio.timeout(timeout):
            while not predicate():
                self._changed.clear()
                await self._changed.wait()

    def send(self, swarm: Swarm, index: int, msg) -> None:
        assert self.udp is not None
        self.udp.sendto(self.packer.pack(msg), swarm.endpoints(index).udp_local)

    async def command(self, swarm: Swarm, index: int, command: int, *params: float) -> int:
        p = [*params, *[0.0] * (7 - len(params))]
        sysid = swarm.endpoints(index).sysid
        before = len(self.of("COMMAND_ACK", sysid))
        self.send(swarm, index, MAV.MAVLink_command_long_message(sysid, 1, command, 0, *p))
        await self.wait(lambda: len(self.of("COMMAND_ACK", sysid)) > before)
        return self.of("COMMAND_ACK", sysid)[-1].result


@contextlib.asynccontextmanager
async def swarm_and_gcs(**config):
    gcs = Gcs()
    gcs.udp = await UdpEndpoint.open(
        gcs.on_messages, ("127.0.0.1", 0), receive_buffer=UDP_RECEIVE_BUFFER
    )
    cfg = SwarmConfig(
        tcp_base=None,
        udp_out=gcs.udp.local_address,
        boot_time_s=0.0,
        speedup=SPEEDUP,
        seed=SEED,
        **config,
    )
    log.info("swarm seed %d", cfg.seed)
    try:
        async with Swarm(cfg) as swarm:
            await gcs.wait(lambda: gcs.of("HEARTBEAT"))
            yield swarm, gcs
    finally:
        gcs.udp.close()


async def fly(swarm: Swarm, gcs: Gcs, index: int = 0) -> None:
    ok = MAV.MAV_RESULT_ACCEPTED
    assert await gcs.command(swarm, index, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ok
    # 3 m: above home for ArduCopter; PX4 reads param7 as AMSL (the home is on the ground).
    truth = swarm.truth(index)
    alt = 3.0 if swarm.config.flavour == "ardupilot" else truth.home[2] + 3.0
    assert await gcs.command(swarm, index, MAV.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt) == ok
    await swarm.wait_until(lambda: swarm.truth(index).nav == "hold", timeout_s=10)


def test_packet_loss_drops_the_configured_fraction_of_packets() -> None:
    async def main() -> None:
        async with swarm_and_gcs(flavour="px4") as (swarm, gcs):
            gpi = MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
            assert await gcs.command(swarm, 0, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, 2e4) == 0
            swarm.set_link_faults(LinkFaults(loss=0.3))
            start = swarm.fleet.time_s
            await swarm.wait_until(lambda: swarm.fleet.time_s > start + 8.0, timeout_s=10)
            swarm.set_link_faults(LinkFaults())
            window = [m for m in gcs.of("GLOBAL_POSITION_INT")
                      if start + 0.5 <= m.time_boot_ms / 1000 <= start + 7.5]  # fmt: skip
            expected = 7.0 * 50  # 50 Hz for 7 s
            assert 0.6 * expected < len(window) < 0.8 * expected
            assert swarm.counters(0)["injected_drops"]["downlink"] > 0.2 * expected

    asyncio.run(main())


def test_latency_delays_both_ways_and_jitter_keeps_order() -> None:
    async def main() -> None:
        async with swarm_and_gcs(flavour="px4", faults=LinkFaults(latency_s=0.5, jitter_s=0.2)) as (
            swarm,
            gcs,
        ):
            sent_at = swarm.clock.now()
            request = (MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION,)
            assert await gcs.command(swarm, 0, MAV.MAV_CMD_REQUEST_MESSAGE, *request) == 0
            assert swarm.clock.now() - sent_at >= 1.0  # two one-way latencies, simulated time
            await swarm.wait_until(lambda: swarm.fleet.time_s > 4.0, timeout_s=10)
            times = [m.time_boot_ms for m in gcs.of("ATTITUDE")]
            assert len(times) > 20
            assert times == sorted(times)

    asyncio.run(main())


def test_a_link_cut_silences_the_vehicle_for_its_duration() -> None:
    async def main() -> None:
        async with swarm_and_gcs(flavour="px4", count=2) as (swarm, gcs):
            await swarm.wait_until(lambda: swarm.fleet.time_s > 1.0, timeout_s=5)
            swarm.cut_link(0, 3.0)
            cut_at = swarm.fleet.time_s
            await swarm.wait_until(lambda: swarm.fleet.time_s > cut_at + 5.0, timeout_s=10)
            times = [m.time_boot_ms / 1000 for m in gcs.of("ATTITUDE", sysid=1)]
            gaps = [b - a for a, b in pairwise(times)]
            assert max(gaps) == pytest.approx(3.0, abs=0.2)
            assert times[-1] > cut_at + 4.0  # back after the cut
            other = [m.time_boot_ms / 1000 for m in gcs.of("ATTITUDE", sysid=2)]
            assert max(b - a for a, b in pairwise(other)) < 0.2

    asyncio.run(main())


def test_a_dead_vehicle_stops_talking_and_falls() -> None:
    async def main() -> None:
        async with swarm_and_gcs(flavour="px4") as (swarm, gcs):
            await fly(swarm, gcs)
            swarm.kill(0)
            killed_at = swarm.fleet.time_s
            heartbeats = len(gcs.of("HEARTBEAT"))
            await swarm.wait_until(lambda: swarm.truth(0).pos_ned[2] >= 0.0, timeout_s=10)
            await swarm.wait_until(lambda: swarm.fleet.time_s > killed_at + 3.0, timeout_s=10)
            assert len(gcs.of("HEARTBEAT")) <= heartbeats + 1  # one may have been in flight
            truth = swarm.truth(0)
            assert not truth.alive
            assert not truth.flying

    asyncio.run(main())


def test_gps_loss_in_flight_lands_and_the_fix_comes_back() -> None:
    async def main() -> None:
        async with swarm_and_gcs(flavour="px4") as (swarm, gcs):
            await fly(swarm, gcs)
            swarm.gps_loss(0, GpsFault.NO_FIX, duration_s=2.0)
            lost_at = swarm.fleet.time_s
            assert swarm.truth(0).mode == "AUTO.LAND"
            await swarm.wait_until(lambda: swarm.fleet.time_s > lost_at + 4.0, timeout_s=10)
            times = [m.time_boot_ms / 1000 for m in gcs.of("GLOBAL_POSITION_INT")]
            gaps = [b - a for a, b in pairwise(times)]
            assert max(gaps) == pytest.approx(2.0, abs=0.3)
            status = [m for m in gcs.of("ESTIMATOR_STATUS") if m.time_usec / 1e6 > lost_at]
            lost = [m for m in status if not m.flags & MAV.ESTIMATOR_POS_HORIZ_ABS]
            assert lost
            assert status[-1].flags & MAV.ESTIMATOR_POS_HORIZ_ABS
            assert any("no global position" in m.text for m in gcs.of("STATUSTEXT"))

    asyncio.run(main())


def test_battery_failsafe_is_reported_and_lands() -> None:
    async def main() -> None:
        async with swarm_and_gcs(flavour="ardupilot") as (swarm, gcs):
            battery = MAV.MAVLINK_MSG_ID_BATTERY_STATUS
            assert await gcs.command(swarm, 0, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, battery, 2e5) == 0
            assert await gcs.command(swarm, 0, MAV.MAV_CMD_DO_SET_MODE, 1, 4) == 0
            await fly(swarm, gcs)
            swarm.battery_failsafe(0)
            await swarm.wait_until(lambda: swarm.truth(0).mode == "LAND", timeout_s=5)
            await gcs.wait(
                lambda: any(
                    m.charge_state == MAV.MAV_BATTERY_CHARGE_STATE_LOW
                    for m in gcs.of("BATTERY_STATUS")
                )
            )
            await swarm.wait_until(lambda: not swarm.truth(0).armed, timeout_s=20)

    asyncio.run(main())


@pytest.mark.parametrize(
    ("flavour", "refused", "text"),
    [
        ("ardupilot", MAV.MAV_RESULT_FAILED, "Arm: Safety Switch"),
        ("px4", MAV.MAV_RESULT_TEMPORARILY_REJECTED, "Arming denied: calibrating"),
    ],
)
def test_a_refused_arm_is_acked_and_explained_while_the_prearm_bit_is_set(
    flavour: str, refused: int, text: str
) -> None:
    async def main() -> None:
        async with swarm_and_gcs(flavour=flavour) as (swarm, gcs):
            interval = (MAV.MAVLINK_MSG_ID_SYS_STATUS, 2e5)
            assert await gcs.command(swarm, 0, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, *interval) == 0
            if flavour == "ardupilot":
                assert await gcs.command(swarm, 0, MAV.MAV_CMD_DO_SET_MODE, 1, 4) == 0
            swarm.refuse_arm(0, duration_s=4.0)
            until = swarm.fleet.time_s + 4.0
            arm = MAV.MAV_CMD_COMPONENT_ARM_DISARM
            assert await gcs.command(swarm, 0, arm, 1) == refused
            await gcs.wait(lambda: any(m.text == text for m in gcs.of("STATUSTEXT")))
            # The pre-arm checks pass all along: only the arm request is refused.
            seen = len(gcs.of("SYS_STATUS"))
            await gcs.wait(lambda: len(gcs.of("SYS_STATUS")) > seen)
            health = gcs.of("SYS_STATUS")[-1].onboard_control_sensors_health
            assert health & MAV.MAV_SYS_STATUS_PREARM_CHECK
            assert not swarm.truth(0).armed
            await swarm.wait_until(lambda: swarm.fleet.time_s >= until, timeout_s=5)
            assert await gcs.command(swarm, 0, arm, 1) == MAV.MAV_RESULT_ACCEPTED
            await swarm.wait_until(lambda: swarm.truth(0).armed, timeout_s=5)
            # Until further notice, and given its own reason.
            assert await gcs.command(swarm, 0, arm, 0) == MAV.MAV_RESULT_ACCEPTED
            swarm.refuse_arm(0, reason="Leaning")
            assert await gcs.command(swarm, 0, arm, 1) == refused
            await gcs.wait(lambda: gcs.of("STATUSTEXT")[-1].text.endswith(": Leaning"))
            swarm.allow_arm(0)
            assert await gcs.command(swarm, 0, arm, 1) == MAV.MAV_RESULT_ACCEPTED

    asyncio.run(main())


def test_a_scheduled_arm_refusal_starts_at_its_time_and_ends_after_its_duration() -> None:
    async def main() -> None:
        # At 4 s: starting the swarm and its link took up to 1.4 s of emulated time on a loaded
        # machine, and the first check must come before the event.
        event = FaultEvent(at_s=4.0, kind=FaultKind.ARM_REFUSED, index=1, duration_s=2.0)
        async with swarm_and_gcs(flavour="px4", count=2, fault_events=(event,)) as (swarm, _gcs):
            vehicle = swarm.vehicle(1)
            now = swarm.fleet.time_s
            assert now < 4.0
            assert vehicle.arm_check_failure(now) is None
            await swarm.wait_until(lambda: swarm.fleet.time_s >= 4.0, timeout_s=10)
            assert vehicle.arm_check_failure(swarm.fleet.time_s) == "calibrating"
            assert swarm.vehicle(0).arm_check_failure(swarm.fleet.time_s) is None
            await swarm.wait_until(lambda: swarm.fleet.time_s >= 6.0, timeout_s=10)
            assert vehicle.arm_check_failure(swarm.fleet.time_s) is None

    asyncio.run(main())


def test_a_duplicate_system_id_shows_up_as_a_second_source_on_the_network() -> None:
    async def main() -> None:
        async with swarm_and_gcs(flavour="px4", count=2) as (swarm, gcs):
            impostor = swarm.spawn_duplicate(0, offset_ne_m=(20.0, 0.0))
            assert swarm.endpoints(impostor).sysid == 1
            assert swarm.endpoints(impostor).udp_local == swarm.endpoints(0).udp_local
            await swarm.wait_until(lambda: swarm.fleet.time_s > 3.0, timeout_s=10)
            lats = {m.lat for m in gcs.of("GLOBAL_POSITION_INT", sysid=1)[-10:]}
            assert len(lats) == 2  # two positions 20 m apart under one id
            parser = gcs.udp.peers.get(swarm.endpoints(0).udp_local).parser
            assert parser.sources[(1, 1)].seq_out_of_order > 0
            assert parser.counters.seq_out_of_order > 0
            # Both answer a command addressed to system 1.
            before = len(gcs.of("COMMAND_ACK"))
            gcs.send(
                swarm, 0, MAV.MAVLink_command_long_message(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0)
            )
            await gcs.wait(lambda: len(gcs.of("COMMAND_ACK")) >= before + 2)

    asyncio.run(main())
