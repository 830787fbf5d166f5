"""What differs between autopilots for the ground station, behind one small interface.

Each flavour registers itself for its MAV_AUTOPILOT value; a vehicle gets its strategy from its
first HEARTBEAT (:func:`autopilot_for`). The lifecycle (`vehicles.lifecycle`) never branches
on the flavour: it asks the strategy for its launch steps, mode numbers, command parameters,
stream set and health predicate. Readiness is each autopilot's own reading of its pre-arm bit
and estimator flags (`prearm_ok`, `estimator_ok`), then the same telemetry checks for all.
"""

from __future__ import annotations

import enum
import math
from abc import ABC, abstractmethod
from collections.abc import Mapping
from typing import ClassVar

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from groundstation.vehicles.fleet import VehicleState
from groundstation.vehicles.frames import north_east_m

MAV = mavlink2
CommandSpec = tuple[int, tuple[float, ...]]  # (MAV_CMD, params)
#: The global solution, kept for the readiness cross-check and the operator (Hz).
GLOBAL_POSITION_HZ = 2.0
#: What places the local solution in the mission frame: both autopilots send these when they
#: change (PX4's GPS_GLOBAL_ORIGIN stream sends only then: SITL sent it once, at link start, so
#: an interval request brings nothing), so they are requested once, until they arrive.
PLACEMENT = (MAV.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, MAV.MAVLINK_MSG_ID_HOME_POSITION)
#: Global and local solutions further apart than this (3-D, m) are a contradiction: not ready.
#: PX4 SIH's global altitude jumps by 1.4 m, so the bound leaves room for that.
AGREE_M = 3.0
#: What a position needs before the vehicle is ready (`telemetry_problem`), by name and id.
POSITION_MESSAGES = (
    ("LOCAL_POSITION_NED", MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED),
    ("GLOBAL_POSITION_INT", MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT),
    ("GPS_GLOBAL_ORIGIN", MAV.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN),
    ("HOME_POSITION", MAV.MAVLINK_MSG_ID_HOME_POSITION),
)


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
    #: The message carrying the position accuracy it reports (`VehicleState.sigma_at`).
    accuracy_msg_id: ClassVar[int]
    #: Time constant of its response to a velocity command (s), as measured on its SITL.
    velocity_lag_s: ClassVar[float]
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

    @abstractmethod
    def prearm_ok(self, state: VehicleState) -> bool:
        """SYS_STATUS says the pre-arm checks pass, in this autopilot's encoding."""

    @abstractmethod
    def estimator_ok(self, flags: int) -> bool:
        """EKF_STATUS_REPORT / ESTIMATOR_STATUS flags say it has an absolute horizontal position.

        Both messages use the same bit values (POS_HORIZ_ABS 16, CONST_POS_MODE 128)."""

    def health_problem(self, state: VehicleState) -> str | None:
        """None if the vehicle may be armed and flown; else what is still missing."""
        if not self.prearm_ok(state):
            return "pre-arm checks failing (SYS_STATUS PREARM bit)"
        if state.estimator_flags is None or not self.estimator_ok(state.estimator_flags):
            return self.estimator_problem
        return telemetry_problem(state)

    def stream_rates(self, position_hz: float) -> Mapping[int, float]:
        """Messages the ground station needs (message id -> rate, Hz)."""
        rates = {
            MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED: position_hz,
            MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: GLOBAL_POSITION_HZ,
            MAV.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
            self.estimator_msg_id: 2.0,
            MAV.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
            MAV.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
        }
        rates.setdefault(self.accuracy_msg_id, 1.0)
        return rates

    @abstractmethod
    def stream_groups(self) -> Mapping[int, int]:
        """Message id -> MAV_DATA_STREAM group, for the REQUEST_DATA_STREAM fallback."""

    def arm(self) -> CommandSpec:
        return MAV.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,)

    def disarm(self) -> CommandSpec:
        return MAV.MAV_CMD_COMPONENT_ARM_DISARM, (0.0,)


def telemetry_problem(state: VehicleState) -> str | None:
    """What the position telemetry still lacks, or where it contradicts itself (None: ready).

    Both autopilots: the local solution (the position source, `fleet`), the origin and home that
    place it, and a global solution that agrees with it within AGREE_M (their difference is
    computed in the origin's tangent plane: metres over tens of metres, exact to micrometres).
    """
    missing = [name for name, msg_id in POSITION_MESSAGES if state.seen(msg_id) == -math.inf]
    if missing or not state.has_position:
        return f"no {', '.join(missing) or 'LOCAL_POSITION_NED'} yet"
    assert state.origin_e7 is not None
    north, east = north_east_m(state.origin_e7, state.lat_e7, state.lon_e7)
    down = -(state.alt_mm - state.origin_e7[2]) / 1000.0
    x, y, z = state.local_ned
    apart = math.sqrt((north - x) ** 2 + (east - y) ** 2 + (down - z) ** 2)
    if apart > AGREE_M:
        return (f"GLOBAL_POSITION_INT and LOCAL_POSITION_NED disagree by {apart:.1f} m "
                f"(more than {AGREE_M:g} m)")  # fmt: skip
    return None


def autopilot_for(autopilot_id: int) -> Autopilot | None:
    """The strategy for a HEARTBEAT.autopilot value, None if the flavour is not supported."""
    cls = Autopilot.registry.get(autopilot_id)
    return cls() if cls is not None else None
