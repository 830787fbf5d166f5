"""Per-vehicle lifecycle (sans-I/O): health gates, launch steps per flavour, retries, failures.

The vehicle's state is written the way the fleet would write it from telemetry; commands leave
through a real CommandSender and come back with COMMAND_ACKs, with the mission time passed in.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from vehicle_states import place, set_height

from groundstation.vehicles.autopilots import PX4, ArduPilot, LaunchStep
from groundstation.vehicles.fleet import VehicleState
from groundstation.vehicles.lifecycle import LifecycleTimeouts, Phase, VehicleLifecycle
from protocols.mavlink.commands import CommandSender

MAV = mavlink2
ARMED = MAV.MAV_MODE_FLAG_SAFETY_ARMED
SENSORS = MAV.MAV_SYS_STATUS_PREARM_CHECK
GOOD_EKF = MAV.EKF_POS_HORIZ_ABS | MAV.EKF_ATTITUDE


def healthy_state(sysid: int = 1) -> VehicleState:
    v = VehicleState(sysid)
    v.sensors_present = v.sensors_enabled = v.sensors_health = SENSORS
    v.estimator_flags = GOOD_EKF
    place(v)
    v.landed_state = MAV.MAV_LANDED_STATE_ON_GROUND
    v.params.update(GUID_TIMEOUT=0.5, COM_OF_LOSS_T=0.5)  # as echoed by PARAM_VALUE
    return v


class Harness:
    """Drives one lifecycle tick by tick and answers its commands like an autopilot would."""

    def __init__(self, autopilot) -> None:
        timeouts = LifecycleTimeouts(arm_s=5.0, takeoff_s=10.0)
        self.sender = CommandSender(own_sysid=255)
        self.state = healthy_state()
        self.life = VehicleLifecycle(1, autopilot, 3.0, 10.0, 0.0, timeouts)
        self.t = 0.0
        self.commands: list[tuple[int, tuple[float, ...]]] = []

    def tick(self, answer: int | None = MAV.MAV_RESULT_ACCEPTED, dt: float = 0.1) -> list:
        self.t += dt
        self.life.step(self.t, self.state, self.sender)
        sent = []
        for _, msg in self.sender.poll(self.t):
            if msg.command == MAV.MAV_CMD_SET_MESSAGE_INTERVAL:
                self.sender.on_ack(ack(msg.command, 0), (1, 1), self.t)
                continue
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                      msg.param7)  # fmt: skip
            sent.append((msg.command, params))
            if answer is not None:
                self.sender.on_ack(ack(msg.command, answer), (1, 1), self.t)
        self.commands += sent
        return sent


def ack(command: int, result: int):
    return MAV.MAVLink_command_ack_message(command, result, 0, 0, 255, 190)


def test_waits_for_prearm_and_ekf_position_before_launching() -> None:
    h = Harness(ArduPilot())
    h.state.estimator_flags = GOOD_EKF | MAV.EKF_CONST_POS_MODE  # SITL before it uses GPS
    for _ in range(5):
        h.tick()
    assert h.life.phase is Phase.WAIT_HEALTHY
    assert "EKF" in h.life.describe()
    h.state.estimator_flags = GOOD_EKF
    h.state.sensors_health = 0
    h.tick()
    assert "PREARM" in h.life.describe()
    h.state.sensors_health = SENSORS
    h.tick()
    assert h.life.phase is Phase.READY
    h.life.launch(h.t)
    assert h.life.phase is Phase.LAUNCHING


def test_setpoint_timeout_is_set_before_launch() -> None:
    h = Harness(ArduPilot())
    h.state.params.clear()
    out = h.life.step(0.1, h.state, h.sender)
    (param,) = [m for m in out if m.get_type() == "PARAM_SET"]
    assert param.param_id == "GUID_TIMEOUT"
    assert param.param_value == 0.5
    assert h.life.step(0.5, h.state, h.sender) == []  # resent once per RETRY_S
    assert [m.get_type() for m in h.life.step(1.2, h.state, h.sender)] == ["PARAM_SET"]
    assert h.life.phase is Phase.READY
    h.life.launch(1.2)
    assert h.life.phase is Phase.READY  # not before the timeout is confirmed
    h.state.params["GUID_TIMEOUT"] = 0.5
    h.life.step(1.3, h.state, h.sender)
    assert h.life.configured
    h.life.launch(1.3)
    assert h.life.phase is Phase.LAUNCHING


def test_streams_are_requested_at_once() -> None:
    h = Harness(ArduPilot())
    h.life.step(0.0, h.state, h.sender)
    asked = [m.param1 for _, m in h.sender.poll(0.0)]
    assert asked == [MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED]  # then one at a time, queued
    assert h.life.streams.missing(0.0, h.state.seen)


def test_ardupilot_guided_arm_takeoff_with_retries_and_self_disarm() -> None:
    h = Harness(ArduPilot())
    h.tick()
    h.life.launch(h.t)
    (cmd,) = h.tick()
    assert cmd == (MAV.MAV_CMD_DO_SET_MODE, (1.0, 4.0, 0, 0, 0, 0, 0))
    assert h.tick() == []  # accepted; waiting for the heartbeat to show GUIDED
    h.state.custom_mode = 4
    (cmd,) = h.tick()
    assert cmd[0] == MAV.MAV_CMD_COMPONENT_ARM_DISARM
    assert cmd[1][0] == 1.0
    h.state.base_mode |= ARMED
    (cmd,) = h.tick(answer=MAV.MAV_RESULT_FAILED)  # EKF not ready: refused
    assert cmd[0] == MAV.MAV_CMD_NAV_TAKEOFF
    assert cmd[1][6] == 3.0
    assert h.tick(answer=MAV.MAV_RESULT_FAILED) == []  # retried only after RETRY_S
    retries = [c for _ in range(12) for c in h.tick(answer=MAV.MAV_RESULT_FAILED)]
    assert [c[0] for c in retries] == [MAV.MAV_CMD_NAV_TAKEOFF]
    h.state.base_mode &= ~ARMED  # the copter disarms itself after refused takeoffs
    (cmd,) = h.tick()
    assert cmd[0] == MAV.MAV_CMD_COMPONENT_ARM_DISARM
    assert h.life.launch_step is LaunchStep.ARM
    h.state.base_mode |= ARMED
    (cmd,) = h.tick()
    assert cmd[0] == MAV.MAV_CMD_NAV_TAKEOFF
    h.state.landed_state = MAV.MAV_LANDED_STATE_IN_AIR
    set_height(h.state, 1.5)
    h.tick()
    assert h.life.phase is Phase.LAUNCHING
    assert not h.life.wants_setpoints  # ArduCopter ignores setpoints before the takeoff ends
    set_height(h.state, 2.9)
    h.tick()
    assert h.life.phase is Phase.AIRBORNE
    assert h.life.wants_setpoints


def test_px4_streams_setpoints_before_offboard() -> None:
    h = Harness(PX4())
    h.tick()
    h.life.launch(h.t)
    (cmd,) = h.tick()
    assert cmd[0] == MAV.MAV_CMD_COMPONENT_ARM_DISARM
    h.state.base_mode |= ARMED
    (cmd,) = h.tick()
    assert cmd[0] == MAV.MAV_CMD_NAV_TAKEOFF
    assert math.isnan(cmd[1][6])  # PX4's own takeoff altitude; the climb to 3 m comes later
    h.state.custom_mode = (4 << 16) | (2 << 24)  # AUTO.TAKEOFF
    h.state.landed_state = MAV.MAV_LANDED_STATE_IN_AIR
    set_height(h.state, 2.5)
    h.tick()
    assert not h.life.wants_setpoints
    h.state.custom_mode = (4 << 16) | (3 << 24)  # AUTO.LOITER: takeoff complete
    h.tick()
    assert h.life.launch_step is LaunchStep.PRESTREAM
    assert h.life.wants_setpoints
    sent = [c for _ in range(12) for c in h.tick()]  # about 1 s of setpoints first
    assert [c[0] for c in sent] == [MAV.MAV_CMD_DO_SET_MODE]
    assert sent[0][1][:3] == (1.0, 6.0, 0.0)
    h.state.custom_mode = 6 << 16
    h.tick()
    assert h.life.phase is Phase.AIRBORNE
    assert PX4().mode_name(h.state.custom_mode) == "OFFBOARD"


def test_arm_refused_until_the_deadline_fails_clearly() -> None:
    h = Harness(ArduPilot())
    h.tick()
    h.life.launch(h.t)
    h.state.custom_mode = 4
    h.state.last_text = "PreArm: Hardware safety switch"
    for _ in range(70):
        h.tick(answer=MAV.MAV_RESULT_FAILED)
    assert h.life.phase is Phase.FAILED
    assert h.life.failure.startswith("arm refused for 5 s")
    assert "MAV_CMD_COMPONENT_ARM_DISARM -> FAILED" in h.life.failure
    assert "Hardware safety switch" in h.life.failure
    arms = [c for c in h.commands if c[0] == MAV.MAV_CMD_COMPONENT_ARM_DISARM]
    assert 4 <= len(arms) <= 6  # once per RETRY_S
    assert any("FAILED: arm refused" in e.text for e in h.life.events)


def test_leaving_guided_in_flight_re_engages_and_failsafe_modes_are_respected() -> None:
    h = Harness(ArduPilot())
    h.tick()
    h.life.launch(h.t)
    h.state.custom_mode = 4
    h.state.base_mode |= ARMED
    h.state.landed_state = MAV.MAV_LANDED_STATE_IN_AIR
    set_height(h.state, 3.0)
    h.tick()
    h.tick()
    assert h.life.phase is Phase.AIRBORNE
    h.state.custom_mode = 5  # LOITER (an RC pilot, say)
    h.tick()
    (cmd,) = h.tick()
    assert cmd[0] == MAV.MAV_CMD_DO_SET_MODE
    h.state.custom_mode = 4
    h.tick()
    assert h.life.phase is Phase.AIRBORNE
    h.state.custom_mode = 6  # RTL by the vehicle's own failsafe: not fought
    h.tick()
    assert h.life.phase is Phase.RETURNING
    assert h.tick() == []
    h.state.base_mode &= ~ARMED
    h.tick()
    assert h.life.phase is Phase.LANDED


def test_land_is_commanded_and_disarm_follows_if_the_vehicle_does_not() -> None:
    h = Harness(ArduPilot())
    h.life.phase = Phase.AIRBORNE
    h.state.custom_mode = 4
    h.state.base_mode |= ARMED
    h.life.land(h.t, h.sender)
    (cmd,) = h.tick()
    assert cmd == (MAV.MAV_CMD_DO_SET_MODE, (1.0, 9.0, 0, 0, 0, 0, 0))
    h.state.custom_mode = 9
    h.state.landed_state = MAV.MAV_LANDED_STATE_ON_GROUND
    sent = [c for _ in range(70) for c in h.tick()]
    assert (MAV.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, 0, 0, 0, 0, 0, 0)) in sent
    h.state.base_mode &= ~ARMED
    h.tick()
    assert h.life.phase is Phase.LANDED
