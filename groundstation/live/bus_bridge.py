"""The central service on the bus (optional, `[mission.bus]`): states and metrics out, commands in.

Composed next to a running `MissionService` (it only reads the service and calls its
`operator`), so the service works unchanged without Zenoh. After every control tick it publishes

- each vehicle's `VehicleState` on the agents' key (`swarm/<mission>/cell/<cx>/<cy>/vehicle/<sysid>/
  state`), with the phase mapped from the lifecycle and the swarm phase, and the ENDING flag once
  the mission ends: a dashboard reads a central and a decentralised mission the same way;
- the tick's metrics as JSON on `swarm/<mission>/fleet/metrics`:
  {"t", "phase", "paused", "H", "min_barrier", "active", "vehicles": {sysid: lifecycle phase}}.

Operator commands come through the mission's command queryable, as for the agents: start, pause,
resume, land, rtl, status; `land` with {"sysid": N} lands vehicle N only. The answer is the
supervisor's line: {"service": true, "answer": "ok: …"}.
"""

from __future__ import annotations

import asyncio
import json
import math
import secrets
import time

import numpy as np

from groundstation.config.keyspace import cell_size_m, mission_name
from groundstation.live.service import MissionService
from groundstation.live.supervisor import SwarmPhase
from groundstation.vehicles.autopilots import LaunchStep
from groundstation.vehicles.lifecycle import Phase as LifePhase
from protocols.bus import keys
from protocols.bus.config import BusConfig
from protocols.bus.payload import ROBOT_UNKNOWN, Flag, Phase, StampClock, VehicleState
from protocols.bus.query import command_file, target_sysid
from protocols.bus.session import open_session

_SWARM_PHASE = {
    SwarmPhase.WAITING: Phase.AIRBORNE,
    SwarmPhase.STAGING: Phase.STAGING,
    SwarmPhase.COVERING: Phase.COVERING,
    SwarmPhase.ENDING: Phase.LANDING,
    SwarmPhase.DONE: Phase.LANDING,
    SwarmPhase.ABORTED: Phase.LANDING,
}


def vehicle_phase(service: MissionService, sysid: int) -> Phase:
    """The bus phase of one of the service's vehicles."""
    sup = service.supervisor
    life = sup.lifecycles[sysid]
    if life.phase in (LifePhase.WAIT_HEALTHY, LifePhase.READY):
        return Phase.IDLE
    if life.phase is LifePhase.LAUNCHING:
        late = life.launch_step in (LaunchStep.TAKEOFF, LaunchStep.PRESTREAM)
        return Phase.TAKING_OFF if late else Phase.PREPARING
    if life.phase is LifePhase.RETURNING or sysid in sup.descending:
        return Phase.LANDING
    if life.phase is LifePhase.LANDED:
        return Phase.LANDED
    if life.phase is LifePhase.FAILED:
        return Phase.FAILED
    if sup.paused and sup.phase in (SwarmPhase.STAGING, SwarmPhase.COVERING):
        return Phase.HOLDING
    return _SWARM_PHASE[sup.phase]


class ServiceBridge:
    """Publishes a running service's fleet on the bus and answers operator commands."""

    def __init__(self, service: MissionService, bus: BusConfig) -> None:
        self.service = service
        self.bus = bus
        self.mission = mission_name(service.scenario, bus)
        self.cell_m = bus.cell_m or cell_size_m(service.scenario, service.config, service.safety)
        self.boot_id = secrets.randbits(32)
        self.published = 0
        self.commands = 0
        self._seq: dict[int, int] = {}
        self._publishers: dict[int, tuple[keys.Cell, object]] = {}

    async def run(self) -> None:
        """Until cancelled; start it once the service has started."""
        service = self.service
        await service.started.wait()
        loop = asyncio.get_running_loop()
        self.stamps = StampClock(time.time_ns(), service.clock.now(), service.options.speedup)
        session = await loop.run_in_executor(None, open_session, self.bus)
        try:
            session.declare_queryable(
                keys.all_commands(self.mission),
                lambda query: loop.call_soon_threadsafe(self._on_query, query),
            )
            metrics = session.declare_publisher(keys.metrics_key(self.mission))
            seen = -1
            try:
                while True:
                    if service.stats.ticks != seen and service.last_tick is not None:
                        seen = service.stats.ticks
                        self._publish(session, metrics)
                    await asyncio.sleep(service.config.period_s / service.options.speedup / 2)
            finally:  # the service has ended (or stops): its last word, e.g. everyone LANDED
                if service.last_tick is not None:
                    self._publish(session, metrics)
        finally:
            session.close()

    def _publish(self, session, metrics) -> None:
        service = self.service
        sup = service.supervisor
        ending = sup.phase in (SwarmPhase.ENDING, SwarmPhase.DONE, SwarmPhase.ABORTED)
        flags = Flag.ENDING if ending else Flag.NONE
        ids = [s for s in sorted(sup.lifecycles) if service.fleet.vehicles[s].has_position]
        if ids:
            snap = service.fleet.snapshot(service.clock.now(), ids)
            pos_enu = service.frame.enu_from_domain(snap.pos_domain)
            counted = service.loop.clearance(snap)  # None: uncertainty not counted
            clearance = np.zeros(len(ids)) if counted is None else counted * service.frame.scale_m
            for sysid, pos, c in zip(ids, pos_enu, clearance.tolist(), strict=True):
                v = service.fleet.vehicles[sysid]
                vn, ve, vd = (a + w for a, w in zip(v.vel_ned_m_s, v.local_track.drift,
                                                    strict=True))  # fmt: skip
                seq = self._seq[sysid] = self._seq.get(sysid, 0) + 1
                state = VehicleState(
                    sysid, self.boot_id, seq, self.stamps.unix_of(v.position_at),
                    vehicle_phase(service, sysid), (float(pos[0]), float(pos[1]), float(pos[2])),
                    (ve, vn, -vd), flags, c, sup.robot_of.get(sysid, ROBOT_UNKNOWN),
                )  # fmt: skip
                self._publisher(session, sysid, pos).put(state.encode())
                self.published += 1
        tick = service.last_tick
        metrics.put(json.dumps({
            "t": round(tick.t, 3),
            "phase": sup.phase.value,
            "paused": sup.paused,
            "H": None if math.isnan(tick.H) else tick.H,
            "min_barrier": tick.min_barrier if np.isfinite(tick.min_barrier) else None,
            "active": tick.active,
            "vehicles": {str(s): life.phase.value for s, life in sorted(sup.lifecycles.items())},
        }))  # fmt: skip

    def _publisher(self, session, sysid: int, pos_enu: np.ndarray):
        cell = keys.cell_of(pos_enu[0], pos_enu[1], self.cell_m)
        known = self._publishers.get(sysid)
        if known is None or known[0] != cell:
            if known is not None:
                known[1].undeclare()
            pub = session.declare_publisher(keys.state_key(self.mission, sysid, cell))
            known = self._publishers[sysid] = (cell, pub)
        return known[1]

    def _on_query(self, query) -> None:
        with query:
            verb = keys.verb_of_command_key(str(query.key_expr))
            if verb is None:
                return
            try:
                if verb == "density":
                    text, sysid = f"density {command_file(query.payload)}", None
                else:
                    sysid = target_sysid(query.payload)
                    text = verb if sysid is None else f"land {sysid}"
            except ValueError as err:
                query.reply_err(json.dumps({"service": True, "error": str(err)}))
                return
            if sysid is not None and verb != "land":
                query.reply_err(json.dumps({"service": True, "error": f"{verb} takes no sysid"}))
                return
            self.commands += 1
            answer = self.service.operator(text)
            query.reply(query.key_expr, json.dumps({"service": True, "answer": answer}))
