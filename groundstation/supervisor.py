"""The swarm's mission, sans-I/O: which vehicles fly, in which control mode, and operator commands.

Phases: WAITING (vehicles are found, get healthy and launch) -> STAGING (fly to the scenario's
start positions, optional) -> COVERING (the paper's controller) -> ENDING (land or RTL) -> DONE,
or ABORTED (a launch failed with on_failure = "abort", or too few vehicles can fly: everyone
airborne lands). Pause holds every vehicle at zero velocity in any flying phase.

Operator commands (text, one per line): ``start``, ``pause``, ``resume``, ``land``, ``rtl``,
``land N`` (system id N only; the others re-cover its area). ``status`` answers with a summary.
"""

from __future__ import annotations

import enum
from collections.abc import Callable

import numpy as np

from protocols.mavlink.codec import MAVLinkMessage
from protocols.mavlink.commands import CommandSender

from .autopilots import Autopilot, autopilot_for
from .fleet import Fleet, VehicleState
from .loop import Mode, TickResult
from .mission import LifecycleTimeouts, Phase, VehicleLifecycle
from .mission_config import MissionConfig

#: Staging is complete when every vehicle is this close to its start (domain units).
STAGE_TOLERANCE = 0.05
#: A managed descent ends (and LAND is commanded) this close above its target (domain units).
DESCENT_TOLERANCE = 0.03
#: Above the altitude floor, the target of a managed descent (domain units).
DESCENT_ABOVE_FLOOR = 0.05
#: A managed descent that takes longer than this (mission s) ends with LAND where it is.
DESCENT_TIMEOUT_S = 60.0


class SwarmPhase(enum.Enum):
    WAITING = "waiting"
    STAGING = "staging"
    COVERING = "covering"
    ENDING = "ending"
    DONE = "done"
    ABORTED = "aborted"


FINISHED = frozenset({SwarmPhase.DONE, SwarmPhase.ABORTED})


class StartPause:
    """The operator's start, pause and resume, answered alike by the supervisor and each agent."""

    started: bool
    paused: bool
    events: list[str]

    def _start_pause(self, verb: str) -> str | None:
        """Apply start, pause or resume; the answer line, None for any other verb."""
        if verb == "start":
            self.started = True
            return "ok: starting"
        if verb == "pause":
            self.paused = True
            self.events.append("operator: pause (hover)")
            return "ok: paused, hovering"
        if verb == "resume":
            self.paused = False
            self.events.append("operator: resume")
            return "ok: resumed"
        return None


class Supervisor(StartPause):
    """Owns every vehicle's lifecycle and the swarm phase."""

    def __init__(
        self, config: MissionConfig, start_positions: np.ndarray, now: float, z_floor: float
    ) -> None:
        """``z_floor``: the safety filter's altitude floor (domain units)."""
        self.config = config
        self.z_land = z_floor + DESCENT_ABOVE_FLOOR
        #: Vehicles in a managed descent before LAND (system id -> since when).
        self.descending: dict[int, float] = {}
        self.start_positions = np.asarray(start_positions, dtype=float)
        self.lifecycles: dict[int, VehicleLifecycle] = {}
        self.robot_of: dict[int, int] = {}
        self.phase = SwarmPhase.WAITING
        self.phase_since = now
        self.started_at = now
        self.paused = False
        self.started = config.autostart
        self.events: list[str] = []
        self._converged_since: float | None = None
        self._active_seen = -1
        self._candidates: dict[int, Autopilot] = {}
        self._ignored: set[int] = set()
        self._numbered = False
        self.aborted_reason: str | None = None
        self.timeouts = LifecycleTimeouts(
            healthy_s=config.healthy_timeout_s,
            arm_s=config.arm_timeout_s,
            takeoff_s=config.takeoff_timeout_s,
        )
        self.ended = False
        self.converged_at: float | None = None

    # -- discovery ------------------------------------------------------------------------------
    def discovered(self, vehicle: VehicleState, link_index: int | None, now: float) -> None:
        """A vehicle sent its first HEARTBEAT; ``link_index`` is its connection's position."""
        sysid = vehicle.sysid
        if sysid in self.lifecycles or sysid in self._ignored or sysid in self._candidates:
            return
        autopilot = autopilot_for(vehicle.autopilot)
        if autopilot is None:
            self._ignore(sysid, f"unsupported autopilot {vehicle.autopilot}")
        elif self.config.vehicles:
            if link_index is None or link_index in self.robot_of.values():
                self._ignore(sysid, f"a second vehicle on link {link_index}")
            else:
                self._adopt(sysid, link_index, autopilot, now)
        elif self._numbered or len(self._candidates) >= self.config.count:
            self._ignore(sysid, f"more vehicles than count = {self.config.count}")
        else:
            self._candidates[sysid] = autopilot
            if len(self._candidates) == self.config.count:
                self._number_candidates(now)

    def _number_candidates(self, now: float) -> None:
        # Discovered vehicles become robots in the order of their system ids, once all are found
        # (or the discovery deadline passed), so the numbering does not depend on timing.
        self._numbered = True
        for robot, sysid in enumerate(sorted(self._candidates)):
            self._adopt(sysid, robot, self._candidates[sysid], now)

    def _ignore(self, sysid: int, reason: str) -> None:
        self._ignored.add(sysid)
        self.events.append(f"system {sysid}: {reason}: ignored")

    def _adopt(self, sysid: int, robot: int, autopilot: Autopilot, now: float) -> None:
        self.robot_of[sysid] = robot
        self.lifecycles[sysid] = VehicleLifecycle(
            sysid,
            autopilot,
            self.config.takeoff_alt_m[robot],
            self.config.control_rate_hz,
            now,
            self.timeouts,
        )
        self.events.append(f"vehicle {sysid} ({autopilot.name}) is robot {robot}")

    # -- every tick -----------------------------------------------------------------------------
    def step(
        self, now: float, fleet: Fleet, sender: CommandSender, link_lost: Callable[[int], bool]
    ) -> list[tuple[int, MAVLinkMessage]]:
        """Advance every lifecycle and the swarm phase; returns extra messages per system id."""
        out: list[tuple[int, MAVLinkMessage]] = []
        for sysid, life in self.lifecycles.items():
            if link_lost(sysid):
                if self.phase is SwarmPhase.ENDING and not life.done:
                    life.fail(now, "link lost while the mission ends")
                continue
            if self.started and self.phase is SwarmPhase.WAITING:
                life.launch(now)
            out += [(sysid, m) for m in life.step(now, fleet.vehicles[sysid], sender)]
            self.events += life.events
            life.events.clear()
        self._advance(now, sender)
        return out

    def _advance(self, now: float, sender: CommandSender) -> None:
        lives = self.lifecycles.values()
        if self.phase is SwarmPhase.WAITING:
            if self.config.on_failure == "abort":
                failed = [life for life in lives if life.phase is Phase.FAILED]
                if failed:
                    self._abort(now, sender, f"vehicle {failed[0].sysid}: {failed[0].failure}")
                    return
            deadline = self.started_at + self.config.healthy_timeout_s
            if now > deadline and self._candidates and not self._numbered:
                self._number_candidates(now)
            everyone = len(self.lifecycles) == self.config.count or now > deadline
            settled = all(life.phase in (Phase.AIRBORNE, Phase.FAILED) for life in lives)
            if everyone and settled and self.lifecycles:
                flying = sum(life.phase is Phase.AIRBORNE for life in lives)
                if flying < self.config.min_vehicles:
                    self._abort(now, sender, f"only {flying} vehicle(s) airborne")
                    return
                missing = self.config.count - len(self.lifecycles)
                if missing:
                    self.events.append(f"{missing} vehicle(s) never appeared: flying without them")
                self._enter(SwarmPhase.STAGING if self.config.stage else SwarmPhase.COVERING, now)
            elif now > deadline and not self.lifecycles:
                self._abort(now, sender, "no vehicle found")
        elif self.phase is SwarmPhase.STAGING:
            if now - self.phase_since > self.config.stage_timeout_s:
                self.events.append("staging timed out: starting coverage from here")
                self._enter(SwarmPhase.COVERING, now)
        elif (
            self.phase is SwarmPhase.COVERING
            and now - self.phase_since > self.config.max_coverage_s
        ):
            self.events.append(f"coverage ran {self.config.max_coverage_s:g} s: ending")
            self._end(now, sender)
        all_done = all(life.done for life in lives)
        if self.phase in (SwarmPhase.STAGING, SwarmPhase.COVERING) and not self.flying():
            self.events.append("no vehicle left flying")
            self._enter(SwarmPhase.DONE if all_done else SwarmPhase.ENDING, now)
        if self.phase in (SwarmPhase.ENDING, SwarmPhase.ABORTED) and all_done:
            if self.phase is SwarmPhase.ENDING:
                self._enter(SwarmPhase.DONE, now)
            self.ended = True

    def observe(self, tick: TickResult, now: float, sender: CommandSender) -> None:
        """Feed the tick's outcome back: descents done, staging complete, convergence."""
        for sysid, pos in zip(tick.sysids.tolist(), tick.pos_domain, strict=True):
            since = self.descending.get(sysid)
            if since is None:
                continue
            low = pos[2] <= self.z_land + DESCENT_TOLERANCE
            if low or now - since > DESCENT_TIMEOUT_S:
                del self.descending[sysid]
                self.lifecycles[sysid].land(now, sender)
        if self.paused:
            self._converged_since = None
            return
        if self.phase is SwarmPhase.STAGING:
            targets = self.targets(tick.sysids)
            err = np.linalg.norm(tick.pos_domain - targets, axis=1)
            fresh = np.isfinite(err)
            if fresh.any() and np.all(err[fresh] < STAGE_TOLERANCE):
                self.events.append("at the start positions: coverage begins")
                self._enter(SwarmPhase.COVERING, now)
        elif self.phase is SwarmPhase.COVERING:
            if tick.active != self._active_seen:
                self._active_seen = tick.active
                self._converged_since = None  # the team changed: it must settle again
            if tick.active and tick.speed_max < self.config.converge_speed:
                if self._converged_since is None:
                    self._converged_since = now
                elif now - self._converged_since >= self.config.converge_hold_s:
                    self.events.append(f"converged: H = {tick.H:.6f} with {tick.active} vehicles")
                    self._converged_since = None
                    self.converged_at = now
                    if self.config.end != "hover":
                        self._end(now, sender)
            else:
                self._converged_since = None

    # -- what the loop asks ---------------------------------------------------------------------
    def flying(self) -> list[int]:
        """System ids that take setpoints now, sorted."""
        return sorted(s for s, life in self.lifecycles.items() if life.wants_setpoints)

    def mode(self) -> Mode:
        if self.paused or self.phase not in (SwarmPhase.STAGING, SwarmPhase.COVERING):
            return Mode.HOLD
        return Mode.STAGE if self.phase is SwarmPhase.STAGING else Mode.COVER

    def descend_mask(self, sysids: np.ndarray) -> np.ndarray:
        return np.array([int(s) in self.descending for s in sysids], dtype=bool)

    def targets(self, sysids: np.ndarray) -> np.ndarray:
        return self.start_positions[[self.robot_of[int(s)] for s in sysids]].reshape(-1, 3)

    # -- operator -------------------------------------------------------------------------------
    def command(self, text: str, now: float, sender: CommandSender) -> str:
        """Apply one operator command; returns the answer line."""
        words = text.strip().split()
        if not words:
            return "error: empty command"
        verb, args = words[0].lower(), words[1:]
        if verb == "status":
            return self.status()
        if args and verb != "land":
            return f"error: {verb} takes no argument"
        answer = self._start_pause(verb)
        if answer is not None:
            return answer
        if verb in ("land", "rtl") and not args:
            self.events.append(f"operator: {verb} all")
            self._end(now, sender, verb)
            return f"ok: {verb} all"
        if verb == "land":
            if len(args) != 1 or not args[0].isdigit() or int(args[0]) not in self.lifecycles:
                return f"error: no vehicle {' '.join(args)!r}; known: {sorted(self.lifecycles)}"
            self.events.append(f"operator: land {args[0]}")
            self._land(int(args[0]), now, sender)
            return f"ok: landing {args[0]}"
        return "error: commands are start, pause, resume, land, land N, rtl, status"

    def status(self) -> str:
        parts = [f"{s}:{life.describe()}" for s, life in sorted(self.lifecycles.items())]
        paused = " (paused)" if self.paused else ""
        return f"{self.phase.value}{paused} " + ", ".join(parts)

    # -- internals ------------------------------------------------------------------------------
    def _land(self, sysid: int, now: float, sender: CommandSender) -> None:
        """A flying vehicle first descends under the filter; others land (or stay) at once."""
        life = self.lifecycles[sysid]
        if life.phase is Phase.AIRBORNE:
            self.descending.setdefault(sysid, now)
        else:
            life.land(now, sender)

    def _end(self, now: float, sender: CommandSender, how: str | None = None) -> None:
        how = how or self.config.end
        for sysid, life in self.lifecycles.items():
            if how == "rtl":
                self.descending.pop(sysid, None)
                life.rtl(now, sender)
            else:
                self._land(sysid, now, sender)
        if self.phase not in FINISHED:
            self._enter(SwarmPhase.ENDING, now)

    def _abort(self, now: float, sender: CommandSender, reason: str) -> None:
        self.aborted_reason = reason
        self.events.append(f"mission ABORTED: {reason}")
        for sysid in self.lifecycles:
            self._land(sysid, now, sender)
        self._enter(SwarmPhase.ABORTED, now)

    def _enter(self, phase: SwarmPhase, now: float) -> None:
        self.events.append(f"mission phase: {phase.value}")
        self.phase = phase
        self.phase_since = now
