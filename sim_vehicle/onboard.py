"""Messages PX4's onboard link streams by default that a ground station rarely uses.

They are built from the same step snapshot as the rest of the telemetry, with plausible values,
so that the load a ground station sees before it asks for less is the real one: PX4 SITL's
onboard (API/offboard) link sent about 400 messages/s per vehicle unasked (ATTITUDE 100 Hz;
HIGHRES_IMU, ATTITUDE_QUATERNION and GLOBAL_POSITION_INT 50 Hz; LOCAL_POSITION_NED and
ODOMETRY 30 Hz; seven more at 10 Hz).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from protocols.mavlink.codec import MAVLinkMessage
from sim_vehicle.dynamics import GRAVITY_M_S2
from sim_vehicle.snapshot import Snapshot

if TYPE_CHECKING:
    from sim_vehicle.vehicle import Vehicle

MAV = mavlink2
_SEA_LEVEL_HPA = 1013.25
_NAN = math.nan
_IDLE_PWM, _HOVER_PWM = 900, 1500
#: Most a rangefinder looking down reads (m), as SIH's simulated one.
_RANGE_MAX_M = 40.0


def _pressure_hpa(alt_amsl_m: float) -> float:
    """International standard atmosphere below 11 km."""
    return _SEA_LEVEL_HPA * (1.0 - 2.25577e-5 * alt_amsl_m) ** 5.25588


def _quaternion(roll: float, pitch: float, yaw: float) -> list[float]:
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]  # fmt: skip


def altitude(v: Vehicle, now: float, snap: Snapshot) -> MAVLinkMessage | None:
    if not v.position_ok():
        return None
    i = v.body
    amsl, rel = snap.alt_mm[i] / 1000.0, snap.rel_alt_mm[i] / 1000.0
    return MAV.MAVLink_altitude_message(
        time_usec=v.time_boot_ms(now) * 1000, altitude_monotonic=amsl, altitude_amsl=amsl,
        altitude_local=-snap.z[i], altitude_relative=rel, altitude_terrain=_NAN,
        bottom_clearance=-snap.z[i],
    )  # fmt: skip


def highres_imu(v: Vehicle, now: float, snap: Snapshot) -> MAVLinkMessage:
    i = v.body
    pressure = _pressure_hpa(snap.alt_m[i])
    return MAV.MAVLink_highres_imu_message(
        time_usec=v.time_boot_ms(now) * 1000,
        xacc=-GRAVITY_M_S2 * math.sin(snap.pitch[i]), yacc=GRAVITY_M_S2 * math.sin(snap.roll[i]),
        zacc=-GRAVITY_M_S2, xgyro=0.0, ygyro=0.0, zgyro=snap.yawspeed[i],
        xmag=0.21, ymag=0.05, zmag=-0.52, abs_pressure=pressure, diff_pressure=0.0,
        pressure_alt=snap.alt_m[i], temperature=25.0, fields_updated=0x1FFF, id=0,
    )  # fmt: skip


def attitude_quaternion(v: Vehicle, now: float, snap: Snapshot) -> MAVLinkMessage:
    i = v.body
    q = _quaternion(snap.roll[i], snap.pitch[i], snap.yaw[i])
    return MAV.MAVLink_attitude_quaternion_message(
        time_boot_ms=v.time_boot_ms(now), q1=q[0], q2=q[1], q3=q[2], q4=q[3], rollspeed=0.0,
        pitchspeed=0.0, yawspeed=snap.yawspeed[i], repr_offset_q=[0.0, 0.0, 0.0, 0.0],
    )  # fmt: skip


def attitude_target(v: Vehicle, now: float, snap: Snapshot) -> MAVLinkMessage:
    i = v.body
    return MAV.MAVLink_attitude_target_message(
        time_boot_ms=v.time_boot_ms(now), type_mask=0,
        q=_quaternion(snap.roll[i], snap.pitch[i], snap.yaw[i]), body_roll_rate=0.0,
        body_pitch_rate=0.0, body_yaw_rate=snap.yawspeed[i], thrust=0.5 if v.flying else 0.0,
    )  # fmt: skip


def odometry(v: Vehicle, now: float, snap: Snapshot) -> MAVLinkMessage | None:
    if not v.home_set:
        return None
    i = v.body
    unknown = [_NAN] + [0.0] * 20
    return MAV.MAVLink_odometry_message(
        time_usec=v.time_boot_ms(now) * 1000, frame_id=MAV.MAV_FRAME_LOCAL_NED,
        child_frame_id=MAV.MAV_FRAME_BODY_FRD, x=snap.x[i], y=snap.y[i], z=snap.z[i],
        q=_quaternion(snap.roll[i], snap.pitch[i], snap.yaw[i]), vx=snap.vx[i], vy=snap.vy[i],
        vz=snap.vz[i], rollspeed=0.0, pitchspeed=0.0, yawspeed=snap.yawspeed[i],
        pose_covariance=unknown, velocity_covariance=unknown, reset_counter=0,
        estimator_type=MAV.MAV_ESTIMATOR_TYPE_AUTOPILOT, quality=100,
    )  # fmt: skip


def position_target_local_ned(v: Vehicle, now: float, _snap: Snapshot) -> MAVLinkMessage:
    vn, ve, vd = (float(x) for x in v.dyn.vel_sp[v.body])
    return MAV.MAVLink_position_target_local_ned_message(
        time_boot_ms=v.time_boot_ms(now), coordinate_frame=MAV.MAV_FRAME_LOCAL_NED,
        type_mask=0x0DC7, x=0.0, y=0.0, z=0.0, vx=vn, vy=ve, vz=vd, afx=0.0, afy=0.0, afz=0.0,
        yaw=0.0, yaw_rate=0.0,
    )  # fmt: skip


def servo_output_raw(v: Vehicle, now: float, _snap: Snapshot) -> MAVLinkMessage:
    pwm = _HOVER_PWM if v.flying else _IDLE_PWM
    return MAV.MAVLink_servo_output_raw_message(
        time_usec=(v.time_boot_ms(now) * 1000) & 0xFFFFFFFF, port=0, servo1_raw=pwm,
        servo2_raw=pwm, servo3_raw=pwm, servo4_raw=pwm, servo5_raw=0, servo6_raw=0,
        servo7_raw=0, servo8_raw=0,
    )  # fmt: skip


def timesync(_v: Vehicle, now: float, _snap: Snapshot) -> MAVLinkMessage:
    # PX4 asks its peer for the time (tc1 = 0) at this rate; a peer may answer.
    return MAV.MAVLink_timesync_message(tc1=0, ts1=int(now * 1e9))


def distance_sensor(v: Vehicle, now: float, snap: Snapshot) -> MAVLinkMessage:
    height = min(max(-snap.z[v.body], 0.1), _RANGE_MAX_M)
    return MAV.MAVLink_distance_sensor_message(
        time_boot_ms=v.time_boot_ms(now), min_distance=10, max_distance=int(_RANGE_MAX_M * 100),
        current_distance=round(height * 100), type=MAV.MAV_DISTANCE_SENSOR_LASER, id=0,
        orientation=MAV.MAV_SENSOR_ROTATION_PITCH_270, covariance=0,
    )  # fmt: skip


def scaled_pressure(v: Vehicle, now: float, snap: Snapshot) -> MAVLinkMessage:
    return MAV.MAVLink_scaled_pressure_message(
        time_boot_ms=v.time_boot_ms(now), press_abs=_pressure_hpa(snap.alt_m[v.body]),
        press_diff=0.0, temperature=2500,
    )  # fmt: skip


def mission_current(_v: Vehicle, _now: float, _snap: Snapshot) -> MAVLinkMessage:
    return MAV.MAVLink_mission_current_message(
        seq=0, total=0, mission_state=MAV.MISSION_STATE_NO_MISSION, mission_mode=0
    )


def vibration(v: Vehicle, now: float, _snap: Snapshot) -> MAVLinkMessage:
    level = 0.02 if v.flying else 0.0
    return MAV.MAVLink_vibration_message(
        time_usec=v.time_boot_ms(now) * 1000, vibration_x=level, vibration_y=level,
        vibration_z=level, clipping_0=0, clipping_1=0, clipping_2=0,
    )  # fmt: skip


BUILDERS = {
    MAV.MAVLINK_MSG_ID_ALTITUDE: altitude,
    MAV.MAVLINK_MSG_ID_HIGHRES_IMU: highres_imu,
    MAV.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: attitude_quaternion,
    MAV.MAVLINK_MSG_ID_ATTITUDE_TARGET: attitude_target,
    MAV.MAVLINK_MSG_ID_ODOMETRY: odometry,
    MAV.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: position_target_local_ned,
    MAV.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: servo_output_raw,
    MAV.MAVLINK_MSG_ID_TIMESYNC: timesync,
    MAV.MAVLINK_MSG_ID_DISTANCE_SENSOR: distance_sensor,
    MAV.MAVLINK_MSG_ID_SCALED_PRESSURE: scaled_pressure,
    MAV.MAVLINK_MSG_ID_MISSION_CURRENT: mission_current,
    MAV.MAVLINK_MSG_ID_VIBRATION: vibration,
}
