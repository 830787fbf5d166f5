"""The live state of every vehicle, fed by validated MAVLink messages, and fleet snapshots.

Position source. Coverage and the safety filter get each vehicle's own EKF solution,
LOCAL_POSITION_NED, placed in the mission frame through that vehicle's GPS_GLOBAL_ORIGIN (the
origin of its local frame) and its HOME_POSITION (whose x, y, z both autopilots give in that local
frame): east/north = origin's offset in the mission frame + local (y, x); z = height above home =
home.z − z. The local solution is what the autopilot itself flies by, and it is smooth where the
global one need not be (PX4 SITL with SIH: GLOBAL_POSITION_INT.relative_alt jumped 1.1-1.4 m every
few tenths of a second while LOCAL_POSITION_NED.z moved by millimetres). GLOBAL_POSITION_INT is
kept for the cross-check of readiness and for the operator. Origin and home are frozen while the
vehicle is in the air: a change then would move its position in the mission frame by a step no
flight made.

Each source passes a `PositionTrack`: a step the measured velocity cannot explain is an estimator
glitch, dropped and counted, never stored (see `position_track`).

Ingest is cheap on purpose (the 50 000 msg/s target): a message only stores its raw fields; the
conversion to the domain runs once per control tick, vectorised over the fleet, in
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

from groundstation.vehicles.events import EventQueue, Notice
from groundstation.vehicles.frames import MissionFrame, north_east_m
from groundstation.vehicles.position_track import PositionTrack

MAV = mavlink2
NEVER = -math.inf
NAN3 = (math.nan, math.nan, math.nan)
# time_boot_ms going back by more than this is a reboot, not a reordered packet.
_REBOOT_BACKSTEP_MS = 10_000
_MAX_REL_ALT_MM = 10_000_000
_MAX_SPEED_CM_S = 10_000
_MAX_LOCAL_M = 100_000.0
_MAX_ACCURACY_M = 10_000.0
_MAX_PARAMS = 256
#: A reported accuracy older than this (s) is unknown: the streams carrying it come at 1 Hz.
ACCURACY_STALE_S = 5.0
#: Origin or home moving by more than this in the air is ignored (m; centimetres are rounding).
_FROZEN_TOLERANCE_M = 0.5
_IN_AIR = frozenset({MAV.MAV_LANDED_STATE_IN_AIR, MAV.MAV_LANDED_STATE_TAKEOFF,
                     MAV.MAV_LANDED_STATE_LANDING})  # fmt: skip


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
    # LOCAL_POSITION_NED, the position source: m and m/s NED about the vehicle's EKF origin
    local_ned: tuple[float, float, float] = NAN3
    local_vel_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    position_boot_ms: int = -1
    position_at: float = NEVER
    # GLOBAL_POSITION_INT, raw units (1e-7 deg, mm, cm/s)
    lat_e7: int = 0
    lon_e7: int = 0
    alt_mm: int = 0
    rel_alt_mm: int = 0
    vel_ned_cm_s: tuple[int, int, int] = (0, 0, 0)
    global_boot_ms: int = -1
    global_at: float = NEVER
    #: Latitude and longitude (1e-7 deg) of the first global sample (its step check's plane).
    global_ref_e7: tuple[int, int] | None = None
    # GPS_GLOBAL_ORIGIN (1e-7 deg, mm AMSL), and its east/north offset in the mission frame (m)
    origin_e7: tuple[int, int, int] | None = None
    origin_en_m: tuple[float, float] | None = None
    # HOME_POSITION: in the local frame (m NED) and geodetic (1e-7 deg, mm AMSL)
    home_local_ned: tuple[float, float, float] | None = None
    home_e7: tuple[int, int, int] | None = None
    # SYS_STATUS
    sensors_present: int = 0
    sensors_enabled: int = 0
    sensors_health: int = 0
    voltage_v: float = math.nan
    battery_pct: int | None = None
    # EKF_STATUS_REPORT / ESTIMATOR_STATUS flags
    estimator_flags: int | None = None
    # 1-sigma position accuracy (horizontal, vertical; m): the estimator's (ESTIMATOR_STATUS)
    # and the GPS receiver's (GPS_RAW_INT h_acc, v_acc)
    estimator_accuracy_m: tuple[float, float] | None = None
    gps_accuracy_m: tuple[float, float] | None = None
    landed_state: int = MAV.MAV_LANDED_STATE_UNDEFINED
    last_text: str = ""
    params: dict[str, float] = field(default_factory=dict)  # PARAM_VALUE echoes
    msg_seen: dict[int, float] = field(default_factory=dict)
    #: Messages heard per id (every id, handled or not): what the stream requester measures.
    msg_count: dict[int, int] = field(default_factory=dict)
    rejected: int = 0
    local_track: PositionTrack = field(default_factory=lambda: PositionTrack("LOCAL_POSITION_NED"))
    global_track: PositionTrack = field(
        default_factory=lambda: PositionTrack("GLOBAL_POSITION_INT")
    )
    #: What an operator should read (glitches, frozen origin); drained by `Fleet.drain_events`.
    events: EventQueue = field(default_factory=EventQueue)
    #: Origin or home moves reported in this flight (reported once a flight).
    frozen_reported: set[str] = field(default_factory=set)

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def in_air(self) -> bool:
        return self.landed_state in _IN_AIR

    @property
    def placed(self) -> bool:
        """Origin and home are known: the local solution can be placed in the mission frame."""
        return self.origin_en_m is not None and self.home_local_ned is not None

    @property
    def has_position(self) -> bool:
        """A local solution was accepted and can be placed in the mission frame."""
        return self.position_at > NEVER and self.placed

    @property
    def rel_alt_m(self) -> float:
        """GLOBAL_POSITION_INT.relative_alt (m): what the global solution says, for the record."""
        return self.rel_alt_mm / 1000.0

    @property
    def height_m(self) -> float:
        """Height above home (m) from the local solution; the global one's until it is placed."""
        if self.has_position:
            assert self.home_local_ned is not None
            return self.home_local_ned[2] - self.local_ned[2]
        return self.rel_alt_m

    @property
    def vel_ned_m_s(self) -> tuple[float, float, float]:
        """Measured velocity (m/s NED), from the position source."""
        if self.position_at > NEVER:
            return self.local_vel_ned
        vn, ve, vd = self.vel_ned_cm_s
        return vn / 100.0, ve / 100.0, vd / 100.0

    def sigma_at(self, now: float) -> float:
        """1-sigma 3-D position uncertainty (m) the vehicle reports: its estimator's, else its
        GPS's, each only while it keeps coming (a stream the service stopped, PX4's GPS_RAW_INT,
        must not stand in with an old value); NaN when it reports neither."""
        for acc, msg_id in ((self.estimator_accuracy_m, MAV.MAVLINK_MSG_ID_ESTIMATOR_STATUS),
                            (self.gps_accuracy_m, MAV.MAVLINK_MSG_ID_GPS_RAW_INT)):  # fmt: skip
            if acc is not None and now - self.seen(msg_id) <= ACCURACY_STALE_S:
                return math.hypot(*acc)
        return math.nan

    def seen(self, msg_id: int) -> float:
        return self.msg_seen.get(msg_id, NEVER)

    def drain_events(self) -> list[Notice]:
        """Its own events and its position tracks', each track's named for the vehicle."""
        out = self.events.drain()
        for track in (self.local_track, self.global_track):
            out += [Notice(f"vehicle {self.sysid}: {e.text}") for e in track.events.drain()]
        return out


def _heartbeat(v: VehicleState, m) -> bool:
    v.autopilot = m.autopilot
    v.base_mode = m.base_mode
    v.custom_mode = m.custom_mode
    v.system_status = m.system_status
    v.heartbeat_at = v.last_rx
    return True


def _newer(boot_ms: int, last_ms: int) -> bool:
    """False for a sample older than the one we have (reordered or duplicated); a clock that
    went back by more than a reboot's worth is a reboot, accepted."""
    return not (0 <= boot_ms < last_ms and last_ms - boot_ms < _REBOOT_BACKSTEP_MS)


def _local_position(v: VehicleState, m) -> bool:
    pos, vel = (m.x, m.y, m.z), (m.vx, m.vy, m.vz)
    if not all(math.isfinite(c) for c in (*pos, *vel)):
        return False
    if max(map(abs, pos)) > _MAX_LOCAL_M or max(map(abs, vel)) > _MAX_SPEED_CM_S / 100.0:
        return False
    boot = m.time_boot_ms
    if not _newer(boot, v.position_boot_ms):
        return False
    if not v.local_track.check(boot / 1000.0, pos, vel):
        return False
    v.local_ned, v.local_vel_ned = pos, vel
    v.position_boot_ms = boot
    v.position_at = v.last_rx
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
    if not _newer(boot, v.global_boot_ms):
        return False
    # The step check in metres north, east, down of the tangent plane at the first sample (a
    # linearisation: samples are metres apart; a cos(lat) of each sample's own would turn 1 m
    # north into 1.5 m east at 35° S).
    if v.global_ref_e7 is None:
        v.global_ref_e7 = (lat, lon)
    ned = (*north_east_m(v.global_ref_e7, lat, lon), -m.alt / 1000.0)
    vel = (m.vx / 100.0, m.vy / 100.0, m.vz / 100.0)
    if not v.global_track.check(boot / 1000.0, ned, vel):
        return False
    v.lat_e7, v.lon_e7, v.alt_mm, v.rel_alt_mm = lat, lon, m.alt, rel
    v.vel_ned_cm_s = (m.vx, m.vy, m.vz)
    v.global_boot_ms = boot
    v.global_at = v.last_rx
    return True


def _geodetic_e7(lat: int, lon: int, alt_mm: int) -> tuple[int, int, int] | None:
    ok = -900_000_000 <= lat <= 900_000_000 and -1_800_000_000 <= lon <= 1_800_000_000
    return (lat, lon, alt_mm) if ok and not (lat == 0 and lon == 0) else None


def _moved_in_air(v: VehicleState, old: tuple[int, int, int] | None, new: tuple[int, int, int],
                  what: str) -> float | None:  # fmt: skip
    """How far ``what`` moved (m) while the vehicle is in the air; None on the ground or before
    it is set, where it may change. In the air the one from before takeoff is kept, whatever
    comes: PX4 corrects its home altitude in steps of ≥ 1 m for 120 s after takeoff, and steps
    under the tolerance would add up. A move beyond it is reported once a flight."""
    if old is None or not v.in_air:
        v.frozen_reported.discard(what)
        return None
    north, east = north_east_m(old, new[0], new[1])
    up = (new[2] - old[2]) / 1000.0
    moved = math.sqrt(north * north + east * east + up * up)
    if moved > _FROZEN_TOLERANCE_M and what not in v.frozen_reported:
        v.frozen_reported.add(what)
        v.events.notice(f"vehicle {v.sysid}: {what} moved {moved:.1f} m in the air: the one "
                        "from before takeoff is kept for this flight")  # fmt: skip
    return moved


def _origin(v: VehicleState, m) -> bool:
    origin = _geodetic_e7(m.latitude, m.longitude, m.altitude)
    if origin is None:
        return False
    moved = _moved_in_air(v, v.origin_e7, origin, "GPS_GLOBAL_ORIGIN")
    if moved is not None:
        return moved <= _FROZEN_TOLERANCE_M  # kept; a real move is counted as rejected
    v.origin_e7 = origin  # the fleet places it in the mission frame (Fleet.ingest)
    return True


def _home(v: VehicleState, m) -> bool:
    home = _geodetic_e7(m.latitude, m.longitude, m.altitude)
    local = (m.x, m.y, m.z)
    if home is None or not all(math.isfinite(c) and abs(c) <= _MAX_LOCAL_M for c in local):
        return False  # ArduPilot sends NaN for x, y, z until its EKF has an origin
    moved = _moved_in_air(v, v.home_e7, home, "HOME_POSITION")
    if moved is not None:
        return moved <= _FROZEN_TOLERANCE_M
    v.home_e7, v.home_local_ned = home, local
    return True


def _accuracy(h_m: float, v_m: float) -> tuple[float, float] | None:
    ok = all(math.isfinite(a) and 0.0 < a <= _MAX_ACCURACY_M for a in (h_m, v_m))
    return (h_m, v_m) if ok else None


def _sys_status(v: VehicleState, m) -> bool:
    v.sensors_present = m.onboard_control_sensors_present
    v.sensors_enabled = m.onboard_control_sensors_enabled
    v.sensors_health = m.onboard_control_sensors_health
    v.voltage_v = m.voltage_battery / 1000.0 if m.voltage_battery != 0xFFFF else math.nan
    v.battery_pct = m.battery_remaining if 0 <= m.battery_remaining <= 100 else v.battery_pct
    return True


def _ekf_status(v: VehicleState, m) -> bool:
    v.estimator_flags = m.flags
    return True


def _estimator_status(v: VehicleState, m) -> bool:
    v.estimator_flags = m.flags
    v.estimator_accuracy_m = _accuracy(m.pos_horiz_accuracy, m.pos_vert_accuracy)
    return True


def _gps_raw(v: VehicleState, m) -> bool:
    fix = m.fix_type >= MAV.GPS_FIX_TYPE_3D_FIX
    v.gps_accuracy_m = _accuracy(m.h_acc / 1000.0, m.v_acc / 1000.0) if fix else None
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
    MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _local_position,
    MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _global_position,
    MAV.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: _origin,
    MAV.MAVLINK_MSG_ID_HOME_POSITION: _home,
    MAV.MAVLINK_MSG_ID_GPS_RAW_INT: _gps_raw,
    MAV.MAVLINK_MSG_ID_SYS_STATUS: _sys_status,
    MAV.MAVLINK_MSG_ID_EKF_STATUS_REPORT: _ekf_status,
    MAV.MAVLINK_MSG_ID_ESTIMATOR_STATUS: _estimator_status,
    MAV.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _extended_sys_state,
    MAV.MAVLINK_MSG_ID_BATTERY_STATUS: _battery,
    MAV.MAVLINK_MSG_ID_STATUSTEXT: _statustext,
    MAV.MAVLINK_MSG_ID_PARAM_VALUE: _param_value,
}
AUTOPILOT_COMPID = MAV.MAV_COMP_ID_AUTOPILOT1


@dataclass(frozen=True)
class FleetSnapshot:
    """The fleet at one instant, as arrays in the order of ``sysids``.

    vel_domain: the velocity measured with each position (LOCAL_POSITION_NED vx, vy, vz) in
    domain units/s (None: not measured, zero). airborne: as last reported, armed and not landed
    (None: all airborne, the cautious reading); a vehicle on the ground is never an obstacle.
    sigma_m: the 1-sigma 3-D position uncertainty each reports, metres (None: NaN, unknown).
    drift_domain: the apparent velocity its velocity reports do not explain (`position_track`),
    domain units/s, and drift_spread_m_s how far that strays from its average, m/s (None: 0).
    """

    t: float
    sysids: np.ndarray  # (N,) int
    pos_domain: np.ndarray  # (N, 3) domain units; NaN rows where no position is known
    position_age_s: np.ndarray  # (N,) inf where never
    link_age_s: np.ndarray  # (N,) since any message
    vel_domain: np.ndarray | None = None  # (N, 3) units/s
    airborne: np.ndarray | None = None  # (N,) bool
    sigma_m: np.ndarray | None = None  # (N,) m
    drift_domain: np.ndarray | None = None  # (N, 3) units/s
    drift_spread_m_s: np.ndarray | None = None  # (N,) m/s

    def __post_init__(self) -> None:
        n = len(self.sysids)
        if self.drift_domain is None:
            object.__setattr__(self, "drift_domain", np.zeros((n, 3)))
        if self.drift_spread_m_s is None:
            object.__setattr__(self, "drift_spread_m_s", np.zeros(n))
        if self.vel_domain is None:
            object.__setattr__(self, "vel_domain", np.zeros((n, 3)))
        if self.airborne is None:
            object.__setattr__(self, "airborne", np.ones(n, dtype=bool))
        if self.sigma_m is None:
            object.__setattr__(self, "sigma_m", np.full(n, np.nan))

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

    @property
    def glitches(self) -> int:
        """Position samples dropped as estimator glitches, over every vehicle and source."""
        return sum(v.local_track.glitches + v.global_track.glitches
                   for v in self.vehicles.values())  # fmt: skip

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
        counts = vehicle.msg_count
        counts[msg_id] = counts.get(msg_id, 0) + 1
        handler = HANDLERS.get(msg_id)
        if handler is None:
            return vehicle
        if handler(vehicle, msg):
            vehicle.msg_seen[msg_id] = now
            if msg_id == MAV.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
                self._place(vehicle)
        else:
            vehicle.rejected += 1
            self.rejected += 1
        return vehicle

    def _place(self, v: VehicleState) -> None:
        """East/north of the vehicle's EKF origin in the mission frame (once per origin)."""
        assert v.origin_e7 is not None
        lat, lon, _alt = v.origin_e7
        enu = self.frame.enu_from_geodetic(np.array([lat * 1e-7]), np.array([lon * 1e-7]),
                                           np.zeros(1))  # fmt: skip
        v.origin_en_m = (float(enu[0, 0]), float(enu[0, 1]))

    def drain_events(self) -> list[Notice]:
        """What the vehicles' states have to tell an operator since the last call."""
        out: list[Notice] = []
        for v in self.vehicles.values():
            if v.events or v.local_track.events or v.global_track.events:
                out += v.drain_events()
        return out

    def snapshot(self, now: float, sysids: Iterable[int] | None = None) -> FleetSnapshot:
        """Positions (domain units) and ages of ``sysids`` (default: all, sorted)."""
        ids = sorted(self.vehicles) if sysids is None else list(sysids)
        vs = [self.vehicles[s] for s in ids]
        n = len(vs)
        unplaced = (math.nan, math.nan)
        raw = np.array(
            [(*(v.origin_en_m or unplaced), *v.local_ned,
              (v.home_local_ned or NAN3)[2], v.position_at, v.last_rx, *v.local_vel_ned,
              v.sigma_at(now), *v.local_track.drift, v.local_track.drift_spread) for v in vs],
            dtype=float,
        ).reshape(n, 16)  # fmt: skip
        east = raw[:, 0] + raw[:, 3]  # origin east + local y (east)
        north = raw[:, 1] + raw[:, 2]  # origin north + local x (north)
        up = raw[:, 5] - raw[:, 4]  # height above home: home z − z (NED)
        pos = self.frame.domain_from_enu(np.column_stack([east, north, up]))
        never = ~np.isfinite(raw[:, 6])
        pos[never] = np.nan
        on_ground = MAV.MAV_LANDED_STATE_ON_GROUND
        return FleetSnapshot(
            t=now,
            sysids=np.array(ids, dtype=int),
            pos_domain=pos.reshape(n, 3),
            position_age_s=now - raw[:, 6],
            link_age_s=now - raw[:, 7],
            vel_domain=self.frame.domain_from_vel_ned(raw[:, 8:11]),
            airborne=np.array([v.armed and v.landed_state != on_ground for v in vs], dtype=bool),
            sigma_m=raw[:, 11],
            drift_domain=self.frame.domain_from_vel_ned(raw[:, 12:15]),
            drift_spread_m_s=raw[:, 15],
        )
