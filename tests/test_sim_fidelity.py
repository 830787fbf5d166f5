"""The emulator against what real SITL sent a ground station (measured 2026-12-16).

PX4 SITL (SIH quadx, main of 2026-03-02) on its onboard link, UDP 14540; ArduCopter SITL
(4.7.0-dev, 90700977c5) on SERIAL0. `../shared/tools/fidelity_diff.py` compares the two live;
these tests pin the facts a ground station acts on, so that a change that loses one fails here.
"""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from test_sim_vehicle_core import Harness

from sim_vehicle.layout import home_positions

MAV = mavlink2
PREARM = MAV.MAV_SYS_STATUS_PREARM_CHECK
LOITER, LAND = (4, 3), (4, 6)  # PX4 (main, sub) modes


def last(h: Harness, msg_type: str, index: int = 0):
    return h.sent(msg_type, index)[-1]


def rate(h: Harness, msg_type: str, seconds: float) -> float:
    before = len(h.sent(msg_type))
    h.run(seconds)
    return (len(h.sent(msg_type)) - before) / seconds


def test_px4_ready_on_the_ground_sends_what_sitl_sends() -> None:
    h = Harness(flavour="px4", boot_time_s=2.0)
    h.run(0.5)  # booting: no position yet, so AUTO.LOITER cannot be armed in
    assert not last(h, "SYS_STATUS").onboard_control_sensors_health & PREARM
    h.run(3.0)
    s = last(h, "SYS_STATUS")
    assert (s.onboard_control_sensors_present, s.onboard_control_sensors_enabled,
            s.onboard_control_sensors_health) == (0x0300402F, 0x0301402F, 0x1320C83F)  # fmt: skip
    e = last(h, "ESTIMATOR_STATUS")
    assert e.flags == 0x3FF  # CONST_POS_MODE included: EKF2's vehicle_at_rest
    assert (e.pos_horiz_accuracy, e.pos_vert_accuracy) == pytest.approx((0.29, 0.06))
    g = last(h, "GPS_RAW_INT")
    assert (g.h_acc, g.v_acc) == (900, 1780)
    # The PREARM health bit is the arming report for the current mode: not in AUTO.LAND.
    assert h.command(MAV.MAV_CMD_DO_SET_MODE, 1, *LAND) == MAV.MAV_RESULT_ACCEPTED
    h.run(0.5)
    assert not last(h, "SYS_STATUS").onboard_control_sensors_health & PREARM


def test_px4_leaves_constant_position_mode_in_flight() -> None:
    h = Harness(flavour="px4")
    h.run(1.0)
    h.fly_to(3.0)
    h.run(1.0)
    assert last(h, "ESTIMATOR_STATUS").flags == 0x3FF & ~MAV.ESTIMATOR_CONST_POS_MODE


def test_ardupilot_ready_words_and_home_announced_once_set_and_again_at_arming() -> None:
    h = Harness(flavour="ardupilot", boot_time_s=4.0)
    h.run(2.0)
    assert h.sent("HOME_POSITION") == []
    assert h.sent("GPS_GLOBAL_ORIGIN") == []
    h.run(2.5)  # the EKF uses GPS at 4 s: home and origin are set and sent, unasked
    assert len(h.sent("HOME_POSITION")) == 1
    assert len(h.sent("GPS_GLOBAL_ORIGIN")) == 1
    home, origin = last(h, "HOME_POSITION"), last(h, "GPS_GLOBAL_ORIGIN")
    assert (home.latitude, home.longitude) == (origin.latitude, origin.longitude)
    assert (home.x, home.y, home.z) == (0.0, 0.0, 0.0)  # home in the local frame: the origin
    h.command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MAV.MAVLINK_MSG_ID_SYS_STATUS, 500_000)
    h.command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MAV.MAVLINK_MSG_ID_GPS_RAW_INT, 500_000)
    h.run(1.0)
    s = last(h, "SYS_STATUS")
    assert (s.onboard_control_sensors_present, s.onboard_control_sensors_enabled,
            s.onboard_control_sensors_health) == (0x5371FC2F, 0x52619C2F, 0x57719C2F)  # fmt: skip
    g = last(h, "GPS_RAW_INT")
    assert (g.h_acc, g.v_acc) == (300, 300)
    assert h.command(MAV.MAV_CMD_DO_SET_MODE, 1, 4) == MAV.MAV_RESULT_ACCEPTED
    assert h.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1) == MAV.MAV_RESULT_ACCEPTED
    assert len(h.sent("HOME_POSITION")) == 2  # home is set again where it arms
    assert len(h.sent("GPS_GLOBAL_ORIGIN")) == 1


def test_px4_onboard_link_streams_its_defaults_until_asked_for_less() -> None:
    h = Harness(flavour="px4")
    h.run(1.0)
    # SITL, unasked (Hz): ATTITUDE 98.5, HIGHRES_IMU 49.2, ATTITUDE_QUATERNION 49.2,
    # GLOBAL_POSITION_INT 49.2, LOCAL_POSITION_NED 29.5, ODOMETRY 29.5, seven at 9.8.
    # The emulator's physics runs at 50 Hz, so ATTITUDE's 100 Hz is 50 here.
    sitl = {"HIGHRES_IMU": 49.2, "ATTITUDE_QUATERNION": 49.2, "GLOBAL_POSITION_INT": 49.2,
            "LOCAL_POSITION_NED": 29.5, "ODOMETRY": 29.5, "ALTITUDE": 9.8, "VFR_HUD": 9.9,
            "TIMESYNC": 9.8, "SERVO_OUTPUT_RAW": 9.8, "GPS_RAW_INT": 7.9, "SYS_STATUS": 4.9,
            "EXTENDED_SYS_STATE": 4.9, "ESTIMATOR_STATUS": 1.0, "HOME_POSITION": 0.5}  # fmt: skip
    for msg_type, hz in sitl.items():
        assert rate(h, msg_type, 4.0) == pytest.approx(hz, rel=0.1), msg_type
    assert rate(h, "ATTITUDE", 2.0) == pytest.approx(50.0, rel=0.05)
    for msg_id in (MAV.MAVLINK_MSG_ID_ATTITUDE, MAV.MAVLINK_MSG_ID_HIGHRES_IMU):
        assert h.command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, -1) == MAV.MAV_RESULT_ACCEPTED
    h.command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 500_000)
    assert rate(h, "ATTITUDE", 2.0) == 0.0
    assert rate(h, "HIGHRES_IMU", 2.0) == 0.0
    assert rate(h, "GLOBAL_POSITION_INT", 4.0) == pytest.approx(2.0, rel=0.15)


@pytest.mark.parametrize("seed", [0, 3])
def test_alt_jitter_moves_home_and_relative_altitudes_in_flight_not_the_local_solution(
    seed,
) -> None:
    """SIH: PX4's in-flight home-altitude correction moved HOME_POSITION, and relative_alt and
    ALTITUDE.altitude_relative with it, between levels 1.1-1.9 m apart every few tenths of a
    second, while LOCAL_POSITION_NED.z and the AMSL altitude moved by centimetres."""
    h = Harness(flavour="px4", alt_jitter_m=1.3, seed=seed)
    h.run(2.0)
    on_ground = [m.relative_alt for m in h.sent("GLOBAL_POSITION_INT")]
    assert max(on_ground) - min(on_ground) < 10  # mm: no jumps on the ground
    h.fly_to(5.0)
    h.run(3.0)
    start = len(h.sent("GLOBAL_POSITION_INT"))
    local_start = len(h.sent("LOCAL_POSITION_NED"))
    altitude_start = len(h.sent("ALTITUDE"))
    h.run(10.0)
    rel = np.array([m.relative_alt for m in h.sent("GLOBAL_POSITION_INT")[start:]]) / 1000.0
    z = np.array([m.z for m in h.sent("LOCAL_POSITION_NED")[local_start:]])
    steps = np.abs(np.diff(rel))
    jumps = steps[steps > 0.5]
    assert len(jumps) >= 20  # every 0.1-0.5 s over 10 s
    assert jumps == pytest.approx(1.3, abs=0.05)
    assert np.abs(np.diff(z)).max() < 0.01
    altitude = np.array([m.altitude_relative for m in h.sent("ALTITUDE")[altitude_start:]])
    assert np.abs(np.diff(altitude)).max() == pytest.approx(1.3, abs=0.05)
    amsl = np.array([m.alt for m in h.sent("GLOBAL_POSITION_INT")[start:]]) / 1000.0
    assert np.abs(np.diff(amsl)).max() < 0.01
    homes = {m.altitude for m in h.sent("HOME_POSITION")[-5:]}
    assert len(homes) > 1  # HOME_POSITION moves with it (0.5 Hz)


def test_homes_may_be_one_point() -> None:
    homes = home_positions((-35.36, 149.16, 584.0), 5, 0.0, "grid")
    assert np.all(homes == homes[0])
    h = Harness(flavour="ardupilot", count=3, spacing_m=0.0)
    assert len({v.origin for v in h.fleet.vehicles}) == 1


def test_px4_sends_its_origin_once_and_when_asked_never_as_a_stream() -> None:
    """SITL: GPS_GLOBAL_ORIGIN once at link start (its stream sends on updates only), and on
    MAV_CMD_REQUEST_MESSAGE; a ground station that waits for it as a stream waits for ever."""
    h = Harness(flavour="px4", boot_time_s=1.0)
    h.run(1.5)
    assert len(h.sent("GPS_GLOBAL_ORIGIN")) == 1
    origin = MAV.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN
    assert h.command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, origin, 500_000) == MAV.MAV_RESULT_ACCEPTED
    h.run(3.0)
    assert len(h.sent("GPS_GLOBAL_ORIGIN")) == 1
    assert h.command(MAV.MAV_CMD_REQUEST_MESSAGE, origin) == MAV.MAV_RESULT_ACCEPTED
    assert len(h.sent("GPS_GLOBAL_ORIGIN")) == 2


def test_velocity_bias_moves_a_vehicle_its_velocity_reports_do_not_show() -> None:
    """SIH: the 1 s means of true minus estimated horizontal velocity were 0.25 m/s (median) and
    0.6 m/s (95th percentile) over five vehicles, while the position estimate stayed true."""
    h = Harness(flavour="px4", velocity_bias_m_s=0.25, seed=5, count=3)
    h.run(1.0)
    for i in range(3):
        h.fly_to(3.0, index=i)
    # OFFBOARD, commanded to hover: any motion is the bias.
    rows = []
    for _ in range(1200):  # 120 s; setpoints at 10 Hz
        for i in range(3):
            h.velocity(0.0, 0.0, 0.0, index=i)
        if h.v(0).mode.name != "OFFBOARD":
            for i in range(3):
                h.command(MAV.MAV_CMD_DO_SET_MODE, 1, 6, index=i)
        h.run(0.1)
        rows.append([(h.v(i).truth().pos_ned, h.sent("LOCAL_POSITION_NED", i)[-1])
                     for i in range(3)])  # fmt: skip
    errors = []
    for i in range(3):
        true = np.array([r[i][0] for r in rows])
        local = np.array([(r[i][1].x, r[i][1].y, r[i][1].z) for r in rows])
        reported_v = np.array([(r[i][1].vx, r[i][1].vy) for r in rows])
        np.testing.assert_allclose(local, true, atol=0.1)  # positions stay true
        for k in range(50, len(rows) - 10, 5):
            moved = (true[k + 10, :2] - true[k, :2]) / 1.0
            errors.append(np.hypot(*(moved - reported_v[k : k + 10].mean(axis=0))))
    assert 0.15 < np.median(errors) < 0.35
    assert 0.4 < np.percentile(errors, 95) < 0.8
