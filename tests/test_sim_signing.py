"""The emulator signs as ArduPilot does, and the attacks on a signed vehicle fail, on its truth.

Each vehicle serves TCP (its SERIAL0, trusted by default) and sends from a UDP socket (its
radio). The ground stations here are this project's transports and, for interoperability, stock
pymavlink (`mavutil`'s own `setup_signing`, as MAVProxy uses it), all on loopback sockets.
"""

from __future__ import annotations

import asyncio
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from protocols.mavlink.codec import Packer
from protocols.mavlink.signing import REPLAY_WINDOW_TICKS, Channel, timestamp_at
from protocols.mavlink.transport import UdpEndpoint, connect_stream
from sim_vehicle.config import SwarmConfig
from sim_vehicle.server import Swarm

MAV = mavlink2
KEY = bytes(range(100, 132))
OTHER = bytes(range(32))
pytestmark = pytest.mark.timeout(60)
GUIDED = 4


class Station:
    """A ground station on one link: signs with ``key`` (None: unsigned) and keeps what it hears."""

    def __init__(self, key: bytes | None = None) -> None:
        # One channel checks what the vehicle sends (with the right key, accepting anything:
        # the verdicts are looked at) and, with a key, signs what this station sends; as on a
        # real link it follows the vehicle's clock once it has read a good signature.
        self.verify = Channel.new(key or KEY, link_id=7, accept_unsigned=lambda _i: True,
                                  streams={}, timestamp=timestamp_at(time.time()))  # fmt: skip
        self.verify.state.sign_outgoing = key is not None
        self.packer = Packer(255, 190, signing=self.verify)
        self.frames: list[tuple[mavlink2.MAVLink_message, bool, bool]] = []
        self.sent: list[bytes] = []
        self.write = None

    def on_messages(self, _peer, messages, _now) -> None:
        for m in messages:
            buf = m.get_msgbuf()
            self.frames.append((m, bool(buf[2] & 1), m.get_signed()))

    def send(self, msg) -> bytes:
        data = self.packer.pack(msg)
        assert data is not None
        self.sent.append(data)
        self.write(data)
        return data

    def command(self, command: int, *params: float) -> bytes:
        p = [*params, *[0.0] * (7 - len(params))]
        return self.send(MAV.MAVLink_command_long_message(1, 1, command, 0, *p))

    def acks(self, command: int) -> list[int]:
        return [m.result for m, _, _ in self.frames
                if m.get_type() == "COMMAND_ACK" and m.command == command]  # fmt: skip

    def latest(self, msg_type: str) -> tuple[bool, bool] | None:
        """(carries a signature, signature good) of the newest ``msg_type``; None before one."""
        return next(((s, g) for m, s, g in reversed(self.frames) if m.get_type() == msg_type),
                    None)  # fmt: skip


async def open_swarm(**changes) -> tuple[Swarm, Station, Station, UdpEndpoint]:
    """A vehicle, a station on its TCP link and one on its UDP radio link."""
    tcp_gs, radio_gs = Station(changes.pop("tcp_key", None)), Station(changes.pop("udp_key", None))
    udp = await UdpEndpoint.open(radio_gs.on_messages, ("127.0.0.1", 0),
                                 signing=radio_gs.verify)  # fmt: skip
    config = SwarmConfig(count=1, tcp_base=0, udp_out=udp.local_address, boot_time_s=0.5,
                         speedup=2.0, **changes)  # fmt: skip
    swarm = Swarm(config)
    await swarm.start()
    conn = await connect_stream(tcp_gs.on_messages, *swarm.endpoints(0).tcp,
                                signing=tcp_gs.verify)  # fmt: skip
    tcp_gs.write = conn.send
    target = swarm.endpoints(0).udp_local
    radio_gs.write = lambda data: udp.sendto(data, target)
    await swarm.wait_until(lambda: swarm.truth(0).booted, 10)
    await asyncio.sleep(0.3)
    return swarm, tcp_gs, radio_gs, udp


async def until(predicate, timeout_s: float = 5.0) -> None:
    async with asyncio.timeout(timeout_s):
        while not predicate():
            await asyncio.sleep(0.02)


def setup_signing(key: bytes, timestamp: int | None = None):
    stamp = timestamp_at(time.time()) if timestamp is None else timestamp
    return MAV.MAVLink_setup_signing_message(1, 1, key, stamp)


def velocity(vn: float):
    return MAV.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, MAV.MAV_FRAME_LOCAL_NED, 0x0DC7, 0, 0, 0, vn, 0, 0, 0, 0, 0, 0, 0
    )


async def wait_ekf(swarm: Swarm) -> None:
    await swarm.wait_until(lambda: swarm.vehicle(0).home_set, 10)


@pytest.mark.asyncio
async def test_setup_signs_every_link_and_an_unsigned_radio_injector_changes_nothing() -> None:
    swarm, tcp_gs, radio_gs, udp = await open_swarm()
    try:
        assert radio_gs.latest("HEARTBEAT") == (False, False)
        tcp_gs.send(setup_signing(KEY))
        await until(lambda: radio_gs.latest("HEARTBEAT") == (True, True))
        await until(lambda: tcp_gs.latest("HEARTBEAT") == (True, True))
        link_ids = {m.get_msgbuf()[-13] for m, s, _ in tcp_gs.frames[-3:] if s}
        assert link_ids == {0}  # TCP is channel 0, the radio channel 1
        assert {m.get_msgbuf()[-13] for m, s, _ in radio_gs.frames[-3:] if s} == {1}
        await wait_ekf(swarm)
        before = swarm.truth(0)
        # An unsigned injector on the radio link: mode, arm, takeoff, setpoints.
        radio_gs.command(MAV.MAV_CMD_DO_SET_MODE, 1, GUIDED)
        radio_gs.send(MAV.MAVLink_set_mode_message(1, 1, GUIDED))
        radio_gs.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196)
        radio_gs.command(MAV.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0)
        for _ in range(5):
            radio_gs.send(velocity(3.0))
        await asyncio.sleep(1.0)
        after = swarm.truth(0)
        assert (after.mode, after.armed, after.flying) == (before.mode, False, False)
        assert after.pos_ned == pytest.approx(before.pos_ned, abs=1e-6)
        assert swarm.counters(0)["link"]["signature_rejected"] >= 9
        assert radio_gs.acks(MAV.MAV_CMD_COMPONENT_ARM_DISARM) == []
        # The same over the trusted TCP link, unsigned: accepted (ArduPilot's channel 0).
        tcp_gs.command(MAV.MAV_CMD_DO_SET_MODE, 1, GUIDED)
        await until(lambda: swarm.truth(0).mode == "GUIDED")
    finally:
        await swarm.stop()
        udp.close()


@pytest.mark.asyncio
async def test_another_key_is_refused_and_a_recorded_signed_setpoint_replayed_later() -> None:
    # The operator signs on the radio link; an intruder with another key shares the socket.
    swarm, _tcp, pilot, udp = await open_swarm(signing_key=KEY, udp_key=KEY)
    intruder = Station(OTHER)
    target = swarm.endpoints(0).udp_local
    intruder.write = lambda data: udp.sendto(data, target)
    try:
        await wait_ekf(swarm)
        intruder.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196)
        intruder.command(MAV.MAV_CMD_DO_SET_MODE, 1, GUIDED)
        await asyncio.sleep(0.5)
        assert not swarm.truth(0).armed
        assert swarm.truth(0).mode != "GUIDED"
        rejected = swarm.counters(0)["link"]["signature_rejected"]
        assert rejected >= 2
        pilot.command(MAV.MAV_CMD_DO_SET_MODE, 1, GUIDED)
        pilot.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        await until(lambda: swarm.truth(0).armed)
        pilot.command(MAV.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0)
        await swarm.wait_until(lambda: swarm.truth(0).nav == "hold", 20)
        recorded = pilot.send(velocity(2.0))
        await swarm.wait_until(lambda: swarm.truth(0).vel_ned[0] > 0.5, 5)
        pilot.send(velocity(0.0))
        await swarm.wait_until(lambda: abs(swarm.truth(0).vel_ned[0]) < 0.05, 10)
        here = swarm.truth(0).pos_ned
        for _ in range(10):
            udp.sendto(recorded, target)  # the recorded frame, byte for byte
        await asyncio.sleep(1.0)
        assert abs(swarm.truth(0).vel_ned[0]) < 0.05
        assert swarm.truth(0).pos_ned[0] == pytest.approx(here[0], abs=0.1)
        assert swarm.counters(0)["link"]["signature_rejected"] >= rejected + 10
        assert pilot.latest("HEARTBEAT") == (True, True)
    finally:
        await swarm.stop()
        udp.close()


@pytest.mark.asyncio
async def test_armed_vehicle_refuses_setup_and_zero_key_turns_signing_off() -> None:
    swarm, tcp_gs, _radio, udp = await open_swarm()
    try:
        await wait_ekf(swarm)
        tcp_gs.command(MAV.MAV_CMD_DO_SET_MODE, 1, GUIDED)
        tcp_gs.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        await until(lambda: swarm.truth(0).armed)
        tcp_gs.send(setup_signing(KEY))
        await until(lambda: any(m.get_type() == "STATUSTEXT" and "signing" in m.text
                                for m, _, _ in tcp_gs.frames))  # fmt: skip
        text = next(m.text for m, _, _ in tcp_gs.frames if m.get_type() == "STATUSTEXT"
                    and "signing" in m.text)  # fmt: skip
        assert text == "ERROR: Won't setup signing when armed"
        after = len(tcp_gs.frames)
        await until(lambda: any(m.get_type() == "HEARTBEAT" for m, _, _ in tcp_gs.frames[after:]))
        assert tcp_gs.latest("HEARTBEAT") == (False, False)  # still unsigned
        tcp_gs.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)
        await until(lambda: not swarm.truth(0).armed)
        tcp_gs.send(setup_signing(KEY))
        await until(lambda: tcp_gs.latest("HEARTBEAT") == (True, True))
        tcp_gs.send(setup_signing(bytes(32), 0))
        await until(lambda: tcp_gs.latest("HEARTBEAT") == (False, False))
    finally:
        await swarm.stop()
        udp.close()


@pytest.mark.asyncio
async def test_started_with_a_key_its_clock_is_a_minute_ahead() -> None:
    start = timestamp_at(time.time())
    swarm, tcp_gs, _radio, udp = await open_swarm(signing_key=KEY)
    try:
        await until(lambda: any(s for _, s, _ in tcp_gs.frames))
        first = next(m for m, s, _ in tcp_gs.frames if s)
        stamp = int.from_bytes(first.get_msgbuf()[-12:-6], "little")
        assert stamp >= start + REPLAY_WINDOW_TICKS
    finally:
        await swarm.stop()
        udp.close()


@pytest.mark.asyncio
async def test_trusting_no_link_refuses_unsigned_on_tcp_too() -> None:
    swarm, tcp_gs, _radio, udp = await open_swarm(signing_key=KEY, trusted_link="none")
    try:
        await wait_ekf(swarm)
        tcp_gs.command(MAV.MAV_CMD_DO_SET_MODE, 1, GUIDED)
        await asyncio.sleep(0.5)
        assert swarm.truth(0).mode != "GUIDED"
        assert tcp_gs.acks(MAV.MAV_CMD_DO_SET_MODE) == []
    finally:
        await swarm.stop()
        udp.close()


@pytest.mark.asyncio
async def test_px4_flavour_ignores_setup_signing_as_px4_main_does() -> None:
    swarm, tcp_gs, radio_gs, udp = await open_swarm(flavour="px4")
    try:
        tcp_gs.send(setup_signing(KEY))
        await asyncio.sleep(0.5)
        assert radio_gs.latest("HEARTBEAT") == (False, False)
        assert swarm.counters(0)["vehicle"]["ignored"] >= 1
    finally:
        await swarm.stop()
        udp.close()


def _stock_peer(port_holder: list[int], key: bytes, results: dict) -> None:
    """Stock pymavlink, in a thread: signs with ``key`` and arms the vehicle over its radio."""
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port_holder[0]}", source_system=255,
                                      source_component=190)  # fmt: skip
    try:
        # mavutil switches to its MAVLink 2 parser on the first MAVLink 2 frame (MAVProxy sets
        # MAVLINK20 instead): set the key up after it, or the switch would drop it.
        conn.wait_heartbeat(timeout=10)
        conn.setup_signing(key, sign_outgoing=True)
        hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
        results["heartbeat_signed"] = hb is not None and hb.get_signed()
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            conn.mav.command_long_send(1, 1, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                       1, 0, 0, 0, 0, 0, 0)  # fmt: skip
            ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=1)
            if ack is not None and ack.command == MAV.MAV_CMD_COMPONENT_ARM_DISARM:
                results["ack"] = (ack.result, ack.get_signed())
                return
    finally:
        conn.close()


@pytest.mark.asyncio
async def test_stock_pymavlink_with_the_key_flies_a_signed_emulator(free_udp_port: int) -> None:
    results: dict = {}
    config = SwarmConfig(count=1, tcp_base=None, udp_out=("127.0.0.1", free_udp_port),
                         boot_time_s=0.5, speedup=2.0, signing_key=KEY,
                         trusted_link="none")  # fmt: skip
    peer = asyncio.create_task(asyncio.to_thread(_stock_peer, [free_udp_port], KEY, results))
    await asyncio.sleep(0.3)  # the peer binds first
    async with Swarm(config) as swarm:
        await wait_ekf(swarm)
        await asyncio.wait_for(peer, 30)
        assert results["heartbeat_signed"]
        assert results["ack"] == (MAV.MAV_RESULT_ACCEPTED, True)
        assert swarm.truth(0).armed
