"""The live state of every vehicle, fed by validated MAVLink messages, and fleet snapshots.

Ingest is cheap on purpose (the 50 000 msg/s target): a message only stores its raw fields; the
geodetic -> domain conversion runs once per control tick, vectorised over the fleet, in
:meth:`Fleet.snapshot`. A value that is out of range or not finite is dropped and counted, never
stored, so it can never drive a vehicle. Positions carry their arrival time: the control loop
holds a vehicle whose position is older than the stale timeout and drops it from the computation
after the lost timeout.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from .frames import MissionFrame

MAV = mavlink2
NEVER = -math.inf
# time_boot_ms going back by more than this is a reboot, not a reordered packet.
_REBOOT_BACKSTEP_MS = 10_000
_MAX_REL_ALT_MM = 10_000_000
_MAX_SPEED_CM_S = 10_000
_MAX_PARAMS = 256


@dataclass(slots=True)
class VehicleState:
    """What the ground station knows of one vehicle; times are the ground station's clock."""

    sysid: int
    autopilot: int | None = None
    base_mode: int = 0
    custom_mode: int = 0
    system_status: int = 0
    heartbeat_at: float = NEVER
    last_rx: float = NEVER
    # GLOBAL_POSITION_INT, raw units (1e-7 deg, mm, cm/s)
    lat_e7: int = 0
    lon_e7: int = 0
    alt_mm: int = 0
    rel_alt_mm: int = 0
    vel_ned_cm_s: tuple[int, int, int] = (0, 0, 0)
    position_boot_ms: int = -1
    position_at: float = NEVER
    # SYS_STATUS
    sensors_present: int = 0
    sensors_enabled: int = 0
    sensors_health: int = 0
    voltage_v: float = math.nan
    battery_pct: int | None = None
    # EKF_STATUS_REPORT / ESTIMATOR_STATUS flags
    estimator_flags: int | None = None
    landed_state: int = MAV.MAV_LANDED_STATE_UNDEFINED
    last_text: str = ""
    params: dict[str, float] = field(default_factory=dict)  # PARAM_VALUE echoes
    msg_seen: dict[int, float] = field(default_factory=dict)
    rejected: int = 0

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def has_position(self) -> bool:
        return self.position_at > NEVER

    @property
    def rel_alt_m(self) -> float:
        return self.rel_alt_mm / 1000.0

    @property
    def home_amsl_m(self) -> float:
        """AMSL of home: GLOBAL_POSITION_INT.alt − relative_alt."""
        return (self.alt_mm - self.rel_alt_mm) / 1000.0

    def seen(self, msg_id: int) -> float:
        return self.msg_seen.get(msg_id, NEVER)


def _heartbeat(v: VehicleState, m) -> bool:
    v.autopilot = m.autopilot
    v.base_mode = m.base_mode
    v.custom_mode = m.custom_mode
    v.system_status = m.system_status
    v.heartbeat_at = v.last_rx
    return True


def _global_position(v: VehicleState, m) -> bool:
    lat, lon, rel = m.lat, m.lon, m.relative_alt
    if not (-900_000_000 <= lat <= 900_000_000 and -1_800_000_000 <= lon <= 1_800_000_000):
        return False
    if lat == 0 and lon == 0:  # ArduPilot sends 0, 0 before it has a position
        return False
    if abs(rel) > _MAX_REL_ALT_MM or max(abs(m.vx), abs(m.vy), abs(m.vz)) > _MAX_SPEED_CM_S:
        return False
    boot = m.time_boot_ms
    if 0 <= boot < v.position_boot_ms and v.position_boot_ms - boot < _REBOOT_BACKSTEP_MS:
        return False  # older than what we have: reordered or duplicated
    v.lat_e7, v.lon_e7, v.alt_mm, v.rel_alt_mm = lat, lon, m.alt, rel
    v.vel_ned_cm_s = (m.vx, m.vy, m.vz)
    v.position_boot_ms = boot
    v.position_at = v.last_rx
    return True


def _sys_status(v: VehicleState, m) -> bool:
    v.sensors_present = m.onboard_control_sensors_present
    v.sensors_enabled = m.onboard_control_sensors_enabled
    v.sensors_health = m.onboard_control_sensors_health
    v.voltage_v = m.voltage_battery / 1000.0 if m.voltage_battery != 0xFFFF else math.nan
    v.battery_pct = m.battery_remaining if 0 <= m.battery_remaining <= 100 else v.battery_pct
    return True


def _estimator(v: VehicleState, m) -> bool:
    v.estimator_flags = m.flags
    return True


def _extended_sys_state(v: VehicleState, m) -> bool:
    v.landed_state = m.landed_state
    return True


def _battery(v: VehicleState, m) -> bool:
    if 0 <= m.battery_remaining <= 100:
        v.battery_pct = m.battery_remaining
    return True


def _statustext(v: VehicleState, m) -> bool:
    v.last_text = m.text if isinstance(m.text, str) else str(m.text)
    return True


def _param_value(v: VehicleState, m) -> bool:
    name = m.param_id if isinstance(m.param_id, str) else m.param_id.decode("ascii", "replace")
    value = float(m.param_value)
    if not math.isfinite(value):
        return False
    name = name.rstrip("\x00")
    if name not in v.params and len(v.params) >= _MAX_PARAMS:
        return False  # a vehicle may not grow our memory without bound
    v.params[name] = value
    return True


Handler = Callable[[VehicleState, object], bool]
HANDLERS: dict[int, Handler] = {
    MAV.MAVLINK_MSG_ID_HEARTBEAT: _heartbeat,
    MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _global_position,
    MAV.MAVLINK_MSG_ID_SYS_STATUS: _sys_status,
    MAV.MAVLINK_MSG_ID_EKF_STATUS_REPORT: _estimator,
    MAV.MAVLINK_MSG_ID_ESTIMATOR_STATUS: _estimator,
    MAV.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _extended_sys_state,
    MAV.MAVLINK_MSG_ID_BATTERY_STATUS: _battery,
    MAV.MAVLINK_MSG_ID_STATUSTEXT: _statustext,
    MAV.MAVLINK_MSG_ID_PARAM_VALUE: _param_value,
}
AUTOPILOT_COMPID = MAV.MAV_COMP_ID_AUTOPILOT1


@dataclass(frozen=True)
class FleetSnapshot:
    """The fleet at one instant, as arrays in the order of ``sysids``.

    vel_domain: the velocity measured with each position (GLOBAL_POSITION_INT vx, vy, vz) in
    domain units/s (None: not measured, zero). airborne: as last reported, armed and not landed
    (None: all airborne, the cautious reading); a vehicle on the ground is never an obstacle.
    """

    t: float
    sysids: np.ndarray  # (N,) int
    pos_domain: np.ndarray  # (N, 3) domain units; NaN rows where no position was ever received
    position_age_s: np.ndarray  # (N,) inf where never
    link_age_s: np.ndarray  # (N,) since any message
    vel_domain: np.ndarray | None = None  # (N, 3) units/s
    airborne: np.ndarray | None = None  # (N,) bool

    def __post_init__(self) -> None:
        n = len(self.sysids)
        if self.vel_domain is None:
            object.__setattr__(self, "vel_domain", np.zeros((n, 3)))
        if self.airborne is None:
            object.__setattr__(self, "airborne", np.ones(n, dtype=bool))

    def index(self) -> dict[int, int]:
        return {int(s): i for i, s in enumerate(self.sysids)}


class Fleet:
    """Vehicles by system id. Only messages from autopilot components (compid 1) update state."""

    def __init__(self, frame: MissionFrame, *, max_vehicles: int = 4096) -> None:
        self.frame = frame
        self.vehicles: dict[int, VehicleState] = {}
        self.max_vehicles = max_vehicles
        self.ignored = 0
        self.rejected = 0

    def ingest(self, msg, now: float) -> VehicleState | None:
        """Apply one routed, framing-valid message; returns the vehicle it updated."""
        header = msg.get_header()
        if header.srcComponent != AUTOPILOT_COMPID:
            self.ignored += 1
            return None
        sysid = header.srcSystem
        vehicle = self.vehicles.get(sysid)
        msg_id = msg.get_msgId()
        if vehicle is None:
            # A vehicle exists once it has sent a HEARTBEAT from a vehicle (not a GCS).
            if msg_id != MAV.MAVLINK_MSG_ID_HEARTBEAT or msg.type == MAV.MAV_TYPE_GCS:
                self.ignored += 1
                return None
            if len(self.vehicles) >= self.max_vehicles:
                self.ignored += 1
                return None
            vehicle = self.vehicles[sysid] = VehicleState(sysid)
        vehicle.last_rx = now
        handler = HANDLERS.get(msg_id)
        if handler is None:
            return vehicle
        if handler(vehicle, msg):
            vehicle.msg_seen[msg_id] = now
        else:
            vehicle.rejected += 1
            self.rejected += 1
        return vehicle

    def snapshot(self, now: float, sysids: Iterable[int] | None = None) -> FleetSnapshot:
        """Positions (domain units) and ages of ``sysids`` (default: all, sorted)."""
        ids = sorted(self.vehicles) if sysids is None else list(sysids)
        vs = [self.vehicles[s] for s in ids]
        n = len(vs)
        raw = np.array(
            [(v.lat_e7, v.lon_e7, v.rel_alt_mm, v.position_at, v.last_rx, *v.vel_ned_cm_s)
             for v in vs],
            dtype=float,
        ).reshape(n, 8)  # fmt: skip
        pos = self.frame.domain_from_geodetic(raw[:, 0] * 1e-7, raw[:, 1] * 1e-7, raw[:, 2] * 1e-3)
        never = ~np.isfinite(raw[:, 3])
        pos[never] = np.nan
        on_ground = MAV.MAV_LANDED_STATE_ON_GROUND
        return FleetSnapshot(
            t=now,
            sysids=np.array(ids, dtype=int),
            pos_domain=pos.reshape(n, 3),
            position_age_s=now - raw[:, 3],
            link_age_s=now - raw[:, 4],
            vel_domain=self.frame.domain_from_vel_ned(raw[:, 5:8] * 0.01),
            airborne=np.array([v.armed and v.landed_state != on_ground for v in vs], dtype=bool),
        )
