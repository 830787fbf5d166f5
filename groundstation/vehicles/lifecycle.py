"""Per-vehicle lifecycle, sans-I/O: wait healthy, launch (mode, arm, take off), fly, land, disarm.

`VehicleLifecycle.step(now, state, sender)` looks at the vehicle's latest state and submits what
is needed through the command sender; it never sleeps and never reads a clock. The launch is the
autopilot strategy's list of steps (ArduPilot: GUIDED, arm, take off; PX4: arm, take off, stream
setpoints, OFFBOARD). A step is done when telemetry shows its effect (mode in the heartbeat,
armed flag, altitude), not when a command is acknowledged. A step already done is re-checked on
every tick: a vehicle that disarms itself after refused takeoffs goes back to arming, one that
leaves GUIDED/OFFBOARD while flying goes back through the mode steps, all within the deadlines.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from groundstation.vehicles.autopilots import Autopilot, LaunchStep
from groundstation.vehicles.autopilots.base import PLACEMENT
from groundstation.vehicles.events import EventQueue
from groundstation.vehicles.fleet import VehicleState
from protocols.mavlink.codec import MAVLinkMessage
from protocols.mavlink.commands import Command, CommandSender, Outcome
from protocols.mavlink.streams import StreamRequester

MAV = mavlink2


def _message_name(msg_id: int) -> str:
    cls = MAV.mavlink_map.get(msg_id)
    return cls.msgname if cls is not None else str(msg_id)


#: A refused or unanswered command of a launch step is retried after this long.
RETRY_S = 1.0
#: A mode change or arming that was accepted must show in the heartbeat within this long.
CONFIRM_S = 3.0
#: Zero-velocity setpoints streamed before OFFBOARD (PX4 wants about 1 s of them).
PRESTREAM_S = 1.0
#: Landed but still armed for this long: disarm explicitly.
DISARM_AFTER_LAND_S = 5.0
#: The vehicle follows a velocity setpoint for at most this long without a newer one. The
#: defaults (ArduCopter 3 s, PX4 1 s) let a stalled ground station's last command fly on for
#: metres; at 10 Hz, 0.5 s is five setpoints in a row lost before the vehicle stops by itself.
SETPOINT_TIMEOUT_S = 0.5
#: Launch waits this long for the setpoint timeout to be confirmed, then goes on without it.
PARAM_WAIT_S = 10.0


class Phase(enum.Enum):
    WAIT_HEALTHY = "wait_healthy"
    READY = "ready"  # healthy on the ground, waiting for the launch
    LAUNCHING = "launching"
    AIRBORNE = "airborne"  # at altitude, following our setpoints
    RETURNING = "returning"  # LAND or RTL (ordered, or the vehicle's own failsafe)
    LANDED = "landed"  # back on the ground and disarmed
    FAILED = "failed"


TERMINAL = frozenset({Phase.LANDED, Phase.FAILED})


@dataclass(frozen=True)
class LifecycleTimeouts:
    healthy_s: float = 120.0
    arm_s: float = 20.0
    takeoff_s: float = 60.0


class VehicleLifecycle:
    """The lifecycle of one vehicle. ``events`` collects what an operator should read."""

    def __init__(
        self,
        sysid: int,
        autopilot: Autopilot,
        takeoff_alt_m: float,
        position_hz: float,
        now: float,
        timeouts: LifecycleTimeouts = LifecycleTimeouts(),
        max_error_m: float | None = None,
    ) -> None:
        """``max_error_m``: a vehicle reporting a larger position uncertainty (1 sigma, 3-D) is
        not healthy (None: not checked)."""
        self.sysid = sysid
        self.max_error_m = max_error_m
        self.target = (sysid, MAV.MAV_COMP_ID_AUTOPILOT1)
        self.autopilot = autopilot
        self.takeoff_alt_m = takeoff_alt_m
        self.timeouts = timeouts
        self.streams = StreamRequester(
            self.target, autopilot.stream_rates(position_hz), autopilot.stream_groups(),
            once=PLACEMENT,
        )  # fmt: skip
        self.phase = Phase.WAIT_HEALTHY
        self.phase_since = now
        self.failure: str | None = None
        self.events = EventQueue()
        self._steps = autopilot.launch_steps
        self._step = 0
        self._step_since = now
        self._cmd: Command | None = None
        self._cmd_at = -1e18
        self._took_off = False
        self._landed_since: float | None = None
        self._problem: str | None = "no telemetry yet"
        self._return_spec: tuple | None = None
        self._param_sent_at = -1e18
        self._param_ok = False
        self._stopped_reported = 0

    # -- queries -------------------------------------------------------------------------------
    @property
    def launch_step(self) -> LaunchStep | None:
        return self._steps[self._step] if self.phase is Phase.LAUNCHING else None

    @property
    def wants_setpoints(self) -> bool:
        """The ground station should stream setpoints to it (flying, or PX4 before OFFBOARD)."""
        if self.phase is Phase.AIRBORNE:
            return True
        return (
            self.phase is Phase.LAUNCHING
            and self._took_off
            and (self.launch_step in (LaunchStep.PRESTREAM, LaunchStep.SET_OFFBOARD))
        )

    @property
    def done(self) -> bool:
        return self.phase in TERMINAL

    def describe(self) -> str:
        if self.phase is Phase.LAUNCHING:
            return f"launching: {self.launch_step.value}"
        if self.phase is Phase.WAIT_HEALTHY:
            return f"waiting: {self._problem}"
        if self.phase is Phase.FAILED:
            return f"failed: {self.failure}"
        return self.phase.value

    # -- operator actions ----------------------------------------------------------------------
    @property
    def configured(self) -> bool:
        """The setpoint timeout was confirmed (or given up on after PARAM_WAIT_S)."""
        return self._param_ok

    def launch(self, now: float) -> None:
        if self.phase is Phase.READY and self._param_ok:
            self._enter(Phase.LAUNCHING, now)
            self._step, self._step_since = 0, now

    def land(self, now: float, sender: CommandSender) -> None:
        self._return(now, sender, self.autopilot.land_mode(), "land")

    def rtl(self, now: float, sender: CommandSender) -> None:
        self._return(now, sender, self.autopilot.rtl_mode(), "RTL")

    def fail(self, now: float, reason: str) -> None:
        if not self.done:
            self.failure = reason
            self.events.notice(f"vehicle {self.sysid} FAILED: {reason}")
            self._enter(Phase.FAILED, now)

    # -- the state machine ---------------------------------------------------------------------
    def step(self, now: float, state: VehicleState, sender: CommandSender) -> list[MAVLinkMessage]:
        """Advance on the latest ``state``; returns extra messages to send (stream fallbacks)."""
        out = self.streams.poll(now, state.seen, sender, state.msg_count)
        self._report_stopped()
        if not self._param_ok:
            out += self._configure(now, state)
        phase = self.phase
        if phase is Phase.WAIT_HEALTHY:
            self._wait_healthy(now, state)
        elif phase is Phase.READY:
            if self.health_problem(state, now) is not None and not state.armed:
                self._enter(Phase.WAIT_HEALTHY, now)
        elif phase is Phase.LAUNCHING:
            self._launching(now, state, sender)
        elif phase is Phase.AIRBORNE:
            self._airborne(now, state)
        elif phase is Phase.RETURNING:
            self._returning(now, state, sender)
        return out

    def _report_stopped(self) -> None:
        stopped = self.streams.stopped
        if len(stopped) == self._stopped_reported:
            return
        new = stopped[self._stopped_reported :]
        self._stopped_reported = len(stopped)
        names = ", ".join(
            f"{_message_name(m)} {self.streams.rates.get(m, 0.0):.0f} Hz" for m in new
        )
        self.events.notice(f"vehicle {self.sysid}: asked to stop unused streams: {names}")

    def _configure(self, now: float, state: VehicleState) -> list[MAVLinkMessage]:
        """PARAM_SET of the setpoint timeout until the vehicle echoes it (or PARAM_WAIT_S)."""
        name = self.autopilot.setpoint_timeout_param
        value = state.params.get(name)
        if value is not None and abs(value - SETPOINT_TIMEOUT_S) < 1e-3:
            self._param_ok = True
            self.events.notice(f"vehicle {self.sysid}: {name} = {SETPOINT_TIMEOUT_S:g} s")
            return []
        if now - self.phase_since > PARAM_WAIT_S and self.phase is not Phase.WAIT_HEALTHY:
            self._param_ok = True
            self.events.notice(f"vehicle {self.sysid}: could not set {name} (now {value}): "
                               "flying with the vehicle's own setpoint timeout")  # fmt: skip
            return []
        if now - self._param_sent_at < RETRY_S:
            return []
        self._param_sent_at = now
        return [
            MAV.MAVLink_param_set_message(
                self.sysid,
                self.target[1],
                name.encode(),
                SETPOINT_TIMEOUT_S,
                MAV.MAV_PARAM_TYPE_REAL32,
            )
        ]

    def health_problem(self, state: VehicleState, now: float) -> str | None:
        """The autopilot's readiness (`Autopilot.health_problem`), then the uncertainty bound."""
        problem = self.autopilot.health_problem(state)
        sigma = state.sigma_at(now)
        if problem is None and self.max_error_m is not None and sigma > self.max_error_m:
            return (f"position uncertainty {sigma:.2f} m above "
                    f"max_position_error_m ({self.max_error_m:g} m)")  # fmt: skip
        return problem

    def _wait_healthy(self, now: float, state: VehicleState) -> None:
        problem = self.health_problem(state, now)
        self._problem = problem
        if problem is None:
            self.events.notice(f"vehicle {self.sysid} healthy ({self.autopilot.name})")
            self._enter(Phase.READY, now)
        elif now - self.phase_since > self.timeouts.healthy_s:
            self.fail(now, f"not healthy after {self.timeouts.healthy_s:g} s: {problem}")

    def _launching(self, now: float, state: VehicleState, sender: CommandSender) -> None:
        # Re-check the steps already done, most basic first.
        for k in range(self._step):
            if not self._satisfied(self._steps[k], state, now):
                self._goto(k, now)
                break
        while self._satisfied(self._steps[self._step], state, now):
            if self._step + 1 == len(self._steps):
                self.events.notice(
                    f"vehicle {self.sysid} airborne at {state.height_m:.1f} m, "
                    f"{self.autopilot.mode_name(state.custom_mode)}"
                )
                self._enter(Phase.AIRBORNE, now)
                return
            self._goto(self._step + 1, now)
        step = self._steps[self._step]
        if step is LaunchStep.PRESTREAM:
            return
        deadline = self.timeouts.arm_s if step is LaunchStep.ARM else self.timeouts.takeoff_s
        if now - self._step_since > deadline:
            detail = self._cmd.describe() if self._cmd is not None else "no answer"
            said = f"; vehicle says: {state.last_text!r}" if state.last_text else ""
            self.fail(now, f"{step.value} refused for {deadline:g} s ({detail}{said})")
            return
        if self._should_send(now):
            command, params = self._command_for(step)
            self._send(sender, command, params, now)

    def _satisfied(self, step: LaunchStep, state: VehicleState, now: float) -> bool:
        if step is LaunchStep.SET_OFFBOARD:
            return self.autopilot.is_offboard(state)
        if step is LaunchStep.ARM:
            return state.armed
        if step is LaunchStep.TAKEOFF:
            if self._took_off:
                return state.landed_state != MAV.MAV_LANDED_STATE_ON_GROUND and state.armed
            self._took_off = self.autopilot.takeoff_complete(state, self.takeoff_alt_m)
            return self._took_off
        # PRESTREAM: setpoints have been flowing long enough
        return self._steps[self._step] is not step or now - self._step_since >= PRESTREAM_S

    def _command_for(self, step: LaunchStep) -> tuple[int, tuple]:
        if step is LaunchStep.SET_OFFBOARD:
            return self.autopilot.offboard_mode()
        if step is LaunchStep.ARM:
            return self.autopilot.arm()
        return self.autopilot.takeoff(self.takeoff_alt_m)

    def _should_send(self, now: float) -> bool:
        cmd = self._cmd
        if cmd is None or cmd.outcome in (Outcome.REJECTED, Outcome.TIMEOUT, Outcome.CANCELLED):
            return now - self._cmd_at >= (0.0 if cmd is None else RETRY_S)
        if cmd.outcome is Outcome.PENDING:
            return False
        # Accepted but not (yet) visible in telemetry. A takeoff takes long to show; others retry.
        if self._steps[self._step] is LaunchStep.TAKEOFF:
            return now - self._cmd_at > self.timeouts.takeoff_s / 2
        return now - self._cmd_at > CONFIRM_S

    def _send(self, sender: CommandSender, command: int, params: tuple, now: float) -> None:
        def report(cmd: Command) -> None:
            if cmd.outcome in (Outcome.REJECTED, Outcome.TIMEOUT):
                self.events.notice(f"vehicle {self.sysid}: {cmd.describe()}")

        self._cmd = sender.submit(self.target, command, params, now, on_done=report)
        self._cmd_at = now

    def _goto(self, index: int, now: float) -> None:
        self._step, self._step_since = index, now
        self._cmd, self._cmd_at = None, -1e18

    def _airborne(self, now: float, state: VehicleState) -> None:
        if not state.armed:
            self.events.notice(f"vehicle {self.sysid} disarmed in flight")
            self._enter(Phase.LANDED, now)
        elif self.autopilot.is_returning(state):
            mode = self.autopilot.mode_name(state.custom_mode)
            self.events.notice(f"vehicle {self.sysid} switched to {mode} by itself")
            self._enter(Phase.RETURNING, now)
        elif not self.autopilot.is_offboard(state):
            mode = self.autopilot.mode_name(state.custom_mode)
            self.events.notice(f"vehicle {self.sysid} left setpoint control ({mode}): re-engaging")
            self._enter(Phase.LAUNCHING, now)
            self._goto(0, now)

    def _return(self, now: float, sender: CommandSender, spec: tuple, what: str) -> None:
        if self.done:
            return
        if self.phase in (Phase.WAIT_HEALTHY, Phase.READY):
            self.events.notice(f"vehicle {self.sysid} stays on the ground ({what})")
            self._enter(Phase.LANDED, now)
            return
        self.events.notice(f"vehicle {self.sysid}: {what}")
        self._send(sender, *spec, now)
        self._return_spec = spec
        self._enter(Phase.RETURNING, now)

    def _returning(self, now: float, state: VehicleState, sender: CommandSender) -> None:
        if not state.armed:
            self.events.notice(f"vehicle {self.sysid} landed and disarmed")
            self._enter(Phase.LANDED, now)
            return
        spec = self._return_spec
        if spec is not None and not self.autopilot.is_returning(state) and self._should_send(now):
            self._send(sender, *spec, now)  # the mode change did not take: again
        if state.landed_state == MAV.MAV_LANDED_STATE_ON_GROUND:
            if self._landed_since is None:
                self._landed_since = now
            elif now - self._landed_since > DISARM_AFTER_LAND_S and self._should_send(now):
                self._send(sender, *self.autopilot.disarm(), now)
        else:
            self._landed_since = None

    def _enter(self, phase: Phase, now: float) -> None:
        self.phase = phase
        self.phase_since = now
