"""The central live service: the asyncio adapter (`vehicles.adapter`) around the swarm's cores.

Data flows one way: link -> router (duplicate ids dropped) -> fleet (validated state) ->
supervisor/lifecycles (commands) and control loop (coverage -> safety -> NED m/s) -> link.
Tasks: the fixed-rate control tick and the 1 Hz GCS heartbeat (the skeleton's), and an optional
operator socket.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from groundstation.config.mission import MissionConfig
from groundstation.config.scenario import Scenario
from groundstation.live.loop import ControlLoop, TickResult
from groundstation.live.supervisor import FINISHED, Supervisor
from groundstation.safety import SafetyConfig
from groundstation.vehicles.adapter import LiveAdapter, TickStats, velocity_setpoint
from groundstation.vehicles.control import Health, Mode
from groundstation.vehicles.events import EventQueue
from groundstation.vehicles.fleet import VehicleState
from protocols.mavlink.link import Endpoint

_HEALTH_WORDS = {Health.FRESH: "fresh again", Health.STALE: "stale (held at zero velocity)",
                 Health.LOST: "lost (out of the computation)",
                 Health.UNCERTAIN: "uncertain: position error above "
                                   "max_position_error_m (held at zero velocity)"}  # fmt: skip


@dataclass
class ServiceOptions:
    out_dir: Path
    speedup: float = 1.0
    #: Operator socket on 127.0.0.1 (0: a free port; None: none).
    control_port: int | None = None
    #: Called with the rich table several times a second (None: no display).
    display: Callable[[object], None] | None = None
    #: udpout endpoints that mirror every vehicle's traffic (QGroundControl, MAVProxy).
    forward: tuple[Endpoint, ...] = ()
    #: Relay what the mirrors send (but never their setpoints to vehicles under control).
    forward_commands: bool = False


@dataclass
class ServiceStats(TickStats):
    """What a run measured (the benchmark and the tests read it)."""

    latency_ms: list[float] = field(default_factory=list)
    setpoints_sent: int = 0


class MissionService(LiveAdapter):
    """Flies one scenario's mission on its links until it ends (or is cancelled)."""

    stats: ServiceStats

    def __init__(
        self,
        scenario: Scenario,
        mission: MissionConfig,
        safety: SafetyConfig,
        options: ServiceOptions,
        *,
        endpoints: list[Endpoint] | None = None,
    ) -> None:
        if endpoints is None:
            texts = mission.vehicles or (mission.discover,)
            endpoints = [Endpoint.parse(text) for text in texts]
        super().__init__(scenario, mission, endpoints, speedup=options.speedup,
                         out_dir=options.out_dir, stats=ServiceStats(), forward=options.forward,
                         forward_commands=options.forward_commands)  # fmt: skip
        self.options = options
        self.safety = safety
        self._health: dict[int, Health] = {}
        self.control_address: tuple[str, int] | None = None
        self.last_tick: TickResult | None = None
        self._control_server: asyncio.Server | None = None

    # -- lifecycle ------------------------------------------------------------------------------
    async def run(self) -> Supervisor:
        """Fly the mission; returns the supervisor (its phase tells how it ended)."""
        await self._fly()
        return self.supervisor

    def _begin(self, now: float) -> None:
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

    async def _open(self) -> list[asyncio.Task]:
        if self.options.control_port is not None:
            self._control_server = await asyncio.start_server(
                self._operator, "127.0.0.1", self.options.control_port
            )
            self.control_address = self._control_server.sockets[0].getsockname()[:2]
        return []

    async def _close(self) -> None:
        if self._control_server is not None:
            self._control_server.close()

    def _up_line(self) -> str:
        return f"service up: {', '.join(str(e) for e in self.endpoints)}"

    def _finished(self) -> bool:
        return self.supervisor.ended

    def _controlled(self) -> Iterable[int]:
        return self.supervisor.flying()

    def _cores(self) -> Iterable[EventQueue]:
        return (self.supervisor.events,)

    def _vehicle_heard(self, vehicle: VehicleState, link_index: int | None, now: float) -> None:
        self.supervisor.discovered(vehicle, link_index, now)

    def operator(self, text: str) -> str:
        """Apply an operator command now (what the control socket and stdin call)."""
        now = self.clock.now()
        words = text.strip().split(maxsplit=1)
        if words and words[0].lower() == "density":
            answer = self._change_density(words[1].strip() if len(words) > 1 else "", now)
        else:
            answer = self.supervisor.command(text, now, self.sender)
        self.flush_commands(now)
        self.drain_events(now)
        return answer

    def _change_density(self, name: str, now: float) -> str:
        """`density FILE`: load it (`config.density_file`) and fly it from the next tick; a
        file that does not load is refused and nothing changes."""
        if not name:
            return "error: density takes a file: density FILE"
        refusal = self.supervisor.density_refusal()
        if refusal is not None:
            return f"error: density refused: {refusal}"
        answer, note = self.replace_density(name)
        if note is None:
            self.event(now, answer)
            return answer
        self.loop.problem = self.scenario.problem
        self.supervisor.density_changed(note)
        return answer

    # -- the control tick -----------------------------------------------------------------------
    def _tick(self, now: float) -> None:
        t0 = time.perf_counter()
        sup = self.supervisor
        flying = sup.flying()
        snap = self.fleet.snapshot(now, flying)
        # Every other vehicle we hear (landing, in RTL, launching, not ours): an obstacle when
        # airborne, kept clear of but not controlled.
        others = self.fleet.snapshot(now, sorted(set(self.fleet.vehicles) - set(flying)))
        mode = sup.mode()
        targets = sup.targets(snap.sysids) if mode is Mode.STAGE else None
        descend = sup.descend_mask(snap.sysids)
        robots = np.array([sup.robot_of[int(s)] for s in snap.sysids], dtype=np.intp)
        tick = self.loop.tick(snap, mode, targets, descend, sup.z_land, others, robots)
        boot_ms = int(now * 1000) & 0xFFFFFFFF
        for sysid, vel in zip(tick.sysids, tick.vel_ned, strict=True):
            self.send(int(sysid), velocity_setpoint(int(sysid), vel, boot_ms))
        sent_at = self.clock.now()
        compute_ms = 1e3 * (time.perf_counter() - t0)
        self.stats.setpoints_sent += len(tick.sysids)
        # Lifecycles and commands after the setpoints: they are not on the latency path.
        for sysid, msg in sup.step(now, self.fleet, self.sender, self._link_lost):
            self.send(sysid, msg)
        latency_ms = 1e3 * (sent_at - tick.newest_rx) / self.speedup
        self.last_tick = tick
        self.stats.compute_ms.append(compute_ms)
        if math.isfinite(latency_ms):
            self.stats.latency_ms.append(latency_ms)
        self._watch_health(tick, now)
        sup.observe(tick, now, self.sender)
        self.flush_commands(now)
        self._record(tick, now, latency_ms, compute_ms, mode)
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
                self.event(now, f"vehicle {sysid} telemetry {_HEALTH_WORDS[health]}")
                self._health[sysid] = health

    def _record(
        self, tick: TickResult, now: float, latency_ms: float, compute_ms: float, mode: Mode
    ) -> None:
        rec, sup = self.recorder, self.supervisor
        assert rec is not None
        robots = [sup.robot_of.get(int(s), -1) for s in tick.sysids]
        rec.setpoint_rows(
            now, tick.sysids, robots, tick.health, tick.pos_domain, tick.u_domain, tick.vel_ned
        )
        health = dict(zip(tick.sysids.tolist(), tick.health.tolist(), strict=True))
        self.record_states(now, sup.lifecycles, sup.robot_of, health)
        rec.metrics_row(
            now, tick.H, tick.min_barrier, tick.active, latency_ms, compute_ms,
            mode.value, sup.phase.value, self.h_max, self.density_version,
        )  # fmt: skip

    # -- display --------------------------------------------------------------------------------
    def table(self, now: float):
        from groundstation.live.table import vehicle_table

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
            {s: self.network.signing_state(s) for s in self.fleet.vehicles},
        )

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
