"""The swarm's mission, sans-I/O: which vehicles fly, in which control mode, and operator commands.

Phases: WAITING (vehicles are found, get healthy and launch) -> STAGING (fly to the scenario's
start positions, optional) -> COVERING (the paper's controller) -> ENDING (land or RTL) -> DONE,
or ABORTED (a launch failed with on_failure = "abort", or too few vehicles can fly: everyone
airborne lands). Pause holds every vehicle at zero velocity in any flying phase.

Launch from shared ground. A vehicle's pad is where it stands when it launches. It launches only
when no airborne or launching vehicle is within clearance (d_safe + tracking margin + both
vehicles' position clearances, horizontally) of its pad, in system-id order, so that two vehicles
on one pad are never airborne within d_safe of each other. With ``stage``, a vehicle flies to its
start position as soon as it is airborne, which takes it off the pad before the next one climbs;
the others launch as their pads clear. A launch that could never become clear is refused with a
line that names the pair and the distance: stage = false (the blocker hovers where it took off),
or the blocker's start position is itself on the pad; one still blocked after stage_timeout_s
too.
``rtl`` is refused when two vehicles' pads are within clearance of each other (they would come
home to one point); ``land`` brings them down where they are.

Operator commands (text, one per line): ``start``, ``pause``, ``resume``, ``land``, ``rtl``,
``land N`` (system id N only; the others re-cover its area). ``status`` answers with a summary.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from groundstation.config.mission import MissionConfig
from groundstation.live.loop import TickResult
from groundstation.safety import SafetyConfig
from groundstation.vehicles.autopilots import Autopilot, autopilot_for
from groundstation.vehicles.control import (
    DESCENT_ABOVE_FLOOR,
    DESCENT_TIMEOUT_S,
    DESCENT_TOLERANCE,
    STAGE_TOLERANCE,
    Mode,
    StartPause,
    clearance_m,
)
from groundstation.vehicles.events import EventQueue
from groundstation.vehicles.fleet import Fleet, FleetSnapshot, VehicleState
from groundstation.vehicles.lifecycle import LifecycleTimeouts, Phase, VehicleLifecycle
from protocols.mavlink.codec import MAVLinkMessage
from protocols.mavlink.commands import CommandSender

#: H is averaged over this long (mission s) for the plateau test (`HPlateau`).
H_AVERAGE_S = 5.0
#: Staging ends once the farthest vehicle has come no closer than STAGE_TOLERANCE to its start
#: in this long (mission s).
STAGE_STALL_S = 10.0


@dataclass
class _PadView:
    """One tick's fleet for launch decisions, built once (every READY vehicle consults it)."""

    sysids: list[int]
    index: dict[int, int]
    pos_domain: np.ndarray  # (N, 3)
    clear: np.ndarray  # (N,) position clearance, domain units
    occupying: np.ndarray  # (N,) bool: airborne or launching, and placed


class SwarmPhase(enum.Enum):
    WAITING = "waiting"
    STAGING = "staging"
    COVERING = "covering"
    ENDING = "ending"
    DONE = "done"
    ABORTED = "aborted"


FINISHED = frozenset({SwarmPhase.DONE, SwarmPhase.ABORTED})


class HPlateau:
    """Whether H has stopped improving: its mean over the last H_AVERAGE_S against its mean
    over the H_AVERAGE_S that ended ``window_s`` earlier. Coverage is a gradient ascent, so H
    rises until the optimum; estimates that wander (PX4 SITL's moved metres in 20 s) keep the
    controller's speeds above any small threshold there, while H stays put."""

    def __init__(self, window_s: float) -> None:
        self.window_s = window_s
        self._samples: deque[tuple[float, float]] = deque()

    def reset(self) -> None:
        self._samples.clear()

    def gain(self, now: float, H: float) -> float | None:
        """Feed H at ``now``; the relative improvement over the window, None until one is full."""
        samples = self._samples
        if math.isfinite(H):
            samples.append((now, H))
        span = self.window_s + H_AVERAGE_S
        while samples and samples[0][0] < now - span:
            samples.popleft()
        if not samples or samples[0][0] > now - span + 0.5 * H_AVERAGE_S:
            return None  # not yet a full window of samples
        old = [h for t, h in samples if t <= now - self.window_s]
        new = [h for t, h in samples if t >= now - H_AVERAGE_S]
        if not old or not new:
            return None
        before = sum(old) / len(old)
        return (sum(new) / len(new) - before) / abs(before) if before else None


class Supervisor(StartPause):
    """Owns every vehicle's lifecycle and the swarm phase."""

    def __init__(
        self, config: MissionConfig, start_positions: np.ndarray, now: float, safety: SafetyConfig
    ) -> None:
        """``safety``: the filter's settings (its altitude floor, distance and gain)."""
        self.config = config
        self.safety = safety
        z_floor = safety.z_min
        #: Pads closer than this plus both vehicles' clearances conflict (domain units).
        self.pad_base = safety.d_safe + config.tracking_margin_m / config.scale
        #: Where each launched vehicle stood when it launched (domain units).
        self.pads: dict[int, np.ndarray] = {}
        self._blocked: dict[int, tuple[float, int]] = {}  # sysid -> (since, blocker)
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
        self.events = EventQueue()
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
        self._plateau = HPlateau(config.converge_plateau_s)
        self._staging: deque[tuple[float, float]] = deque()  # (t, farthest from its start)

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
        self.events.notice(f"system {sysid}: {reason}: ignored")

    def _adopt(self, sysid: int, robot: int, autopilot: Autopilot, now: float) -> None:
        self.robot_of[sysid] = robot
        self.lifecycles[sysid] = VehicleLifecycle(
            sysid,
            autopilot,
            self.config.takeoff_alt_m[robot],
            self.config.control_rate_hz,
            now,
            self.timeouts,
            max_error_m=self.config.max_position_error_m,
        )
        self.events.notice(f"vehicle {sysid} ({autopilot.name}) is robot {robot}")
        if autopilot.velocity_lag_s > self.config.velocity_lag_s:
            # The barrier gain is chosen for the mission's lag (a·τ ≤ 1/4, `live`): a slower
            # vehicle overshoots it.
            self.events.notice(
                f"vehicle {sysid}: {autopilot.name} follows velocity commands with a lag of "
                f"about {autopilot.velocity_lag_s:g} s, more than mission.velocity_lag_s = "
                f"{self.config.velocity_lag_s:g} s: its barriers may overshoot"
            )

    # -- every tick -----------------------------------------------------------------------------
    def step(
        self, now: float, fleet: Fleet, sender: CommandSender, link_lost: Callable[[int], bool]
    ) -> list[tuple[int, MAVLinkMessage]]:
        """Advance every lifecycle and the swarm phase; returns extra messages per system id."""
        out: list[tuple[int, MAVLinkMessage]] = []
        launching = self.started and self.phase is SwarmPhase.WAITING
        pads = self._pad_view(fleet.snapshot(now)) if launching else None
        for sysid, life in sorted(self.lifecycles.items()):
            if link_lost(sysid):
                if self.phase is SwarmPhase.ENDING and not life.done:
                    life.fail(now, "link lost while the mission ends")
            else:
                if pads is not None and life.phase is Phase.READY and life.configured:
                    self._launch_if_clear(sysid, pads, now)
                out += [(sysid, m) for m in life.step(now, fleet.vehicles[sysid], sender)]
            self.events.extend(life.events.drain())
        self._advance(now, sender)
        return out

    # -- launch from shared ground ------------------------------------------------------------
    def _pad_view(self, snap: FleetSnapshot) -> _PadView:
        launching = np.array([(life := self.lifecycles.get(int(s))) is not None
                              and life.phase is Phase.LAUNCHING for s in snap.sysids],
                             dtype=bool)  # fmt: skip
        placed = np.all(np.isfinite(snap.pos_domain), axis=1)
        return _PadView(snap.sysids.tolist(), snap.index(), snap.pos_domain,
                        self._clearance(snap), (snap.airborne | launching) & placed)  # fmt: skip

    def _launch_if_clear(self, sysid: int, pads: _PadView, now: float) -> None:
        """Launch ``sysid`` unless an airborne or launching vehicle is over its pad."""
        me = pads.index[sysid]
        pad = pads.pos_domain[me]
        if not np.all(np.isfinite(pad)):
            return  # not placed yet: health keeps it READY only once it is, so this is brief
        apart = np.hypot(*(pads.pos_domain[:, :2] - pad[:2]).T)
        need = self.pad_base + pads.clear[me] + pads.clear
        close = pads.occupying & (apart < need)
        close[me] = False
        if not close.any():
            self._blocked.pop(sysid, None)
            self.pads[sysid] = pad.copy()
            self.lifecycles[sysid].launch(now)
            pads.occupying[me] = True  # for the vehicles after it in this tick
            return
        k = int(np.flatnonzero(close)[np.argmin(apart[close])])
        self._wait_for_pad(sysid, pads.sysids[k], float(apart[k]), float(need[k]), pad, now)

    def _wait_for_pad(
        self, sysid: int, blocker: int, apart: float, need: float, pad: np.ndarray, now: float
    ) -> None:
        scale = self.config.scale
        words = (f"vehicle {blocker} is {apart * scale:.1f} m from its pad "
                 f"(clear at {need * scale:.1f} m)")  # fmt: skip
        since, seen = self._blocked.get(sysid, (now, -1))
        if seen != blocker:
            self.events.notice(f"vehicle {sysid} waits to launch: {words}")
        self._blocked[sysid] = (since, blocker)
        ours = self.lifecycles.get(blocker)
        if ours is not None and ours.phase is Phase.AIRBORNE:
            if not self.config.stage:
                self._refuse(sysid, f"{words}, and stage = false leaves it there", now)
                return
            start = self.start_positions[self.robot_of[blocker]]
            off = float(np.hypot(*(start[:2] - pad[:2])))
            if off < need:
                self._refuse(sysid, f"{words}, and its start position is {off * scale:.1f} m "
                             "from that pad", now)  # fmt: skip
                return
        if now - since > self.config.stage_timeout_s:
            self._refuse(sysid, f"{words} after {self.config.stage_timeout_s:g} s", now)

    def _refuse(self, sysid: int, why: str, now: float) -> None:
        self._blocked.pop(sysid, None)
        self.lifecycles[sysid].fail(now, f"not launched: {why}")

    def _clearance(self, snap: FleetSnapshot) -> np.ndarray:
        """Each vehicle's position clearance (domain units), as the control loop counts it."""
        c = self.config
        gain = self.safety.alpha_gain
        return clearance_m(snap.sigma_m, snap.drift_spread_m_s, c.position_error_floor_m,
                           c.max_position_error_m, gain) / c.scale  # fmt: skip

    def _pad_conflict(self) -> str | None:
        """Two launched vehicles whose pads are within clearance (floor clearances) of each
        other: where RTL would bring both."""
        floor = 2.0 * self.config.position_error_floor_m / self.config.scale
        ids = sorted(self.pads)
        for a_k, a in enumerate(ids):
            for b in ids[a_k + 1 :]:
                d = float(np.hypot(*(self.pads[a][:2] - self.pads[b][:2])))
                if d < self.pad_base + floor:
                    return (f"vehicles {a} and {b} took off {d * self.config.scale:.1f} m apart "
                            "and RTL would bring both to that ground")  # fmt: skip
        return None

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
                    self.events.notice(f"{missing} vehicle(s) never appeared: flying without them")
                self._enter(SwarmPhase.STAGING if self.config.stage else SwarmPhase.COVERING, now)
            elif now > deadline and not self.lifecycles:
                self._abort(now, sender, "no vehicle found")
        elif self.phase is SwarmPhase.STAGING:
            if now - self.phase_since > self.config.stage_timeout_s:
                self.events.notice("staging timed out: starting coverage from here")
                self._enter(SwarmPhase.COVERING, now)
        elif (
            self.phase is SwarmPhase.COVERING
            and now - self.phase_since > self.config.max_coverage_s
        ):
            self.events.notice(f"coverage ran {self.config.max_coverage_s:g} s: ending")
            self._end(now, sender)
        all_done = all(life.done for life in lives)
        if self.phase in (SwarmPhase.STAGING, SwarmPhase.COVERING) and not self.flying():
            self.events.notice("no vehicle left flying")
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
                self.events.notice("at the start positions: coverage begins")
                self._enter(SwarmPhase.COVERING, now)
            elif fresh.any() and self._staging_stalled(now, float(err[fresh].max())):
                # Start positions closer than the filter keeps the vehicles (d_safe plus
                # margins) cannot all be reached, and estimates that wander keep them from
                # settling exactly: as close as they get will do.
                worst = float(err[fresh].max()) * self.config.scale
                self.events.notice(f"staging settled up to {worst:.1f} m from the start "
                                   f"positions (no closer in {STAGE_STALL_S:g} s): "
                                   "coverage begins")  # fmt: skip
                self._enter(SwarmPhase.COVERING, now)
        elif self.phase is SwarmPhase.COVERING:
            if tick.active != self._active_seen:
                self._active_seen = tick.active
                self._converged_since = None  # the team changed: it must settle again
                self._plateau.reset()
            settled = self._settled(tick, now)
            gain = self._plateau.gain(now, tick.H)
            flat = gain is not None and gain < self.config.converge_h_tol
            if settled or flat:
                how = "" if settled else (
                    f" (H improved {100 * gain:+.3f} % in {self.config.converge_plateau_s:g} s)"
                )  # fmt: skip
                self.events.notice(f"converged: H = {tick.H:.6f} with {tick.active} vehicles{how}")
                self.converged_at = now
                self._plateau.reset()
                if self.config.end != "hover":
                    self._end(now, sender)

    def _staging_stalled(self, now: float, worst: float) -> bool:
        """The farthest vehicle's distance to its start has not shrunk by STAGE_TOLERANCE in
        STAGE_STALL_S."""
        history = self._staging
        history.append((now, worst))
        while len(history) > 1 and history[1][0] <= now - STAGE_STALL_S:
            history.popleft()
        then, before = history[0]
        return now - then >= STAGE_STALL_S and before - worst < STAGE_TOLERANCE

    def _settled(self, tick: TickResult, now: float) -> bool:
        """Every filtered speed has stayed below converge_speed for converge_hold_s."""
        if not (tick.active and tick.speed_max < self.config.converge_speed):
            self._converged_since = None
            return False
        if self._converged_since is None:
            self._converged_since = now
            return False
        if now - self._converged_since < self.config.converge_hold_s:
            return False
        self._converged_since = None
        return True

    # -- what the loop asks ---------------------------------------------------------------------
    def flying(self) -> list[int]:
        """System ids that take setpoints now, sorted."""
        return sorted(s for s, life in self.lifecycles.items() if life.wants_setpoints)

    def mode(self) -> Mode:
        if self.paused:
            return Mode.HOLD
        if self.phase is SwarmPhase.COVERING:
            return Mode.COVER
        staging = self.phase is SwarmPhase.STAGING
        # While the others launch, the airborne ones fly to their starts: off the pads.
        waiting = self.phase is SwarmPhase.WAITING and self.config.stage
        return Mode.STAGE if staging or waiting else Mode.HOLD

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
        if verb == "rtl" and (conflict := self._pad_conflict()) is not None:
            return f"error: rtl refused: {conflict}; use land"
        if verb in ("land", "rtl") and not args:
            self.events.notice(f"operator: {verb} all")
            self._end(now, sender, verb)
            return f"ok: {verb} all"
        if verb == "land":
            if len(args) != 1 or not args[0].isdigit() or int(args[0]) not in self.lifecycles:
                return f"error: no vehicle {' '.join(args)!r}; known: {sorted(self.lifecycles)}"
            self.events.notice(f"operator: land {args[0]}")
            self._land(int(args[0]), now, sender)
            return f"ok: landing {args[0]}"
        return "error: commands are start, pause, resume, land, land N, rtl, status"

    def density_refusal(self) -> str | None:
        """Why the density cannot change now (None: it can)."""
        if self.phase in FINISHED or self.phase is SwarmPhase.ENDING:
            return f"the mission is {self.phase.value}"
        return None

    def density_changed(self, text: str) -> None:
        """The density was replaced: H and its plateau start afresh (Proposition 1 holds again
        from now), and a converged team covers again."""
        self.events.notice(text)
        self._converged_since = None
        self._plateau.reset()
        self.converged_at = None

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
        if how == "rtl" and (conflict := self._pad_conflict()) is not None:
            self.events.notice(f"end = rtl refused: {conflict}: landing instead")
            how = "land"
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
        self.events.notice(f"mission ABORTED: {reason}")
        for sysid in self.lifecycles:
            self._land(sysid, now, sender)
        self._enter(SwarmPhase.ABORTED, now)

    def _enter(self, phase: SwarmPhase, now: float) -> None:
        self._converged_since = None
        self._plateau.reset()
        self._staging.clear()
        self.events.notice(f"mission phase: {phase.value}")
        self.phase = phase
        self.phase_since = now
