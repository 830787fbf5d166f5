"""The sans-I/O core of a swarm: every vehicle, their shared physics and their schedule.

:meth:`Fleet.step` advances the physics by one fixed step and polls exactly the vehicles that have
something due (a heap keyed by due time), so the cost per step does not grow with idle vehicles.
No sockets, no clock: the caller owns time.
"""

from __future__ import annotations

import heapq
import math

import numpy as np
import pymap3d

from protocols.mavlink.codec import MAVLinkMessage
from sim_vehicle.config import SwarmConfig
from sim_vehicle.dynamics import Dynamics
from sim_vehicle.faults import GpsFault
from sim_vehicle.flavours import FLAVOURS
from sim_vehicle.flavours.base import FailsafeAction
from sim_vehicle.layout import home_positions
from sim_vehicle.params import ParamStore
from sim_vehicle.sensors import AltitudeJitter, PositionSensors, VelocityBias
from sim_vehicle.snapshot import Snapshot, take_snapshot
from sim_vehicle.vehicle import Vehicle

_GOLDEN = 0.6180339887498949


class Fleet:
    def __init__(self, config: SwarmConfig, *, wait_for_client: bool) -> None:
        self.config = config
        self.flavour = FLAVOURS[config.flavour]()
        self.dyn = Dynamics(1.0 / config.physics_hz)
        self.time_s = 0.0
        seeds = np.random.SeedSequence(config.seed)
        sensor_seed, uid_seed, self.fault_seed, jitter_seed, bias_seed = seeds.spawn(5)
        self.sensors = PositionSensors(np.random.default_rng(sensor_seed))
        self.jitter = (
            AltitudeJitter(np.random.default_rng(jitter_seed), config.alt_jitter_m)
            if config.alt_jitter_m > 0
            else None
        )
        self._home_up: np.ndarray | None = None
        self.velocity_bias = (
            VelocityBias(np.random.default_rng(bias_seed), config.velocity_bias_m_s)
            if config.velocity_bias_m_s > 0
            else None
        )
        self._uid_high = int(uid_seed.generate_state(1)[0]) | 1
        self._origins = np.zeros((0, 3))
        self._reported: np.ndarray | None = None
        self._snap: Snapshot | None = None
        self._heap: list[tuple[float, int]] = []
        self._scheduled: list[float] = []
        self.vehicles: list[Vehicle] = []
        self._overrides = dict(config.params)
        if config.gcs_failsafe is not None:
            name, value = self.flavour.gcs_failsafe_param(FailsafeAction(config.gcs_failsafe))
            self._overrides.setdefault(name, value)
        homes = home_positions(config.origin, config.count, config.spacing_m, config.layout)
        for i in range(config.count):
            lat, lon, alt = (float(c) for c in homes[i])
            v = self._add(config.sysid(i), (lat, lon, alt))
            if not (wait_for_client and self.flavour.waits_for_client):
                v.start_boot(self.time_s)
                self.reschedule(v)

    def _add(self, sysid: int, home: tuple[float, float, float]) -> Vehicle:
        index = len(self.vehicles)
        params = ParamStore(
            self.flavour.param_specs(), {**self._overrides, self.flavour.sysid_param: sysid}
        )
        body = self.dyn.add_body(self.flavour.tuning(params).limits)
        self.sensors.add_body(self.config.pos_noise_m)
        if self.jitter is not None:
            self.jitter.add_body()
        if self.velocity_bias is not None:
            self.velocity_bias.add_body()
        self._origins = np.vstack([self._origins, home])
        v = Vehicle(
            index=index,
            sysid=sysid,
            uid=(self._uid_high << 32) | index,
            flavour=self.flavour,
            dyn=self.dyn,
            body=body,
            origin=home,
            params=params,
            boot_time_s=self.config.boot_time_s,
            stream_phase=(index * _GOLDEN) % 1.0,
            snapshot=self.snapshot,
        )
        self.vehicles.append(v)
        self._scheduled.append(math.inf)
        self._snap = None
        return v

    def add_duplicate(self, of_index: int, offset_ne_m: tuple[float, float]) -> Vehicle:
        """A second, independent vehicle claiming the system id of vehicle ``of_index``."""
        victim = self.vehicles[of_index]
        north, east = offset_ne_m
        lat, lon, alt = pymap3d.enu2geodetic(east, north, 0.0, *victim.origin)
        v = self._add(victim.sysid, (float(lat), float(lon), float(alt)))
        v.start_boot(self.time_s)
        self.reschedule(v)
        return v

    def snapshot(self) -> Snapshot:
        """What every vehicle reports in the current step (computed once per step, on demand)."""
        if self._snap is None:
            reported = self._reported if self._reported is not None else self.dyn.pos_ned
            o = self._origins
            self._snap = take_snapshot(
                self.dyn, reported, o[:, 0], o[:, 1], o[:, 2], home_up_m=self._home_up
            )
        return self._snap

    def step(self) -> list[tuple[Vehicle, list[MAVLinkMessage]]]:
        """Advance one physics step; return the messages each due vehicle sends."""
        if self.velocity_bias is not None:
            self.dyn.vel_bias = self.velocity_bias.sample(self.dyn.dt_s)
        self.dyn.step()
        self.time_s += self.dyn.dt_s
        self._reported = self.sensors.sample(self.dyn.pos_ned, self.dyn.dt_s)
        if self.jitter is not None:
            flying = np.array([v.flying for v in self.vehicles], dtype=bool)
            self._home_up = self.jitter.sample(self.time_s, flying)
        self._snap = None
        now = self.time_s
        out = []
        heap = self._heap
        while heap and heap[0][0] <= now:
            due, index = heapq.heappop(heap)
            if due != self._scheduled[index]:
                continue  # superseded by an earlier entry
            v = self.vehicles[index]
            self._scheduled[index] = math.inf
            msgs = v.poll(now)
            if msgs:
                out.append((v, msgs))
            self.reschedule(v)
        return out

    def reschedule(self, v: Vehicle) -> None:
        """Make sure ``v`` is polled at its next due time (call after input or a fault)."""
        due = v.next_due()
        if due < self._scheduled[v.index]:
            self._scheduled[v.index] = due
            heapq.heappush(self._heap, (due, v.index))

    def set_gps(self, index: int, fault: GpsFault) -> None:
        v = self.vehicles[index]
        self.sensors.set_gps(v.body, fault)
        v.set_gps(fault, self.time_s)
