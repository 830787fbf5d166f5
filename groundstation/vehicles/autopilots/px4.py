"""PX4: arm, AUTO.TAKEOFF, then setpoints streamed before OFFBOARD; ESTIMATOR_STATUS health."""

from __future__ import annotations

import math
from collections.abc import Mapping

from groundstation.vehicles.autopilots.base import MAV, Autopilot, CommandSpec, LaunchStep
from groundstation.vehicles.fleet import VehicleState

# custom_mode = main_mode << 16 | sub_mode << 24 (px4_custom_mode.h)
MAIN_NAMES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD",
              7: "STABILIZED", 8: "RATTITUDE"}  # fmt: skip
AUTO_SUB_NAMES = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND"}
AUTO, OFFBOARD = 4, 6
AUTO_TAKEOFF, AUTO_RTL, AUTO_LAND = 2, 5, 6


def _set_mode(main: int, sub: int = 0) -> CommandSpec:
    return MAV.MAV_CMD_DO_SET_MODE, (float(MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), main, sub)


class PX4(Autopilot):
    autopilot_id = MAV.MAV_AUTOPILOT_PX4
    name = "px4"
    # PX4 takes off in AUTO.TAKEOFF, then holds in AUTO.LOITER; OFFBOARD is accepted only while
    # setpoints arrive (> 2 Hz, about 1 s of them first), and left after COM_OF_LOSS_T.
    launch_steps = (LaunchStep.ARM, LaunchStep.TAKEOFF, LaunchStep.PRESTREAM,
                    LaunchStep.SET_OFFBOARD)  # fmt: skip
    setpoint_timeout_param = "COM_OF_LOSS_T"  # default 1 s, then it leaves OFFBOARD
    estimator_msg_id = MAV.MAVLINK_MSG_ID_ESTIMATOR_STATUS
    estimator_problem = "estimator has no absolute horizontal position (ESTIMATOR_STATUS)"
    # pos_horiz_accuracy, pos_vert_accuracy: EKF2's 1-sigma errors (get_ekf_lpos_accuracy).
    accuracy_msg_id = MAV.MAVLINK_MSG_ID_ESTIMATOR_STATUS
    # SITL (SIH, 2026-12-16): stopping from 1 m/s, 0.2 s of dead time then τ ≈ 0.45 s.
    velocity_lag_s = 0.6

    def prearm_ok(self, state: VehicleState) -> bool:
        # SYS_STATUS stream: the bit is set in health only, from the arming-check report for
        # the current navigation state (can_arm_mode_flags); present and enabled stay 0.
        return bool(state.sensors_health & MAV.MAV_SYS_STATUS_PREARM_CHECK)

    def estimator_ok(self, flags: int) -> bool:
        # EKF2 raises const_pos_mode also while the vehicle is at rest (vehicle_at_rest), so on
        # the ground it is always set (real SITL: flags 0x3FF); only the absolute position counts.
        return bool(flags & MAV.ESTIMATOR_POS_HORIZ_ABS)

    def mode_name(self, custom_mode: int) -> str:
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        name = MAIN_NAMES.get(main, f"MAIN_{main}")
        return f"{name}.{AUTO_SUB_NAMES.get(sub, sub)}" if main == AUTO else name

    def offboard_mode(self) -> CommandSpec:
        return _set_mode(OFFBOARD)

    def is_offboard(self, state: VehicleState) -> bool:
        return (state.custom_mode >> 16) & 0xFF == OFFBOARD

    def is_returning(self, state: VehicleState) -> bool:
        mode = state.custom_mode
        return (mode >> 16) & 0xFF == AUTO and (mode >> 24) & 0xFF in (AUTO_RTL, AUTO_LAND)

    def land_mode(self) -> CommandSpec:
        return _set_mode(AUTO, AUTO_LAND)

    def rtl_mode(self) -> CommandSpec:
        return _set_mode(AUTO, AUTO_RTL)

    def takeoff(self, alt_m: float) -> CommandSpec:
        # NaN everywhere: here, current yaw, and PX4's own takeoff altitude (MIS_TAKEOFF_ALT). A
        # given param7 would be read as AMSL by PX4 but as height by other stacks, so the climb
        # to alt_m is left to the staging phase, with velocity setpoints, after OFFBOARD.
        del alt_m
        nan = math.nan
        return MAV.MAV_CMD_NAV_TAKEOFF, (nan, 0, 0, nan, nan, nan, nan)

    def takeoff_complete(self, state: VehicleState, alt_m: float) -> bool:
        # AUTO.TAKEOFF hands over to AUTO.LOITER at MIS_TAKEOFF_ALT.
        del alt_m
        mode = state.custom_mode
        in_takeoff = (mode >> 16) & 0xFF == AUTO and (mode >> 24) & 0xFF == AUTO_TAKEOFF
        flying = state.landed_state == MAV.MAV_LANDED_STATE_IN_AIR
        return state.armed and flying and not in_takeoff and state.height_m > 0.5

    def stream_groups(self) -> Mapping[int, int]:
        return {}  # PX4 has no REQUEST_DATA_STREAM
