"""What differs between autopilots, as one strategy class per flavour.

The vehicle core (:mod:`sim_vehicle.vehicle`) never branches on the autopilot: it asks its
:class:`Flavour` for mode numbers, heartbeat fields, parameter names and meanings, takeoff and
setpoint rules, failsafe actions, estimator reports and status texts.
"""

from __future__ import annotations

import enum
import math
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sim_vehicle.dynamics import Limits
from sim_vehicle.params import ParamSpec, ParamStore

MAV = mavlink2


class ModeKind(enum.Enum):
    """What a flight mode makes the emulated vehicle do."""

    #: Pilot modes. There is no pilot, so in the air they hold position (centred sticks).
    MANUAL = "manual"
    HOLD = "hold"
    #: Follows external setpoints: ArduPilot GUIDED, PX4 OFFBOARD.
    GUIDED = "guided"
    #: PX4 AUTO.TAKEOFF (ArduPilot takes off inside GUIDED).
    TAKEOFF = "takeoff"
    LAND = "land"
    RTL = "rtl"
    #: Mission modes; the emulator's mission is always empty, so they are refused.
    MISSION = "mission"


@dataclass(frozen=True)
class ModeSpec:
    name: str
    custom_mode: int
    kind: ModeKind
    #: base_mode flags besides CUSTOM_MODE_ENABLED and SAFETY_ARMED.
    base_flags: int
    armable: bool = True
    #: Arming (and entering it) needs an absolute position estimate.
    needs_position: bool = False
    #: Entering it does not, but arming in it does (ArduCopter GUIDED: requires_GPS()).
    arm_needs_position: bool = False
    #: ArduPilot: MAV_CMD_NAV_TAKEOFF is accepted in this mode.
    user_takeoff: bool = False


class FailsafeAction(enum.Enum):
    NONE = "none"
    HOLD = "hold"
    LAND = "land"
    RTL = "rtl"


class SetpointLossAction(enum.Enum):
    """What happens when external setpoints stop."""

    #: Stop and hover, staying in the mode (ArduCopter GUIDED after GUID_TIMEOUT).
    STOP = "stop"
    #: Leave the mode for the hold mode (PX4 after COM_OF_LOSS_T).
    LEAVE_MODE = "leave_mode"


class Event(enum.Enum):
    """Things a vehicle reports with STATUSTEXT."""

    PREARM_FAILING = "prearm_failing"
    EKF_USING_GPS = "ekf_using_gps"
    ARMED = "armed"
    DISARMED = "disarmed"
    ARM_REFUSED = "arm_refused"
    TAKEOFF_REFUSED = "takeoff_refused"
    TAKEOFF_DEFAULT_ALT = "takeoff_default_alt"
    TAKEOFF_ALREADY_HIGHER = "takeoff_already_higher"
    TAKEOFF_DONE = "takeoff_done"
    LANDED = "landed"
    MODE_REFUSED = "mode_refused"
    SETPOINTS_LOST = "setpoints_lost"
    GCS_LOST = "gcs_lost"
    GCS_REGAINED = "gcs_regained"
    BATTERY_LOW = "battery_low"
    GPS_LOST = "gps_lost"
    GPS_DEGRADED = "gps_degraded"
    GPS_RESTORED = "gps_restored"
    SIGNING_REFUSED_ARMED = "signing_refused_armed"


@dataclass(frozen=True)
class Tuning:
    """Flavour parameters turned into the units and meanings the vehicle core works with."""

    limits: Limits
    takeoff_speed_m_s: float
    #: Takeoff height above the current position when the command gives none (PX4
    #: MIS_TAKEOFF_ALT; None: a takeoff must give one).
    default_takeoff_alt_m: float | None
    land_speed_m_s: float
    land_speed_high_m_s: float
    #: Below this height LAND descends at ``land_speed_m_s``, above at ``land_speed_high_m_s``.
    land_slow_below_m: float
    rtl_alt_m: float
    setpoint_timeout_s: float
    setpoint_loss: SetpointLossAction
    gcs_timeout_s: float
    gcs_action: FailsafeAction
    #: Only heartbeats from this system id count as the GCS (None: any GCS heartbeat).
    gcs_sysid: int | None
    battery_capacity_mah: float
    battery_low_fraction: float
    battery_action: FailsafeAction
    #: Disarm when armed on the ground this long without taking off (0: never).
    disarm_preflight_s: float
    #: Disarm this long after touching down (0: at once).
    disarm_after_land_s: float


@dataclass(frozen=True)
class SensorWords:
    """SYS_STATUS onboard_control_sensors_* of a ready vehicle on the ground, as its SITL sends
    them; the vehicle clears health bits for what is failing (GPS, estimator, pre-arm, battery)."""

    present: int
    enabled: int
    health: int


@dataclass(frozen=True)
class EstimatorFlags:
    """One flavour's estimator flag bits for each generic condition."""

    attitude: int
    horiz_abs: int
    const_pos_mode: int
    gps_glitch: int


@dataclass(frozen=True)
class EstimatorState:
    """Generic estimator condition, reported by each flavour in its own message."""

    attitude: bool
    horiz_abs: bool
    const_pos_mode: bool
    gps_glitch: bool
    pos_variance: float
    #: 1-sigma (horizontal, vertical) accuracy of the estimate, metres (inf without one).
    accuracy_m: tuple[float, float]


#: Capabilities both autopilots report; each adds its PARAM_VALUE encoding.
COMMON_CAPABILITIES = (
    MAV.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | MAV.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | MAV.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | MAV.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | MAV.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | MAV.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | MAV.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
)


class Flavour(ABC):
    """One autopilot's conventions. Subclasses are stateless singletons."""

    name: str
    autopilot: int
    #: Custom mode number encoding; subclasses fill the mode table.
    modes: tuple[ModeSpec, ...]
    boot_mode: str
    hold_mode: str
    land_mode: str
    rtl_mode: str
    #: PX4 switches to AUTO.TAKEOFF for a takeoff; ArduPilot stays in its mode (None).
    takeoff_mode: str | None
    #: Mode after a takeoff completes (None: stay in the current mode).
    after_takeoff_mode: str | None
    #: Setpoints that climb are honoured on the ground (PX4 OFFBOARD); ArduPilot ignores setpoints
    #: until a takeoff has completed.
    setpoints_on_ground: bool
    #: Sent without being asked for (message id -> rate in Hz, simulated time).
    default_streams: Mapping[int, float]
    #: REQUEST_DATA_STREAM groups (stream id -> message ids); empty if unsupported.
    data_stream_groups: Mapping[int, tuple[int, ...]]
    #: The firmware waits for a client on its primary (TCP) port before it boots.
    waits_for_client: bool
    #: SETUP_SIGNING installs a key and every link is signed from then on (ArduPilot); PX4's
    #: main of 2026-03 has no MAVLink signing and ignores the message.
    supports_signing: bool
    #: PARAM_VALUE carries integers bytewise (PX4) instead of cast to float (ArduPilot).
    param_bytewise: bool
    #: Parameter holding the system id (read-only in the emulator: it takes effect at reboot).
    sysid_param: str
    parameters: tuple[ParamSpec, ...]
    #: The parameter selecting the GCS-loss failsafe, and its value for each action.
    gcs_failsafe_param_name: str
    gcs_failsafe_values: Mapping[FailsafeAction, int]
    capabilities: int
    flight_sw_version: int
    sensor_words: SensorWords
    #: EXTENDED_SYS_STATE.vtol_state of a multicopter (SITL: ArduCopter MC, PX4 UNDEFINED).
    vtol_state: int
    estimator_msg_id: int
    estimator_flags: EstimatorFlags
    #: The estimator reports constant-position mode whenever the vehicle is at rest on the
    #: ground, also with a position (PX4's EKF2: const_pos_mode includes vehicle_at_rest).
    const_pos_at_rest: bool
    #: Sent once, unasked, when the EKF origin and home are set (ArduPilot's AP_AHRS::set_home:
    #: HOME_POSITION and GPS_GLOBAL_ORIGIN; PX4 GPS_GLOBAL_ORIGIN, on its update).
    announced_at_home: tuple[int, ...]
    #: Sent once, unasked, at arming, which sets home again (ArduPilot: HOME_POSITION; PX4's
    #: periodic HOME_POSITION carries the new one).
    announced_at_arming: tuple[int, ...]
    #: Streams that send only when their content changes, whatever interval is asked (PX4's
    #: GPS_GLOBAL_ORIGIN stream); a ground station gets them with MAV_CMD_REQUEST_MESSAGE.
    on_change_only: frozenset[int]
    #: 1-sigma accuracies (m, horizontal and vertical) the vehicle reports with a good fix:
    #: in GPS_RAW_INT h_acc, v_acc, and in ESTIMATOR_STATUS.
    gps_accuracy_m: tuple[float, float]
    estimator_accuracy_m: tuple[float, float]
    arm_refused_result: int
    #: What a failing arm-time check (run on an arm request, after the pre-arm checks, which
    #: keep passing) reports by default: the reason of :meth:`Swarm.refuse_arm`.
    arm_check_reason: str
    #: A forced arm (param2 = 21196) skips the arm-time checks.
    forced_arm_skips_arm_checks: bool
    disarm_refused_result: int
    takeoff_refused_result: int
    mode_refused_result: int
    #: STATUSTEXT severity and text template (``{detail}`` filled in) per event; absent: silent.
    status_texts: Mapping[Event, tuple[int, str]]

    def __init__(self) -> None:
        self._by_name = {m.name: m for m in self.modes}
        self._by_custom = {m.custom_mode: m for m in self.modes}

    @classmethod
    def param_names(cls) -> frozenset[str]:
        return frozenset(spec.name for spec in cls.param_specs())

    @classmethod
    def param_specs(cls) -> tuple[ParamSpec, ...]:
        return cls.parameters

    @abstractmethod
    def tuning(self, params: ParamStore) -> Tuning: ...

    def gcs_failsafe_param(self, action: FailsafeAction) -> tuple[str, float]:
        """The parameter assignment that selects ``action`` on GCS loss."""
        return self.gcs_failsafe_param_name, self.gcs_failsafe_values[action]

    def decode_mode_command(self, param1: float, param2: float, param3: float) -> ModeSpec | None:
        """The mode a MAV_CMD_DO_SET_MODE asks for (None if unknown or malformed)."""
        if not (math.isfinite(param1) and math.isfinite(param2)) or param2 != int(param2):
            return None
        custom = self.command_custom_mode(int(param2), param3)
        return None if custom is None else self.decode_set_mode(int(param1), custom)

    @abstractmethod
    def command_custom_mode(self, param2: int, param3: float) -> int | None:
        """The custom mode a DO_SET_MODE's integral param2 and its param3 encode (None: invalid)."""

    @abstractmethod
    def takeoff_target_m(
        self, param7: float, tuning: Tuning, home_amsl_m: float, height_m: float
    ) -> float | None:
        """Height above home a MAV_CMD_NAV_TAKEOFF climbs to, from its param7 (None: invalid).

        ``height_m`` is the vehicle's current height above home. The result may be below it.
        """

    @abstractmethod
    def estimator_report(self, state: EstimatorState, time_usec: int) -> MAV.MAVLink_message: ...

    def estimator_flag_bits(self, state: EstimatorState) -> int:
        """The flags field of this flavour's estimator report for ``state``."""
        bits = self.estimator_flags
        flags = 0
        if state.attitude:
            flags |= bits.attitude
        if state.horiz_abs:
            flags |= bits.horiz_abs
        if state.const_pos_mode:
            flags |= bits.const_pos_mode
        if state.gps_glitch:
            flags |= bits.gps_glitch
        return flags

    def status_text(self, event: Event, detail: str = "") -> tuple[int, str] | None:
        """Severity and text of the STATUSTEXT for ``event`` (None: this autopilot is silent)."""
        entry = self.status_texts.get(event)
        if entry is None:
            return None
        severity, template = entry
        return severity, template.format(detail=detail)

    def mode(self, name: str) -> ModeSpec:
        return self._by_name[name]

    def mode_by_custom(self, custom_mode: int) -> ModeSpec | None:
        return self._by_custom.get(custom_mode)

    def decode_set_mode(self, base_mode: int, custom_mode: int) -> ModeSpec | None:
        """The mode a SET_MODE message asks for."""
        if not base_mode & MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return None
        return self.mode_by_custom(custom_mode)

    def heartbeat(self, mode: ModeSpec, armed: bool, system_status: int) -> MAV.MAVLink_message:
        base_mode = MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mode.base_flags
        if armed:
            base_mode |= MAV.MAV_MODE_FLAG_SAFETY_ARMED
        return MAV.MAVLink_heartbeat_message(
            type=MAV.MAV_TYPE_QUADROTOR,
            autopilot=self.autopilot,
            base_mode=base_mode,
            custom_mode=mode.custom_mode,
            system_status=system_status,
            mavlink_version=3,
        )
