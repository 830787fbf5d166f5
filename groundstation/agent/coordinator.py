"""One agent's mission, sans-I/O: its vehicle's lifecycle and the team's phases, via the bus.

There is no central node: each agent publishes its phase (and flags) with its state and reads
the others'. The rules, applied by every agent to what it hears:

- start: with `autostart`, or on the operator's `start` (a queryable every agent answers), or
  when a teammate is already on its way (a late or restarted agent catches up);
- after takeoff (AIRBORNE) an agent waits until every teammate it expects (`[mission] count`) is
  airborne, failed or landed, or `healthy_timeout_s` after its launch, as the central supervisor
  waits for every vehicle; then it stages (STAGING, to its [[robots]] start; STAGED when within
  the supervisor's tolerance), or covers directly with `stage = false`;
- coverage starts when every expected teammate is STAGED or further, or `stage_timeout_s` after
  staging began, so the team starts from the start positions together, as in the central run;
- an agent that finds teammates already covering joins them (skipping the barriers): this is how
  a restarted agent rejoins;
- convergence: an agent is SETTLED when its filtered speed stays below `converge_speed` for
  `converge_hold_s` with no silent neighbour (ghost) in its filter; it declares the mission
  converged when it and every fresh covering teammate are settled, then ends the mission
  (`end`) and raises the ENDING flag;
- ENDING spreads: an agent that hears a teammate ENDING ends too (land, or RTL with the flag);
  landing is the supervisor's managed descent under the filter, then LAND;
- pause/resume/land/rtl come from the operator (queryables); `land` with a system id lands that
  vehicle only, and the others re-cover its area.
A vehicle found already flying (the agent was restarted) is adopted as airborne.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from groundstation.agent.controller import AgentStep
from groundstation.agent.neighbours import NeighbourView, has_flag, in_phases
from groundstation.config.mission import MissionConfig
from groundstation.vehicles.autopilots import LaunchStep, autopilot_for
from groundstation.vehicles.autopilots.base import PLACEMENT
from groundstation.vehicles.control import (
    DESCENT_ABOVE_FLOOR,
    DESCENT_TIMEOUT_S,
    DESCENT_TOLERANCE,
    STAGE_TOLERANCE,
    Mode,
    StartPause,
)
from groundstation.vehicles.events import EventQueue
from groundstation.vehicles.fleet import VehicleState
from groundstation.vehicles.lifecycle import LifecycleTimeouts, VehicleLifecycle
from groundstation.vehicles.lifecycle import Phase as LifePhase
from protocols.bus.payload import Flag, Phase
from protocols.mavlink.codec import MAVLinkMessage
from protocols.mavlink.commands import CommandSender
from protocols.mavlink.streams import StreamRequester

MAV = mavlink2

#: After its vehicle is down, an agent keeps publishing for this long (mission s), then ends.
LINGER_S = 2.0
#: Above this height (m) an armed vehicle found at start-up is taken as flying.
AIRBORNE_ABOVE_M = 0.5

_AIRBORNE_OR_DONE = frozenset(
    {Phase.AIRBORNE, Phase.STAGING, Phase.STAGED, Phase.COVERING, Phase.HOLDING,
     Phase.LANDING, Phase.LANDED, Phase.FAILED}
)  # fmt: skip
_STAGED_OR_DONE = frozenset(
    {Phase.STAGED, Phase.COVERING, Phase.HOLDING, Phase.LANDING, Phase.LANDED, Phase.FAILED}
)
_ON_THE_WAY = frozenset(
    {Phase.PREPARING, Phase.TAKING_OFF, Phase.AIRBORNE, Phase.STAGING, Phase.STAGED,
     Phase.COVERING, Phase.HOLDING}
)  # fmt: skip
_COVERING = frozenset({Phase.COVERING, Phase.HOLDING})
_STAGING = frozenset({Phase.STAGING, Phase.STAGED})


@dataclass(frozen=True)
class Control:
    """What the controller does this tick."""

    send: bool  # stream setpoints (the lifecycle wants them)
    mode: Mode
    target: np.ndarray | None
    descend: bool


class AgentCoordinator(StartPause):
    """The mission of one vehicle; ``events`` collects what an operator should read."""

    def __init__(
        self,
        config: MissionConfig,
        robot: int,
        start_position: np.ndarray,
        now: float,
        *,
        z_floor: float,
    ) -> None:
        self.config = config
        self.robot = robot
        self.start_position = np.asarray(start_position, dtype=float)
        self.z_land = z_floor + DESCENT_ABOVE_FLOOR
        self.timeouts = LifecycleTimeouts(
            healthy_s=config.healthy_timeout_s,
            arm_s=config.arm_timeout_s,
            takeoff_s=config.takeoff_timeout_s,
        )
        self.lifecycle: VehicleLifecycle | None = None
        self.team_phase = Phase.IDLE  # this agent's place in the team's sequence, once airborne
        self.team_since = now
        self.started = config.autostart
        self.launched_at: float | None = None
        self.staging_since: float | None = None
        self.paused = False
        self.ending: str | None = None  # "land" | "rtl" once the swarm's mission ends
        self.descending_since: float | None = None
        self.settled_since: float | None = None
        self.settled = False
        self.converged_at: float | None = None
        self._team_seen: tuple[int, ...] = ()
        self.done_at: float | None = None
        self.adopted = False  # the vehicle was flying when this agent found it
        self._land_pending = False  # land once the adopted vehicle is under control
        self._placing: StreamRequester | None = None  # placement asked for before attach
        self.events = EventQueue()

    # -- the vehicle ----------------------------------------------------------------------------
    def attach(
        self, vehicle: VehicleState, now: float, sender: CommandSender | None = None
    ) -> bool:
        """Make the lifecycle once the vehicle's flavour is known (and, if it is armed, its
        position: it may be flying); True if made. Until then, asks the vehicle (through
        ``sender``) for what places its position: a vehicle sends its origin and home only when
        they change, long before an agent restarted over it is there to hear them."""
        if self.lifecycle is not None or vehicle.autopilot is None:
            return False
        if vehicle.armed and not vehicle.has_position:
            if sender is not None:
                if self._placing is None:
                    rates = {MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self.config.control_rate_hz}
                    self._placing = StreamRequester((vehicle.sysid, 1), rates, {}, once=PLACEMENT)
                self._placing.poll(now, vehicle.seen, sender)
            return False
        autopilot = autopilot_for(vehicle.autopilot)
        if autopilot is None:
            self.events.notice(f"vehicle {vehicle.sysid}: unsupported autopilot "
                               f"{vehicle.autopilot}")  # fmt: skip
            return False
        takeoff_alt = self.config.takeoff_alt_m[self.robot]
        flying = vehicle.armed and vehicle.height_m > AIRBORNE_ABOVE_M
        self.adopted = flying
        if flying:
            # Restarted over a flying vehicle: its takeoff counts as done where it is.
            takeoff_alt = min(takeoff_alt, vehicle.height_m)
            self.started = True
            self.events.notice(f"vehicle {vehicle.sysid} is flying: adopting it")
        self.lifecycle = VehicleLifecycle(
            vehicle.sysid, autopilot, takeoff_alt, self.config.control_rate_hz, now, self.timeouts,
            max_error_m=self.config.max_position_error_m,
        )  # fmt: skip
        self.events.notice(f"vehicle {vehicle.sysid} ({autopilot.name}) is robot {self.robot}")
        return True

    # -- every tick -----------------------------------------------------------------------------
    def step(
        self,
        now: float,
        vehicle: VehicleState,
        team: NeighbourView,
        sender: CommandSender,
        *,
        everyone_in_view: bool = True,
    ) -> list[MAVLinkMessage]:
        """Advance the lifecycle and the team phase; returns extra messages for the vehicle.

        ``everyone_in_view``: this agent's subscriptions cover the whole domain, so it can hear
        every teammate and the barriers wait for `count`; otherwise they wait for the teammates
        it hears (a local barrier), and the deadlines bound the wait."""
        life = self.lifecycle
        if life is None:
            return []
        fresh = team.age_s <= self.config.stale_after_s
        if self.ending is None:
            ending = fresh & has_flag(team.flags, Flag.ENDING)
            if ending.any():
                rtl = bool(np.any(has_flag(team.flags[ending], Flag.RTL)))
                self.events.notice(f"vehicle {int(team.sysids[ending][0])} ends the mission")
                self.end(now, sender, "rtl" if rtl else "land")
        if not self.started and np.any(fresh & in_phases(team.phase, _ON_THE_WAY)):
            self.started = True
            self.events.notice("the team is on its way: starting")
        # An adopted vehicle is flying: take control of it even if the mission is ending.
        may_launch = self.adopted or (self.started and self.ending is None)
        if may_launch and life.phase is LifePhase.READY:
            life.launch(now)
            if self.launched_at is None:
                self.launched_at = now
        out = life.step(now, vehicle, sender)
        self.events.extend(life.events.drain())
        if life.phase is LifePhase.AIRBORNE and self._land_pending:
            self._land_pending = False
            self._land(now, sender)
        if life.phase is LifePhase.AIRBORNE and self.descending_since is None:
            self._advance(now, team, fresh, everyone_in_view)
        if life.done and self.done_at is None:
            self.done_at = now + LINGER_S
        return out

    def _ready(self, team: NeighbourView, phases: frozenset[Phase], everyone: bool) -> bool:
        inside = in_phases(team.phase, phases)
        if everyone:
            return np.count_nonzero(inside) >= self.config.count - 1
        return bool(inside.all())

    def _advance(self, now: float, team: NeighbourView, fresh: np.ndarray, everyone: bool) -> None:
        cfg = self.config
        phase = self.team_phase
        ahead_covering = bool(np.any(fresh & in_phases(team.phase, _COVERING)))
        if phase in (Phase.IDLE, Phase.AIRBORNE):
            if phase is Phase.IDLE:
                self._enter(Phase.AIRBORNE, now)
            launched = self.launched_at if self.launched_at is not None else now
            ready = self._ready(team, _AIRBORNE_OR_DONE, everyone)
            late = now - launched > cfg.healthy_timeout_s
            ahead_staging = bool(np.any(fresh & in_phases(team.phase, _STAGING)))
            if ahead_covering:
                self._enter(Phase.COVERING, now, "joining the team's coverage")
            elif ready or late or ahead_staging:
                if late and not ready:
                    self.events.notice("not every teammate is airborne: going on without them")
                if cfg.stage:
                    self.staging_since = now
                    self._enter(Phase.STAGING, now)
                else:
                    self._enter(Phase.COVERING, now)
        elif phase in (Phase.STAGING, Phase.STAGED):
            assert self.staging_since is not None
            timed_out = now - self.staging_since > cfg.stage_timeout_s
            ready = self._ready(team, _STAGED_OR_DONE, everyone)
            if ahead_covering:
                self._enter(Phase.COVERING, now, "joining the team's coverage")
            elif phase is Phase.STAGED and (ready or timed_out):
                self._enter(Phase.COVERING, now)
            elif timed_out:
                self._enter(Phase.COVERING, now, "staging timed out: starting coverage from here")
        elif phase is Phase.COVERING and now - self.team_since > cfg.max_coverage_s:
            self.events.notice(f"coverage ran {cfg.max_coverage_s:g} s: ending")
            self.end(now, None, cfg.end)

    def control(self) -> Control:
        life = self.lifecycle
        send = life is not None and life.wants_setpoints
        if self.descending_since is not None:
            return Control(send, Mode.HOLD, None, True)
        phase = self.team_phase
        if life is None or life.phase is not LifePhase.AIRBORNE or self.paused:
            return Control(send, Mode.HOLD, None, False)
        if phase in (Phase.STAGING, Phase.STAGED):
            return Control(send, Mode.STAGE, self.start_position, False)
        if phase is Phase.COVERING:
            return Control(send, Mode.COVER, None, False)
        return Control(send, Mode.HOLD, None, False)

    def observe(
        self,
        now: float,
        result: AgentStep,
        position: np.ndarray,
        team: NeighbourView,
        sender: CommandSender,
    ) -> None:
        """Feed the tick's outcome back: descent done, at the start, settled, converged."""
        life = self.lifecycle
        if self.descending_since is not None:
            low = position[2] <= self.z_land + DESCENT_TOLERANCE
            if low or now - self.descending_since > DESCENT_TIMEOUT_S:
                self.descending_since = None
                if life is not None:
                    life.land(now, sender)
            return
        if self.team_phase is Phase.STAGING:
            if np.linalg.norm(position - self.start_position) < STAGE_TOLERANCE:
                self._enter(Phase.STAGED, now)
            return
        if self.team_phase is not Phase.COVERING or self.paused or self.ending is not None:
            self.settled_since, self.settled = None, False
            return
        cfg = self.config
        fresh = team.age_s <= cfg.stale_after_s
        covering = fresh & in_phases(team.phase, _COVERING)
        in_view = tuple(int(s) for s in team.sysids[covering])
        if in_view != self._team_seen:
            self._team_seen = in_view
            self.settled_since, self.settled = None, False  # the team changed: settle again
        # Not while a silent neighbour is held off: its ghost constrains the optimum, and it is
        # either coming back or about to be forgotten (then the others re-cover its area).
        if float(np.linalg.norm(result.u_domain)) < cfg.converge_speed and not result.ghosts:
            if self.settled_since is None:
                self.settled_since = now
            self.settled = now - self.settled_since >= cfg.converge_hold_s
        else:
            self.settled_since, self.settled = None, False
        if not self.settled:
            return
        if np.all(has_flag(team.flags[covering], Flag.SETTLED)):
            self.converged_at = now
            self.events.notice(
                f"converged: local H = {result.H_local:.6f} with {int(covering.sum())} "
                "covering teammates in view"
            )
            if cfg.end != "hover":
                self.end(now, sender, cfg.end)

    # -- operator and ending --------------------------------------------------------------------
    def command(
        self, verb: str, now: float, sender: CommandSender, *, only_this: bool = False
    ) -> str:
        """Apply an operator command; returns the answer line.

        ``only_this``: the command names this vehicle (``land`` then lands it alone; the others
        re-cover its area)."""
        answer = self._start_pause(verb)
        if answer is not None:
            return answer
        if verb == "land" and only_this:
            self.events.notice("operator: land this vehicle")
            self._land(now, sender)
            return "ok: landing"
        if verb in ("land", "rtl"):
            self.events.notice(f"operator: {verb} all")
            self.end(now, sender, verb)
            return f"ok: {verb} all"
        if verb == "status":
            return f"ok: {self.describe()}"
        return f"error: unknown command {verb!r}"

    def density_changed(self, text: str) -> None:
        """The density was replaced: settle again (Proposition 1 holds again from now)."""
        self.events.notice(text)
        self.settled_since, self.settled = None, False
        self.converged_at = None

    def end(self, now: float, sender: CommandSender | None, how: str) -> None:
        """The swarm's mission ends here: land (managed descent) or RTL; raises ENDING."""
        if self.ending is not None:
            return
        self.ending = how
        self.paused = False
        if how == "rtl":
            if self.lifecycle is not None and sender is not None:
                self.lifecycle.rtl(now, sender)
        else:
            self._land(now, sender)

    def _land(self, now: float, sender: CommandSender | None) -> None:
        life = self.lifecycle
        if life is None:
            return
        if life.phase is LifePhase.AIRBORNE:
            if self.descending_since is None:
                self.descending_since = now
        elif self.adopted and life.phase in (LifePhase.WAIT_HEALTHY, LifePhase.READY,
                                             LifePhase.LAUNCHING):  # fmt: skip
            self._land_pending = True  # flying, not under control yet: land once it is
        elif sender is not None:
            life.land(now, sender)

    # -- what is published ----------------------------------------------------------------------
    @property
    def phase(self) -> Phase:
        life = self.lifecycle
        if life is None or life.phase in (LifePhase.WAIT_HEALTHY, LifePhase.READY):
            return Phase.IDLE
        if life.phase is LifePhase.LAUNCHING:
            late = life.launch_step in (LaunchStep.TAKEOFF, LaunchStep.PRESTREAM)
            return Phase.TAKING_OFF if late else Phase.PREPARING
        if life.phase is LifePhase.RETURNING or self.descending_since is not None:
            return Phase.LANDING
        if life.phase is LifePhase.LANDED:
            return Phase.LANDED
        if life.phase is LifePhase.FAILED:
            return Phase.FAILED
        if self.paused and self.team_phase is Phase.COVERING:
            return Phase.HOLDING
        return self.team_phase if self.team_phase is not Phase.IDLE else Phase.AIRBORNE

    @property
    def flags(self) -> Flag:
        flags = Flag.SETTLED if self.settled else Flag.NONE
        if self.ending is not None:
            flags |= Flag.ENDING | (Flag.RTL if self.ending == "rtl" else Flag.NONE)
        return flags

    def finished(self, now: float) -> bool:
        """The vehicle is down (or failed) and the linger time is over: the agent may exit."""
        return self.done_at is not None and now >= self.done_at

    def describe(self) -> str:
        life = self.lifecycle
        what = life.describe() if life is not None else "no vehicle yet"
        paused = " (paused)" if self.paused else ""
        return f"{self.phase.name.lower()}{paused}: {what}"

    def _enter(self, phase: Phase, now: float, why: str | None = None) -> None:
        if why:
            self.events.notice(why)
        self.events.notice(f"team phase: {phase.name.lower()}")
        self.team_phase = phase
        self.team_since = now
