"""Readiness as each autopilot means it, on the words real SITL sends (2026-12-16).

PX4 SITL (SIH, main of 2026-03) ready on the ground: SYS_STATUS present 0x0300402f, enabled
0x0301402f, health 0x1320c83f (PREARM in health only); ESTIMATOR_STATUS flags 0x3ff (with
CONST_POS_MODE: EKF2 raises it at rest). ArduCopter SITL (4.7.0-dev) ready: present 0x5371fc2f,
enabled 0x52619c2f, health 0x57719c2f; EKF_STATUS_REPORT flags 0x33f. The rule every vehicle
used to get (PREARM present, enabled and healthy; CONST_POS_MODE clear) kept PX4 on the ground.
"""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from vehicle_states import ARDUPILOT_READY, PX4_READY, place

from groundstation.vehicles.autopilots import PX4, ArduPilot
from groundstation.vehicles.autopilots.base import PLACEMENT
from groundstation.vehicles.fleet import VehicleState

MAV = mavlink2


def state(words: tuple[int, int, int, int]) -> VehicleState:
    v = place(VehicleState(1))
    v.sensors_present, v.sensors_enabled, v.sensors_health, v.estimator_flags = words
    return v


def test_px4_is_ready_on_what_px4_sends() -> None:
    assert PX4().health_problem(state(PX4_READY)) is None


def test_ardupilot_is_ready_on_what_ardupilot_sends() -> None:
    assert ArduPilot().health_problem(state(ARDUPILOT_READY)) is None


def test_each_reads_its_own_bits() -> None:
    # ArduPilot's rules on PX4's words: the PREARM bit is not "present", and CONST_POS_MODE is
    # set at rest. Both fail, which is what kept real PX4 on the ground.
    assert "PREARM" in ArduPilot().health_problem(state(PX4_READY))
    v = state(PX4_READY)
    v.sensors_present |= MAV.MAV_SYS_STATUS_PREARM_CHECK
    v.sensors_enabled |= MAV.MAV_SYS_STATUS_PREARM_CHECK
    assert "EKF" in ArduPilot().health_problem(v)
    # ArduCopter in constant-position mode has no GPS yet (it refuses the takeoff).
    waiting = state(ARDUPILOT_READY)
    waiting.estimator_flags |= MAV.EKF_CONST_POS_MODE
    assert "EKF" in ArduPilot().health_problem(waiting)
    # PX4 without the PREARM health bit, or without an absolute position, is not ready.
    no_prearm = state(PX4_READY)
    no_prearm.sensors_health &= ~MAV.MAV_SYS_STATUS_PREARM_CHECK
    assert "PREARM" in PX4().health_problem(no_prearm)
    no_position = state(PX4_READY)
    no_position.estimator_flags &= ~MAV.ESTIMATOR_POS_HORIZ_ABS
    assert "ESTIMATOR_STATUS" in PX4().health_problem(no_position)


@pytest.mark.parametrize("autopilot", [PX4(), ArduPilot()])
def test_the_telemetry_must_be_complete_and_agree(autopilot) -> None:
    words = PX4_READY if autopilot.name == "px4" else ARDUPILOT_READY
    for missing in (MAV.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, MAV.MAVLINK_MSG_ID_HOME_POSITION,
                    MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT):  # fmt: skip
        v = state(words)
        del v.msg_seen[missing]
        name = MAV.mavlink_map[missing].msgname
        assert autopilot.health_problem(v) == f"no {name} yet"
    v = state(words)
    v.lat_e7 += 450  # the global solution 5 m north of the local one (1e-7 deg: 1.1 cm)
    assert "disagree by 5.0 m" in autopilot.health_problem(v)
    v.lat_e7 -= 225  # 2.5 m north, 1.4 m up: within 3 m (PX4 SIH's altitude jumps 1.4 m)
    v.alt_mm += 1400
    assert autopilot.health_problem(v) is None


def test_each_asks_for_what_it_reports_its_accuracy_in() -> None:
    assert MAV.MAVLINK_MSG_ID_GPS_RAW_INT in ArduPilot().stream_rates(10.0)
    assert MAV.MAVLINK_MSG_ID_GPS_RAW_INT not in PX4().stream_rates(10.0)
    for autopilot in (PX4(), ArduPilot()):
        rates = autopilot.stream_rates(10.0)
        assert rates[MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED] == 10.0  # the position source
        assert rates[MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT] < 10.0
        # Placement is requested once (MAV_CMD_REQUEST_MESSAGE): PX4 sends the origin on change.
        assert not set(PLACEMENT) & set(rates)
