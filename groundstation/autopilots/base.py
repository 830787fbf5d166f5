"""What differs between autopilots for the ground station, behind one small interface.

Each flavour registers itself for its MAV_AUTOPILOT value; a vehicle gets its strategy from its
first HEARTBEAT (:func:`autopilot_for`). The lifecycle in `groundstation.mission` never branches
on the flavour: it asks the strategy for its launch steps, mode numbers, command parameters,
stream set and health predicate.
"""

from __future__ import annotations

import enum
from abc import ABC, abstractmethod
from collections.abc import Mapping
from typing import ClassVar

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ..fleet import VehicleState

MAV = mavlink2
CommandSpec = tuple[int, tuple[float, ...]]  # (MAV_CMD, params)


class LaunchStep(enum.Enum):
    """Steps from healthy on the ground to hovering at the takeoff altitude, taking setpoints."""

    SET_OFFBOARD = "set_offboard"  # GUIDED / OFFBOARD
    ARM = "arm"
    TAKEOFF = "takeoff"
    #: Zero-velocity setpoints for a while before the mode switch (PX4 needs them).
    PRESTREAM = "prestream"


class Autopilot(ABC):
    """A flavour's conventions as queries; subclasses are stateless."""

    autopilot_id: ClassVar[int]
    name: ClassVar[str]
    launch_steps: ClassVar[tuple[LaunchStep, ...]]
    #: The parameter bounding how long the vehicle follows a velocity setpoint with no newer one.
    setpoint_timeout_param: ClassVar[str]
    #: EKF_STATUS_REPORT or ESTIMATOR_STATUS, and what health says while it lacks a position.
    estimator_msg_id: ClassVar[int]
    estimator_problem: ClassVar[str]
    registry: ClassVar[dict[int, type[Autopilot]]] = {}

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        Autopilot.registry[cls.autopilot_id] = cls

    @abstractmethod
    def mode_name(self, custom_mode: int) -> str: ...

    @abstractmethod
    def offboard_mode(self) -> CommandSpec:
        """MAV_CMD_DO_SET_MODE for the mode that follows external setpoints."""

    @abstractmethod
    def is_offboard(self, state: VehicleState) -> bool:
        """The vehicle is in the mode that follows our setpoints (GUIDED / OFFBOARD)."""

    @abstractmethod
    def is_returning(self, state: VehicleState) -> bool:
        """The vehicle is landing or returning by itself (LAND / RTL: a failsafe or our order)."""

    @abstractmethod
    def land_mode(self) -> CommandSpec: ...

    @abstractmethod
    def rtl_mode(self) -> CommandSpec: ...

    @abstractmethod
    def takeoff(self, alt_m: float) -> CommandSpec:
        """MAV_CMD_NAV_TAKEOFF toward ``alt_m`` above home."""

    @abstractmethod
    def takeoff_complete(self, state: VehicleState, alt_m: float) -> bool:
        """The takeoff toward ``alt_m`` has finished and the vehicle holds in the air."""

    def health_problem(self, state: VehicleState) -> str | None:
        """None if the vehicle may be armed and flown; else what is still missing."""
        if not prearm_ok(state):
            return "pre-arm checks failing (SYS_STATUS PREARM bit)"
        if not estimator_has_position(state.estimator_flags):
            return self.estimator_problem
        if not state.has_position:
            return "no GLOBAL_POSITION_INT yet"
        return None

    def stream_rates(self, position_hz: float) -> Mapping[int, float]:
        """Messages the ground station needs (message id -> rate, Hz)."""
        return {
            MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: position_hz,
            MAV.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
            self.estimator_msg_id: 2.0,
            MAV.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
            MAV.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
        }

    @abstractmethod
    def stream_groups(self) -> Mapping[int, int]:
        """Message id -> MAV_DATA_STREAM group, for the REQUEST_DATA_STREAM fallback."""

    def arm(self) -> CommandSpec:
        return MAV.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,)

    def disarm(self) -> CommandSpec:
        return MAV.MAV_CMD_COMPONENT_ARM_DISARM, (0.0,)


def prearm_ok(state: VehicleState) -> bool:
    """SYS_STATUS reports the pre-arm check present, enabled and healthy."""
    bit = MAV.MAV_SYS_STATUS_PREARM_CHECK
    return bool(state.sensors_present & state.sensors_enabled & state.sensors_health & bit)


def estimator_has_position(flags: int | None) -> bool:
    """EKF_STATUS_REPORT / ESTIMATOR_STATUS: absolute horizontal position, not const-pos mode.

    Both messages use the same bit values (POS_HORIZ_ABS 16, CONST_POS_MODE 128).
    """
    if flags is None:
        return False
    return bool(flags & MAV.EKF_POS_HORIZ_ABS) and not flags & MAV.EKF_CONST_POS_MODE


def autopilot_for(autopilot_id: int) -> Autopilot | None:
    """The strategy for a HEARTBEAT.autopilot value, None if the flavour is not supported."""
    cls = Autopilot.registry.get(autopilot_id)
    return cls() if cls is not None else None
