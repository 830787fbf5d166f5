"""PX4-like behaviour (modelled on PX4 v1.14/1.15 multicopter)."""

from __future__ import annotations

import math
from types import MappingProxyType

from sim_vehicle.dynamics import Limits
from sim_vehicle.flavours.base import (
    COMMON_CAPABILITIES,
    MAV,
    EstimatorFlags,
    EstimatorState,
    Event,
    FailsafeAction,
    Flavour,
    ModeKind,
    ModeSpec,
    SensorWords,
    SetpointLossAction,
    Tuning,
)
from sim_vehicle.params import INT32, REAL32, ParamSpec, ParamStore

# px4_custom_mode.h: custom_mode = main_mode << 16 | sub_mode << 24.
MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED = (
    1, 2, 3, 4, 5, 6, 7,
)  # fmt: skip
SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND = 2, 3, 4, 5, 6


def custom_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


# base_mode flags as PX4's get_mavlink_mode_state sets them.
_MANUAL = MAV.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
_STAB = _MANUAL | MAV.MAV_MODE_FLAG_STABILIZE_ENABLED
_POS = _STAB | MAV.MAV_MODE_FLAG_GUIDED_ENABLED
_AUTO = (
    MAV.MAV_MODE_FLAG_AUTO_ENABLED
    | MAV.MAV_MODE_FLAG_STABILIZE_ENABLED
    | MAV.MAV_MODE_FLAG_GUIDED_ENABLED
)

_DLL_ACTIONS = {
    0: FailsafeAction.NONE,
    1: FailsafeAction.HOLD,
    2: FailsafeAction.RTL,
    3: FailsafeAction.LAND,
}
_LOW_BAT_ACTIONS = {
    0: FailsafeAction.NONE,
    2: FailsafeAction.LAND,
    3: FailsafeAction.RTL,
}

_PARAMS = (
    ParamSpec("MAV_SYS_ID", 1, INT32, 1, 250),
    # Offboard setpoint timeout (s).
    ParamSpec("COM_OF_LOSS_T", 1.0, REAL32, 0.0, 60.0),
    ParamSpec("COM_DL_LOSS_T", 10, INT32, 5, 300),
    ParamSpec("NAV_DLL_ACT", 0, INT32, 0, 3),
    # PX4 leaves the capacity unset (-1); the emulator needs one to count charge.
    ParamSpec("BAT1_CAPACITY", 5000.0, REAL32, 1.0, 1_000_000.0),
    ParamSpec("BAT_LOW_THR", 0.15, REAL32, 0.12, 0.5),
    # PX4 ships with 0 (warn only); the emulator lands, so a battery fault is visible.
    ParamSpec("COM_LOW_BAT_ACT", 2, INT32, 0, 3),
    ParamSpec("MPC_XY_VEL_MAX", 12.0, REAL32, 0.0, 20.0),
    ParamSpec("MPC_Z_VEL_MAX_UP", 3.0, REAL32, 0.5, 8.0),
    ParamSpec("MPC_Z_VEL_MAX_DN", 1.5, REAL32, 0.5, 4.0),
    ParamSpec("MPC_ACC_HOR", 3.0, REAL32, 2.0, 15.0),
    ParamSpec("MPC_ACC_UP_MAX", 4.0, REAL32, 1.0, 15.0),
    ParamSpec("MPC_TKO_SPEED", 1.5, REAL32, 1.0, 5.0),
    ParamSpec("MIS_TAKEOFF_ALT", 2.5, REAL32, 0.0, 80.0),
    ParamSpec("MPC_LAND_SPEED", 0.7, REAL32, 0.6, 4.0),
    ParamSpec("MPC_LAND_ALT2", 5.0, REAL32, 0.0, 122.0),
    ParamSpec("RTL_RETURN_ALT", 60.0, REAL32, 0.0, 150.0),
    ParamSpec("COM_DISARM_PRFLT", 10.0, REAL32, -1.0, 20.0),
    ParamSpec("COM_DISARM_LAND", 2.0, REAL32, -1.0, 20.0),
)


class PX4Flavour(Flavour):
    name = "px4"
    autopilot = MAV.MAV_AUTOPILOT_PX4
    modes = (
        ModeSpec("MANUAL", custom_mode(MAIN_MANUAL), ModeKind.MANUAL, _MANUAL),
        ModeSpec("ALTCTL", custom_mode(MAIN_ALTCTL), ModeKind.MANUAL, _STAB),
        ModeSpec("POSCTL", custom_mode(MAIN_POSCTL), ModeKind.MANUAL, _POS, needs_position=True),
        ModeSpec(
            "AUTO.TAKEOFF",
            custom_mode(MAIN_AUTO, SUB_TAKEOFF),
            ModeKind.TAKEOFF,
            _AUTO,
            needs_position=True,
        ),
        ModeSpec(
            "AUTO.LOITER",
            custom_mode(MAIN_AUTO, SUB_LOITER),
            ModeKind.HOLD,
            _AUTO,
            needs_position=True,
        ),
        ModeSpec(
            "AUTO.MISSION",
            custom_mode(MAIN_AUTO, SUB_MISSION),
            ModeKind.MISSION,
            _AUTO,
            needs_position=True,
        ),
        ModeSpec(
            "AUTO.RTL",
            custom_mode(MAIN_AUTO, SUB_RTL),
            ModeKind.RTL,
            _AUTO,
            armable=False,
            needs_position=True,
        ),
        ModeSpec(
            "AUTO.LAND", custom_mode(MAIN_AUTO, SUB_LAND), ModeKind.LAND, _AUTO, armable=False
        ),
        ModeSpec("ACRO", custom_mode(MAIN_ACRO), ModeKind.MANUAL, _MANUAL),
        ModeSpec(
            "OFFBOARD", custom_mode(MAIN_OFFBOARD), ModeKind.GUIDED, _AUTO, needs_position=True
        ),
        ModeSpec("STABILIZED", custom_mode(MAIN_STABILIZED), ModeKind.MANUAL, _STAB),
    )
    boot_mode = "AUTO.LOITER"
    hold_mode = "AUTO.LOITER"
    land_mode = "AUTO.LAND"
    rtl_mode = "AUTO.RTL"
    takeoff_mode = "AUTO.TAKEOFF"
    after_takeoff_mode = "AUTO.LOITER"
    setpoints_on_ground = True
    # The onboard (API/offboard) link a ground station uses in SITL (UDP 14540 + i): PX4's
    # MAVLINK_MODE_ONBOARD defaults (mavlink_main.cpp) of the messages the emulator builds, Hz;
    # GPS_RAW_INT follows each GPS fix (SITL: 8 Hz), MISSION_CURRENT comes from the mission
    # service; GPS_GLOBAL_ORIGIN (1 Hz there) sends on change only. ATTITUDE's 100 Hz is capped
    # at the physics rate (50 Hz by default).
    default_streams = MappingProxyType(
        {
            MAV.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
            MAV.MAVLINK_MSG_ID_TIMESYNC: 10.0,
            MAV.MAVLINK_MSG_ID_HIGHRES_IMU: 50.0,
            MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
            MAV.MAVLINK_MSG_ID_ATTITUDE: 100.0,
            MAV.MAVLINK_MSG_ID_ALTITUDE: 10.0,
            MAV.MAVLINK_MSG_ID_DISTANCE_SENSOR: 10.0,
            MAV.MAVLINK_MSG_ID_ODOMETRY: 30.0,
            MAV.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
            MAV.MAVLINK_MSG_ID_ATTITUDE_TARGET: 10.0,
            MAV.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
            MAV.MAVLINK_MSG_ID_ESTIMATOR_STATUS: 1.0,
            MAV.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
            MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 50.0,
            MAV.MAVLINK_MSG_ID_GPS_RAW_INT: 8.0,
            MAV.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
            MAV.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
            MAV.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 10.0,
            MAV.MAVLINK_MSG_ID_SCALED_PRESSURE: 1.0,
            MAV.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 10.0,
            MAV.MAVLINK_MSG_ID_SYS_STATUS: 5.0,
            MAV.MAVLINK_MSG_ID_VFR_HUD: 10.0,
            MAV.MAVLINK_MSG_ID_VIBRATION: 0.5,
        }
    )
    data_stream_groups = MappingProxyType({})
    waits_for_client = False
    supports_signing = False
    param_bytewise = True
    sysid_param = "MAV_SYS_ID"
    parameters = _PARAMS
    gcs_failsafe_param_name = "NAV_DLL_ACT"
    gcs_failsafe_values = MappingProxyType(
        {
            FailsafeAction.NONE: 0,
            FailsafeAction.HOLD: 1,
            FailsafeAction.RTL: 2,
            FailsafeAction.LAND: 3,
        }
    )
    capabilities = COMMON_CAPABILITIES | MAV.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    # v1.15.0, FIRMWARE_VERSION_TYPE_OFFICIAL (255).
    flight_sw_version = (1 << 24) | (15 << 16) | 255
    # SITL, ready on the ground: present 0x0300402f, enabled 0x0301402f, health 0x1320c83f.
    sensor_words = SensorWords(present=0x0300402F, enabled=0x0301402F, health=0x1320C83F)
    vtol_state = MAV.MAV_VTOL_STATE_UNDEFINED
    estimator_msg_id = MAV.MAVLINK_MSG_ID_ESTIMATOR_STATUS
    # SITL on the ground: 0x3FF, every bit up to PRED_POS_HORIZ_ABS, CONST_POS_MODE included.
    const_pos_at_rest = True
    # SITL sent GPS_GLOBAL_ORIGIN once, at link start, and again only when asked
    # (MAV_CMD_REQUEST_MESSAGE): its stream sends on updates of the EKF origin only.
    announced_at_home = (MAV.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN,)
    announced_at_arming = ()
    on_change_only = frozenset({MAV.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN})
    # SITL on the ground: GPS_RAW_INT h_acc 900, v_acc 1780 mm; ESTIMATOR_STATUS
    # pos_horiz_accuracy 0.29 m, pos_vert_accuracy 0.06 m.
    gps_accuracy_m = (0.9, 1.78)
    estimator_accuracy_m = (0.29, 0.06)
    estimator_flags = EstimatorFlags(
        attitude=MAV.ESTIMATOR_ATTITUDE
        | MAV.ESTIMATOR_VELOCITY_VERT
        | MAV.ESTIMATOR_POS_VERT_ABS
        | MAV.ESTIMATOR_POS_VERT_AGL,
        horiz_abs=MAV.ESTIMATOR_VELOCITY_HORIZ
        | MAV.ESTIMATOR_POS_HORIZ_REL
        | MAV.ESTIMATOR_POS_HORIZ_ABS
        | MAV.ESTIMATOR_PRED_POS_HORIZ_REL
        | MAV.ESTIMATOR_PRED_POS_HORIZ_ABS,
        const_pos_mode=MAV.ESTIMATOR_CONST_POS_MODE,
        gps_glitch=MAV.ESTIMATOR_GPS_GLITCH,
    )
    # Commander answers TRANSITION_DENIED of an arm request with TEMPORARILY_REJECTED.
    arm_refused_result = MAV.MAV_RESULT_TEMPORARILY_REJECTED
    # Commander::arm refuses "Arming denied: calibrating" before any check that force skips; the
    # SYS_STATUS pre-arm bit comes from the health and arming checks, which still pass.
    arm_check_reason = "calibrating"
    forced_arm_skips_arm_checks = False
    disarm_refused_result = MAV.MAV_RESULT_TEMPORARILY_REJECTED
    takeoff_refused_result = MAV.MAV_RESULT_TEMPORARILY_REJECTED
    mode_refused_result = MAV.MAV_RESULT_TEMPORARILY_REJECTED
    status_texts = MappingProxyType(
        {
            Event.PREARM_FAILING: (MAV.MAV_SEVERITY_CRITICAL, "Preflight Fail: {detail}"),
            Event.EKF_USING_GPS: (MAV.MAV_SEVERITY_INFO, "EKF: GPS checks passed"),
            Event.ARMED: (MAV.MAV_SEVERITY_INFO, "Armed by external command"),
            Event.DISARMED: (MAV.MAV_SEVERITY_INFO, "Disarmed"),
            Event.ARM_REFUSED: (MAV.MAV_SEVERITY_CRITICAL, "Arming denied: {detail}"),
            Event.TAKEOFF_REFUSED: (MAV.MAV_SEVERITY_CRITICAL, "Takeoff denied: {detail}"),
            Event.TAKEOFF_DEFAULT_ALT: (
                MAV.MAV_SEVERITY_INFO,
                "Using default takeoff altitude: {detail} m",
            ),
            Event.TAKEOFF_ALREADY_HIGHER: (
                MAV.MAV_SEVERITY_CRITICAL,
                "Already higher than takeoff altitude",
            ),
            Event.TAKEOFF_DONE: (MAV.MAV_SEVERITY_INFO, "Takeoff complete"),
            Event.LANDED: (MAV.MAV_SEVERITY_INFO, "Landing detected"),
            Event.MODE_REFUSED: (MAV.MAV_SEVERITY_CRITICAL, "Switching mode denied: {detail}"),
            Event.SETPOINTS_LOST: (MAV.MAV_SEVERITY_WARNING, "Failsafe activated: offboard lost"),
            Event.GCS_LOST: (MAV.MAV_SEVERITY_CRITICAL, "Connection to ground station lost"),
            Event.GCS_REGAINED: (MAV.MAV_SEVERITY_INFO, "Data link regained"),
            Event.BATTERY_LOW: (MAV.MAV_SEVERITY_WARNING, "Low battery level! {detail}"),
            Event.GPS_LOST: (MAV.MAV_SEVERITY_CRITICAL, "Failsafe activated: no global position"),
            Event.GPS_DEGRADED: (MAV.MAV_SEVERITY_WARNING, "GNSS data fusion stopped"),
            Event.GPS_RESTORED: (MAV.MAV_SEVERITY_INFO, "GNSS data fusion restored"),
        }
    )

    def tuning(self, params: ParamStore) -> Tuning:
        limits = Limits(
            speed_xy_m_s=params["MPC_XY_VEL_MAX"],
            speed_up_m_s=params["MPC_Z_VEL_MAX_UP"],
            speed_down_m_s=params["MPC_Z_VEL_MAX_DN"],
            accel_xy_m_s2=params["MPC_ACC_HOR"],
            accel_z_m_s2=params["MPC_ACC_UP_MAX"],
            # SITL (SIH, 2026-12-16): a stop from 1 m/s follows 0.2 s of dead time and then
            # τ ≈ 0.45 s; one first-order lag of 0.6 s stands for both. (A 1 m/s step reached
            # only 0.8 m/s in 3 s there, which this model does not reproduce.)
            velocity_tau_xy_s=0.6,
        )
        return Tuning(
            limits=limits,
            takeoff_speed_m_s=params["MPC_TKO_SPEED"],
            default_takeoff_alt_m=params["MIS_TAKEOFF_ALT"],
            land_speed_m_s=params["MPC_LAND_SPEED"],
            land_speed_high_m_s=params["MPC_Z_VEL_MAX_DN"],
            land_slow_below_m=params["MPC_LAND_ALT2"],
            rtl_alt_m=params["RTL_RETURN_ALT"],
            setpoint_timeout_s=params["COM_OF_LOSS_T"],
            setpoint_loss=SetpointLossAction.LEAVE_MODE,
            gcs_timeout_s=params["COM_DL_LOSS_T"],
            gcs_action=_DLL_ACTIONS[int(params["NAV_DLL_ACT"])],
            gcs_sysid=None,
            battery_capacity_mah=params["BAT1_CAPACITY"],
            battery_low_fraction=params["BAT_LOW_THR"],
            battery_action=_LOW_BAT_ACTIONS.get(
                int(params["COM_LOW_BAT_ACT"]), FailsafeAction.NONE
            ),
            disarm_preflight_s=max(0.0, params["COM_DISARM_PRFLT"]),
            disarm_after_land_s=max(0.0, params["COM_DISARM_LAND"]),
        )

    def command_custom_mode(self, param2: int, param3: float) -> int | None:
        # MAVSDK and QGC send param2 = main mode, param3 = sub mode (0 or NaN when unused).
        sub = param3 if math.isfinite(param3) else 0.0
        if sub != int(sub) or not 0 <= param2 < 256 or not 0 <= sub < 256:
            return None
        return custom_mode(param2, int(sub))

    def takeoff_target_m(
        self, param7: float, tuning: Tuning, home_amsl_m: float, height_m: float
    ) -> float | None:
        # Navigator stores param7 as the takeoff altitude AMSL (navigator_main.cpp); NaN means
        # the current altitude plus MIS_TAKEOFF_ALT (Takeoff::set_takeoff_position).
        if math.isnan(param7):
            assert tuning.default_takeoff_alt_m is not None
            return height_m + tuning.default_takeoff_alt_m
        return param7 - home_amsl_m if math.isfinite(param7) else None

    def estimator_report(self, state: EstimatorState, time_usec: int) -> MAV.MAVLink_message:
        horizontal, vertical = state.accuracy_m
        return MAV.MAVLink_estimator_status_message(
            time_usec=time_usec,
            flags=self.estimator_flag_bits(state),
            vel_ratio=0.05,
            pos_horiz_ratio=state.pos_variance,
            pos_vert_ratio=0.05,
            mag_ratio=0.05,
            hagl_ratio=0.0,
            tas_ratio=0.0,
            pos_horiz_accuracy=horizontal,
            pos_vert_accuracy=vertical,
        )
