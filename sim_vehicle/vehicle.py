"""One emulated vehicle, sans-I/O: messages and the time go in, messages come out.

:meth:`Vehicle.handle` takes a decoded MAVLink message and returns the immediate replies;
:meth:`Vehicle.poll` runs the 10 Hz logic (start-up sequence, failsafes, flight phases) and returns
the telemetry due. The body it flies is a row of the swarm's vectorised
:class:`~sim_vehicle.dynamics.Dynamics`. Everything that differs between autopilots is asked of the
vehicle's :class:`~sim_vehicle.flavours.base.Flavour`.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import pymap3d
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from protocols.mavlink.codec import MAVLinkMessage, addressed_to
from sim_vehicle import battery as battery_model
from sim_vehicle import commands, services, telemetry
from sim_vehicle.battery import Battery
from sim_vehicle.dynamics import AxisMode, Dynamics
from sim_vehicle.faults import GpsFault
from sim_vehicle.flavours.base import (
    EstimatorState,
    Event,
    FailsafeAction,
    Flavour,
    ModeKind,
    ModeSpec,
    SetpointLossAction,
    Tuning,
)
from sim_vehicle.params import ParamStore
from sim_vehicle.sensors import DEGRADED_SIGMA_M
from sim_vehicle.setpoints import Setpoint, SetpointError, decode_global, decode_local
from sim_vehicle.signing import StoredKey
from sim_vehicle.snapshot import Snapshot
from sim_vehicle.streams import StreamScheduler

MAV = mavlink2
LOGIC_PERIOD_S = 0.1
#: Fractions of the boot time at which SITL gets a GPS fix and passes its pre-arm checks (PREARM
#: bit at ~23 s of the ~41 s until the EKF uses GPS).
GPS_FIX_FRACTION = 0.1
PREARM_FRACTION = 0.55
_TAKEOFF_DONE_MARGIN_M = 0.1
_STOPPED_M_S = 0.2
_RTL_ARRIVED_M = 1.0
_LIFTOFF_M_S = 0.05
_MAX_TAKEOFF_ALT_M = 1000.0


class Nav(enum.Enum):
    """What the vehicle is doing, whatever its flight mode is called."""

    GROUND = "ground"
    TAKEOFF = "takeoff"
    HOLD = "hold"
    BRAKE = "brake"
    VELOCITY = "velocity"
    POSITION = "position"
    LAND = "land"
    RTL_CLIMB = "rtl_climb"
    RTL_RETURN = "rtl_return"
    FALLING = "falling"


_FLYING = frozenset(Nav) - {Nav.GROUND, Nav.FALLING}
_SETPOINT_NAVS = frozenset({Nav.HOLD, Nav.BRAKE, Nav.VELOCITY, Nav.POSITION})


@dataclass(frozen=True)
class BootTimeline:
    """Seconds after boot start of the start-up milestones."""

    gps_fix_s: float
    prearm_s: float
    ekf_gps_s: float

    @classmethod
    def scaled(cls, boot_time_s: float) -> BootTimeline:
        return cls(GPS_FIX_FRACTION * boot_time_s, PREARM_FRACTION * boot_time_s, boot_time_s)


@dataclass
class VehicleCounters:
    """Input a vehicle received and what became of it."""

    messages_in: int = 0
    wrong_target: int = 0
    ignored: int = 0
    commands: int = 0
    commands_unsupported: int = 0
    commands_invalid: int = 0
    setpoints_applied: int = 0
    setpoints_ignored: int = 0
    setpoint_errors: dict[str, int] = field(default_factory=dict)
    params_rejected: int = 0

    def as_dict(self) -> dict[str, object]:
        d = dict(vars(self))
        d["setpoint_errors"] = dict(self.setpoint_errors)
        return d


@dataclass(frozen=True)
class VehicleTruth:
    """The emulator's ground truth of one vehicle (for tests and demos, not sent anywhere)."""

    index: int
    sysid: int
    alive: bool
    booted: bool
    armed: bool
    mode: str
    nav: str
    flying: bool
    pos_ned: tuple[float, float, float]
    vel_ned: tuple[float, float, float]
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    yaw_rad: float
    home: tuple[float, float, float]
    home_set: bool
    gps: str
    battery_remaining: float
    failsafe: bool


class Vehicle:
    def __init__(
        self,
        *,
        index: int,
        sysid: int,
        uid: int,
        flavour: Flavour,
        dyn: Dynamics,
        body: int,
        origin: tuple[float, float, float],
        params: ParamStore,
        boot_time_s: float,
        stream_phase: float,
        snapshot: Callable[[], Snapshot],
        compid: int = MAV.MAV_COMP_ID_AUTOPILOT1,
    ) -> None:
        self.index = index
        self.sysid = sysid
        self.compid = compid
        self.uid = uid
        self.flavour = flavour
        self.dyn = dyn
        self.body = body
        #: EKF origin and home (the boot location on the ground); each vehicle has its own.
        self.origin = origin
        self.params = params
        self.timeline = BootTimeline.scaled(boot_time_s)
        self.streams = StreamScheduler(flavour.default_streams, stream_phase)
        self.snapshot = snapshot
        self.counters = VehicleCounters()
        self.tuning: Tuning = flavour.tuning(params)
        self._tuning_version = params.version
        self.battery = Battery(self.tuning.battery_capacity_mah)
        self.dyn.set_limits(body, self.tuning.limits)

        self.alive = True
        self.boot_start: float | None = None
        self.home_set = False
        self.armed = False
        self.mode: ModeSpec = flavour.mode(flavour.boot_mode)
        self.nav = Nav.GROUND
        self.gps = GpsFault.OK
        self.battery_low = False
        self.gcs_failsafe = False
        self.battery_failsafe = False
        self.gps_failsafe = False
        #: Reason an arm-time check fails (fault injection), until ``_arm_refused_until``.
        self.arm_refusal: str | None = None
        self._arm_refused_until = math.inf
        self._takeoff_alt_m = 0.0
        self._disarm_at: float | None = None
        self._last_setpoint_at = -math.inf
        self._velocity_since = -math.inf
        self._gcs_seen_at: float | None = None
        self._next_logic = math.inf
        self._last_logic = 0.0
        self._outbox: list[MAVLinkMessage] = []
        #: The signing key and timestamp the firmware keeps (its radio applies them).
        self.signing = StoredKey()

    # ----------------------------------------------------------------------------- life cycle

    def start_boot(self, now: float) -> None:
        """Power on the firmware (idempotent): the start-up sequence runs from ``now``."""
        if self.boot_start is not None:
            return
        self.boot_start = now
        self.streams.start(now)
        self._next_logic = now
        self._last_logic = now

    @property
    def booted(self) -> bool:
        return self.boot_start is not None

    def time_boot_ms(self, now: float) -> int:
        start = now if self.boot_start is None else self.boot_start
        return int((now - start) * 1000.0) & 0xFFFFFFFF

    def next_due(self) -> float:
        if not self.alive or self.boot_start is None:
            return math.inf
        return min(self._next_logic, self.streams.next_due())

    def poll(self, now: float) -> list[MAVLinkMessage]:
        """Run the logic if due and return what is due to be sent at ``now``."""
        if not self.alive or self.boot_start is None:
            return []
        if now >= self._next_logic:
            self._logic(now)
            self._next_logic = max(self._next_logic + LOGIC_PERIOD_S, now)
        out, self._outbox = self._outbox, []
        due = [m for m in self.streams.due(now) if m not in self.flavour.on_change_only]
        if due:
            snap = self.snapshot()
            for msg_id in due:
                msg = telemetry.build(self, msg_id, now, snap)
                if msg is not None:
                    out.append(msg)
        return out

    def take_outbox(self) -> list[MAVLinkMessage]:
        out, self._outbox = self._outbox, []
        return out

    # ---------------------------------------------------------------------------- input

    def handle(self, msg: MAVLinkMessage, now: float) -> list[MAVLinkMessage]:
        """React to one message from a ground station; return the immediate replies."""
        if not self.alive or self.boot_start is None:
            return []
        self.counters.messages_in += 1
        if not addressed_to(msg, self.sysid, self.compid):
            self.counters.wrong_target += 1
            return []
        handler = _HANDLERS.get(msg.get_msgId())
        if handler is None:
            self.counters.ignored += 1
            return []
        out = handler(self, msg, now)
        return self.take_outbox() + out

    def _on_heartbeat(self, msg: MAVLinkMessage, now: float) -> list[MAVLinkMessage]:
        gcs = self.tuning.gcs_sysid
        if msg.type == MAV.MAV_TYPE_GCS and (gcs is None or msg.get_srcSystem() == gcs):
            self._gcs_seen_at = now
        return []

    def _on_setpoint_local(self, msg: MAVLinkMessage, now: float) -> list[MAVLinkMessage]:
        pos = self.dyn.pos_ned[self.body]
        result = decode_local(
            msg, pos_ned_now=(pos[0], pos[1], pos[2]), yaw_now=float(self.dyn.yaw[self.body])
        )
        self._on_setpoint(result, now)
        return []

    def _on_setpoint_global(self, msg: MAVLinkMessage, now: float) -> list[MAVLinkMessage]:
        self._on_setpoint(decode_global(msg, origin=self.origin, home_alt_m=self.origin[2]), now)
        return []

    def _on_setpoint(self, result: Setpoint | SetpointError, now: float) -> None:
        if isinstance(result, SetpointError):
            errors = self.counters.setpoint_errors
            errors[result.value] = errors.get(result.value, 0) + 1
            return
        self._last_setpoint_at = now
        if not self._honours_setpoint(result):
            self.counters.setpoints_ignored += 1
            return
        self.counters.setpoints_applied += 1
        if result.yaw_rad is not None or result.yaw_rate_rad_s is not None:
            self.dyn.command_yaw(self.body, result.yaw_rad, result.yaw_rate_rad_s or 0.0)
        if result.pos_ned is not None:
            self._set_nav(Nav.POSITION, pos_ned=result.pos_ned)
        else:
            assert result.vel_ned is not None
            self._set_nav(Nav.VELOCITY, vel_ned=result.vel_ned)
            self._velocity_since = now

    def _honours_setpoint(self, sp: Setpoint) -> bool:
        if not (self.armed and self.mode.kind is ModeKind.GUIDED):
            return False
        if self.nav in _SETPOINT_NAVS:
            return True
        # Taking off from the ground by setpoint (PX4 OFFBOARD); ArduPilot ignores setpoints
        # until its takeoff has completed.
        return self.nav is Nav.GROUND and self.flavour.setpoints_on_ground and _climbs(sp)

    def _on_setup_signing(self, msg: MAVLinkMessage, _now: float) -> list[MAVLinkMessage]:
        """ArduPilot's handle_setup_signing: refused while armed, else stored and activated
        on every link at once; an all-zero key with timestamp 0 turns signing off."""
        if not self.flavour.supports_signing:
            self.counters.ignored += 1
        elif self.armed:
            self._event(Event.SIGNING_REFUSED_ARMED)
        else:
            self.signing.install(bytes(msg.secret_key), msg.initial_timestamp)
        return []

    def _on_set_mode(self, msg: MAVLinkMessage, now: float) -> list[MAVLinkMessage]:
        result = self.request_mode(
            self.flavour.decode_set_mode(msg.base_mode, msg.custom_mode), now
        )
        return [commands.ack(MAV.MAVLINK_MSG_ID_SET_MODE, result, msg)]

    # ----------------------------------------------------------------------- state queries

    @property
    def flying(self) -> bool:
        return self.nav in _FLYING

    def position_ok(self) -> bool:
        """The estimator has an absolute horizontal position (EKF using GPS)."""
        return self.home_set and self.gps is not GpsFault.NO_FIX

    def prearm_ok(self, now: float) -> bool:
        if self.boot_start is None or now < self.boot_start + self.timeline.prearm_s:
            return False
        return not self.battery_low and self.gps is not GpsFault.NO_FIX

    def prearm_health(self, now: float) -> bool:
        """The PREARM health bit of SYS_STATUS: the pre-arm checks for the current mode (both
        SITLs clear it in a mode that cannot be armed in yet: PX4 AUTO.LOITER, ArduCopter
        GUIDED, before the EKF has a position)."""
        return self.prearm_ok(now) and self._mode_arm_problem() is None

    def _mode_arm_problem(self) -> str | None:
        if not self.mode.armable:
            return f"Mode {self.mode.name} not armable"
        needs = self.mode.needs_position or self.mode.arm_needs_position
        return "Need Position Estimate" if needs and not self.position_ok() else None

    def gps_accuracy_m(self, now: float) -> tuple[float, float]:
        """1-sigma (horizontal, vertical) accuracy of the fix it reports, metres."""
        return self._accuracy(self.flavour.gps_accuracy_m, self.gps_fix(now))

    def estimator_accuracy_m(self) -> tuple[float, float]:
        """1-sigma (horizontal, vertical) accuracy of its position estimate, metres."""
        return self._accuracy(self.flavour.estimator_accuracy_m, self.position_ok())

    def _accuracy(self, good: tuple[float, float], ok: bool) -> tuple[float, float]:
        """``good`` with a good fix, worse with a degraded one, inf without."""
        if self.gps is GpsFault.DEGRADED:
            return good[0] + DEGRADED_SIGMA_M, good[1] + DEGRADED_SIGMA_M
        return good if ok else (math.inf, math.inf)

    def gps_fix(self, now: float) -> bool:
        started = self.boot_start is not None and now >= self.boot_start + self.timeline.gps_fix_s
        return started and self.gps is not GpsFault.NO_FIX

    @property
    def failsafe(self) -> bool:
        return self.gcs_failsafe or self.battery_failsafe or self.gps_failsafe

    def system_status(self, now: float) -> int:
        if not self.gps_fix(now) and self.gps is GpsFault.OK:
            return MAV.MAV_STATE_BOOT
        if self.failsafe:
            return MAV.MAV_STATE_CRITICAL
        if self.armed:
            return MAV.MAV_STATE_ACTIVE
        return MAV.MAV_STATE_STANDBY

    def landed_state(self) -> int:
        if self.nav is Nav.TAKEOFF:
            return MAV.MAV_LANDED_STATE_TAKEOFF
        if self.nav is Nav.LAND:
            return MAV.MAV_LANDED_STATE_LANDING
        if self.flying:
            return MAV.MAV_LANDED_STATE_IN_AIR
        return MAV.MAV_LANDED_STATE_ON_GROUND

    def estimator_state(self, now: float) -> EstimatorState:
        started = self.boot_start is not None and now >= self.boot_start + self.timeline.gps_fix_s
        horiz = self.position_ok()
        degraded = self.gps is GpsFault.DEGRADED
        at_rest = self.flavour.const_pos_at_rest and not self.flying
        return EstimatorState(
            attitude=started,
            horiz_abs=horiz,
            const_pos_mode=started and (not horiz or at_rest),
            gps_glitch=degraded,
            pos_variance=0.8 if degraded else (0.05 if horiz else 1.0),
            accuracy_m=self.estimator_accuracy_m(),
        )

    def truth(self) -> VehicleTruth:
        pos = self.dyn.pos_ned[self.body]
        vel = self.dyn.vel_ned[self.body]
        lat, lon, alt = pymap3d.ned2geodetic(pos[0], pos[1], pos[2], *self.origin)
        return VehicleTruth(
            index=self.index,
            sysid=self.sysid,
            alive=self.alive,
            booted=self.booted,
            armed=self.armed,
            mode=self.mode.name,
            nav=self.nav.value,
            flying=self.flying,
            pos_ned=(float(pos[0]), float(pos[1]), float(pos[2])),
            vel_ned=(float(vel[0]), float(vel[1]), float(vel[2])),
            lat_deg=float(lat),
            lon_deg=float(lon),
            alt_amsl_m=float(alt),
            yaw_rad=float(self.dyn.yaw[self.body]),
            home=self.origin,
            home_set=self.home_set,
            gps=self.gps.value,
            battery_remaining=self.battery.remaining,
            failsafe=self.failsafe,
        )

    # -------------------------------------------------------------------------- actions
    # Each returns a MAV_RESULT; a refusal also queues the flavour's STATUSTEXT.

    def arm(self, now: float, *, force: bool = False) -> int:
        if self.armed:
            return MAV.MAV_RESULT_ACCEPTED
        if not force:
            if not self.prearm_ok(now):
                reason = "Battery low" if self.battery_low else "Gyros inconsistent"
                self._event(Event.PREARM_FAILING, reason)
                return self.flavour.arm_refused_result
            reason = self._mode_arm_problem()
            if reason is not None:
                self._event(Event.ARM_REFUSED, reason)
                return self.flavour.arm_refused_result
        refusal = self.arm_check_failure(now)
        if refusal is not None and not (force and self.flavour.forced_arm_skips_arm_checks):
            self._event(Event.ARM_REFUSED, refusal)
            return self.flavour.arm_refused_result
        self.armed = True
        self._event(Event.ARMED)
        self._announce(now, self.flavour.announced_at_arming)  # home is set again here
        self._set_nav(Nav.GROUND)
        self._schedule_disarm(now, self.tuning.disarm_preflight_s)
        if self.mode.kind is ModeKind.TAKEOFF:
            self._start_takeoff(self._default_takeoff_alt())
        return MAV.MAV_RESULT_ACCEPTED

    def disarm(self, _now: float, *, force: bool = False) -> int:
        if not self.armed:
            return MAV.MAV_RESULT_ACCEPTED
        if self.flying and not force:
            return self.flavour.disarm_refused_result
        self.armed = False
        self._disarm_at = None
        self._event(Event.DISARMED)
        self._set_nav(Nav.FALLING if self.flying else Nav.GROUND)
        return MAV.MAV_RESULT_ACCEPTED

    def takeoff(self, _now: float, param7: float) -> int:
        """MAV_CMD_NAV_TAKEOFF; the flavour says what its altitude (param7) means."""
        height = -float(self.dyn.pos_ned[self.body][2])
        alt_m = self.flavour.takeoff_target_m(param7, self.tuning, self.origin[2], height)
        # Over 1 km from home either way (PX4's AMSL param7 of -1e9) is no altitude: refused.
        if alt_m is None or abs(alt_m) > _MAX_TAKEOFF_ALT_M:
            return MAV.MAV_RESULT_DENIED
        reason = None
        takeoff_mode = self.flavour.takeoff_mode
        if not self.armed:
            reason = "not armed"
        elif self.nav is not Nav.GROUND:
            reason = "already flying"
        elif not self.position_ok():
            reason = "EKF not using GPS"
        elif takeoff_mode is None and not self.mode.user_takeoff:
            reason = f"mode {self.mode.name} cannot take off"
        if reason is not None:
            self._event(Event.TAKEOFF_REFUSED, reason)
            return self.flavour.takeoff_refused_result
        if takeoff_mode is not None:
            self.mode = self.flavour.mode(takeoff_mode)
        if math.isnan(param7):
            self._event(Event.TAKEOFF_DEFAULT_ALT, f"{alt_m - height:.1f}")
        if alt_m < height:
            self._event(Event.TAKEOFF_ALREADY_HIGHER)  # it does not descend
        if alt_m <= height + _TAKEOFF_DONE_MARGIN_M:
            # Nothing to climb: the takeoff is complete where the vehicle stands.
            after = self.flavour.after_takeoff_mode
            if after is not None:
                self.mode = self.flavour.mode(after)
            return MAV.MAV_RESULT_ACCEPTED
        self._start_takeoff(alt_m)
        return MAV.MAV_RESULT_ACCEPTED

    def request_mode(self, spec: ModeSpec | None, now: float) -> int:
        reason = None
        if spec is None:
            reason = "unknown mode"
        elif spec == self.mode:
            return MAV.MAV_RESULT_ACCEPTED
        elif spec.kind is ModeKind.MISSION:
            reason = "no mission"
        elif spec.needs_position and not self.position_ok():
            reason = f"{spec.name} requires position"
        elif spec.kind is ModeKind.GUIDED and not self._setpoints_recent(now):
            reason = f"{spec.name} needs setpoints first"
        if reason is not None:
            self._event(Event.MODE_REFUSED, reason)
            return self.flavour.mode_refused_result
        assert spec is not None
        self._enter_mode(spec)
        return MAV.MAV_RESULT_ACCEPTED

    def _setpoints_recent(self, now: float) -> bool:
        # A mode that is left when setpoints stop cannot be entered without them (PX4 OFFBOARD).
        if self.tuning.setpoint_loss is not SetpointLossAction.LEAVE_MODE:
            return True
        return now - self._last_setpoint_at <= self.tuning.setpoint_timeout_s

    def _enter_mode(self, spec: ModeSpec) -> None:
        self.mode = spec
        if not self.flying:
            if spec.kind is ModeKind.TAKEOFF and self.armed and self.position_ok():
                self._start_takeoff(self._default_takeoff_alt())
            return
        if spec.kind is ModeKind.LAND:
            self._set_nav(Nav.LAND)
        elif spec.kind is ModeKind.RTL:
            self._set_nav(Nav.RTL_CLIMB)
        elif self.nav not in (Nav.HOLD, Nav.BRAKE):
            self._set_nav(Nav.BRAKE)

    def _default_takeoff_alt(self) -> float:
        default = self.tuning.default_takeoff_alt_m
        return 2.5 if default is None else default

    def _start_takeoff(self, alt_m: float) -> None:
        self._takeoff_alt_m = alt_m
        self._disarm_at = None
        self.dyn.set_limits(
            self.body, replace(self.tuning.limits, speed_up_m_s=self.tuning.takeoff_speed_m_s)
        )
        self._set_nav(Nav.TAKEOFF)

    # ------------------------------------------------------------------------ fault hooks

    def kill(self) -> None:
        """Vehicle death: silent from now on, motors off, falls."""
        self.alive = False
        self.armed = False
        self._set_nav(Nav.FALLING)

    def set_gps(self, fault: GpsFault, _now: float) -> None:
        if fault is self.gps:
            return
        self.gps = fault
        if fault is GpsFault.OK:
            self.gps_failsafe = False
            self._event(Event.GPS_RESTORED)
        elif fault is GpsFault.DEGRADED:
            self._event(Event.GPS_DEGRADED)
        else:
            self._event(Event.GPS_LOST)
            if self.flying:
                self.gps_failsafe = True
                self._failsafe(FailsafeAction.LAND)

    def refuse_arm(self, reason: str, until_s: float = math.inf) -> None:
        """Fail an arm-time check with ``reason`` until ``until_s``; pre-arm checks still pass."""
        self.arm_refusal = reason
        self._arm_refused_until = until_s

    def allow_arm(self) -> None:
        self.arm_refusal = None
        self._arm_refused_until = math.inf

    def arm_check_failure(self, now: float) -> str | None:
        """The failing arm-time check at ``now``, if any."""
        return self.arm_refusal if now < self._arm_refused_until else None

    def inject_battery_failsafe(self) -> None:
        """Drain the battery just below the low threshold; the next logic step reacts."""
        self.battery.drain_to(max(0.0, self.tuning.battery_low_fraction - 0.01))

    # -------------------------------------------------------------------------- logic

    def _logic(self, now: float) -> None:
        dt = now - self._last_logic
        self._last_logic = now
        self.refresh_tuning()
        assert self.boot_start is not None
        ekf_ready = now >= self.boot_start + self.timeline.ekf_gps_s
        if not self.home_set and ekf_ready and self.gps is not GpsFault.NO_FIX:
            self.home_set = True
            self._event(Event.EKF_USING_GPS)
            self._announce(now, self.flavour.announced_at_home)
        speed = math.hypot(*self.dyn.vel_ned[self.body])
        self.battery.update(
            dt, battery_model.current_draw_a(armed=self.armed, flying=self.flying, speed_m_s=speed)
        )
        self._check_setpoint_loss(now)
        self._check_gcs(now)
        self._check_battery()
        self._advance_nav(now, speed)
        disarm_due = self._disarm_at is not None and now >= self._disarm_at
        if self.armed and disarm_due and self.nav is Nav.GROUND:
            self.disarm(now)

    def refresh_tuning(self) -> None:
        """Re-derive settings after a parameter change."""
        if self.params.version == self._tuning_version:
            return
        self._tuning_version = self.params.version
        self.tuning = self.flavour.tuning(self.params)
        self.battery.capacity_mah = self.tuning.battery_capacity_mah
        if self.nav is not Nav.TAKEOFF:
            self.dyn.set_limits(self.body, self.tuning.limits)

    def _check_setpoint_loss(self, now: float) -> None:
        if self.mode.kind is not ModeKind.GUIDED:
            return
        t = self.tuning
        if t.setpoint_loss is SetpointLossAction.LEAVE_MODE:
            if now - self._last_setpoint_at > t.setpoint_timeout_s:
                self._event(Event.SETPOINTS_LOST)
                self._enter_mode(self.flavour.mode(self.flavour.hold_mode))
        elif self.nav is Nav.VELOCITY and now - self._velocity_since > t.setpoint_timeout_s:
            self._event(Event.SETPOINTS_LOST)
            self._set_nav(Nav.BRAKE)

    def _check_gcs(self, now: float) -> None:
        if self._gcs_seen_at is None:
            return  # the GCS failsafe arms itself once a GCS has been heard
        t = self.tuning
        lost = now - self._gcs_seen_at > t.gcs_timeout_s
        if (
            lost
            and not self.gcs_failsafe
            and self.flying
            and t.gcs_action is not FailsafeAction.NONE
        ):
            self.gcs_failsafe = True
            self._event(Event.GCS_LOST)
            self._failsafe(t.gcs_action)
        elif not lost and self.gcs_failsafe:
            self.gcs_failsafe = False
            self._event(Event.GCS_REGAINED)

    def _check_battery(self) -> None:
        if self.battery_low or self.battery.remaining > self.tuning.battery_low_fraction:
            return
        self.battery_low = True
        b = self.battery
        self._event(Event.BATTERY_LOW, f"{b.voltage_v:.2f}V used {b.consumed_mah:.0f} mAh")
        if self.flying and self.tuning.battery_action is not FailsafeAction.NONE:
            self.battery_failsafe = True
            self._failsafe(self.tuning.battery_action)

    def _failsafe(self, action: FailsafeAction) -> None:
        f = self.flavour
        if action is FailsafeAction.RTL and not self.home_set:
            action = FailsafeAction.LAND
        name = {
            FailsafeAction.HOLD: f.hold_mode,
            FailsafeAction.LAND: f.land_mode,
            FailsafeAction.RTL: f.rtl_mode,
        }[action]
        self._enter_mode(f.mode(name))

    def _advance_nav(self, now: float, speed: float) -> None:
        b = self.body
        pos = self.dyn.pos_ned[b]
        alt = -float(pos[2])
        on_ground = bool(self.dyn.on_ground[b])
        t = self.tuning
        nav = self.nav
        if nav is Nav.TAKEOFF:
            if alt >= self._takeoff_alt_m - _TAKEOFF_DONE_MARGIN_M:
                self.dyn.set_limits(b, t.limits)
                self._event(Event.TAKEOFF_DONE)
                after = self.flavour.after_takeoff_mode
                if after is not None:
                    self.mode = self.flavour.mode(after)
                self._set_nav(Nav.HOLD, pos_ned=(pos[0], pos[1], -self._takeoff_alt_m))
        elif nav is Nav.BRAKE:
            if speed < _STOPPED_M_S:
                self._set_nav(Nav.HOLD)
        elif nav is Nav.LAND:
            if on_ground:
                self._touchdown(now, t.disarm_after_land_s)
            else:
                descent = t.land_speed_m_s if alt < t.land_slow_below_m else t.land_speed_high_m_s
                self.dyn.command(
                    b, h_mode=AxisMode.POSITION, v_mode=AxisMode.VELOCITY,
                    vel_ned=(0.0, 0.0, descent), pos_ned=self.dyn.pos_sp[b],
                )  # fmt: skip
        elif nav is Nav.RTL_CLIMB:
            if alt >= t.rtl_alt_m - _TAKEOFF_DONE_MARGIN_M:
                self._set_nav(Nav.RTL_RETURN)
        elif nav is Nav.RTL_RETURN:
            if math.hypot(pos[0], pos[1]) < _RTL_ARRIVED_M and speed < _STOPPED_M_S:
                self._set_nav(Nav.LAND)
        elif nav in _SETPOINT_NAVS and on_ground and self.dyn.vel_sp[b][2] >= 0.0:
            self._touchdown(now, t.disarm_preflight_s)

    def _touchdown(self, now: float, disarm_after_s: float) -> None:
        self._event(Event.LANDED)
        self._set_nav(Nav.GROUND)
        if disarm_after_s <= 0.0:
            self.disarm(now)
        else:
            self._schedule_disarm(now, disarm_after_s)

    def _schedule_disarm(self, now: float, delay_s: float) -> None:
        self._disarm_at = now + delay_s if delay_s > 0.0 else None

    def _set_nav(
        self,
        nav: Nav,
        *,
        pos_ned: tuple[float, float, float] | None = None,
        vel_ned: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> None:
        """Enter ``nav`` and give the body the matching command."""
        self.nav = nav
        b, dyn = self.body, self.dyn
        here = dyn.pos_ned[b]
        if nav is Nav.FALLING or (nav is Nav.GROUND and not self.armed):
            dyn.cut_thrust(b)
        elif nav is Nav.GROUND:
            dyn.command(b, h_mode=AxisMode.POSITION, v_mode=AxisMode.VELOCITY)
        elif nav is Nav.TAKEOFF:
            target = (here[0], here[1], -self._takeoff_alt_m)
            dyn.command(b, h_mode=AxisMode.POSITION, v_mode=AxisMode.POSITION, pos_ned=target)
        elif nav in (Nav.HOLD, Nav.POSITION):
            dyn.command(b, h_mode=AxisMode.POSITION, v_mode=AxisMode.POSITION, pos_ned=pos_ned)
        elif nav in (Nav.BRAKE, Nav.VELOCITY):
            dyn.command(b, h_mode=AxisMode.VELOCITY, v_mode=AxisMode.VELOCITY, vel_ned=vel_ned)
        elif nav is Nav.LAND:
            dyn.command(
                b, h_mode=AxisMode.POSITION, v_mode=AxisMode.VELOCITY,
                vel_ned=(0.0, 0.0, self.tuning.land_speed_m_s),
            )  # fmt: skip
        elif nav is Nav.RTL_CLIMB:
            target = (here[0], here[1], min(here[2], -self.tuning.rtl_alt_m))
            dyn.command(b, h_mode=AxisMode.POSITION, v_mode=AxisMode.POSITION, pos_ned=target)
        elif nav is Nav.RTL_RETURN:
            dyn.command(
                b, h_mode=AxisMode.POSITION, v_mode=AxisMode.POSITION,
                pos_ned=(0.0, 0.0, here[2]),
            )  # fmt: skip

    def _announce(self, now: float, msg_ids: tuple[int, ...]) -> None:
        """Send these messages once, unasked."""
        snap = self.snapshot()
        for msg_id in msg_ids:
            msg = telemetry.build(self, msg_id, now, snap)
            if msg is not None:
                self._outbox.append(msg)

    def _event(self, event: Event, detail: str = "") -> None:
        report = self.flavour.status_text(event, detail)
        if report is None:
            return
        severity, text = report
        self._outbox.append(
            MAV.MAVLink_statustext_message(
                severity=severity, text=text.encode()[:50], id=0, chunk_seq=0
            )
        )


def _climbs(sp: Setpoint) -> bool:
    if sp.pos_ned is not None:
        return sp.pos_ned[2] < -_TAKEOFF_DONE_MARGIN_M
    assert sp.vel_ned is not None
    return sp.vel_ned[2] < -_LIFTOFF_M_S


_HANDLERS: dict[int, Callable[[Vehicle, MAVLinkMessage, float], list[MAVLinkMessage]]] = {
    MAV.MAVLINK_MSG_ID_HEARTBEAT: Vehicle._on_heartbeat,
    MAV.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: Vehicle._on_setpoint_local,
    MAV.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT: Vehicle._on_setpoint_global,
    MAV.MAVLINK_MSG_ID_SET_MODE: Vehicle._on_set_mode,
    MAV.MAVLINK_MSG_ID_SETUP_SIGNING: Vehicle._on_setup_signing,
    MAV.MAVLINK_MSG_ID_COMMAND_LONG: commands.on_command_long,
    MAV.MAVLINK_MSG_ID_COMMAND_INT: commands.on_command_int,
    **services.HANDLERS,
}
