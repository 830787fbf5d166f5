"""The agent's asyncio adapter (`vehicles.adapter`): one vehicle over MAVLink, the team over Zenoh.

Data flows one way: link -> network (router, fleet) -> coordinator (lifecycle, team phase) and
controller (own state + neighbours -> coverage -> eq. 13 -> NED m/s) -> link; after each tick the
state goes out on the bus. Neighbours' states wait in a Zenoh ring channel per subscribed cell
(`protocols.bus.cells`, filled by Zenoh's own threads) and each tick drains them first, so every
core runs on one thread and a state costs no thread hand-off: hearing 28 neighbours took the
agent's process 0.044–0.051 cores this way against 0.078–0.098 with a Python callback per state
handed to the loop (`python -m bench.agent_ingest`). A state's receipt is then the tick that
drains it, at most a period after it arrived; its age counts from its stamp (`neighbours`).
Command queries are rare and are handed to the event loop (`loop.call_soon_threadsafe`).

The tick is phase-locked to the vehicle's telemetry by the skeleton's schedule, as in the central
service. The state is published right after the setpoint, stamped with the time its position was
measured, so a neighbour's view is that old plus the bus latency. With ``--out`` the run folder
is the central service's: every frame in `telemetry.tlog`, and per tick the vehicle's row in
`states.csv`, its setpoint and the agent's metrics.

Subscriptions follow the vehicle: it hears the 3 × 3 cells (of `cell_m` metres, at least the
largest distance at which another vehicle can be a neighbour) around its own, re-subscribing when
it changes cell, new cells first. Operator commands arrive on the mission's command queryable;
every agent answers for itself ({"sysid", "answer"}); a command with {"sysid": N} is answered by
vehicle N only.

Fault injection for tests (`AgentOptions.faults`): received states pass a seeded
`protocols.link_faults.LinkShaper` (loss, delay, jitter) before they reach the neighbour table.
"""

from __future__ import annotations

import asyncio
import json
import math
import secrets
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from groundstation.agent.controller import AgentController, AgentStep
from groundstation.agent.coordinator import AgentCoordinator
from groundstation.agent.neighbours import NeighbourTable
from groundstation.config.keyspace import cell_size_m, mission_name
from groundstation.config.mission import MissionConfig
from groundstation.config.scenario import Scenario
from groundstation.safety import SafetyConfig
from groundstation.vehicles.adapter import LiveAdapter, TickStats, velocity_setpoint
from groundstation.vehicles.control import Health, clearance_m
from groundstation.vehicles.events import EventQueue
from groundstation.vehicles.fleet import FleetSnapshot
from groundstation.vehicles.fleet import VehicleState as FleetVehicle
from groundstation.vehicles.lifecycle import Phase as LifePhase
from protocols.bus import keys
from protocols.bus.cells import CellSubscriptions
from protocols.bus.config import BusConfig
from protocols.bus.payload import Phase, StampClock, VehicleState
from protocols.bus.query import command_file, target_sysid
from protocols.bus.session import open_session
from protocols.link_faults import Direction, LinkFaults, LinkShaper
from protocols.mavlink.codec import MAVLinkMessage
from protocols.mavlink.link import Endpoint

STATUS_PERIOD_S = 1.0


@dataclass
class AgentOptions:
    speedup: float = 1.0
    #: Only this system id on the link is ours (default: the first vehicle heard).
    sysid: int | None = None
    faults: LinkFaults = field(default_factory=LinkFaults)
    fault_seed: int = 0
    out_dir: Path | None = None


@dataclass
class AgentStats(TickStats):
    published: int = 0
    received: int = 0
    injected_drops: int = 0
    injected_delays: int = 0  # states held back by the injected delay
    resubscriptions: int = 0


class Agent(LiveAdapter):
    """Flies one vehicle of a scenario's mission as a member of the team on the bus."""

    stats: AgentStats

    def __init__(
        self,
        scenario: Scenario,
        mission: MissionConfig,
        safety: SafetyConfig,
        endpoint: Endpoint,
        robot: int,
        bus: BusConfig,
        options: AgentOptions,
    ) -> None:
        super().__init__(scenario, mission, [endpoint], speedup=options.speedup,
                         out_dir=options.out_dir, stats=AgentStats())  # fmt: skip
        self.safety = safety
        self.endpoint = endpoint
        self.robot = robot
        self.bus = bus
        self.options = options
        self.log_prefix = f"[robot {robot}] "
        self.mission = mission_name(scenario, bus)
        self.cell_m = (
            bus.cell_m if bus.cell_m is not None else cell_size_m(scenario, mission, safety)
        )
        self.boot_id = secrets.randbits(32)
        self.sysid: int | None = options.sysid
        self.last_step: AgentStep | None = None
        self._seq = 0
        self._publish_cell: keys.Cell | None = None
        self._cells: CellSubscriptions | None = None
        self._publisher = None
        self._shaper = LinkShaper(options.faults, np.random.default_rng(options.fault_seed))
        self._status = None
        self.session = None
        self._everyone_in_view = False
        d = scenario.problem.domain
        corners = self.frame.enu_from_domain(np.array([[d.x_min, d.y_min], [d.x_max, d.y_max]]))
        self._domain_cells = [keys.cell_of(x, y, self.cell_m) for x, y in corners]

    @property
    def link(self):
        """The link to the vehicle, once open."""
        return self.links[0] if self.links else None

    # -- lifecycle ------------------------------------------------------------------------------
    async def run(self) -> int:
        """Fly until the vehicle is down; exit status 0 if it landed, 1 if it failed."""
        await self._fly()
        life = self.coordinator.lifecycle
        return 0 if life is not None and life.phase is LifePhase.LANDED else 1

    def _begin(self, now: float) -> None:
        self._loop = asyncio.get_running_loop()
        self.stamps = StampClock(time.time_ns(), now, self.speedup)
        cfg = self.config
        self.coordinator = AgentCoordinator(
            cfg, self.robot, self.scenario.positions[self.robot], now, z_floor=self.safety.z_min
        )
        self.controller = AgentController(
            self.scenario.problem,
            self.safety,
            self.frame,
            cfg.agent,
            period_s=cfg.period_s,
            stale_after_s=cfg.stale_after_s,
            margin_m=cfg.tracking_margin_m,
            max_error_m=cfg.max_position_error_m,
            robot=self.robot,
        )
        self.table = NeighbourTable(0, self.stamps, cfg.agent.forget_after_s)

    async def _open(self) -> list[asyncio.Task]:
        loop = self._loop
        self.session = await loop.run_in_executor(None, open_session, self.bus)
        self._cells = CellSubscriptions(self.session, self.mission)
        self._queryable = self.session.declare_queryable(
            keys.all_commands(self.mission),
            lambda query: loop.call_soon_threadsafe(self._on_query, query),
        )
        return [asyncio.create_task(self._statuses(), name="status")]

    async def _close(self) -> None:
        if self.session is not None:
            self.session.close()

    def _up_line(self) -> str:
        return (f"agent up: robot {self.robot}, {self.endpoint}, bus {self.bus.mode} as mission "
                f"{self.mission!r} (cell {self.cell_m:g} m, boot {self.boot_id:#010x}, faults "
                f"{self.options.faults})")  # fmt: skip

    def _finished(self) -> bool:
        return self.coordinator.finished(self.clock.now())

    def _controlled(self) -> Iterable[int]:
        return () if self.sysid is None else (self.sysid,)

    def _cores(self) -> Iterable[EventQueue]:
        life = self.coordinator.lifecycle  # its events wait there while the link is lost
        return (self.coordinator.events, self.table.events,
                *((life.events,) if life is not None else ()))  # fmt: skip

    def send(self, sysid: int, msg: MAVLinkMessage) -> bool:
        """Only to its own vehicle: another system id heard on its link is not ours."""
        return sysid == self.sysid and super().send(sysid, msg)

    def land_now(self) -> None:
        """Land this agent's vehicle (an interrupt): the operator's `land` for it alone."""
        self.coordinator.command("land", self.clock.now(), self.sender, only_this=True)

    # -- MAVLink side ---------------------------------------------------------------------------
    def _vehicle_heard(self, vehicle: FleetVehicle, _link_index: int | None, now: float) -> None:
        if self.sysid is None:
            self.sysid = vehicle.sysid
        if vehicle.sysid != self.sysid:
            self.event(now, f"system {vehicle.sysid}: not ours, ignored")
            return
        self.table.own_sysid = vehicle.sysid
        self._status = self.session.declare_publisher(keys.status_key(self.mission, vehicle.sysid))
        self.event(now, f"vehicle {vehicle.sysid} on {self.endpoint}")

    # -- the control tick -----------------------------------------------------------------------
    def _tick(self, now: float) -> None:
        vehicle = self.fleet.vehicles.get(self.sysid) if self.sysid is not None else None
        if vehicle is None:
            return
        t0 = time.perf_counter()
        coord, cfg = self.coordinator, self.config
        coord.attach(vehicle, now, self.sender)
        self._cells.drain(self._on_state)
        self.table.expire(now)
        team = self.table.view(now)
        if now - vehicle.last_rx <= cfg.lost_after_s:
            everyone = self._everyone_in_view
            for msg in coord.step(now, vehicle, team, self.sender, everyone_in_view=everyone):
                self.send(vehicle.sysid, msg)
        snap = self.fleet.snapshot(now, [self.sysid])
        pos = snap.pos_domain[0]
        known = bool(np.all(np.isfinite(pos)))
        control = coord.control()
        clearance = self.clearance(snap)
        step = None
        certain = not snap.sigma_m[0] > cfg.max_position_error_m  # unknown (NaN) is capped
        fresh = bool(snap.position_age_s[0] <= cfg.stale_after_s)
        own_fresh = fresh and certain
        health = (Health.LOST if not known else Health.STALE if not fresh
                  else Health.FRESH if certain else Health.UNCERTAIN)  # fmt: skip
        if control.send and known:
            step = self.controller.step(
                pos, own_fresh, team, control.mode, control.target, control.descend,
                coord.z_land, clearance_m=clearance, drift_domain=snap.drift_domain[0],
            )  # fmt: skip
            self.send(
                vehicle.sysid,
                velocity_setpoint(vehicle.sysid, step.vel_ned, int(now * 1000) & 0xFFFFFFFF),
            )
            coord.observe(now, step, pos, team, self.sender)
            self.last_step = step
        if known:
            self._publish(vehicle, pos, clearance)
            self._follow_cells(pos)
        self.stats.compute_ms.append(1e3 * (time.perf_counter() - t0))
        self._record(now, pos, step, control.mode.value, health)

    def _record(self, now: float, pos: np.ndarray, step: AgentStep | None, mode: str,
                health: Health) -> None:  # fmt: skip
        """The run folder's rows of one tick: its vehicle's state, then its setpoint and metrics
        when it sent one."""
        rec, life = self.recorder, self.coordinator.lifecycle
        if rec is None or life is None or self.sysid is None:
            return
        sysid = self.sysid
        sent = {sysid: int(health)} if step is not None else {}
        self.record_states(now, {sysid: life}, {sysid: self.robot}, sent)
        if step is None:
            return
        rec.setpoint_rows(now, np.array([sysid]), [self.robot], np.array([int(health)]),
                          pos[None], step.u_domain[None], step.vel_ned[None])  # fmt: skip
        min_h = step.min_distance**2 - self.safety.d_safe**2
        rec.metrics_row(now, step.H_local, min_h, len(step.coverage) + 1, math.nan,
                        self.stats.compute_ms[-1], mode, self.coordinator.phase.name.lower(),
                        self.h_max, self.density_version)  # fmt: skip

    # -- bus side -------------------------------------------------------------------------------
    def clearance(self, snap: FleetSnapshot) -> float:
        """Its position clearance (m) in its one-vehicle ``snap``, as the central loop counts it
        (`loop.clearance_m`)."""
        cfg = self.config
        return float(clearance_m(snap.sigma_m, snap.drift_spread_m_s, cfg.position_error_floor_m,
                                 cfg.max_position_error_m, self.safety.alpha_gain)[0])  # fmt: skip

    def _publish(self, vehicle: FleetVehicle, pos_domain: np.ndarray, clearance: float) -> None:
        pos = self.frame.enu_from_domain(pos_domain)
        cell = keys.cell_of(pos[0], pos[1], self.cell_m)
        if cell != self._publish_cell or self._publisher is None:
            if self._publisher is not None:
                self._publisher.undeclare()
            self._publisher = self.session.declare_publisher(
                keys.state_key(self.mission, self.sysid, cell)
            )
            self._publish_cell = cell
        # What it moves by: its velocity report and the drift that report does not explain.
        vn, ve, vd = (v + w for v, w in zip(vehicle.vel_ned_m_s, vehicle.local_track.drift,
                                            strict=True))  # fmt: skip
        self._seq += 1
        state = VehicleState(
            sysid=self.sysid,
            boot_id=self.boot_id,
            seq=self._seq & 0xFFFFFFFF,
            stamp_ns=self.stamps.unix_of(vehicle.position_at),
            phase=self.coordinator.phase,
            pos_enu_m=(float(pos[0]), float(pos[1]), float(pos[2])),
            vel_enu_mps=(ve, vn, -vd),
            flags=self.coordinator.flags,
            clearance_m=clearance,
            robot=self.robot,
        )
        self._publisher.put(state.encode())
        self.stats.published += 1

    def _follow_cells(self, pos_domain: np.ndarray) -> None:
        x, y, _ = self.frame.enu_from_domain(pos_domain)
        cell = keys.cell_of(x, y, self.cell_m)
        if not self._cells.follow(cell, self._on_state):
            return
        self.stats.resubscriptions += 1
        (x0, y0), (x1, y1) = self._domain_cells
        self._everyone_in_view = (
            x0 >= cell[0] - 1 and x1 <= cell[0] + 1 and (y0 >= cell[1] - 1 and y1 <= cell[1] + 1)
        )

    def _on_state(self, data: bytes) -> None:
        self.stats.received += 1
        if not self.options.faults.active:
            self.table.ingest(data, self.clock.now())
            return
        now = self.clock.now()
        delay = self._shaper.admit(Direction.DOWNLINK, now)  # mission seconds from now
        if delay is None:
            self.stats.injected_drops += 1
        elif delay <= 0.0:
            self.table.ingest(data, now)
        else:
            # From the drain, not the arrival: up to a period more than the delay asked for.
            self.stats.injected_delays += 1
            self._loop.call_later(self.clock.delay_to(now + delay), self._ingest_now, data)

    def _ingest_now(self, data: bytes) -> None:
        self.table.ingest(data, self.clock.now())

    def _on_query(self, query) -> None:
        with query:
            verb = keys.verb_of_command_key(str(query.key_expr))
            try:
                name = command_file(query.payload) if verb == "density" else None
                target = None if verb == "density" else target_sysid(query.payload)
            except ValueError as err:
                query.reply_err(json.dumps({"sysid": self.sysid, "error": str(err)}))
                return
            if verb is None or (target is not None and target != self.sysid):
                return
            now = self.clock.now()
            if name is not None:
                answer = self._change_density(name)
            else:
                answer = self.coordinator.command(verb, now, self.sender,
                                                  only_this=target is not None)  # fmt: skip
            self.flush_commands(now)
            self.drain_events(now)
            reply = {"sysid": self.sysid, "robot": self.robot, "answer": answer}
            query.reply(query.key_expr, json.dumps(reply))

    def _change_density(self, name: str) -> str:
        """`density FILE` from the bus: this agent loads FILE itself (`config.density_file`)."""
        if self.coordinator.ending is not None:
            return "error: density refused: the mission is ending"
        answer, note = self.replace_density(name)
        if note is None:
            self.coordinator.events.notice(answer)
            return answer
        self.controller.problem = self.scenario.problem
        self.coordinator.density_changed(note)
        return answer

    async def _statuses(self) -> None:
        k = 0
        while True:
            k += 1
            await self.clock.sleep_until(k * STATUS_PERIOD_S)
            if self._status is not None:
                self._status.put(json.dumps(self.status()))

    def status(self) -> dict:
        """What a dashboard (or a test) reads on the status key."""
        step = self.last_step
        compute = self.stats.compute_ms[-200:]
        return {
            "t": round(self.clock.now(), 3),
            "sysid": self.sysid,
            "robot": self.robot,
            "boot_id": self.boot_id,
            "phase": self.coordinator.phase.name.lower(),
            "describe": self.coordinator.describe(),
            "coverage": list(step.coverage) if step else [],
            "obstacles": list(step.obstacles) if step else [],
            "ghosts": list(step.ghosts) if step else [],
            "fresh": self._fresh_ids(),
            "H_local": None if step is None or math.isnan(step.H_local) else step.H_local,
            "speed": float(np.linalg.norm(step.u_domain)) if step else None,
            "settled": self.coordinator.settled,
            "cells": len(self._cells) if self._cells is not None else 0,
            "heard": sorted(self.table.entries),
            "ticks": self.stats.ticks,
            "overruns": self.stats.overruns,
            "published": self.stats.published,
            "received": self.stats.received,
            "injected_drops": self.stats.injected_drops,
            "injected_delays": self.stats.injected_delays,
            "compute_ms_p50": float(np.median(compute)) if compute else None,
            "neighbours": self.table.counters.as_dict(),
            "link": self.link.counters().as_dict() if self.link is not None else {},
        }

    def _fresh_ids(self) -> list[int]:
        now = self.clock.now()
        stale = self.config.stale_after_s
        return sorted(s for s, n in self.table.entries.items() if now - n.seen_at <= stale)


__all__ = ["Agent", "AgentOptions", "Phase"]
