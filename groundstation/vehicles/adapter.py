"""The asyncio skeleton of a live ground station, shared by the central service and the agent.

It owns what both do the same way: the mission clock, the MAVLink links feeding the vehicles'
`Network`, the run folder (every frame into ``telemetry.tlog``, the tick's rows through the
subclass), the 1 Hz GCS heartbeat, the tick schedule, command flushing, and the one place where
the cores' events are drained (`drain_events`). A subclass builds its cores in `_begin`, opens
what else it needs in `_open` (an operator socket, a Zenoh session), and computes in `_tick`.

The tick runs on a fixed schedule (one per period) whose phase locks to the telemetry: a tick
runs as soon as every vehicle under control (`_controlled`) has sent a new position since the
previous tick (at least half a period after it) and the schedule restarts from there; otherwise
it runs at the scheduled time, or just after the next position to arrive within a quarter
period of it (so it uses telemetry that is milliseconds old, not whatever is left since the last
burst). With positions requested at the control rate, setpoints are computed right after each
round.

Time: every core gets mission time from `protocols.clock.MissionClock`, which is the event
loop's clock times ``speedup`` (1 for real vehicles; an emulator run faster than real time gets
the same factor, so rates and timeouts keep their meaning in mission seconds).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import shutil
import time
from abc import ABC, abstractmethod
from collections.abc import Hashable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from groundstation.config.density_file import load_density
from groundstation.config.mission import MissionConfig
from groundstation.config.scenario import Scenario
from groundstation.coverage.engine import evaluate
from groundstation.vehicles.events import EventQueue, PositionIn, VehicleHeard
from groundstation.vehicles.fleet import VehicleState
from groundstation.vehicles.frames import MissionFrame
from groundstation.vehicles.lifecycle import VehicleLifecycle
from groundstation.vehicles.network import Network
from groundstation.vehicles.recorder import LiveRecorder
from protocols.clock import MissionClock, cancel_all
from protocols.mavlink.codec import LinkCounters, MAVLinkMessage
from protocols.mavlink.link import Endpoint, Link, gcs_heartbeat, open_link
from protocols.mavlink.signing import Channel, LinkSigner, key_id, load_timestamp, save_timestamp
from protocols.tables import ConfigError

log = logging.getLogger(__name__)
MAV = mavlink2
#: What a mirror may not send to a vehicle under control: setpoints and manual control.
SETPOINT_IDS = frozenset({
    MAV.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
    MAV.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT,
    MAV.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET,
    MAV.MAVLINK_MSG_ID_MANUAL_CONTROL,
    MAV.MAVLINK_MSG_ID_RC_CHANNELS_OVERRIDE,
})  # fmt: skip
#: Heartbeats between two saves of the signing timestamp (ArduPilot saves it every 30 s).
SIGNING_SAVE_EVERY = 30
#: SET_POSITION_TARGET_LOCAL_NED type_mask: ignore position, acceleration, yaw and yaw rate.
VELOCITY_ONLY_MASK = 0x0DC7


def velocity_setpoint(sysid: int, vel_ned: np.ndarray, boot_ms: int) -> MAVLinkMessage:
    """SET_POSITION_TARGET_LOCAL_NED for the autopilot of ``sysid``: velocity only, NED m/s."""
    vn, ve, vd = (float(x) for x in vel_ned)
    return MAV.MAVLink_set_position_target_local_ned_message(
        boot_ms, sysid, MAV.MAV_COMP_ID_AUTOPILOT1, MAV.MAV_FRAME_LOCAL_NED,
        VELOCITY_ONLY_MASK, 0, 0, 0, vn, ve, vd, 0, 0, 0, 0, 0,
    )  # fmt: skip


@dataclass
class TickStats:
    """What the schedule measured (the benchmarks and the tests read it)."""

    ticks: int = 0
    #: Ticks that ran more than a period late (the schedule then restarts from now).
    overruns: int = 0
    #: Ticks that ran on the period deadline because some position had not arrived.
    deadline_ticks: int = 0
    compute_ms: list[float] = field(default_factory=list)


class LiveAdapter(ABC):
    """Links, clock, recorder, heartbeat, tick schedule and event draining of one live run."""

    #: The adapter's name in its log lines.
    log_prefix = ""

    def __init__(
        self,
        scenario: Scenario,
        mission: MissionConfig,
        endpoints: list[Endpoint],
        *,
        speedup: float,
        out_dir: Path | None,
        stats: TickStats,
        forward: Sequence[Endpoint] = (),
        forward_commands: bool = False,
    ) -> None:
        """``forward``: endpoints (udpout) that get a copy of every vehicle's frames, for
        QGroundControl or MAVProxy; what they send is dropped unless ``forward_commands``, and
        even then setpoints to a vehicle under control are dropped."""
        self.scenario = scenario
        self.config = mission
        self.endpoints = endpoints
        self.speedup = speedup
        self.out_dir = out_dir
        self.stats = stats
        self.frame = MissionFrame(*mission.origin, mission.scale)
        signing = mission.signing
        self.signer = None if signing is None else LinkSigner(
            signing.load_key(),
            require=signing.require,
            timestamp=load_timestamp(signing.timestamp_file, time.time()),
        )  # fmt: skip
        self.network = Network.for_mission(self.frame, mission, self.signer)
        self.fleet, self.sender = self.network.fleet, self.network.sender
        self.router = self.network.router
        #: (mission time, text) of every event, as `events.log` has them.
        self.events: list[tuple[float, str]] = []
        self.links: list[Link] = []
        self.recorder: LiveRecorder | None = None
        self.started = asyncio.Event()
        #: Set after every tick (events drained); observers such as the console clear it.
        self.ticked = asyncio.Event()
        self._link_index: dict[str, int] = {}
        self._round = asyncio.Event()  # every controlled vehicle sent a position since the tick
        self._position = asyncio.Event()  # any position arrived
        self._awaiting: set[int] = set()
        self.forward, self.forward_commands = tuple(forward), forward_commands
        self.mirrors: list[Link] = []
        #: Messages from the mirrors: relayed, dropped (read-only or no such vehicle), blocked.
        self.mirror_counts = {"relayed": 0, "dropped": 0, "blocked": 0}
        self.h_max = evaluate(scenario.problem, np.zeros((0, 3))).H_max  # of the density flown
        self.density_version = 0  # how many times the operator replaced the density

    # -- what a subclass provides ---------------------------------------------------------------
    @abstractmethod
    def _begin(self, now: float) -> None:
        """Build the cores (the clock runs)."""

    async def _open(self) -> list[asyncio.Task]:
        """Open what else the run needs before the links; background tasks to cancel at the end."""
        return []

    @abstractmethod
    async def _close(self) -> None:
        """Close what `_open` opened (also after an `_open` that failed part way)."""

    @abstractmethod
    def _up_line(self) -> str:
        """The event-log line once everything is open."""

    @abstractmethod
    def _finished(self) -> bool:
        """Whether the run is over (the schedule stops)."""

    @abstractmethod
    def _controlled(self) -> Iterable[int]:
        """The system ids whose positions the next tick waits for."""

    @abstractmethod
    def _tick(self, now: float) -> None:
        """One control tick at mission time ``now``."""

    def _cores(self) -> Iterable[EventQueue]:
        """The event queues of the subclass's cores, drained after the network's."""
        return ()

    @abstractmethod
    def _vehicle_heard(self, vehicle: VehicleState, link_index: int | None, now: float) -> None:
        """A new system id spoke on the link with index ``link_index`` in ``endpoints``."""

    # -- the run --------------------------------------------------------------------------------
    async def _fly(self) -> None:
        """Open everything, run the schedule until `_finished`, close everything."""
        self.clock = MissionClock(self.speedup)
        now = self.clock.now()
        self._begin(now)
        with contextlib.ExitStack() as stack:
            if self.out_dir is not None:
                self.recorder = stack.enter_context(
                    LiveRecorder(self.out_dir, self.scenario.path, self.scenario.data_files)
                )
            tasks: list[asyncio.Task] = []
            try:
                tasks += await self._open()
                if self.signer is not None:
                    self.event(now, self._signing_line())
                for endpoint in self.forward:
                    mirror = open_link(endpoint, self._from_mirror, clock=self.clock.now,
                                       signing=self._channel())  # fmt: skip
                    self.mirrors.append(mirror)
                    await mirror.start()
                on_raw = self._on_raw if self.recorder is not None or self.mirrors else None
                for k, endpoint in enumerate(self.endpoints):
                    link = open_link(endpoint, self._on_messages, on_raw=on_raw,
                                     clock=self.clock.now, signing=self._channel())  # fmt: skip
                    self._link_index[link.name] = k
                    self.links.append(link)  # closed in `finally` even if its start fails
                    await link.start()
                self.event(now, self._up_line())
                self.started.set()
                tasks.append(asyncio.create_task(self._heartbeats(), name="gcs heartbeat"))
                await self._schedule()
            finally:
                await cancel_all(tasks)
                await self._close()  # first: no operator command reaches a closing link
                for link in (*self.links, *self.mirrors):
                    await link.close()
                self._save_signing_timestamp()
                self.drain_events(self.clock.now())

    def _channel(self) -> Channel | None:
        return self.signer.channel() if self.signer is not None else None

    def _signing_line(self) -> str:
        assert self.signer is not None
        policy = "required" if self.signer.require else "not required (unsigned frames flagged)"
        return f"signing: every link signed with key {key_id(self.signer.key)}, signatures {policy}"

    def _save_signing_timestamp(self) -> None:
        if self.signer is not None and self.config.signing is not None:
            path = self.config.signing.timestamp_file
            try:
                save_timestamp(path, self.signer.timestamp)
            except OSError as err:
                self.event(self.clock.now(), f"signing: cannot save the timestamp to {path}: "
                           f"{err.strerror}")  # fmt: skip

    async def _schedule(self) -> None:
        period = self.config.period_s
        last = scheduled = self.clock.now()
        while not self._finished():
            scheduled += period
            await self.clock.sleep_until(last + 0.5 * period)
            locked = await self.clock.wait(self._round, scheduled)
            if not locked:
                self.stats.deadline_ticks += 1
                self._position.clear()
                await self.clock.wait(self._position, scheduled + 0.25 * period)
            now = self.clock.now()
            if now > scheduled + period:  # fell behind by more than a tick: skip, do not burst
                self.stats.overruns += 1
                scheduled = now
            if locked:
                scheduled = now
            last = now
            self._round.clear()
            self._awaiting = set(self._controlled())
            self._tick(now)
            self.stats.ticks += 1
            self.flush_commands(now)
            self.drain_events(now)
            self.ticked.set()

    async def _heartbeats(self) -> None:
        beat = gcs_heartbeat()
        k = 0
        while True:
            if self.signer is not None:
                self.signer.advance(time.time())
                if k % SIGNING_SAVE_EVERY == 0:
                    self._save_signing_timestamp()
            for link in self.links:
                link.broadcast(beat)
            k += 1
            await self.clock.sleep_until(k * 1.0)

    # -- receive --------------------------------------------------------------------------------
    def _on_messages(
        self, link: Link, source: Hashable, messages: list[MAVLinkMessage], now: float
    ) -> None:
        network = self.network
        network.on_messages(link, source, messages, now)
        if network.events:
            for event in network.events.drain():
                self._handle(event, now)

    def _on_raw(self, outgoing: bool, data: bytes) -> None:
        if self.recorder is not None:
            self.recorder.now = self.clock.now()
            self.recorder.frame(outgoing, data)
        if not outgoing:
            for mirror in self.mirrors:
                mirror.forward(data)

    def _from_mirror(
        self, link: Link, _source: Hashable, messages: list[MAVLinkMessage], now: float
    ) -> None:
        """What QGroundControl or MAVProxy sends on a mirror: relayed to its target vehicle only
        with forward_commands, and never a setpoint to a vehicle we control."""
        counts = self.mirror_counts
        for msg in messages:
            target = getattr(msg, "target_system", None)
            if not self.forward_commands or target not in self.fleet.vehicles:
                if counts["dropped"] == 0:
                    why = "read-only" if not self.forward_commands else "no such vehicle"
                    self.event(now, f"mirror {link.name}: its messages are dropped ({why})")
                counts["dropped"] += 1
            elif msg.get_msgId() in SETPOINT_IDS and target in set(self._controlled()):
                if counts["blocked"] == 0:
                    self.event(now, f"mirror {link.name}: setpoints to vehicles under control "
                               "are dropped (ours keep control)")  # fmt: skip
                counts["blocked"] += 1
            else:
                counts["relayed"] += 1
                self.send(target, msg)

    # -- send -----------------------------------------------------------------------------------
    def send(self, sysid: int, msg: MAVLinkMessage) -> bool:
        return self.network.send(sysid, msg, self.clock.now())

    def flush_commands(self, now: float) -> None:
        """Send what the command sender has due (first tries and retries)."""
        for (sysid, _compid), msg in self.sender.poll(now):
            self.send(sysid, msg)

    # -- events ---------------------------------------------------------------------------------
    def drain_events(self, now: float) -> None:
        """Take every core's queued events: the one place where they are handled."""
        for event in self.network.drain_events():
            self._handle(event, now)
        for queue in self._cores():
            for event in queue.drain():
                self._handle(event, now)

    def _handle(self, event: object, now: float) -> None:
        if isinstance(event, PositionIn):
            self._position.set()
            awaiting = self._awaiting
            if event.sysid in awaiting:
                awaiting.discard(event.sysid)
                if not awaiting:
                    self._round.set()
        elif isinstance(event, VehicleHeard):
            self._vehicle_heard(event.vehicle, self._link_index.get(event.link.name), now)
        else:
            self.event(now, event.describe())  # type: ignore[attr-defined]

    def replace_density(self, name: str) -> tuple[str, str | None]:
        """`density FILE`: make FILE's density the scenario's (`config.density_file`); returns
        the operator's answer and the events line (None: refused, and nothing changed). The
        subclass hands the new problem to its controller and its core. The run folder keeps a
        copy of each density flown, for the figures."""
        path = Path(name).expanduser()
        try:
            density = load_density(path, self.scenario)
        except ConfigError as err:
            return f"error: density {name} refused, the mission goes on unchanged: {err}", None
        old = self.h_max
        problem = dataclasses.replace(self.scenario.problem, density=density)
        self.scenario = dataclasses.replace(self.scenario, problem=problem)
        self.h_max = evaluate(problem, np.zeros((0, 3))).H_max
        self.density_version += 1
        if self.recorder is not None and self.out_dir is not None:
            shutil.copyfile(path, self.out_dir / f"density-{self.density_version}{path.suffix}")
        change = f"H_max {old:.6f} -> {self.h_max:.6f}"
        note = f"density: {name} replaces the density (version {self.density_version}): {change}"
        return f"ok: density {name}: {change}", note

    def event(self, now: float, text: str) -> None:
        """Log one line: the adapter's list, `events.log` and the logger."""
        self.events.append((now, text))
        if self.recorder is not None:
            self.recorder.event(now, text)
        log.info("t=%.2f %s%s", now, self.log_prefix, text)

    # -- record ---------------------------------------------------------------------------------
    def record_states(
        self,
        now: float,
        lifecycles: dict[int, VehicleLifecycle],
        robot_of: dict[int, int],
        health: dict[int, int],
    ) -> None:
        """One `states.csv` row per vehicle with a lifecycle (health −1: not controlled)."""
        if self.recorder is None or not lifecycles:
            return
        ids = sorted(lifecycles)
        snap = self.fleet.snapshot(now, ids)
        rows = []
        for sysid, pos, age in zip(ids, snap.pos_domain, snap.link_age_s, strict=True):
            v, life = self.fleet.vehicles[sysid], lifecycles[sysid]
            rows.append((
                f"{now:.3f}", sysid, robot_of[sysid], life.phase.value,
                life.autopilot.mode_name(v.custom_mode), int(v.armed),
                health.get(sysid, -1), *(f"{x:.6g}" for x in pos), f"{v.rel_alt_m:.3f}",
                f"{age:.3f}", "" if v.battery_pct is None else v.battery_pct,
                self.network.signing_state(sysid),
            ))  # fmt: skip
        self.recorder.state_rows(rows)

    def counters(self) -> LinkCounters:
        """Framing counters over every link."""
        total = LinkCounters()
        for link in self.links:
            total.add(link.counters())
        return total
