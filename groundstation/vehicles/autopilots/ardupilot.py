"""ArduCopter: GUIDED, takeoff inside GUIDED, health from PREARM and EKF_STATUS_REPORT."""

from __future__ import annotations

from collections.abc import Mapping

from pymavlink import mavutil

from groundstation.vehicles.autopilots.base import MAV, Autopilot, CommandSpec, LaunchStep
from groundstation.vehicles.fleet import VehicleState

GUIDED, RTL, LAND, SMART_RTL = 4, 6, 9, 21
#: Takeoff is complete within this fraction (or 0.2 m) of the target altitude.
TAKEOFF_TOLERANCE = 0.05
_MODE_NAMES: dict[int, str] = dict(mavutil.mode_mapping_acm)


def _set_mode(custom_mode: int) -> CommandSpec:
    return MAV.MAV_CMD_DO_SET_MODE, (float(MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), custom_mode)


class ArduPilot(Autopilot):
    autopilot_id = MAV.MAV_AUTOPILOT_ARDUPILOTMEGA
    name = "ardupilot"
    # ArduCopter takes off only armed and in GUIDED (or LOITER/POSHOLD), and follows velocity
    # setpoints once the takeoff has completed.
    launch_steps = (LaunchStep.SET_OFFBOARD, LaunchStep.ARM, LaunchStep.TAKEOFF)
    setpoint_timeout_param = "GUID_TIMEOUT"  # default 3 s
    # Real SITL sets PREARM at ~23 s but uses GPS only at ~41 s; a takeoff in between is refused
    # and the copter disarms itself: health waits for both (mavlink-notes.md).
    estimator_msg_id = MAV.MAVLINK_MSG_ID_EKF_STATUS_REPORT
    estimator_problem = "EKF has no absolute horizontal position (EKF_STATUS_REPORT)"
    # EKF_STATUS_REPORT's variances are test ratios, not metres; the GPS reports h_acc, v_acc.
    accuracy_msg_id = MAV.MAVLINK_MSG_ID_GPS_RAW_INT
    # SITL: 1 m/s north for 3 s moved it 2.3 m, a first-order lag of 0.7 s (2026-12-16: 0.3 s
    # of dead time then τ ≈ 0.43 s).
    velocity_lag_s = 0.7

    def prearm_ok(self, state: VehicleState) -> bool:
        # GCS_MAVLINK::update_sensor_status_flags: the bit is present and enabled whenever
        # arming checks are on, healthy once AP_Arming's pre-arm checks pass.
        bit = MAV.MAV_SYS_STATUS_PREARM_CHECK
        return bool(state.sensors_present & state.sensors_enabled & state.sensors_health & bit)

    def estimator_ok(self, flags: int) -> bool:
        # Real SITL sets PREARM at ~23 s but uses GPS only at ~41 s, and until then reports
        # constant-position mode; a takeoff in between is refused.
        return bool(flags & MAV.EKF_POS_HORIZ_ABS) and not flags & MAV.EKF_CONST_POS_MODE

    def mode_name(self, custom_mode: int) -> str:
        return _MODE_NAMES.get(custom_mode, f"MODE_{custom_mode}")

    def offboard_mode(self) -> CommandSpec:
        return _set_mode(GUIDED)

    def is_offboard(self, state: VehicleState) -> bool:
        return state.custom_mode == GUIDED

    def is_returning(self, state: VehicleState) -> bool:
        return state.custom_mode in (LAND, RTL, SMART_RTL)

    def land_mode(self) -> CommandSpec:
        return _set_mode(LAND)

    def rtl_mode(self) -> CommandSpec:
        return _set_mode(RTL)

    def takeoff(self, alt_m: float) -> CommandSpec:
        # param7: altitude above home, metres (Copter's do_user_takeoff).
        return MAV.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, alt_m)

    def takeoff_complete(self, state: VehicleState, alt_m: float) -> bool:
        # Copter ignores velocity setpoints until its takeoff is complete, which it is once the
        # altitude target is reached.
        return state.armed and state.height_m >= alt_m - max(0.2, TAKEOFF_TOLERANCE * alt_m)

    def stream_groups(self) -> Mapping[int, int]:
        # ArduPilot's stream groups (GCS_MAVLink ap_message lists).
        return {
            MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED: MAV.MAV_DATA_STREAM_POSITION,
            MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: MAV.MAV_DATA_STREAM_POSITION,
            MAV.MAVLINK_MSG_ID_SYS_STATUS: MAV.MAV_DATA_STREAM_EXTENDED_STATUS,
            MAV.MAVLINK_MSG_ID_GPS_RAW_INT: MAV.MAV_DATA_STREAM_EXTENDED_STATUS,
            MAV.MAVLINK_MSG_ID_EKF_STATUS_REPORT: MAV.MAV_DATA_STREAM_EXTRA3,
            MAV.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: MAV.MAV_DATA_STREAM_EXTRA3,
            MAV.MAVLINK_MSG_ID_BATTERY_STATUS: MAV.MAV_DATA_STREAM_EXTRA3,
        }
