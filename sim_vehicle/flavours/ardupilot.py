"""ArduCopter-like behaviour (modelled on ArduCopter master, 4.7-dev, in SITL)."""

from __future__ import annotations

import math
from types import MappingProxyType

from sim_vehicle import battery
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
from sim_vehicle.params import INT8, INT16, INT32, REAL32, ParamSpec, ParamStore

# ArduCopter sets STABILIZE_ENABLED and MANUAL_INPUT_ENABLED in every mode, GUIDED_ENABLED in the
# modes that navigate by themselves (GCS_MAVLINK_Copter::base_mode).
_BASE = MAV.MAV_MODE_FLAG_STABILIZE_ENABLED | MAV.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
_NAV = _BASE | MAV.MAV_MODE_FLAG_GUIDED_ENABLED

# FS_GCS_ENABLE / BATT_FS_LOW_ACT values and what the emulator does for them. SmartRTL and
# DO_LAND_START variants fall back to RTL; "brake or land" is a hold.
_GCS_ACTIONS = {
    0: FailsafeAction.NONE,
    1: FailsafeAction.RTL,
    2: FailsafeAction.RTL,
    3: FailsafeAction.RTL,
    4: FailsafeAction.RTL,
    5: FailsafeAction.LAND,
    6: FailsafeAction.RTL,
    7: FailsafeAction.HOLD,
}
_BATT_ACTIONS = {
    0: FailsafeAction.NONE,
    1: FailsafeAction.LAND,
    2: FailsafeAction.RTL,
    3: FailsafeAction.RTL,
    4: FailsafeAction.RTL,
    5: FailsafeAction.LAND,
    6: FailsafeAction.RTL,
    7: FailsafeAction.HOLD,
}

_PARAMS = (
    ParamSpec("SYSID_THISMAV", 1, INT16, 1, 255),
    ParamSpec("SYSID_MYGCS", 255, INT16, 1, 255),
    # Velocity setpoint timeout of GUIDED (s).
    ParamSpec("GUID_TIMEOUT", 3.0, REAL32, 0.1, 5.0),
    ParamSpec("FS_GCS_ENABLE", 0, INT8, 0, 7),
    ParamSpec("FS_GCS_TIMEOUT", 5.0, REAL32, 2.0, 120.0),
    ParamSpec("BATT_CAPACITY", 3300, INT32, 1, 1_000_000),
    ParamSpec("BATT_LOW_VOLT", 10.5, REAL32, 0.0, 100.0),
    # ArduCopter ships with 0 (warn only); the emulator lands, so a battery fault is visible.
    ParamSpec("BATT_FS_LOW_ACT", 1, INT8, 0, 7),
    ParamSpec("WPNAV_SPEED", 1000.0, REAL32, 10.0, 2000.0),
    ParamSpec("WPNAV_SPEED_UP", 250.0, REAL32, 10.0, 1000.0),
    ParamSpec("WPNAV_SPEED_DN", 150.0, REAL32, 10.0, 500.0),
    ParamSpec("WPNAV_ACCEL", 250.0, REAL32, 50.0, 500.0),
    ParamSpec("PILOT_ACCEL_Z", 250, INT16, 50, 500),
    ParamSpec("LAND_SPEED", 50, INT16, 30, 200),
    ParamSpec("LAND_SPEED_HIGH", 0, INT16, 0, 500),
    ParamSpec("RTL_ALT", 1500, INT32, 30, 300_000),
    ParamSpec("DISARM_DELAY", 10, INT8, 0, 127),
)


class ArduPilotFlavour(Flavour):
    name = "ardupilot"
    autopilot = MAV.MAV_AUTOPILOT_ARDUPILOTMEGA
    modes = (
        ModeSpec("STABILIZE", 0, ModeKind.MANUAL, _BASE),
        ModeSpec("ACRO", 1, ModeKind.MANUAL, _BASE),
        ModeSpec("ALT_HOLD", 2, ModeKind.MANUAL, _BASE, user_takeoff=True),
        ModeSpec("AUTO", 3, ModeKind.MISSION, _NAV, armable=False, needs_position=True),
        # SITL (2026-12-16): GUIDED is entered before the EKF uses GPS, but arming in it is
        # refused ("Arm: Need Position Estimate": AP_Arming_Copter::mandatory_gps_checks).
        ModeSpec("GUIDED", 4, ModeKind.GUIDED, _NAV, arm_needs_position=True, user_takeoff=True),
        ModeSpec("LOITER", 5, ModeKind.HOLD, _NAV, needs_position=True, user_takeoff=True),
        ModeSpec("RTL", 6, ModeKind.RTL, _NAV, armable=False, needs_position=True),
        ModeSpec("LAND", 9, ModeKind.LAND, _BASE, armable=False),
        ModeSpec("POSHOLD", 16, ModeKind.HOLD, _NAV, needs_position=True, user_takeoff=True),
        ModeSpec("BRAKE", 17, ModeKind.HOLD, _NAV, armable=False, needs_position=True),
        ModeSpec("SMART_RTL", 21, ModeKind.RTL, _NAV, armable=False, needs_position=True),
    )
    boot_mode = "STABILIZE"
    hold_mode = "BRAKE"
    land_mode = "LAND"
    rtl_mode = "RTL"
    takeoff_mode = None
    after_takeoff_mode = None
    setpoints_on_ground = False
    # Nothing but HEARTBEAT until a ground station asks: ArduCopter defaults every SRn_* stream
    # rate to 0 (GCS_MAVLINK_Parameters::var_info), and SITL was observed to behave so.
    default_streams = MappingProxyType({MAV.MAVLINK_MSG_ID_HEARTBEAT: 1.0})
    # REQUEST_DATA_STREAM groups, as ArduCopter's STREAM_*_msgs (only what is emulated).
    data_stream_groups = MappingProxyType(
        {
            MAV.MAV_DATA_STREAM_EXTENDED_STATUS: (
                MAV.MAVLINK_MSG_ID_SYS_STATUS,
                MAV.MAVLINK_MSG_ID_GPS_RAW_INT,
            ),
            MAV.MAV_DATA_STREAM_POSITION: (
                MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
            ),
            MAV.MAV_DATA_STREAM_EXTRA1: (MAV.MAVLINK_MSG_ID_ATTITUDE,),
            MAV.MAV_DATA_STREAM_EXTRA2: (MAV.MAVLINK_MSG_ID_VFR_HUD,),
            MAV.MAV_DATA_STREAM_EXTRA3: (
                MAV.MAVLINK_MSG_ID_BATTERY_STATUS,
                MAV.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
            ),
        }
    )
    waits_for_client = True
    supports_signing = True
    param_bytewise = False
    sysid_param = "SYSID_THISMAV"
    parameters = _PARAMS
    gcs_failsafe_param_name = "FS_GCS_ENABLE"
    gcs_failsafe_values = MappingProxyType(
        {
            FailsafeAction.NONE: 0,
            FailsafeAction.RTL: 1,
            FailsafeAction.LAND: 5,
            FailsafeAction.HOLD: 7,
        }
    )
    capabilities = COMMON_CAPABILITIES | MAV.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    # 4.7.0, FIRMWARE_VERSION_TYPE_DEV (0).
    flight_sw_version = (4 << 24) | (7 << 16)
    # SITL, ready on the ground; PREARM_CHECK is present and enabled whenever arming checks are
    # on, healthy once they pass (GCS_MAVLINK::update_sensor_status_flags).
    sensor_words = SensorWords(present=0x5371FC2F, enabled=0x52619C2F, health=0x57719C2F)
    vtol_state = MAV.MAV_VTOL_STATE_MC
    estimator_msg_id = MAV.MAVLINK_MSG_ID_EKF_STATUS_REPORT
    const_pos_at_rest = False
    announced_at_home = (MAV.MAVLINK_MSG_ID_HOME_POSITION, MAV.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
    announced_at_arming = (MAV.MAVLINK_MSG_ID_HOME_POSITION,)
    on_change_only = frozenset()
    # SITL: GPS_RAW_INT h_acc 300, v_acc 300 mm. Its EKF reports no accuracy in metres
    # (EKF_STATUS_REPORT carries test ratios), so the estimator's is the receiver's.
    gps_accuracy_m = (0.3, 0.3)
    estimator_accuracy_m = (0.3, 0.3)
    estimator_flags = EstimatorFlags(
        attitude=MAV.EKF_ATTITUDE | MAV.EKF_VELOCITY_VERT | MAV.EKF_POS_VERT_ABS,
        horiz_abs=MAV.EKF_VELOCITY_HORIZ
        | MAV.EKF_POS_HORIZ_REL
        | MAV.EKF_POS_HORIZ_ABS
        | MAV.EKF_PRED_POS_HORIZ_REL
        | MAV.EKF_PRED_POS_HORIZ_ABS,
        const_pos_mode=MAV.EKF_CONST_POS_MODE,
        gps_glitch=MAV.EKF_GPS_GLITCHING,
    )
    arm_refused_result = MAV.MAV_RESULT_FAILED
    # AP_Arming_Copter::arm_checks (run by AP_Arming::arm after the pre-arm checks) ends with the
    # hardware safety switch: check_failed(true, "Safety Switch"), prefixed "Arm: " while arming.
    # A forced arm runs only the mandatory checks, not arm_checks.
    arm_check_reason = "Safety Switch"
    forced_arm_skips_arm_checks = True
    disarm_refused_result = MAV.MAV_RESULT_FAILED
    takeoff_refused_result = MAV.MAV_RESULT_FAILED
    mode_refused_result = MAV.MAV_RESULT_FAILED
    status_texts = MappingProxyType(
        {
            Event.PREARM_FAILING: (MAV.MAV_SEVERITY_CRITICAL, "PreArm: {detail}"),
            Event.EKF_USING_GPS: (MAV.MAV_SEVERITY_INFO, "EKF3 IMU0 is using GPS"),
            Event.ARMED: (MAV.MAV_SEVERITY_INFO, "Arming motors"),
            Event.DISARMED: (MAV.MAV_SEVERITY_INFO, "Disarming motors"),
            Event.ARM_REFUSED: (MAV.MAV_SEVERITY_CRITICAL, "Arm: {detail}"),
            Event.TAKEOFF_REFUSED: (MAV.MAV_SEVERITY_WARNING, "Takeoff failed: {detail}"),
            Event.TAKEOFF_DONE: (MAV.MAV_SEVERITY_INFO, "Takeoff complete"),
            Event.LANDED: (MAV.MAV_SEVERITY_INFO, "Landed"),
            Event.MODE_REFUSED: (MAV.MAV_SEVERITY_WARNING, "Mode change failed: {detail}"),
            Event.SETPOINTS_LOST: (MAV.MAV_SEVERITY_INFO, "Guided: velocity timeout, stopping"),
            Event.GCS_LOST: (MAV.MAV_SEVERITY_CRITICAL, "GCS Failsafe"),
            Event.GCS_REGAINED: (MAV.MAV_SEVERITY_CRITICAL, "GCS Failsafe Cleared"),
            Event.BATTERY_LOW: (MAV.MAV_SEVERITY_CRITICAL, "Battery 1 is low {detail}"),
            Event.GPS_LOST: (MAV.MAV_SEVERITY_CRITICAL, "EKF Failsafe: changed to LAND Mode"),
            Event.GPS_DEGRADED: (MAV.MAV_SEVERITY_CRITICAL, "GPS Glitch or Compass error"),
            Event.GPS_RESTORED: (MAV.MAV_SEVERITY_CRITICAL, "Glitch cleared"),
            # GCS_Signing.cpp, handle_setup_signing.
            Event.SIGNING_REFUSED_ARMED: (
                MAV.MAV_SEVERITY_WARNING,
                "ERROR: Won't setup signing when armed",
            ),
        }
    )

    def tuning(self, params: ParamStore) -> Tuning:
        cm = 0.01
        limits = Limits(
            speed_xy_m_s=params["WPNAV_SPEED"] * cm,
            speed_up_m_s=params["WPNAV_SPEED_UP"] * cm,
            speed_down_m_s=params["WPNAV_SPEED_DN"] * cm,
            accel_xy_m_s2=params["WPNAV_ACCEL"] * cm,
            accel_z_m_s2=params["PILOT_ACCEL_Z"] * cm,
        )
        land_high = params["LAND_SPEED_HIGH"] or params["WPNAV_SPEED_DN"]
        return Tuning(
            limits=limits,
            takeoff_speed_m_s=limits.speed_up_m_s,
            default_takeoff_alt_m=None,
            land_speed_m_s=params["LAND_SPEED"] * cm,
            land_speed_high_m_s=land_high * cm,
            land_slow_below_m=10.0,
            rtl_alt_m=params["RTL_ALT"] * cm,
            setpoint_timeout_s=params["GUID_TIMEOUT"],
            setpoint_loss=SetpointLossAction.STOP,
            gcs_timeout_s=params["FS_GCS_TIMEOUT"],
            gcs_action=_GCS_ACTIONS[int(params["FS_GCS_ENABLE"])],
            gcs_sysid=int(params["SYSID_MYGCS"]),
            battery_capacity_mah=params["BATT_CAPACITY"],
            battery_low_fraction=battery.fraction_at_voltage(params["BATT_LOW_VOLT"]),
            battery_action=_BATT_ACTIONS[int(params["BATT_FS_LOW_ACT"])],
            disarm_preflight_s=params["DISARM_DELAY"],
            disarm_after_land_s=0.0,
        )

    def command_custom_mode(self, param2: int, _param3: float) -> int | None:
        # param2 is the custom mode itself.
        return param2

    def takeoff_target_m(
        self, param7: float, _tuning: Tuning, _home_amsl_m: float, _height_m: float
    ) -> float | None:
        # GUIDED takeoff: param7 is the altitude above home (m); ArduCopter has no default.
        return param7 if math.isfinite(param7) and param7 > 0.0 else None

    def estimator_report(self, state: EstimatorState, _time_usec: int) -> MAV.MAVLink_message:
        # Variances are test ratios in ArduPilot: below 0.5 is good, above 1 is a failure.
        return MAV.MAVLink_ekf_status_report_message(
            flags=self.estimator_flag_bits(state),
            velocity_variance=0.05,
            pos_horiz_variance=state.pos_variance,
            pos_vert_variance=0.05,
            compass_variance=0.05,
            terrain_alt_variance=0.0,
            airspeed_variance=0.0,
        )
