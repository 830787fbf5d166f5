"""The sans-I/O vehicle core, driven in simulated time without sockets or sleeps.

Input messages are packed by pymavlink and parsed by the shared codec, so they carry real headers.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable

import pymap3d
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from protocols.mavlink.codec import FrameParser, Packer
from sim_vehicle.config import SwarmConfig
from sim_vehicle.faults import GpsFault
from sim_vehicle.fleet import Fleet

MAV = mavlink2
ACCEPTED = MAV.MAV_RESULT_ACCEPTED
GUIDED, LOITER_PX4, OFFBOARD_PX4 = 4, (4 << 16) | (3 << 24), 6 << 16


class Harness:
    """A fleet plus a ground station that speaks to it through the codec."""

    def __init__(self, *, wait_for_client: bool = False, **config: object) -> None:
        config.setdefault("tcp_base", 0)
        config.setdefault("boot_time_s", 0.0)
        self.fleet = Fleet(SwarmConfig(**config), wait_for_client=wait_for_client)
        self.gcs = {sysid: Packer(sysid, 190) for sysid in (255, 245)}
        self.parser = FrameParser(datagram=True)
        self.out: list[list] = [[] for _ in self.fleet.vehicles]

    @property
    def now(self) -> float:
        return self.fleet.time_s

    def v(self, index: int = 0):
        return self.fleet.vehicles[index]

    def send(self, msg, index: int = 0, gcs: int = 255) -> list:
        (parsed,) = self.parser.feed(self.gcs[gcs].pack(msg), self.now)
        v = self.v(index)
        replies = v.handle(parsed, self.now)
        self.fleet.reschedule(v)
        self._record(v.index, replies)
        return replies

    def command(self, command: int, *params: float, index: int = 0) -> int:
        p = [*params, *[0.0] * (7 - len(params))]
        sysid = self.v(index).sysid
        replies = self.send(MAV.MAVLink_command_long_message(sysid, 1, command, 0, *p), index)
        (ack,) = [m for m in replies if m.get_type() == "COMMAND_ACK"]
        return ack.result

    def velocity(self, vn: float, ve: float, vd: float, index: int = 0) -> None:
        self.send(
            MAV.MAVLink_set_position_target_local_ned_message(
                0, self.v(index).sysid, 1, MAV.MAV_FRAME_LOCAL_NED, 0x0DC7,
                0, 0, 0, vn, ve, vd, 0, 0, 0, 0, 0,
            ),
            index,
        )  # fmt: skip

    def gcs_heartbeat(self, gcs: int = 255) -> None:
        self.send(MAV.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), gcs=gcs)

    def run(self, seconds: float, each_step: Callable[[], None] | None = None) -> None:
        end = self.now + seconds
        while self.now < end - 1e-9:
            self._step()
            if each_step is not None:
                each_step()

    def run_until(self, predicate: Callable[[], bool], max_s: float) -> float:
        """Step until ``predicate()``; return the simulated time it took."""
        start = self.now
        while not predicate():
            if self.now - start > max_s:
                raise AssertionError(f"condition not met within {max_s} s")
            self._step()
        return self.now - start

    def sent(self, msg_type: str, index: int = 0) -> list:
        return [m for m in self.out[index] if m.get_type() == msg_type]

    def texts(self, index: int = 0) -> list[str]:
        return [m.text for m in self.sent("STATUSTEXT", index)]

    def _step(self) -> None:
        for v, msgs in self.fleet.step():
            self._record(v.index, msgs)

    def _record(self, index: int, msgs: list) -> None:
        while len(self.out) <= index:
            self.out.append([])
        self.out[index] += msgs

    def fly_to(self, alt_m: float = 2.0, index: int = 0) -> None:
        """Arm in the flavour's position mode and take off (boot must be complete)."""
        v = self.v(index)
        if v.flavour.name == "ardupilot":
            assert self.command(MAV.MAV_CMD_DO_SET_MODE, 1, GUIDED, index=index) == ACCEPTED
        assert self.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1, index=index) == ACCEPTED
        takeoff = (0, 0, 0, 0, 0, 0, takeoff_param7(v, alt_m))
        assert self.command(MAV.MAV_CMD_NAV_TAKEOFF, *takeoff, index=index) == ACCEPTED
        self.run_until(lambda: v.nav.value == "hold", 10.0)


def takeoff_param7(v, height_m: float) -> float:
    """MAV_CMD_NAV_TAKEOFF param7 for ``height_m`` above the vehicle: ArduCopter reads it as a
    height above home, PX4 as an altitude AMSL (QGroundControl adds the vehicle's own)."""
    return height_m if v.flavour.name == "ardupilot" else v.truth().alt_amsl_m + height_m


def test_arducopter_start_up_sequence_and_refusals_follow_sitl() -> None:
    h = Harness(flavour="ardupilot", boot_time_s=10.0)
    v = h.v()
    h.run(1.0)
    assert h.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1) == MAV.MAV_RESULT_FAILED
    assert any(t.startswith("PreArm:") for t in h.texts())
    h.run(5.0)  # past the pre-arm time (0.55 of the boot time), before the EKF uses GPS
    assert v.prearm_ok(h.now)
    assert v.prearm_health(h.now)  # in STABILIZE (SITL: 18 s before the EKF used GPS)
    assert not v.position_ok()
    # GUIDED is entered, but not armed in: it needs a position (SITL, 2026-12-16).
    assert h.command(MAV.MAV_CMD_DO_SET_MODE, 1, GUIDED) == ACCEPTED
    assert not v.prearm_health(h.now)
    assert h.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1) == MAV.MAV_RESULT_FAILED
    assert h.texts()[-1] == "Arm: Need Position Estimate"
    h.run_until(lambda: "EKF3 IMU0 is using GPS" in h.texts(), 5.0)
    assert h.now == pytest.approx(10.0, abs=0.15)
    assert h.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    assert h.command(MAV.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0) == ACCEPTED


@pytest.mark.parametrize(
    ("flavour", "refused", "text", "forced"),
    [
        ("ardupilot", MAV.MAV_RESULT_FAILED, "Arm: Safety Switch", ACCEPTED),
        ("px4", MAV.MAV_RESULT_TEMPORARILY_REJECTED, "Arming denied: calibrating",
         MAV.MAV_RESULT_TEMPORARILY_REJECTED),
    ],
)  # fmt: skip
def test_a_failing_arm_time_check_refuses_arming_while_the_prearm_bit_is_set(
    flavour: str, refused: int, text: str, forced: int
) -> None:
    h = Harness(flavour=flavour)
    h.command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MAV.MAVLINK_MSG_ID_SYS_STATUS, 1e5)
    h.run(0.5)
    if flavour == "ardupilot":
        assert h.command(MAV.MAV_CMD_DO_SET_MODE, 1, GUIDED) == ACCEPTED
    v = h.v()
    until = h.now + 3.0
    v.refuse_arm(v.flavour.arm_check_reason, until_s=until)
    arm = MAV.MAV_CMD_COMPONENT_ARM_DISARM
    assert h.command(arm, 1) == refused
    assert h.texts()[-1] == text
    assert h.sent("STATUSTEXT")[-1].severity == MAV.MAV_SEVERITY_CRITICAL
    h.run(0.5)
    assert h.sent("SYS_STATUS")[-1].onboard_control_sensors_health & MAV.MAV_SYS_STATUS_PREARM_CHECK
    assert not v.armed
    # ArduCopter's forced arm runs only the mandatory checks; PX4 refuses before any check it skips.
    assert h.command(arm, 1, 21196) == forced
    assert h.command(arm, 0, 21196) == ACCEPTED
    assert h.command(arm, 1) == refused
    h.run_until(lambda: h.now >= until, 5.0)
    assert h.command(arm, 1) == ACCEPTED  # the refusal has expired


def test_an_armed_vehicle_that_does_not_take_off_disarms_itself() -> None:
    h = Harness(flavour="ardupilot")
    h.run(0.2)
    h.command(MAV.MAV_CMD_DO_SET_MODE, 1, GUIDED)
    assert h.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    took = h.run_until(lambda: not h.v().armed, 15.0)
    assert took == pytest.approx(10.0, abs=0.2)  # DISARM_DELAY


def test_arducopter_waits_for_a_client_and_px4_does_not() -> None:
    ap = Harness(flavour="ardupilot", wait_for_client=True)
    px4 = Harness(flavour="px4", wait_for_client=True)
    ap.run(3.0)
    px4.run(3.0)
    assert ap.out[0] == []
    assert px4.sent("HEARTBEAT")
    ap.v().start_boot(ap.now)
    ap.fleet.reschedule(ap.v())
    ap.run(1.5)
    assert len(ap.sent("HEARTBEAT")) in (1, 2)
    assert ap.sent("GLOBAL_POSITION_INT") == []  # only on request


def test_arducopter_ignores_velocity_setpoints_until_the_takeoff_completes() -> None:
    h = Harness(flavour="ardupilot")
    h.run(0.2)
    h.command(MAV.MAV_CMD_DO_SET_MODE, 1, GUIDED)
    h.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    h.velocity(1.0, 0.0, 0.0)  # on the ground
    assert h.command(MAV.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0) == ACCEPTED
    h.run(1.0, lambda: h.velocity(1.0, 0.0, 0.0))  # during the climb
    assert h.v().counters.setpoints_ignored >= 40
    assert abs(h.v().truth().pos_ned[0]) < 1e-9
    h.run_until(lambda: h.v().nav.value == "hold", 5.0)
    h.run(2.0, lambda: h.velocity(1.0, 0.0, 0.0))
    assert h.v().truth().pos_ned[0] > 0.8


def test_arducopter_holds_a_velocity_for_guid_timeout_then_stops_in_guided() -> None:
    h = Harness(flavour="ardupilot")
    h.run(0.2)
    h.fly_to(2.0)
    h.velocity(0.0, 1.0, 0.0)  # one setpoint, then silence
    h.run(2.8)
    assert h.v().truth().vel_ned[1] > 0.9  # still held before GUID_TIMEOUT (3 s)
    h.run(0.4)
    assert h.v().nav.value == "brake"
    h.run_until(lambda: h.v().nav.value == "hold", 5.0)
    assert h.v().mode.name == "GUIDED"
    assert math.hypot(*h.v().truth().vel_ned) < 0.2


def test_px4_needs_setpoints_before_offboard_and_leaves_it_without_them() -> None:
    h = Harness(flavour="px4")
    h.run(0.2)
    h.fly_to(2.5)
    assert h.v().mode.custom_mode == LOITER_PX4
    assert h.command(MAV.MAV_CMD_DO_SET_MODE, 1, 6, 0) == MAV.MAV_RESULT_TEMPORARILY_REJECTED
    h.velocity(0.0, 0.0, 0.0)
    assert h.command(MAV.MAV_CMD_DO_SET_MODE, 1, 6, 0) == ACCEPTED
    h.run(2.0, lambda: h.velocity(1.0, 0.0, 0.0))
    assert h.v().truth().vel_ned[0] == pytest.approx(1.0, abs=0.05)
    took = h.run_until(lambda: h.v().mode.custom_mode != OFFBOARD_PX4, 3.0)
    assert took == pytest.approx(1.0, abs=0.15)  # COM_OF_LOSS_T
    assert h.v().mode.name == "AUTO.LOITER"
    assert "Failsafe activated: offboard lost" in h.texts()


def test_px4_takes_off_by_offboard_setpoint_from_the_ground() -> None:
    h = Harness(flavour="px4")
    h.run(0.2)
    h.velocity(0.0, 0.0, 0.0)
    assert h.command(MAV.MAV_CMD_DO_SET_MODE, 1, 6, 0) == ACCEPTED
    assert h.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    h.run(2.0, lambda: h.velocity(0.0, 0.0, -1.0))
    assert h.v().flying
    assert h.v().truth().pos_ned[2] < -1.0


@pytest.mark.parametrize(
    ("flavour", "action", "params", "mode"),
    [
        ("ardupilot", "land", {}, "LAND"),
        ("ardupilot", "rtl", {}, "RTL"),
        ("px4", "hold", {"COM_DL_LOSS_T": 5}, "AUTO.LOITER"),
        ("px4", "land", {"COM_DL_LOSS_T": 5}, "AUTO.LAND"),
    ],
)
def test_gcs_loss_triggers_the_configured_failsafe(flavour, action, params, mode) -> None:
    h = Harness(flavour=flavour, gcs_failsafe=action, params=params)
    h.run(0.2)
    h.fly_to(3.0)
    if flavour == "px4":  # leave AUTO.LOITER so that the hold action is visible
        h.velocity(0.0, 0.0, 0.0)
        assert h.command(MAV.MAV_CMD_DO_SET_MODE, 1, 6, 0) == ACCEPTED
    h.gcs_heartbeat()
    last_heartbeat = h.now
    # Setpoints keep coming (PX4 stays in OFFBOARD) but heartbeats have stopped.
    h.run_until(lambda: (h.velocity(0.0, 0.0, 0.0), h.v().gcs_failsafe)[1], 15.0)
    assert h.now - last_heartbeat == pytest.approx(h.v().tuning.gcs_timeout_s, abs=0.15)
    assert h.v().mode.name == mode
    h.gcs_heartbeat()
    h.run(0.2)
    assert not h.v().gcs_failsafe


def test_gcs_failsafe_only_counts_heartbeats_from_the_configured_gcs_id() -> None:
    h = Harness(flavour="ardupilot", gcs_failsafe="land")
    h.run(0.2)
    h.gcs_heartbeat(gcs=245)  # not SYSID_MYGCS (255): never arms the failsafe
    h.fly_to(2.0)
    h.run(8.0)
    assert not h.v().gcs_failsafe
    assert h.v().mode.name == "GUIDED"


def test_rtl_returns_home_lands_and_disarms() -> None:
    h = Harness(flavour="ardupilot", params={"RTL_ALT": 500})
    h.run(0.2)
    h.fly_to(2.0)
    h.run(4.0, lambda: h.velocity(2.0, 1.0, 0.0))
    assert h.command(MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH) == ACCEPTED
    peak = [0.0]
    h.run_until(
        lambda: peak.__setitem__(0, max(peak[0], -h.v().truth().pos_ned[2])) or not h.v().armed,
        60.0,
    )
    truth = h.v().truth()
    assert peak[0] == pytest.approx(5.0, abs=0.2)  # climbed to RTL_ALT first
    assert math.hypot(*truth.pos_ned[:2]) < 1.0
    assert not truth.flying


def test_battery_failsafe_lands_and_is_reported() -> None:
    h = Harness(flavour="px4")
    h.run(0.2)
    h.fly_to(3.0)
    h.v().inject_battery_failsafe()
    h.run(0.2)
    assert h.v().mode.name == "AUTO.LAND"
    assert any(t.startswith("Low battery") for t in h.texts())
    h.run(1.5)
    status = h.v()
    assert status.battery_low
    assert status.system_status(h.now) == MAV.MAV_STATE_CRITICAL
    h.run_until(lambda: not h.v().armed, 20.0)


def test_gps_loss_in_flight_lands_and_stops_global_position() -> None:
    h = Harness(flavour="ardupilot")
    h.run(0.2)
    h.command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 1e5)
    h.fly_to(3.0)
    h.fleet.set_gps(0, GpsFault.NO_FIX)
    assert h.v().mode.name == "LAND"
    before = len(h.sent("GLOBAL_POSITION_INT"))
    h.run(1.0)
    assert len(h.sent("GLOBAL_POSITION_INT")) == before
    h.run_until(lambda: not h.v().armed, 20.0)


def test_degraded_gps_is_noisy_and_flagged_but_keeps_position() -> None:
    h = Harness(flavour="ardupilot", seed=7)
    h.run(0.2)
    for msg_id in (MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED, MAV.MAVLINK_MSG_ID_EKF_STATUS_REPORT):
        h.command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e5)
    h.fleet.set_gps(0, GpsFault.DEGRADED)
    h.run(5.0)
    xs = [m.x for m in h.sent("LOCAL_POSITION_NED")[-20:]]
    assert max(xs) - min(xs) > 1.0  # several metres of noise on a vehicle standing still
    assert h.v().truth().pos_ned == (0.0, 0.0, 0.0)
    assert h.sent("EKF_STATUS_REPORT")[-1].flags & MAV.EKF_GPS_GLITCHING


def test_forced_disarm_in_flight_makes_the_vehicle_fall() -> None:
    h = Harness(flavour="px4")
    h.run(0.2)
    h.fly_to(5.0)
    disarm = MAV.MAV_CMD_COMPONENT_ARM_DISARM
    assert h.command(disarm, 0) == MAV.MAV_RESULT_TEMPORARILY_REJECTED
    assert h.command(disarm, 0, 21196) == ACCEPTED
    h.run_until(lambda: h.v().truth().pos_ned[2] >= 0.0, 5.0)
    assert h.v().nav.value == "falling"


def test_parameters_reject_bad_values_and_echo_what_is_in_force() -> None:
    h = Harness(flavour="ardupilot")
    h.run(0.2)
    listing = h.send(MAV.MAVLink_param_request_list_message(1, 1))
    assert [m.param_index for m in listing] == list(range(len(listing)))
    assert {m.param_count for m in listing} == {len(listing)}
    (echo,) = h.send(MAV.MAVLink_param_set_message(1, 1, b"GUID_TIMEOUT", 99.0, 9))
    assert echo.param_value == 3.0  # out of range (0.1..5): unchanged
    (echo,) = h.send(MAV.MAVLink_param_set_message(1, 1, b"GUID_TIMEOUT", math.nan, 9))
    assert echo.param_value == 3.0
    assert h.send(MAV.MAVLink_param_set_message(1, 1, b"NO_SUCH_PARAM", 1.0, 9)) == []
    assert h.v().counters.params_rejected == 3
    (echo,) = h.send(MAV.MAVLink_param_set_message(1, 1, b"WPNAV_SPEED", 500.0, 9))
    assert echo.param_value == 500.0
    assert h.v().tuning.limits.speed_xy_m_s == 5.0


def test_px4_integer_parameters_travel_bytewise() -> None:
    h = Harness(flavour="px4")
    h.run(0.2)
    wire = struct.unpack("<f", struct.pack("<i", 2))[0]
    (echo,) = h.send(MAV.MAVLink_param_set_message(1, 1, b"NAV_DLL_ACT", wire, 6))
    assert struct.unpack("<i", struct.pack("<f", echo.param_value))[0] == 2
    assert h.v().tuning.gcs_action.value == "rtl"


def test_heartbeat_fields_follow_each_autopilot() -> None:
    ap = Harness(flavour="ardupilot")
    ap.run(0.2)
    ap.fly_to(2.0)
    ap.run(1.0)
    hb = ap.sent("HEARTBEAT")[-1]
    assert (hb.autopilot, hb.type, hb.custom_mode, hb.base_mode) == (3, 2, GUIDED, 217)
    assert hb.system_status == MAV.MAV_STATE_ACTIVE
    px4 = Harness(flavour="px4")
    px4.run(0.2)
    px4.velocity(0.0, 0.0, 0.0)
    px4.command(MAV.MAV_CMD_DO_SET_MODE, 1, 6, 0)
    px4.run(1.0, lambda: px4.velocity(0.0, 0.0, 0.0))
    hb = px4.sent("HEARTBEAT")[-1]
    assert (hb.autopilot, hb.custom_mode) == (MAV.MAV_AUTOPILOT_PX4, OFFBOARD_PX4)


def test_each_vehicle_has_its_own_uid_and_answers_capability_requests() -> None:
    h = Harness(flavour="px4", count=3)
    h.run(0.2)
    uids = set()
    for i in range(3):
        replies = h.send(
            MAV.MAVLink_command_long_message(i + 1, 1, 520, 0, 1, 0, 0, 0, 0, 0, 0), index=i
        )
        (version,) = [m for m in replies if m.get_type() == "AUTOPILOT_VERSION"]
        assert version.capabilities & MAV.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        uids.add(version.uid)
    assert len(uids) == 3


def test_the_mission_is_empty_but_answered() -> None:
    h = Harness(flavour="ardupilot")
    h.run(0.2)
    (count,) = h.send(MAV.MAVLink_mission_request_list_message(1, 1, 0))
    assert count.count == 0
    assert count.target_system == 255
    (ack,) = h.send(MAV.MAVLink_mission_count_message(1, 1, 5, 0))
    assert ack.type == MAV.MAV_MISSION_NO_SPACE
    (ack,) = h.send(MAV.MAVLink_mission_clear_all_message(1, 1, 0))
    assert ack.type == MAV.MAV_MISSION_ACCEPTED
    assert h.command(MAV.MAV_CMD_DO_SET_MODE, 1, 3) == MAV.MAV_RESULT_FAILED  # AUTO: no mission


def test_local_position_is_relative_to_each_vehicles_own_origin() -> None:
    h = Harness(flavour="px4", count=2, spacing_m=10.0, layout="line")
    h.run(1.5)
    a, b = (h.sent("LOCAL_POSITION_NED", i)[-1] for i in (0, 1))
    assert (a.x, a.y, b.x, b.y) == (0.0, 0.0, 0.0, 0.0)
    ga, gb = (h.sent("GLOBAL_POSITION_INT", i)[-1] for i in (0, 1))
    e, n, _ = pymap3d.geodetic2enu(
        gb.lat * 1e-7, gb.lon * 1e-7, gb.alt * 1e-3, ga.lat * 1e-7, ga.lon * 1e-7, ga.alt * 1e-3
    )
    assert e == pytest.approx(10.0, abs=0.02)
    assert n == pytest.approx(0.0, abs=0.02)


def test_streams_follow_requests_and_groups() -> None:
    h = Harness(flavour="ardupilot")
    h.run(0.2)
    h.send(MAV.MAVLink_request_data_stream_message(1, 1, MAV.MAV_DATA_STREAM_POSITION, 5, 1))
    h.run(2.0)
    assert len(h.sent("GLOBAL_POSITION_INT")) in (10, 11)  # 5 Hz for 2 s, phase-shifted
    assert len(h.sent("LOCAL_POSITION_NED")) in (10, 11)
    gpi = MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
    assert h.command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, -1) == ACCEPTED
    assert h.command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, 1000) == ACCEPTED  # 1 kHz: clamped
    assert h.v().streams.interval(gpi) == 0.02
    assert h.command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, 60000, 1e5) == MAV.MAV_RESULT_DENIED
    assert h.command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, math.nan, 1e5) == MAV.MAV_RESULT_DENIED
    assert h.command(12345) == MAV.MAV_RESULT_UNSUPPORTED


def test_takeoff_altitude_defaults_per_flavour() -> None:
    px4 = Harness(flavour="px4", params={"MIS_TAKEOFF_ALT": 3.5})
    px4.run(0.2)
    px4.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    nan_alt = (0, 0, 0, 0, 0, 0, math.nan)
    assert px4.command(MAV.MAV_CMD_NAV_TAKEOFF, *nan_alt) == ACCEPTED  # MIS_TAKEOFF_ALT
    assert "Using default takeoff altitude: 3.5 m" in px4.texts()
    px4.run_until(lambda: px4.v().nav.value == "hold", 10.0)
    assert -px4.v().truth().pos_ned[2] == pytest.approx(3.5, abs=0.15)
    ap = Harness(flavour="ardupilot")
    ap.run(0.2)
    ap.command(MAV.MAV_CMD_DO_SET_MODE, 1, GUIDED)
    ap.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ap.command(MAV.MAV_CMD_NAV_TAKEOFF, *nan_alt) == MAV.MAV_RESULT_DENIED


def test_px4_reads_the_takeoff_altitude_as_amsl() -> None:
    h = Harness(flavour="px4", origin=(47.397742, 8.545594, 488.0))
    h.run(0.2)
    v = h.v()
    assert v.truth().alt_amsl_m == pytest.approx(488.0)
    assert h.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    # 4 m, read as an altitude AMSL: below the vehicle, so it stays where it is, armed, in Hold.
    assert h.command(MAV.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 4.0) == ACCEPTED
    assert h.texts()[-1] == "Already higher than takeoff altitude"
    assert (v.mode.name, v.nav.value, v.armed) == ("AUTO.LOITER", "ground", True)
    h.run(1.0)
    assert v.truth().pos_ned[2] == 0.0
    # 492 m AMSL: 4 m above this home.
    assert h.command(MAV.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 492.0) == ACCEPTED
    assert v.mode.name == "AUTO.TAKEOFF"
    h.run_until(lambda: v.nav.value == "hold", 10.0)
    assert v.mode.name == "AUTO.LOITER"
    assert v.truth().alt_amsl_m == pytest.approx(492.0, abs=0.15)
    assert h.command(MAV.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, math.inf) == MAV.MAV_RESULT_DENIED


def test_runs_are_deterministic_for_a_seed() -> None:
    def trace(seed: int) -> list[tuple]:
        h = Harness(flavour="ardupilot", seed=seed, pos_noise_m=0.5, count=2)
        h.run(0.2)
        for i in range(2):
            h.command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, 32, 1e5, index=i)
        h.fly_to(2.0, index=1)
        h.run(2.0, lambda: h.velocity(0.5, 0.5, 0.0, index=1))
        return [
            (m.time_boot_ms, m.x, m.y, m.z)
            for i in range(2)
            for m in h.sent("LOCAL_POSITION_NED", i)
        ]

    assert trace(3) == trace(3)
    assert trace(3) != trace(4)


def test_a_message_interval_that_message_interval_cannot_report_is_denied() -> None:
    """Found by `bench.fuzz` (b): 1e10 us was accepted, and the MESSAGE_INTERVAL answering the
    next GET_MESSAGE_INTERVAL then failed to pack (int32), raising out of the receive path."""
    h = Harness(flavour="ardupilot")
    h.run(0.2)
    gpi = MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
    for too_long in (2.0**31, 1e10, 3e38):
        assert h.command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, too_long) == MAV.MAV_RESULT_DENIED
    assert h.v().streams.interval(gpi) is None  # unchanged: not streamed until asked
    assert h.command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, 2e9) == ACCEPTED  # 33 min
    replies = h.send(MAV.MAVLink_command_long_message(1, 1, MAV.MAV_CMD_GET_MESSAGE_INTERVAL,
                                                      0, gpi, 0, 0, 0, 0, 0, 0))  # fmt: skip
    (interval,) = [m for m in replies if m.get_type() == "MESSAGE_INTERVAL"]
    assert interval.interval_us == 2_000_000_000
    assert Packer(1, 1).pack(interval) is not None


def test_px4_refuses_a_takeoff_altitude_more_than_a_kilometre_from_home() -> None:
    """Found by `bench.fuzz` (b): param7 = -1e9 m AMSL was "already higher than the takeoff
    altitude" and switched an armed vehicle on the ground from POSCTL to AUTO.LOITER."""
    h = Harness(flavour="px4")
    h.run(0.2)
    v = h.v()
    assert h.command(MAV.MAV_CMD_DO_SET_MODE, 1, 3) == ACCEPTED  # POSCTL
    assert h.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    home = v.truth().alt_amsl_m
    for absurd in (-1e9, home - 1001.0, home + 1001.0):
        assert h.command(MAV.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, absurd) == (
            MAV.MAV_RESULT_DENIED)  # fmt: skip
        assert (v.mode.name, v.nav.value, v.armed) == ("POSCTL", "ground", True)
    assert h.command(MAV.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, home - 999.0) == ACCEPTED
    assert v.mode.name == "AUTO.LOITER"  # a kilometre down is still an altitude: already higher
