"""The live swarm service: the asyncio adapter around the sans-I/O cores.

Data flows one way: link -> router (duplicate ids dropped) -> fleet (validated state) ->
supervisor/lifecycles (commands) and control loop (coverage -> safety -> NED m/s) -> link.
Tasks: the fixed-rate control tick, the 1 Hz GCS heartbeat, and an optional operator socket.

The tick runs on a fixed schedule (one per period) whose phase locks to the telemetry: a tick
runs as soon as every vehicle under control has sent a new position since the previous tick (at
least half a period after it) and the schedule restarts from there; otherwise it runs at the
scheduled time, or just after the next position to arrive within a quarter period of it (so
it uses telemetry that is milliseconds old, not whatever is left since the last burst). With
positions requested at the control rate, setpoints are computed right after each round.

Time: every core gets mission time from :class:`MissionClock`, which is the event loop's clock
times ``speedup`` (1 for real vehicles; an emulator run faster than real time gets the same factor,
so rates and timeouts keep their meaning in mission seconds).
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from protocols.mavlink.codec import LinkCounters, MAVLinkMessage
from protocols.mavlink.link import Endpoint, Link, gcs_heartbeat, open_link

from .config import Scenario
from .fleet import VehicleState
from .frames import MissionFrame
from .live_recorder import LiveRecorder
from .loop import ControlLoop, Health, Mode, TickResult
from .mission_config import MissionConfig
from .network import Network
from .safety import SafetyConfig
from .supervisor import FINISHED, Supervisor

log = logging.getLogger(__name__)
MAV = mavlink2
#: SET_POSITION_TARGET_LOCAL_NED type_mask: ignore position, acceleration, yaw and yaw rate.
VELOCITY_ONLY_MASK = 0x0DC7
_HEALTH_WORDS = {Health.FRESH: "fresh again", Health.STALE: "stale (held at zero velocity)",
                 Health.LOST: "lost (out of the computation)",
                 Health.UNCERTAIN: "uncertain: position error above "
                                   "max_position_error_m (held at zero velocity)"}  # fmt: skip


def velocity_setpoint(sysid: int, vel_ned: np.ndarray, boot_ms: int) -> MAVLinkMessage:
    """SET_POSITION_TARGET_LOCAL_NED for the autopilot of ``sysid``: velocity only, NED m/s."""
    vn, ve, vd = (float(x) for x in vel_ned)
    return MAV.MAVLink_set_position_target_local_ned_message(
        boot_ms, sysid, MAV.MAV_COMP_ID_AUTOPILOT1, MAV.MAV_FRAME_LOCAL_NED,
        VELOCITY_ONLY_MASK, 0, 0, 0, vn, ve, vd, 0, 0, 0, 0, 0,
    )  # fmt: skip


async def cancel_all(tasks: list[asyncio.Task]) -> None:
    """Cancel background tasks and wait until all have ended (the service's and the agent's);
    one that had failed is logged. A cancellation of the caller itself still propagates."""
    for task in tasks:
        task.cancel()
    for task, result in zip(tasks, await asyncio.gather(*tasks, return_exceptions=True),
                            strict=True):  # fmt: skip
        if isinstance(result, Exception):
            log.error("background task %s failed: %r", task.get_name(), result)


class MissionClock:
    """Mission seconds: the event loop's clock scaled by ``speedup``."""

    def __init__(self, speedup: float = 1.0) -> None:
        self.speedup = speedup
        self._loop = asyncio.get_running_loop()
        self._t0 = self._loop.time()

    def now(self) -> float:
        return (self._loop.time() - self._t0) * self.speedup

    def wall_of(self, mission_s: float) -> float:
        """The event-loop time at which mission time ``mission_s`` is reached."""
        return self._t0 + mission_s / self.speedup

    def delay_to(self, mission_s: float) -> float:
        """Event-loop seconds from now until mission time ``mission_s`` (0 once it has passed)."""
        return max(0.0, self.wall_of(mission_s) - self._loop.time())

    async def sleep_until(self, mission_s: float) -> None:
        await asyncio.sleep(self.delay_to(mission_s))

    async def wait(self, event: asyncio.Event, until: float) -> bool:
        """Wait for ``event`` until mission time ``until``; True if it is set."""
        if event.is_set():
            return True
        try:
            await asyncio.wait_for(event.wait(), self.delay_to(until))
        except TimeoutError:
            return False
        return True


@dataclass
class ServiceOptions:
    out_dir: Path
    speedup: float = 1.0
    #: Operator socket on 127.0.0.1 (0: a free port; None: none).
    control_port: int | None = None
    #: Called with the rich table several times a second (None: no display).
    display: Callable[[object], None] | None = None


@dataclass
class ServiceStats:
    """What a run measured (the benchmark and the tests read it)."""

    ticks: int = 0
    overruns: int = 0
    latency_ms: list[float] = field(default_factory=list)
    compute_ms: list[float] = field(default_factory=list)
    setpoints_sent: int = 0
    #: Ticks that ran on the period deadline because some position had not arrived.
    deadline_ticks: int = 0


class MissionService:
    """Flies one scenario's mission on its links until it ends (or is cancelled)."""

    def __init__(
        self,
        scenario: Scenario,
        mission: MissionConfig,
        safety: SafetyConfig,
        options: ServiceOptions,
        *,
        endpoints: list[Endpoint] | None = None,
    ) -> None:
        self.scenario = scenario
        self.config = mission
        self.options = options
        self.frame = MissionFrame(*mission.origin, mission.scale)
        if endpoints is None:
            texts = mission.vehicles or (mission.discover,)
            endpoints = [Endpoint.parse(text) for text in texts]
        self.endpoints = endpoints
        self.safety = safety
        self.stats = ServiceStats()
        self.events: list[tuple[float, str]] = []
        self.network = Network.for_mission(
            self.frame, mission, on_new_vehicle=self._new_vehicle, on_position=self._position_in
        )
        self.fleet, self.sender = self.network.fleet, self.network.sender
        self.router = self.network.router
        self.link_stats = self.network.link_stats
        self.links: list[Link] = []
        self._link_index: dict[str, int] = {}
        self._health: dict[int, Health] = {}
        self._boot = 0.0
        self.control_address: tuple[str, int] | None = None
        self.last_tick: TickResult | None = None
        self.started = asyncio.Event()
        self._round = asyncio.Event()  # every controlled vehicle sent a position since the tick
        self._position = asyncio.Event()  # any position arrived
        self._awaiting: set[int] = set()

    # -- lifecycle ------------------------------------------------------------------------------
    async def run(self) -> Supervisor:
        """Fly the mission; returns the supervisor (its phase tells how it ended)."""
        self.clock = MissionClock(self.options.speedup)
        now = self.clock.now()
        self.supervisor = Supervisor(self.config, self.scenario.positions, now, self.safety)
        self.loop = ControlLoop(
            self.scenario.problem,
            self.safety,
            self.frame,
            period_s=self.config.period_s,
            stale_after_s=self.config.stale_after_s,
            lost_after_s=self.config.lost_after_s,
            obstacle_timeout_s=self.config.obstacle_timeout_s,
            margin_m=self.config.tracking_margin_m,
            error_floor_m=self.config.position_error_floor_m,
            max_error_m=self.config.max_position_error_m,
        )
        with LiveRecorder(self.options.out_dir, self.scenario.path) as recorder:
            self.recorder = recorder
            tasks: list[asyncio.Task] = []
            control_server = None
            try:
                for k, endpoint in enumerate(self.endpoints):
                    link = open_link(
                        endpoint,
                        self.network.on_messages,
                        on_raw=self._on_raw,
                        clock=self.clock.now,
                    )
                    self._link_index[link.name] = k
                    await link.start()
                    self.links.append(link)
                if self.options.control_port is not None:
                    control_server = await asyncio.start_server(
                        self._operator, "127.0.0.1", self.options.control_port
                    )
                    self.control_address = control_server.sockets[0].getsockname()[:2]
                self._event(now, f"service up: {', '.join(str(e) for e in self.endpoints)}")
                self.started.set()
                tasks.append(asyncio.create_task(self._heartbeats(), name="gcs heartbeat"))
                await self._control()
            finally:
                await cancel_all(tasks)
                if control_server is not None:
                    control_server.close()
                for link in self.links:
                    await link.close()
                self._drain_events(self.clock.now())
        return self.supervisor

    def operator(self, text: str) -> str:
        """Apply an operator command now (what the control socket and stdin call)."""
        now = self.clock.now()
        answer = self.supervisor.command(text, now, self.sender)
        self._flush_commands(now)
        self._drain_events(now)
        return answer

    # -- receive --------------------------------------------------------------------------------
    def _on_raw(self, outgoing: bool, data: bytes) -> None:
        self.recorder.now = self.clock.now()
        self.recorder.frame(outgoing, data)

    def _new_vehicle(self, vehicle: VehicleState, link: Link) -> None:
        self.supervisor.discovered(vehicle, self._link_index.get(link.name), self.clock.now())

    def _position_in(self, vehicle: VehicleState) -> None:
        self._position.set()
        awaiting = self._awaiting
        if vehicle.sysid in awaiting:
            awaiting.discard(vehicle.sysid)
            if not awaiting:
                self._round.set()

    # -- send -----------------------------------------------------------------------------------
    def send(self, sysid: int, msg: MAVLinkMessage) -> bool:
        return self.network.send(sysid, msg, self.clock.now())

    def _flush_commands(self, now: float) -> None:
        for (sysid, _compid), msg in self.sender.poll(now):
            self.send(sysid, msg)

    async def _heartbeats(self) -> None:
        beat = gcs_heartbeat()
        k = 0
        while True:
            for link in self.links:
                link.broadcast(beat)
            k += 1
            await self.clock.sleep_until(k * 1.0)

    # -- the control tick -----------------------------------------------------------------------
    async def _control(self) -> None:
        period = self.config.period_s
        last = scheduled = self.clock.now()
        while not self.supervisor.ended:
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
            self._tick(now)

    def _tick(self, now: float) -> None:
        t0 = time.perf_counter()
        sup = self.supervisor
        flying = sup.flying()
        self._round.clear()
        self._awaiting = set(flying)
        snap = self.fleet.snapshot(now, flying)
        # Every other vehicle we hear (landing, in RTL, launching, not ours): an obstacle when
        # airborne, kept clear of but not controlled.
        others = self.fleet.snapshot(now, sorted(set(self.fleet.vehicles) - set(flying)))
        mode = sup.mode()
        targets = sup.targets(snap.sysids) if mode is Mode.STAGE else None
        descend = sup.descend_mask(snap.sysids)
        tick = self.loop.tick(snap, mode, targets, descend, sup.z_land, others)
        boot_ms = int(now * 1000) & 0xFFFFFFFF
        for sysid, vel in zip(tick.sysids, tick.vel_ned, strict=True):
            self.send(int(sysid), velocity_setpoint(int(sysid), vel, boot_ms))
        sent_at = self.clock.now()
        compute_ms = 1e3 * (time.perf_counter() - t0)
        self.stats.setpoints_sent += len(tick.sysids)
        # Lifecycles and commands after the setpoints: they are not on the latency path.
        for sysid, msg in sup.step(now, self.fleet, self.sender, self._link_lost):
            self.send(sysid, msg)
        latency_ms = 1e3 * (sent_at - tick.newest_rx) / self.options.speedup
        self.last_tick = tick
        self.stats.ticks += 1
        self.stats.compute_ms.append(compute_ms)
        if math.isfinite(latency_ms):
            self.stats.latency_ms.append(latency_ms)
        self._watch_health(tick, now)
        sup.observe(tick, now, self.sender)
        self._flush_commands(now)
        self._record(tick, now, latency_ms, compute_ms, mode)
        self._drain_events(now)
        if self.options.display is not None and self.stats.ticks % 3 == 0:
            self.options.display(self.table(now))

    def _link_lost(self, sysid: int) -> bool:
        v = self.fleet.vehicles.get(sysid)
        return v is None or self.clock.now() - v.last_rx > self.config.lost_after_s

    def _watch_health(self, tick: TickResult, now: float) -> None:
        for sysid, health in zip(tick.sysids, tick.health, strict=True):
            sysid, health = int(sysid), Health(int(health))
            before = self._health.get(sysid, Health.FRESH)
            if health != before:
                self._event(now, f"vehicle {sysid} telemetry {_HEALTH_WORDS[health]}")
                self._health[sysid] = health

    def _record(
        self, tick: TickResult, now: float, latency_ms: float, compute_ms: float, mode: Mode
    ) -> None:
        rec, sup = self.recorder, self.supervisor
        robots = [sup.robot_of.get(int(s), -1) for s in tick.sysids]
        rec.setpoint_rows(
            now, tick.sysids, robots, tick.health, tick.pos_domain, tick.u_domain, tick.vel_ned
        )
        ids = sorted(sup.lifecycles)
        if ids:
            snap = self.fleet.snapshot(now, ids)
            rows = []
            health = dict(zip(tick.sysids.tolist(), tick.health.tolist(), strict=True))
            for sysid, pos, age in zip(ids, snap.pos_domain, snap.link_age_s, strict=True):
                v, life = self.fleet.vehicles[sysid], sup.lifecycles[sysid]
                rows.append((
                    f"{now:.3f}", sysid, sup.robot_of[sysid], life.phase.value,
                    life.autopilot.mode_name(v.custom_mode), int(v.armed),
                    health.get(sysid, -1), *(f"{x:.6g}" for x in pos), f"{v.rel_alt_m:.3f}",
                    f"{age:.3f}", "" if v.battery_pct is None else v.battery_pct,
                ))  # fmt: skip
            rec.state_rows(rows)
        rec.metrics_row(
            now, tick.H, tick.min_barrier, tick.active, latency_ms, compute_ms,
            mode.value, sup.phase.value,
        )  # fmt: skip

    # -- events and display ---------------------------------------------------------------------
    def _event(self, now: float, text: str) -> None:
        self.events.append((now, text))
        self.recorder.event(now, text)
        log.info("t=%.2f %s", now, text)

    def _drain_events(self, now: float) -> None:
        for text in self.supervisor.events:
            self._event(now, text)
        self.supervisor.events.clear()
        for route_event in self.router.drain_events():
            self._event(now, route_event.describe())
        for text in self.fleet.drain_events():
            self._event(now, text)

    def table(self, now: float):
        from .live_table import vehicle_table

        tick = self.last_tick
        return vehicle_table(
            now,
            self.supervisor.phase.value + (" (paused)" if self.supervisor.paused else ""),
            tick.H if tick is not None else math.nan,
            tick.active if tick is not None else 0,
            self.fleet.vehicles,
            self.supervisor.lifecycles,
            self.supervisor.robot_of,
            {s: self.network.report(s, now) for s in self.fleet.vehicles},
        )

    def counters(self) -> LinkCounters:
        """Framing counters over every link."""
        total = LinkCounters()
        for link in self.links:
            total.add(link.counters())
        return total

    @property
    def finished(self) -> bool:
        return self.supervisor.phase in FINISHED

    # -- operator socket ------------------------------------------------------------------------
    async def _operator(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            while line := await reader.readline():
                text = line.decode("utf-8", "replace").strip()
                if text:
                    writer.write((self.operator(text) + "\n").encode())
                    await writer.drain()
        except (ConnectionError, asyncio.IncompleteReadError):
            pass
        finally:
            writer.close()
